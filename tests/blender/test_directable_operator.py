"""Directable weathering in Blender (issue 13): a painted mask, rain and wind from a direction or a lamp,
the spheroidal and cavernous modes, and the accessibility attribute with the material's hollows."""
from __future__ import annotations

import bpy
import numpy as np
import pytest
from mathutils import Euler


@pytest.fixture
def cube(settings):
    settings.resolution = 32
    settings.radius = 2.0
    cube = bpy.data.objects["Cube"]
    # Blender's cube has 8 vertices: the mask needs vertices to follow it across the faces.
    bpy.context.view_layer.objects.active = cube
    bpy.ops.object.mode_set(mode='EDIT')
    bpy.ops.mesh.select_all(action='SELECT')
    bpy.ops.mesh.subdivide(number_cuts=7)
    bpy.ops.object.mode_set(mode='OBJECT')
    return cube


def top_half_group(obj, name="top"):
    group = obj.vertex_groups.new(name=name)
    top = [v.index for v in obj.data.vertices if v.co.z > 0]
    group.add(top, 1.0, 'REPLACE')
    return group


def depth_by_height(obj):
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    depth = np.empty(len(mesh.vertices), np.float32)
    mesh.attributes["weathering_depth"].data.foreach_get("value", depth)
    z = co.reshape(-1, 3)[:, 2]
    return float(depth[z > 0.4].mean()), float(depth[z < -0.4].mean())


@pytest.mark.parametrize("invert", [False, True])
def test_a_vertex_group_says_where(cube, invert):
    top_half_group(cube)
    assert bpy.ops.object.weather_stone(mask="top", invert_mask=invert) == {'FINISHED'}
    top, bottom = depth_by_height(bpy.data.objects["Cube_weathered"])
    painted, spared = (bottom, top) if invert else (top, bottom)
    assert painted > 0.003 and spared < 0.1 * painted


def test_a_point_attribute_or_a_colour_masks_too(cube):
    n = len(cube.data.vertices)
    co = np.empty(n * 3, np.float32)
    cube.data.vertices.foreach_get("co", co)
    under = (co.reshape(-1, 3)[:, 2] < 0).astype(np.float32)
    cube.data.attributes.new("wet", 'FLOAT', 'POINT').data.foreach_set("value", under)
    colour = cube.data.color_attributes.new("paint", 'FLOAT_COLOR', 'POINT')
    colour.data.foreach_set("color", np.repeat(under, 4))
    for name in ("wet", "paint"):
        assert bpy.ops.object.weather_stone(mask=name) == {'FINISHED'}
        result = bpy.context.active_object
        top, bottom = depth_by_height(result)
        assert bottom > 0.003 and top < 0.1 * bottom, name
        bpy.data.objects.remove(result)
        bpy.context.view_layer.objects.active = cube
        cube.select_set(True)


def test_the_mask_search_lists_groups_and_attributes(ext, cube):
    top_half_group(cube, "rim")
    cube.data.attributes.new("wet", 'FLOAT', 'POINT')
    cube.data.attributes.new("per_face", 'FLOAT', 'FACE')
    found = ext.operators.properties.mask_names(None, bpy.context, "")
    names = [n for n, _ in found]
    assert "rim" in names and "wet" in names and "per_face" not in names and "position" not in names
    assert [n for n, _ in ext.operators.properties.mask_names(None, bpy.context, "RI")] == ["rim"]


def test_a_missing_mask_is_refused_naming_what_there_is(cube, state):
    top_half_group(cube, "rim")
    before = state()
    with pytest.raises(RuntimeError, match="no vertex group or point attribute 'rain'.*'rim'"):
        bpy.ops.object.weather_stone(mask="rain")
    assert state() == before


def test_a_mask_group_made_and_never_painted_is_refused(cube, state):
    # New in Weight Paint, set as the Mask, not painted yet: the job would give the stone back unchanged.
    cube.vertex_groups.new(name="Wear")
    before = state()
    with pytest.raises(RuntimeError, match="'Cube': the mask is 0 on every vertex, so nothing would weather"):
        bpy.ops.object.weather_stone(mask="Wear")
    assert state() == before
    cube.vertex_groups["Wear"].add([0], 0.5, 'REPLACE')
    assert bpy.ops.object.weather_stone(mask="Wear") == {'FINISHED'}


def all_one_mask(obj, kind):
    """The whole stone painted (weight 1 everywhere): a mask that changes nothing, unless it is lost."""
    if kind == "group":
        obj.vertex_groups.new(name="all").add(range(len(obj.data.vertices)), 1.0, 'REPLACE')
    else:
        attribute = obj.data.attributes.new("all", 'FLOAT', 'POINT')
        attribute.data.foreach_set("value", np.ones(len(obj.data.vertices), np.float32))


@pytest.mark.parametrize("kind", ["group", "attribute"])
@pytest.mark.parametrize("stack, culprit", [(("REMESH",), "Remesh"),
                                            (("BEVEL", "REMESH", "TRIANGULATE"), "Remesh"),
                                            (("TRIANGULATE", "REMESH"), "Remesh")])
def test_a_mask_a_modifier_drops_is_refused_naming_the_modifier(cube, state, kind, stack, culprit):
    """Issue 19, item 5: a Remesh under the stone rebuilds every vertex without the painted weights, which
    then read as 0: an all-one mask weathered nothing and reported success."""
    all_one_mask(cube, kind)
    for kind_of_modifier in stack:
        cube.modifiers.new(kind_of_modifier.title(), kind_of_modifier)
    before = state()
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone(mask="all")
    message = str(caught.value).strip()
    what = "vertex group" if kind == "group" else "point attribute"
    assert message == (f"Error: 'Cube': the mask {what} 'all' is on the object, but its modifier '{culprit}' "
                       "removes it from the evaluated mesh that is weathered; apply the modifier and paint the "
                       "mask on the result, or turn the modifier off")
    assert state() == before
    assert all(m.show_viewport for m in cube.modifiers)  # the stack was switched back as it was


@pytest.mark.parametrize("kind", ["group", "attribute"])
def test_a_mask_the_modifiers_keep_still_says_where(cube, kind):
    """No false alarm: Bevel and Triangulate carry the weights over to the vertices they make."""
    if kind == "group":
        top_half_group(cube, "top")
    else:
        co = np.empty(len(cube.data.vertices) * 3, np.float32)
        cube.data.vertices.foreach_get("co", co)
        top = (co.reshape(-1, 3)[:, 2] > 0).astype(np.float32)
        cube.data.attributes.new("top", 'FLOAT', 'POINT').data.foreach_set("value", top)
    cube.modifiers.new("Bevel", 'BEVEL')
    cube.modifiers.new("Triangulate", 'TRIANGULATE')
    assert bpy.ops.object.weather_stone(mask="top") == {'FINISHED'}
    top, bottom = depth_by_height(bpy.data.objects["Cube_weathered"])
    assert top > 0.003 and bottom < 0.1 * top


@pytest.mark.parametrize("domain, data_type, what", [
    ('FACE', 'FLOAT', "a Face attribute of type Float"),
    ('EDGE', 'FLOAT', "an Edge attribute of type Float"),
    ('CORNER', 'FLOAT_COLOR', "a Face Corner attribute of type Color"),
    ('POINT', 'INT', "a Point attribute of type Integer"),
    ('POINT', 'BOOLEAN', "a Point attribute of type Boolean"),
    ('POINT', 'FLOAT_VECTOR', "a Point attribute of type Vector"),
])
def test_a_mask_attribute_of_the_wrong_kind_is_refused_saying_what_it_is(cube, state, domain, data_type, what):
    """Issue 19, item 12: it was reported as missing, beside a list of what there is that left it out."""
    cube.data.attributes.new("wet", data_type, domain)
    before = state()
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone(mask="wet")
    message = str(caught.value).strip()
    assert message == (f"Error: 'Cube': the mask 'wet' is {what}; a mask must be a point-domain float or colour "
                       "attribute, or a vertex group: convert it (Attributes ▸ Convert Attribute), or paint a "
                       "vertex group")
    assert state() == before


def test_rain_from_a_sun_lamp_wears_the_side_it_shines_on(cube):
    bpy.ops.object.light_add(type='SUN')
    sun = bpy.context.active_object
    sun.rotation_euler = Euler((0.0, 0.0, 0.0))  # shines straight down: rain from above
    bpy.context.view_layer.objects.active = cube
    sun.select_set(False)
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(exposure_strength=1.0, exposure_object=sun.name) == {'FINISHED'}
    top, bottom = depth_by_height(bpy.context.active_object)
    assert top >= 2 * bottom
    # turned upside down, the same lamp wears the bottom; Weather From is ignored while a lamp is set
    bpy.data.objects.remove(bpy.context.active_object)
    sun.rotation_euler = Euler((np.pi, 0.0, 0.0))
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(exposure_strength=1.0, exposure_object=sun.name,
                                        exposure_direction=(0.0, 0.0, 1.0)) == {'FINISHED'}
    top, bottom = depth_by_height(bpy.context.active_object)
    assert bottom >= 2 * top


def test_a_weather_object_that_is_gone_is_refused(cube, state):
    before = state()
    with pytest.raises(RuntimeError, match="Weather Object 'Sun' is gone"):
        bpy.ops.object.weather_stone(exposure_strength=0.5, exposure_object="Sun")
    assert state() == before


@pytest.mark.parametrize("where", ["new", "turned", "nowhere"])
def test_a_weather_object_in_another_scene_is_refused_naming_that_scene(cube, state, where):
    """Issue 19, item 11: only this scene is evaluated, so another scene's lamp has a stale transform (a new
    one's reads as rain from above); it is refused before anything is read, saying where it is."""
    other = bpy.data.scenes.new("Elsewhere")
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", 'SUN'))
    if where != "nowhere":
        other.collection.objects.link(sun)
    if where == "turned":
        sun.rotation_euler = Euler((np.pi, 0.0, 0.0))  # shines up: rain from below
        other.view_layers[0].update()
    before = state()
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone(exposure_strength=1.0, exposure_object="Sun")
    message = str(caught.value).strip()
    assert "\n" not in message
    assert message.startswith("Error: the Weather Object 'Sun' is not in this scene ('Scene'; "), message
    assert ("it is in no scene)" if where == "nowhere" else "it is in scene 'Elsewhere')") in message, message
    assert state() == before
    # linked into this scene too, it is used, turned as it is
    bpy.context.scene.collection.objects.link(sun)
    assert bpy.ops.object.weather_stone(exposure_strength=1.0, exposure_object="Sun") == {'FINISHED'}
    top, bottom = depth_by_height(bpy.context.active_object)
    assert bottom >= 2 * top if where == "turned" else top >= 2 * bottom


@pytest.mark.parametrize("mode", ['SPHEROIDAL', 'CAVERNOUS'])
def test_the_tafoni_modes_run_from_the_operator(cube, mode):
    assert bpy.ops.object.weather_stone(mode=mode, steps=30, bubble_radius=3.0) == {'FINISHED'}
    result = bpy.context.active_object
    assert result.stone_weathering.mode == mode
    top, bottom = depth_by_height(result)
    assert top > 0 and bottom > 0


def test_a_sequence_in_a_tafoni_mode_is_refused(cube, state):
    before = state()
    with pytest.raises(RuntimeError, match="aging sequence follows iterations"):
        bpy.ops.object.weather_stone(mode='CAVERNOUS', sequence=True, iterations=3)
    assert state() == before


def test_moss_in_the_hollows_reads_a_labelled_accessibility_attribute(ext, cube):
    assert bpy.ops.object.weather_stone(hollows='MOSS') == {'FINISHED'}
    result = bpy.context.active_object
    mesh = result.data
    values = np.empty(len(mesh.vertices), np.float32)
    mesh.attributes["accessibility"].data.foreach_get("value", values)
    assert values.max() > 0
    material = result.material_slots[0].material
    assert material.name == "StoneWeathering Moss"
    shader = ext.operators.shader
    node = material.node_tree.nodes[shader.ACCESSIBILITY_NODE]
    assert node.label == shader.ACCESSIBILITY_NODE and node.attribute_name == "accessibility"
    # the moss mix reaches the surface's colour
    principled = next(n for n in material.node_tree.nodes if n.type == 'BSDF_PRINCIPLED')
    assert principled.inputs["Base Color"].links[0].from_node.name == "Moss in hollows"


@pytest.mark.parametrize("hollows", ['MOSS', 'DARKEN'])
def test_hollows_with_the_sources_materials_are_refused_and_leave_nothing(cube, state, hollows):
    """Issue 19, item 6: Materials: Source puts the source's materials on the result, so the StoneWeathering
    variant that draws the hollows went unused: the job reported success, the hollows were nowhere and
    "StoneWeathering Moss" was left in the file. Refused, naming the fix, with nothing made."""
    before = state()
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone(hollows=hollows, materials='SOURCE')
    name = hollows.title()
    assert str(caught.value).strip() == (
        f"Error: 'Cube': Hollows ({name}) needs Materials: Minerals: it is drawn by the StoneWeathering material, "
        "and Materials: Source gives the result the source's own ('Material'); set Materials to Minerals, or "
        "Hollows to None")
    assert state() == before  # no "StoneWeathering Moss" (state() lists every material)


def test_hollows_with_materials_source_on_a_source_without_materials_get_the_stone_material(cube):
    """A source with no material gives StoneWeathering under Materials: Source too: its hollows work."""
    cube.data.materials.clear()
    assert bpy.ops.object.weather_stone(hollows='MOSS', materials='SOURCE') == {'FINISHED'}
    result = bpy.context.active_object
    assert [slot.material.name for slot in result.material_slots] == ["StoneWeathering Moss"]


def test_no_accessibility_unless_asked(cube):
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    assert "accessibility" not in bpy.context.active_object.data.attributes
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(accessibility=True) == {'FINISHED'}
    result = bpy.context.active_object
    assert "accessibility" in result.data.attributes
    assert result.material_slots[0].material.name == "StoneWeathering"
