"""The material a weathered result gets: stone from the mineral colour and weathering depth attributes,
editable through its labelled nodes, kept when an artist rewired it, and the one the renders use."""
from __future__ import annotations

import bpy
import numpy as np


def upstream(socket):
    """Every node whose output reaches `socket`."""
    found = set()
    todo = [socket]
    while todo:
        for link in todo.pop().links:
            if link.from_node not in found:
                found.add(link.from_node)
                todo.extend(link.from_node.inputs)
    return found


def surface(material):
    output = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    return output.inputs["Surface"]


def labelled(material, label):
    node = material.node_tree.nodes.get(label)
    assert node is not None and node.label == label, f"no node named and labelled {label!r}"
    return node


def test_the_result_material_is_stone_coloured_by_the_attributes(ext, settings):
    shader = ext.operators.shader
    bpy.ops.object.weather_stone()
    material = bpy.context.active_object.data.materials[0]
    assert material.name == shader.MATERIAL_NAME
    colour = labelled(material, shader.COLOUR_NODE)
    depth = labelled(material, shader.DEPTH_NODE)
    assert (colour.attribute_name, depth.attribute_name) == ("mineral_colour", "weathering_depth")
    feeding = upstream(surface(material))
    assert {colour, depth} <= feeding
    # Crystal speckle and bump: a texture feeds the shading, not only the flat attribute colour.
    assert any(n.bl_idname == "ShaderNodeTexVoronoi" for n in feeding)
    bsdf = next(n for n in feeding if n.bl_idname == "ShaderNodeBsdfPrincipled")
    assert bsdf.inputs["Normal"].is_linked


def test_an_artists_rewired_material_is_kept_for_later_results(ext, settings, select):
    shader = ext.operators.shader
    bpy.ops.object.weather_stone()
    material = bpy.context.active_object.data.materials[0]
    tree = material.node_tree
    depth = labelled(material, shader.DEPTH_NODE)
    for link in list(depth.outputs[0].links) + list(depth.outputs["Color"].links):
        tree.links.remove(link)
    emission = tree.nodes.new("ShaderNodeEmission")
    tree.links.new(emission.outputs[0], surface(material))

    select(bpy.data.objects["Cube"])
    bpy.ops.object.weather_stone()
    result = bpy.context.active_object
    assert result.name != "Cube_weathered" and result.data.materials[0] == material
    assert [m.name for m in bpy.data.materials if m.name.startswith(shader.MATERIAL_NAME)] == [
        shader.MATERIAL_NAME]
    assert upstream(surface(material)) == {emission}
    assert not depth.outputs[0].is_linked


def test_the_renders_use_the_same_shader(ext):
    from scripts import render

    shader = ext.operators.shader
    made = render.stone_material("Render stone", feature_size=0.01, depth_scale=0.05)
    built = bpy.data.materials.new("Built")
    shader.build_stone_nodes(built, feature_size=0.01, depth_scale=0.05)
    kinds = sorted((n.bl_idname, n.label) for n in made.node_tree.nodes)
    assert kinds == sorted((n.bl_idname, n.label) for n in built.node_tree.nodes)
    assert {labelled(made, shader.COLOUR_NODE), labelled(made, shader.DEPTH_NODE)} <= upstream(surface(made))


def test_an_object_without_the_attributes_renders_stone_grey_not_black(ext, scene):
    # Cycles reads a missing attribute as black; assigning the material to an unweathered object (or a
    # mesh that lost its attributes) should still give stone.
    cube = bpy.data.objects["Cube"]
    cube.data.materials.clear()
    cube.data.materials.append(ext.operators.shader.result_material(depth_scale=0.1))
    scene.render.engine = 'CYCLES'
    scene.cycles.samples = 2
    scene.cycles.use_denoising = False
    scene.render.resolution_x = scene.render.resolution_y = 24
    scene.view_settings.view_transform = 'Standard'
    scene.world = None
    bpy.data.objects["Light"].data.energy = 3000
    bpy.ops.render.render()
    result = bpy.data.images["Render Result"]
    path = bpy.app.tempdir + "grey.png"
    result.save_render(filepath=path)
    image = bpy.data.images.load(path)
    pixels = np.array(image.pixels[:]).reshape(24, 24, 4)[8:16, 8:16, :3]  # the cube fills the middle
    assert pixels.mean() > 0.1
    # Grey-brown stone, not one saturated colour.
    assert pixels.mean(axis=(0, 1)).max() - pixels.mean(axis=(0, 1)).min() < 0.15
