"""The aging sequence (issue 12): iterations 1 … N as objects shown one per frame, from one weathering pass."""
from __future__ import annotations

import bpy
import numpy as np


def mesh_arrays(obj):
    mesh = obj.data
    co = np.empty(len(mesh.vertices) * 3, np.float32)
    mesh.vertices.foreach_get("co", co)
    corners = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", corners)
    depth = np.empty(len(mesh.vertices), np.float32)
    mesh.attributes["weathering_depth"].data.foreach_get("value", depth)
    return co, corners, depth


def test_three_steps_one_per_frame_each_equal_to_a_single_run(settings, state):
    settings.iterations = 3
    settings.radius = 2.0
    cube = bpy.data.objects["Cube"]
    before = state()["states"]["Cube"]
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = 10, 11
    scene.frame_set(10)
    assert bpy.ops.object.weather_stone(sequence=True) == {'FINISHED'}
    collection = bpy.data.collections["Cube_aging"]
    assert collection.name in cube.users_collection[0].children  # beside the original
    steps = [bpy.data.objects[f"Cube_aging_{k}"] for k in (1, 2, 3)]
    assert sorted(o.name for o in collection.objects) == [o.name for o in steps]
    assert [o.stone_weathering.iterations for o in steps] == [1, 2, 3]
    assert all(o.stone_weathering.source == "Cube" for o in steps)
    assert scene.frame_end == 12  # made long enough for every step
    assert state()["states"]["Cube"] == before and "Cube" in bpy.data.objects

    # Scrubbing: on each step's frame only that step shows, in the viewport and in renders; the first
    # shows before the sequence, the last after it.
    for frame, shown in ((9, 0), (10, 0), (11, 1), (12, 2), (13, 2)):
        scene.frame_set(frame)
        assert [o.hide_viewport for o in steps] == [k != shown for k in range(3)], frame
        assert [o.hide_render for o in steps] == [k != shown for k in range(3)], frame
    assert all(o.animation_data is not None and o.animation_data.action is not None for o in steps)

    # Step 2 is what a run with two iterations makes.
    scene.frame_set(11)
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj == cube)
    bpy.context.view_layer.objects.active = cube
    assert bpy.ops.object.weather_stone(iterations=2, sequence=False) == {'FINISHED'}
    single = bpy.context.active_object
    for got, want in zip(mesh_arrays(steps[1]), mesh_arrays(single)):
        np.testing.assert_array_equal(got, want)
    first, last = mesh_arrays(steps[0])[2], mesh_arrays(steps[2])[2]
    assert first.max() < last.max()  # the stone ages: the last step is eaten deeper


def test_each_step_takes_the_sources_uv_map_and_materials(settings):
    settings.iterations = 2
    settings.materials = 'SOURCE'
    assert bpy.ops.object.weather_stone(sequence=True) == {'FINISHED'}
    for k in (1, 2):
        obj = bpy.data.objects[f"Cube_aging_{k}"]
        assert "UVMap" in obj.data.uv_layers
        assert [m.name for m in obj.data.materials] == ["Material"]


def test_the_plain_function_makes_a_sequence_too(ext, settings):
    cube = bpy.data.objects["Cube"]
    written = ext.operators.weather_stone.weather_objects(bpy.context, [cube], iterations=2, sequence=True)
    assert [o.name for o in written] == ["Cube_aging_1", "Cube_aging_2"]
    assert not bpy.context.scene.stone_weathering.sequence  # the scene's settings stay as they were
