"""Bedding and rain that runs in Blender (issue 24): the operator's anisotropy and runoff, and the wetness
attribute on the result."""
from __future__ import annotations

import bpy
import numpy as np
import pytest


@pytest.fixture
def cube(settings):
    settings.resolution = 32
    settings.radius = 2.0
    return bpy.data.objects["Cube"]


def attribute(obj, name):
    values = np.empty(len(obj.data.vertices), np.float32)
    obj.data.attributes[name].data.foreach_get("value", values)
    return values


def test_wetness_is_written_only_when_asked_and_the_underside_is_dry(cube):
    assert bpy.ops.object.weather_stone(runoff=1.0) == {'FINISHED'}
    assert "wetness" not in bpy.context.active_object.data.attributes
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(runoff=1.0, wetness=True) == {'FINISHED'}
    result = bpy.context.active_object
    wet = attribute(result, "wetness")
    co = np.empty(len(result.data.vertices) * 3, np.float32)
    result.data.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    under = (co[:, 2] < -0.95) & (np.abs(co[:, 0]) < 0.8) & (np.abs(co[:, 1]) < 0.8)
    assert under.any() and np.all(wet[under] == 0)
    assert wet.max() > 0 and wet.max() <= 1


def test_anisotropy_changes_the_result_and_is_refused_in_the_tafoni_modes(cube):
    assert bpy.ops.object.weather_stone(anisotropy=1.0) == {'FINISHED'}
    ball = len(bpy.context.active_object.data.vertices)
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(anisotropy=3.0, bedding_source='STRATA', material_source='STRATA') \
        == {'FINISHED'}
    assert len(bpy.context.active_object.data.vertices) != ball
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    with pytest.raises(RuntimeError, match="anisotropy"):
        bpy.ops.object.weather_stone(mode='CAVERNOUS', anisotropy=2.0)


def test_joint_sets_open_the_stone_along_them(cube):
    assert bpy.ops.object.weather_stone(material_source='GRAINS') == {'FINISHED'}
    plain = bpy.context.active_object
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(material_source='GRAINS', joint_sets=2, joint_spacing=0.5,
                                        joint_width=0.1, joint_value=0.95) == {'FINISHED'}
    jointed = bpy.context.active_object
    assert attribute(jointed, "weathering_depth").mean() > attribute(plain, "weathering_depth").mean()
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    with pytest.raises(RuntimeError, match="joint set 1"):
        bpy.ops.object.weather_stone(joint_sets=1, joint_spacing=0.05, joint_width=0.04)


def test_the_stone_material_streaks_with_the_wetness(ext, cube):
    shader = ext.operators.shader
    assert bpy.ops.object.weather_stone(runoff=0.5, wetness=True) == {'FINISHED'}
    result = bpy.context.active_object
    material = result.data.materials[0]
    wet = material.node_tree.nodes[shader.WETNESS_NODE]
    assert wet.label == shader.WETNESS_NODE and wet.attribute_name == "wetness"
    assert "wetness" in result.data.attributes
    output = next(n for n in material.node_tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    found, todo = set(), [output.inputs["Surface"]]
    while todo:
        for link in todo.pop().links:
            if link.from_node not in found:
                found.add(link.from_node)
                todo.extend(link.from_node.inputs)
    assert wet in found  # it reaches the shading: colour and roughness
    bsdf = next(n for n in found if n.bl_idname == "ShaderNodeBsdfPrincipled")
    assert bsdf.inputs["Roughness"].is_linked


def test_an_objects_z_can_be_the_bedding(cube):
    from mathutils import Euler

    empty = bpy.data.objects.new("Beds", None)
    bpy.context.scene.collection.objects.link(empty)
    empty.rotation_euler = Euler((np.pi / 2, 0.0, 0.0))  # its Z along world -Y: vertical beds facing Y
    bpy.context.view_layer.update()
    kw = dict(anisotropy=3.0, material_source='STRATA', normal=(0.0, 1.0, 0.0))
    assert bpy.ops.object.weather_stone(bedding=(0.0, 1.0, 0.0), **kw) == {'FINISHED'}
    by_normal = attribute(bpy.context.active_object, "weathering_depth")
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone(bedding_object="Beds", **kw) == {'FINISHED'}
    by_object = attribute(bpy.context.active_object, "weathering_depth")
    np.testing.assert_allclose(np.sort(by_object), np.sort(by_normal), atol=1e-6)  # ±Y: the same planes
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    bpy.data.objects.remove(empty)
    with pytest.raises(RuntimeError, match="Bedding Object 'Beds' is gone"):
        bpy.ops.object.weather_stone(bedding_object="Beds", **kw)
