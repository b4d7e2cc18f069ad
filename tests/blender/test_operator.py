"""bpy.ops.object.weather_stone and its mesh conversion, on the real bpy module."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import bpy
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def world_vertices(obj):
    co = np.empty(len(obj.data.vertices) * 3, dtype=np.float64)
    obj.data.vertices.foreach_get("co", co)
    m = np.array([tuple(r) for r in obj.matrix_world])
    return co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]


def evaluated_bounds(ext, obj):
    vertices, _ = ext.operators.mesh_io.world_mesh(obj, bpy.context.evaluated_depsgraph_get())
    return vertices.min(axis=0), vertices.max(axis=0)


# --- mesh_io --------------------------------------------------------------------------------------------

def test_world_mesh_reads_the_default_cube_as_triangles(ext):
    vertices, triangles = ext.operators.mesh_io.world_mesh(bpy.data.objects["Cube"],
                                                           bpy.context.evaluated_depsgraph_get())
    assert vertices.shape == (8, 3) and vertices.dtype == np.float64
    assert triangles.shape == (12, 3)
    np.testing.assert_allclose(vertices.min(axis=0), -1, atol=1e-6)
    np.testing.assert_allclose(vertices.max(axis=0), 1, atol=1e-6)


def test_world_mesh_applies_modifiers_and_the_world_transform(ext):
    cube = bpy.data.objects["Cube"]
    array = cube.modifiers.new("Array", 'ARRAY')
    array.count = 2
    cube.location = (5.0, 0.0, 0.0)
    cube.scale = (1.0, 2.0, 0.5)
    cube.rotation_euler = (0.0, 0.0, math.pi / 2)
    vertices, triangles = ext.operators.mesh_io.world_mesh(cube, bpy.context.evaluated_depsgraph_get())
    assert len(triangles) == 24  # the array's second cube is there
    # Local x in [-1, 3] (array), y in [-1, 1]; scaled (1, 2, 0.5), then turned 90° about z, moved +5 in x.
    np.testing.assert_allclose(vertices.min(axis=0), (5 - 2, -1, -0.5), atol=1e-5)
    np.testing.assert_allclose(vertices.max(axis=0), (5 + 2, 3, 0.5), atol=1e-5)
    assert len(cube.data.vertices) == 8  # reading never touches the original mesh


def test_build_mesh_round_trips_geometry_and_attributes(ext):
    io = ext.operators.mesh_io
    bpy.ops.mesh.primitive_uv_sphere_add(segments=12, ring_count=6)
    sphere = bpy.context.active_object
    vertices, triangles = io.world_mesh(sphere, bpy.context.evaluated_depsgraph_get())
    n = len(vertices)
    rng = np.random.default_rng(1)
    colours = rng.random((n, 4)).astype(np.float32)
    index = rng.integers(0, 3, n)
    depth = rng.random(n)
    mesh = io.build_mesh("round_trip", vertices, triangles, colours=colours, mineral_index=index, depth=depth)
    assert mesh.validate() is False  # nothing needed fixing
    assert len(mesh.polygons) == len(triangles)
    np.testing.assert_allclose(io.local_vertices(mesh), vertices, atol=1e-5)
    got = np.empty(len(mesh.loops), dtype=np.int32)
    mesh.loops.foreach_get("vertex_index", got)
    np.testing.assert_array_equal(got, triangles.ravel())

    colour = mesh.color_attributes["mineral_colour"]
    assert (colour.domain, colour.data_type) == ('POINT', 'FLOAT_COLOR')
    assert mesh.color_attributes.active_color.name == "mineral_colour"
    np.testing.assert_allclose(io.read_attribute(mesh, "mineral_colour"), colours, atol=1e-6)
    assert (mesh.attributes["mineral_index"].domain, mesh.attributes["mineral_index"].data_type) == ('POINT', 'INT')
    np.testing.assert_array_equal(io.read_attribute(mesh, "mineral_index"), index)
    assert (mesh.attributes["weathering_depth"].domain,
            mesh.attributes["weathering_depth"].data_type) == ('POINT', 'FLOAT')
    np.testing.assert_allclose(io.read_attribute(mesh, "weathering_depth"), depth, atol=1e-6)


def test_build_mesh_moves_world_vertices_into_an_objects_local_space(ext):
    io = ext.operators.mesh_io
    matrix = np.diag([2.0, 2.0, 2.0, 1.0])
    matrix[:3, 3] = (1.0, 2.0, 3.0)
    world = np.array([[1.0, 2.0, 3.0], [3.0, 2.0, 3.0], [1.0, 4.0, 3.0]])
    mesh = io.build_mesh("local", world, np.array([[0, 1, 2]]), inverse_matrix=np.linalg.inv(matrix))
    np.testing.assert_allclose(io.local_vertices(mesh), [[0, 0, 0], [1, 0, 0], [0, 1, 0]], atol=1e-6)


# --- the operator ---------------------------------------------------------------------------------------

def test_weathers_the_selected_cube_into_a_new_selected_object(ext, settings, state):
    before = state()["states"]["Cube"]
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    result = bpy.data.objects["Cube_weathered"]
    assert bpy.context.view_layer.objects.active == result
    assert [o.name for o in bpy.context.selected_objects] == ["Cube_weathered"]
    assert state()["states"]["Cube"] == before  # the original is untouched
    assert len(result.data.polygons) > 100
    mesh = result.data
    assert mesh.validate() is False  # a clean mesh: nothing needed fixing
    assert all(p.use_smooth for p in mesh.polygons)
    assert mesh.color_attributes["mineral_colour"].domain == 'POINT'
    assert mesh.color_attributes["mineral_colour"].data_type == 'FLOAT_COLOR'
    assert mesh.attributes["mineral_index"].data_type == 'INT'
    assert mesh.attributes["weathering_depth"].data_type == 'FLOAT'
    index = ext.operators.mesh_io.read_attribute(mesh, "mineral_index")
    assert index.min() >= 0 and index.max() < len(settings.minerals)
    assert ext.operators.mesh_io.read_attribute(mesh, "weathering_depth").max() > 0
    assert result.users_collection == bpy.data.objects["Cube"].users_collection


def test_result_material_reads_the_mineral_colour_and_depth_attributes(settings):
    bpy.ops.object.weather_stone()
    material = bpy.data.objects["Cube_weathered"].data.materials[0]
    assert material.name == "StoneWeathering"
    nodes = material.node_tree.nodes
    attributes = {n.attribute_name: n for n in nodes if n.bl_idname == "ShaderNodeAttribute"}
    assert set(attributes) == {"mineral_colour", "weathering_depth", "wetness"}
    bsdf = next(n for n in nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    assert bsdf.inputs["Roughness"].default_value == pytest.approx(0.85)
    assert bsdf.inputs["Base Color"].is_linked

    def upstream(socket, seen=None):
        for link in socket.links:
            yield link.from_node
            for s in link.from_node.inputs:
                yield from upstream(s)

    feeding = set(upstream(bsdf.inputs["Base Color"]))
    assert set(attributes.values()) <= feeding  # both attributes reach the base colour
    # A second result shares the material, so an artist's rewiring carries over.
    bpy.ops.object.weather_stone()
    assert bpy.context.active_object.data.materials[0] == material


def test_settings_are_recorded_on_the_result_and_saved_in_the_blend(settings, tmp_path):
    settings.seed = 7
    settings.minerals[0].name = "quartz"
    bpy.ops.object.weather_stone()
    path = str(tmp_path / "weathered.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    record = bpy.data.objects["Cube_weathered"].stone_weathering
    assert record.source == "Cube"
    assert (record.resolution, record.seed) == (24, 7)
    assert record.radius == pytest.approx(1.5)
    assert [m.name for m in record.minerals] == ["quartz", "medium", "fragile"]
    assert bpy.context.scene.stone_weathering.seed == 7


def test_unset_operator_properties_come_from_the_scene_and_set_ones_win(settings):
    settings.seed = 3
    bpy.ops.object.weather_stone(resolution=16, minerals=[
        {"name": "only", "lower": 0.0, "upper": 1.0, "radius_scale": 1.0, "spread_scale": 0.2,
         "colour": (1.0, 0.0, 0.0)}])
    record = bpy.context.active_object.stone_weathering
    assert record.resolution == 16
    assert record.seed == 3
    assert [m.name for m in record.minerals] == ["only"]
    assert settings.resolution == 24  # the call did not change the panel's settings
    colours = np.unique(np.round(
        bpy.context.active_object.data.color_attributes["mineral_colour"].data[0].color[:3], 4))
    assert tuple(colours) == (0.0, 1.0)


def test_radius_zero_gives_the_voxelised_remeshed_original(ext, settings):
    settings.radius = 0.0
    bpy.ops.object.weather_stone()
    result = bpy.data.objects["Cube_weathered"]
    vertices = world_vertices(result)
    voxel = 2.0 / settings.resolution
    np.testing.assert_allclose(vertices.min(axis=0), -1, atol=voxel)
    np.testing.assert_allclose(vertices.max(axis=0), 1, atol=voxel)
    depth = ext.operators.mesh_io.read_attribute(result.data, "weathering_depth")
    assert np.abs(depth).max() < voxel


def test_weathering_erodes_inside_the_original(settings):
    settings.radius = 3.0
    bpy.ops.object.weather_stone()
    vertices = world_vertices(bpy.data.objects["Cube_weathered"])
    voxel = 2.0 / settings.resolution
    assert np.all(np.abs(vertices) <= 1 + voxel)
    # Corners get rounded: no vertex sits near a cube corner any more.
    assert np.linalg.norm(vertices, axis=1).max() < math.sqrt(3) - 2 * voxel


def test_modifiers_and_transform_are_respected(ext, settings, state):
    cube = bpy.data.objects["Cube"]
    array = cube.modifiers.new("Array", 'ARRAY')
    array.count = 2
    cube.location = (4.0, -2.0, 1.0)
    cube.rotation_euler = (0.3, 0.2, 0.5)
    cube.scale = (0.5, 1.0, 2.0)
    bpy.context.view_layer.update()
    before = state()["states"]["Cube"]
    settings.radius = 0.0
    bpy.ops.object.weather_stone()
    result = bpy.data.objects["Cube_weathered"]
    lower, upper = evaluated_bounds(ext, cube)
    voxel = float(np.max(upper - lower)) / settings.resolution
    vertices = world_vertices(result)
    np.testing.assert_allclose(vertices.min(axis=0), lower, atol=1.5 * voxel)
    np.testing.assert_allclose(vertices.max(axis=0), upper, atol=1.5 * voxel)
    np.testing.assert_allclose(np.array(result.matrix_world), np.array(cube.matrix_world), atol=1e-6)
    assert len(result.modifiers) == 0  # the array is baked into the result, not applied twice
    assert state()["states"]["Cube"] == before


def test_every_selected_mesh_is_weathered_and_other_types_are_skipped(settings, select):
    bpy.ops.mesh.primitive_uv_sphere_add(location=(4, 0, 0))
    bpy.ops.mesh.primitive_cylinder_add(location=(-4, 0, 0))
    select(bpy.data.objects["Cube"], bpy.data.objects["Sphere"], bpy.data.objects["Cylinder"],
           bpy.data.objects["Camera"])
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    names = sorted(o.name for o in bpy.context.selected_objects)
    assert names == ["Cube_weathered", "Cylinder_weathered", "Sphere_weathered"]
    assert bpy.context.view_layer.objects.active.name == "Cube_weathered"  # the active one's result
    assert "Camera_weathered" not in bpy.data.objects
    sphere = world_vertices(bpy.data.objects["Sphere_weathered"])
    assert np.linalg.norm(sphere.mean(axis=0) - (4, 0, 0)) < 0.2


def test_objects_weathered_together_share_one_voxel_size(ext, settings, select):
    # A set of assets must erode by the same world depth: the largest object sets the voxel size.
    bpy.ops.mesh.primitive_cube_add(size=6.0, location=(10, 0, 0))
    big = bpy.context.active_object
    select(bpy.data.objects["Cube"], big)
    scene = bpy.context.scene.stone_weathering
    job = ext.operators.inputs.prepare_job(bpy.context, scene)
    assert job.settings.voxel_size == pytest.approx(6.0 / scene.resolution)
    small = next(i for i in job.inputs if i.name == "Cube")
    assert small.estimate.voxel_size == pytest.approx(6.0 / scene.resolution)
    select(bpy.data.objects["Cube"])
    alone = ext.operators.inputs.prepare_job(bpy.context, scene)
    assert alone.settings.voxel_size is None and alone.inputs[0].estimate.voxel_size == pytest.approx(2.0 / scene.resolution)


def test_objects_that_touch_weather_on_one_world_lattice(ext, settings, select):
    """Weathered together, a cube and the bigger block it touches each come out exactly as they do alone at
    the shared voxel size: ε and the material are keyed on one world lattice, so where the stones meet
    nothing depends on which job or which neighbour produced them."""
    core = ext.core
    bpy.ops.mesh.primitive_cube_add(size=4.0, location=(3, 0, 0))  # its face x = 1 touches the cube's
    block = bpy.context.active_object
    cube = bpy.data.objects["Cube"]
    select(cube, block)
    scene = bpy.context.scene.stone_weathering
    job = ext.operators.inputs.prepare_job(bpy.context, scene)
    h = job.settings.voxel_size
    assert h == pytest.approx(4.0 / scene.resolution)
    grids = [core.volume.voxelise.grid_for(*i.bounds, h, 0) for i in job.inputs]
    for grid in grids:  # both grids sit on the world lattice of spacing h
        np.testing.assert_allclose(np.asarray(grid.origin), grid.lattice_origin * h, atol=1e-9)
    job.run()
    for item, together in zip(job.inputs, job.results):
        alone = core.weather_mesh(item.vertices, item.triangles, job.settings)
        np.testing.assert_array_equal(together.vertices, alone.vertices)
        np.testing.assert_array_equal(together.mineral_index, alone.mineral_index)
    # and both results have surface at the plane where they touch
    near = [np.abs(r.vertices[:, 0] - 1.0) < 2 * h for r in job.results]
    assert all(n.any() for n in near)


def test_keep_original_off_replaces_the_original_mesh_only(ext, settings, state):
    cube = bpy.data.objects["Cube"]
    cube.modifiers.new("Bevel", 'BEVEL')
    before = state()
    bpy.ops.object.weather_stone(keep_original=False)
    after = state()
    assert after["objects"] == before["objects"]
    cube = bpy.data.objects["Cube"]
    assert len(cube.data.polygons) > 100
    assert "mineral_colour" in cube.data.color_attributes
    assert len(cube.modifiers) == 0
    assert cube.stone_weathering.source == "Cube"
    assert after["states"]["Cube"]["matrix"] == before["states"]["Cube"]["matrix"]


def test_target_face_count_decimates_and_keeps_the_attributes(ext, settings):
    bpy.ops.object.weather_stone(target_faces=400)
    mesh = bpy.data.objects["Cube_weathered"].data
    assert 300 <= len(mesh.polygons) <= 420
    assert "mineral_colour" in mesh.color_attributes
    assert {"mineral_index", "weathering_depth"} <= set(mesh.attributes.keys())
    assert mesh.materials[0].name == "StoneWeathering"
    assert not bpy.data.objects["Cube_weathered"].modifiers


def test_undo_restores_the_scene_exactly(settings, state):
    bpy.ops.ed.undo_push(message="before weathering")
    before = state()
    # The second argument asks for the undo step a click in the UI makes (script calls skip it).
    assert bpy.ops.object.weather_stone('EXEC_DEFAULT', True) == {'FINISHED'}
    assert "Cube_weathered" in bpy.data.objects
    bpy.ops.ed.undo()
    assert state() == before
    bpy.ops.ed.redo()
    assert "Cube_weathered" in bpy.data.objects


def test_undo_after_replacing_the_original_brings_it_back(settings, state):
    bpy.data.objects["Cube"].modifiers.new("Bevel", 'BEVEL')
    bpy.ops.ed.undo_push(message="before weathering")
    before = state()
    bpy.ops.object.weather_stone('EXEC_DEFAULT', True, keep_original=False)
    assert state() != before
    bpy.ops.ed.undo()
    assert state() == before


def test_invoke_in_background_runs_synchronously(settings):
    assert bpy.app.background
    assert bpy.ops.object.weather_stone('INVOKE_DEFAULT') == {'FINISHED'}
    assert "Cube_weathered" in bpy.data.objects


def test_image_stack_material(ext, settings, tmp_path, state):
    for i in range(3):
        image = bpy.data.images.new(f"slice{i}", 8, 8)
        pixels = np.random.default_rng(i).random((8, 8, 4)).astype(np.float32)
        pixels[..., 3] = 1
        image.pixels.foreach_set(pixels.ravel())
        image.filepath_raw = str(tmp_path / f"slice_{i:02d}.png")
        image.file_format = 'PNG'
        image.save()
        bpy.data.images.remove(image)
    (tmp_path / "notes.txt").write_text("not an image, ignored")
    settings.material_source = 'IMAGE_STACK'
    settings.image_folder = str(tmp_path)
    images_before = state()["images"]
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    assert "Cube_weathered" in bpy.data.objects
    assert state()["images"] == images_before  # the slices were read and their datablocks removed


def test_image_stack_loader_returns_rgba_slices_in_name_order(ext, tmp_path, state):
    for i, value in enumerate((0.25, 0.75)):
        image = bpy.data.images.new(f"s{i}", 4, 2)
        pixels = np.full((2, 4, 4), value, dtype=np.float32)
        pixels[..., 3] = 1.0
        image.pixels.foreach_set(pixels.ravel())
        image.filepath_raw = str(tmp_path / f"b{1 - i}.png")  # reversed names: b1 is 0.25, b0 is 0.75
        image.file_format = 'PNG'
        image.save()
        bpy.data.images.remove(image)
    before = state()["images"]
    images = ext.operators.image_stack.load_images(str(tmp_path))
    assert [im.shape for im in images] == [(2, 4, 4), (2, 4, 4)]
    assert images[0][..., 0].mean() == pytest.approx(0.75, abs=0.01)
    assert images[1][..., 0].mean() == pytest.approx(0.25, abs=0.01)
    assert state()["images"] == before


# --- the worker: modal progress and cancel --------------------------------------------------------------

def test_job_on_a_thread_reports_progress_and_finishes(ext, settings, state):
    ws = ext.operators.weather_stone  # noqa: F841
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    seen = []
    job.on_progress = lambda fraction, message: seen.append(fraction)
    before = state()
    job.start()
    assert job.wait(timeout=120)
    assert job.error is None and not job.cancelled
    assert state() == before  # nothing is written until the main thread asks
    assert seen == sorted(seen) and seen[-1] == pytest.approx(1.0)
    written = ext.operators.results.write_results(bpy.context, job, settings)
    assert [o.name for o in written] == ["Cube_weathered"]


def test_cancel_mid_job_leaves_the_scene_as_it_was(ext, settings, state, select):
    bpy.ops.mesh.primitive_uv_sphere_add(location=(4, 0, 0))
    select(bpy.data.objects["Cube"], bpy.data.objects["Sphere"])
    ws = ext.operators.weather_stone  # noqa: F841
    before = state()
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    # Cancel the moment the worker reports its first stage, as ESC would from the modal loop.
    job.on_progress = lambda fraction, message: job.cancel()
    job.start()
    assert job.wait(timeout=120)
    assert job.cancelled and job.error is None
    assert job.results[1] is None
    assert state() == before


def test_cancel_before_start_does_no_work(ext, settings):
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    job.cancel()
    job.start()
    job.wait()
    assert job.cancelled and job.results == [None]


def test_weathering_errors_on_the_worker_reach_the_main_thread(ext, settings):
    ws = ext.operators.weather_stone  # noqa: F841
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    job.inputs[0].vertices = job.inputs[0].vertices[:0]  # a broken mesh only core notices
    job.start()
    job.wait()
    assert isinstance(job.error, ext.core.errors.WeatheringError)


def test_materials_source_leaves_no_unused_stone_material(settings, select):
    """Issue 19, item 6 (what it left behind): results are written with StoneWeathering and then take their
    source's materials; one no result kept is not left in bpy.data. A source without materials keeps it."""
    settings.materials = 'SOURCE'
    cube = bpy.data.objects["Cube"]
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    assert [s.material.name for s in bpy.data.objects["Cube_weathered"].material_slots] == ["Material"]
    assert not any(m.name.startswith("StoneWeathering") for m in bpy.data.materials)
    bpy.ops.mesh.primitive_ico_sphere_add(location=(4, 0, 0))
    bare = bpy.context.active_object
    select(cube, bare)
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    assert [s.material.name for s in bpy.data.objects[f"{bare.name}_weathered"].material_slots] == ["StoneWeathering"]
    assert [s.material.name for s in bpy.data.objects["Cube_weathered.001"].material_slots] == ["Material"]


@pytest.mark.parametrize("mode, advice", [('MORPHOLOGICAL', "lower the radius or the iterations"),
                                          ('SPHEROIDAL', "lower the steps or make its minerals more durable "
                                                         "(a lower radius ×)")])
def test_a_result_with_no_faces_is_refused_in_its_modes_terms(ext, settings, state, mode, advice):
    """Issue 19, item 10: the last check before anything is written names what that mode has."""
    settings.mode = mode
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    job.run()
    result = job.results[0]
    result.faces = result.faces[:0]  # what core never hands back, and the writer refuses all the same
    before = state()
    with pytest.raises(ext.core.errors.WeatheringError) as caught:
        ext.operators.weather_stone.write_all(bpy.context, job, settings, {})
    assert str(caught.value) == f"Weathering removed all of 'Cube'; {advice}"
    assert state() == before


# --- refusals -------------------------------------------------------------------------------------------

def test_poll_explains_an_empty_selection(select):
    select()
    assert not bpy.ops.object.weather_stone.poll()
    with pytest.raises(RuntimeError, match="Select one or more mesh objects"):
        bpy.ops.object.weather_stone()


def test_poll_explains_a_selection_without_meshes(select):
    select(bpy.data.objects["Camera"], bpy.data.objects["Light"])
    with pytest.raises(RuntimeError, match="Select one or more mesh objects"):
        bpy.ops.object.weather_stone()


def test_poll_explains_edit_mode():
    bpy.ops.object.mode_set(mode='EDIT')
    with pytest.raises(RuntimeError, match="Object Mode"):
        bpy.ops.object.weather_stone()


def refused(match, state, **props):
    before = state()
    with pytest.raises(RuntimeError, match=match):
        bpy.ops.object.weather_stone(**props)
    assert state() == before


def test_a_job_too_big_for_memory_is_refused(settings, state, monkeypatch):
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(1024 * 1024))
    # Issue 19, item 13: the refusal names what set the budget, and how to raise it.
    refused(r"would need about .* but the STONE_WEATHERING_MEMORY_LIMIT variable allows only 1\.0 MiB; lower the "
            "resolution, or raise STONE_WEATHERING_MEMORY_LIMIT$", state)


def test_the_memory_limit_preference_refuses_too(ext, settings, state):
    prefs = bpy.context.preferences.addons[ext.__name__].preferences
    prefs.memory_limit = 0.5
    refused(r"but the add-on's Memory Limit preference allows only 512\.0 KiB; lower the resolution, or raise "
            r"Memory Limit \(Preferences ▸ Add-ons ▸ Stone Weathering\)$", state)


def refusal(state, **props):
    before = state()
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone(**props)
    assert state() == before
    return str(caught.value).strip()


def test_the_memory_refusal_quotes_the_plan_that_would_run(ext, settings, state, monkeypatch):
    """Issue 19, item 13: under a budget below the fixed part the dense job does not fit, and its tiles
    need more still (halos and their machinery on a small grid). The refusal, and the panel, quoted the
    tiles' figure; the job that needs least is the dense one, and either is refused."""
    memory, costs, plan = ext.core.job.memory, ext.core.job.costs, ext.core.job.plan
    budget = costs.FIXED_BYTES - 4 * memory.MIB
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(budget))
    core_settings = ext.operators.properties.weather_settings(settings)
    lower, upper = np.array([-1.0, -1, -1]), np.array([1.0, 1, 1])
    dense = ext.core.estimate(lower, upper, core_settings, budget=2**40)  # it fits there: the dense figures
    grid = ext.core.volume.voxelise.grid_for(lower, upper, dense.voxel_size, 0)
    tiled = plan.estimate_tiled(grid, core_settings, budget=budget)
    assert budget < dense.peak_bytes < tiled.peak_bytes  # the case: neither fits, the tiles need more
    message = refusal(state)
    assert f"would need about {memory.format_bytes(dense.peak_bytes)} (grid " in message, message
    panel, panel_budget = ext.operators.inputs.active_estimate(bpy.context)
    assert (panel.peak_bytes, panel_budget) == (dense.peak_bytes, budget)


def test_a_masked_job_the_tiles_would_fit_is_refused_for_its_dense_figure(ext, settings, state, monkeypatch):
    """A mask keeps a job dense (tiles refuse it): a budget only its tiles would fit was passed on their
    figure, and the dense job then ran over it. It is refused with the dense figure, as the panel says."""
    memory = ext.core.job.memory
    settings.resolution = 128  # the tiles fit a budget below the dense job (as in the test below)
    cube = bpy.data.objects["Cube"]
    cube.vertex_groups.new(name="all").add(range(len(cube.data.vertices)), 1.0, 'REPLACE')
    lower, upper = np.array([-1.0, -1, -1]), np.array([1.0, 1, 1])
    core_settings = ext.operators.properties.weather_settings(settings)
    dense = ext.core.estimate(lower, upper, core_settings, budget=2**40)
    tiled = ext.core.estimate(lower, upper, core_settings, budget=dense.peak_bytes - 1)
    budget = (tiled.peak_bytes + dense.peak_bytes) // 2
    assert tiled.peak_bytes <= budget < dense.peak_bytes  # its tiles would fit
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(budget))
    message = refusal(state, mask="all")
    shape = "×".join(str(n) for n in dense.grid_shape)
    assert f"would need about {memory.format_bytes(dense.peak_bytes)} (grid {shape}) but the " in message
    settings.mask = "all"
    assert ext.operators.inputs.active_estimate(bpy.context)[0].peak_bytes == dense.peak_bytes


def test_a_job_bigger_than_this_machine_is_refused_without_allocating(settings, state, monkeypatch):
    # 2048³ voxels would need hundreds of GiB dense; in tiles over 5 GiB (its output mesh and one tile
    # per core). Under a 4 GiB budget even that is refused. Were it allocated, the test would crash or
    # run for an hour rather than see the refusal.
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(4 * 2**30))
    refused(r"would need about .* GiB .* lower the resolution", state, resolution=2048)


def test_a_job_too_big_to_weather_at_once_runs_in_tiles_and_gives_the_same_stone(ext, settings, monkeypatch):
    # A budget the dense job exceeds but its tiles fit: the operator switches to tiles on its own.
    settings.resolution = 128  # below about 100 voxels the tiles' halos cost more memory than they save
    cube = bpy.data.objects["Cube"]
    lower, upper = np.array([-1.0, -1, -1]), np.array([1.0, 1, 1])
    props = ext.operators.properties
    dense = ext.core.estimate(lower, upper, props.weather_settings(settings), budget=2**40)
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    whole = bpy.data.objects["Cube_weathered"]
    whole.name = "Cube_dense"
    budget = dense.peak_bytes - 1
    tiled = ext.core.estimate(lower, upper, props.weather_settings(settings), budget=budget)
    assert tiled.peak_bytes <= budget < dense.peak_bytes
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(budget))
    bpy.context.view_layer.objects.active = cube
    cube.select_set(True)
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    tiles = bpy.data.objects["Cube_weathered"]

    from scipy.spatial import cKDTree

    def points(obj):
        co = np.empty(len(obj.data.vertices) * 3, np.float32)
        obj.data.vertices.foreach_get("co", co)
        return co.reshape(-1, 3)

    a, b = points(whole), points(tiles)
    assert len(a) == len(b) and len(tiles.data.polygons) == len(whole.data.polygons)
    # the same vertices, whatever order the tiles assembled them in: each has its twin, one to one
    gap, twin = cKDTree(b).query(a)
    assert gap.max() < 1e-5 and len(np.unique(twin)) == len(a)


def test_running_out_of_memory_mid_job_is_reported_and_changes_nothing(ext, settings, state, monkeypatch):
    # Other programs can take memory after the estimate said yes; the artist gets a message, not a trace.
    def exhausted(*_args, **_kwargs):
        raise MemoryError()

    monkeypatch.setattr(ext.core.job.process, "weather_mesh", exhausted)  # as the job calls it
    refused("Ran out of memory while weathering; nothing was changed", state)


def test_a_mesh_without_faces_is_refused(settings, state, select):
    mesh = bpy.data.meshes.new("Points")
    mesh.vertices.add(3)
    obj = bpy.data.objects.new("Points", mesh)
    bpy.context.scene.collection.objects.link(obj)
    select(obj)
    refused("'Points' has no faces", state)


@pytest.mark.parametrize("rows, match", [
    ([(0.0, 0.4), (0.5, 1.0)], "gap between 'a' and 'b'"),
    ([(0.1, 0.5), (0.5, 1.0)], "gap below 'a'"),
    ([(0.0, 0.5), (0.5, 0.9)], "gap above 'b'"),
    ([(0.0, 0.6), (0.4, 1.0)], "overlap"),
    ([(0.5, 0.2), (0.2, 1.0)], "empty"),
])
def test_bad_mineral_tables_are_refused(settings, state, rows, match):
    # Blender's dict-to-collection conversion wants every field.
    minerals = [{"name": n, "lower": lo, "upper": up, "radius_scale": 1.0, "spread_scale": 0.3,
                 "colour": (0.5, 0.5, 0.5)} for n, (lo, up) in zip("ab", rows)]
    refused(match, state, minerals=minerals)


def test_a_missing_image_folder_is_refused(settings, state, tmp_path):
    refused("does not exist", state, material_source='IMAGE_STACK', image_folder=str(tmp_path / "nope"))


def test_an_unset_image_folder_is_refused(settings, state):
    refused("needs an image folder", state, material_source='IMAGE_STACK', image_folder="")


def test_a_folder_without_images_is_refused(settings, state, tmp_path):
    (tmp_path / "readme.txt").write_text("no images here")
    refused("contains no images", state, material_source='IMAGE_STACK', image_folder=str(tmp_path))


def test_an_unreadable_image_is_refused_and_leaves_no_datablock(settings, state, tmp_path):
    (tmp_path / "broken.png").write_bytes(b"this is not a png")
    refused("Cannot read image 'broken.png'", state, material_source='IMAGE_STACK',
            image_folder=str(tmp_path))  # state() includes the image datablocks


def test_a_zero_scaled_object_is_refused(settings, state):
    bpy.data.objects["Cube"].scale = (1.0, 0.0, 1.0)
    bpy.context.view_layer.update()
    refused("scaled to zero|no size", state)


# --- headless -------------------------------------------------------------------------------------------

def test_background_script_prints_progress_and_weathers(tmp_path):
    script = (
        "import sys; sys.path.insert(0, {root!r})\n"
        "from scripts import blender_setup; blender_setup.enable_extension()\n"
        "import bpy\n"
        "bpy.ops.object.weather_stone(resolution=20, radius=1.5, seed=2)\n"
        "print('RESULT', [o.name for o in bpy.context.selected_objects])\n"
    ).format(root=str(ROOT))
    env = dict(os.environ)
    env.pop("STONE_WEATHERING_MEMORY_LIMIT", None)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    assert "Stone Weathering:" in done.stdout and "100.0%" in done.stdout
    assert "RESULT ['Cube_weathered']" in done.stdout


def test_modal_loop_cancels_on_escape_and_only_finishes_once_the_worker_stopped(ext, settings, state):
    ws = ext.operators.weather_stone  # noqa: F841
    before = state()
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    release = threading.Event()

    def hold(fraction, message):
        release.wait(30)  # keep the worker busy until the test has pressed Esc

    job.on_progress = hold
    job.start()
    assert ext.core.job.process.modal_action(job, 'TIMER', 'NOTHING', False) == 'PROGRESS'
    assert ext.core.job.process.modal_action(job, 'LEFTMOUSE', 'PRESS', False) == 'IGNORE'  # no editing mid-job
    assert ext.core.job.process.modal_action(job, 'WHEELUPMOUSE', 'PRESS', False) == 'PASS'  # but the view still moves
    assert ext.core.job.process.modal_action(job, 'ESC', 'PRESS', False) == 'CANCEL'
    job.cancel()
    assert ext.core.job.process.modal_action(job, 'ESC', 'PRESS', True) != 'CANCEL'
    release.set()
    job.wait(120)
    assert ext.core.job.process.modal_action(job, 'TIMER', 'NOTHING', True) == 'FINISH'
    assert job.cancelled
    assert state() == before


@pytest.mark.parametrize("primitive", [
    "primitive_uv_sphere_add", "primitive_ico_sphere_add", "primitive_cylinder_add", "primitive_cone_add",
    "primitive_torus_add", "primitive_monkey_add",
])
def test_primitives_weather_into_closed_meshes_inside_their_bounds(ext, settings, select, primitive):
    getattr(bpy.ops.mesh, primitive)()
    obj = bpy.context.active_object
    select(obj)
    assert bpy.ops.object.weather_stone() == {'FINISHED'}
    result = bpy.data.objects[obj.name + "_weathered"]
    lower, upper = evaluated_bounds(ext, obj)
    voxel = float(np.max(upper - lower)) / settings.resolution
    vertices = world_vertices(result)
    assert np.all(vertices >= lower - 1.5 * voxel) and np.all(vertices <= upper + 1.5 * voxel)
    # Closed: every edge is shared by exactly two faces.
    edges = np.sort(np.array([e for p in result.data.polygons for e in p.edge_keys]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert np.all(counts == 2)


def test_redo_panel_reruns_with_changed_properties_on_the_restored_scene(settings, state):
    bpy.ops.ed.undo_push(message="before weathering")
    before = state()
    bpy.ops.object.weather_stone('EXEC_DEFAULT', True)
    wm = bpy.context.window_manager
    last = wm.operators[-1]
    assert last.bl_idname == "OBJECT_OT_weather_stone"
    last.properties.seed = 5
    last.properties.resolution = 16
    # What editing the redo panel does. ed.undo_redo needs a 3D View region (without one bpy crashes).
    window = wm.windows[0]
    area = next(a for a in window.screen.areas if a.type == 'VIEW_3D')
    region = next(r for r in area.regions if r.type == 'WINDOW')
    with bpy.context.temp_override(window=window, area=area, region=region):
        assert bpy.ops.ed.undo_redo() == {'FINISHED'}
    assert sorted(o.name for o in bpy.data.objects) == sorted(before["objects"] + ["Cube_weathered"])
    record = bpy.data.objects["Cube_weathered"].stone_weathering
    assert (record.seed, record.resolution) == (5, 16)
    assert state()["states"]["Cube"] == before["states"]["Cube"]


def test_values_from_an_earlier_call_do_not_override_the_scene_settings(settings):
    bpy.ops.object.weather_stone(seed=3, resolution=20)
    bpy.ops.object.weather_stone('INVOKE_DEFAULT')  # as the panel button calls it
    record = bpy.context.active_object.stone_weathering
    assert (record.seed, record.resolution) == (settings.seed, settings.resolution) == (0, 24)


def test_while_a_job_runs_the_button_is_disabled_and_says_why(ext, settings, monkeypatch):
    ws = ext.operators.weather_stone  # noqa: F841
    assert bpy.ops.object.weather_stone.poll()
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    monkeypatch.setattr(ws, "_RUNNING", job)
    assert ws.running_job() is job
    assert not bpy.ops.object.weather_stone.poll()
    with pytest.raises(RuntimeError, match="job is running"):
        bpy.ops.object.weather_stone()


def _driven_operator(ext, job):
    """The real operator's modal methods on a stand-in for the instance Blender would make in a window
    (the bpy module has none): the job, the report log and the state the methods keep."""
    from types import MethodType, SimpleNamespace

    cls = ext.operators.weather_stone.OBJECT_OT_weather_stone
    reports = []
    op = ext.operators.properties.settings_holder(bpy.context.scene.stone_weathering)
    op.__dict__.update(_job=job, _surfaces={}, _cancelling=False, _timer=None,
                       report=lambda kind, message: reports.append((set(kind), message)))
    for name in ("_status", "_stop", "_finished", "job_event"):
        setattr(op, name, MethodType(getattr(cls, name), op))
    return (lambda event_type, value='NOTHING': cls.modal(op, bpy.context, SimpleNamespace(type=event_type, value=value))), reports


def test_escape_in_the_modal_loop_while_the_worker_runs_writes_nothing(ext, settings, state, monkeypatch):
    settings.resolution = 160
    settings.iterations = 3
    ws = ext.operators.weather_stone
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    monkeypatch.setattr(ws, "_RUNNING", job)
    before = state()
    job.start()
    deadline = time.monotonic() + 60
    while job.fraction == 0.0 and time.monotonic() < deadline:  # the child is at work
        time.sleep(0.01)
    modal, reports = _driven_operator(ext, job)
    assert modal('TIMER') == {'RUNNING_MODAL'} and not job.done
    assert modal('LEFTMOUSE', 'PRESS') == {'RUNNING_MODAL'}  # no editing mid-job
    process = job._process
    assert process is not None and process.poll() is None  # the child is at work when Esc comes
    assert modal('ESC', 'PRESS') == {'CANCELLED'}  # at once: the child process is killed
    assert job.cancelled and ws.running_job() is None
    assert reports == [({'INFO'}, "Weathering cancelled; nothing was changed")]
    # The kill happened: the child ended by SIGKILL (not by finishing the job) within a few seconds, was
    # reaped, and gave back nothing.
    assert job.wait(5), "the job's thread still waits for its child 5 s after Esc"
    if os.name == "posix":
        import signal

        assert process.returncode == -signal.SIGKILL, process.returncode
    with pytest.raises(ProcessLookupError):
        os.kill(process.pid, 0)
    assert job.results == [None] and job.error is None
    assert state() == before


def test_the_modal_loop_writes_the_result_once_the_worker_is_done(ext, settings, state, monkeypatch):
    ws = ext.operators.weather_stone
    job = ext.operators.inputs.prepare_job(bpy.context, settings)
    monkeypatch.setattr(ws, "_RUNNING", job)
    job.start()
    modal, reports = _driven_operator(ext, job)
    deadline = time.monotonic() + 120
    outcome = modal('TIMER')
    while outcome == {'RUNNING_MODAL'} and time.monotonic() < deadline:
        time.sleep(0.05)
        outcome = modal('TIMER')
    assert outcome == {'FINISHED'}
    assert "Cube_weathered" in bpy.data.objects and ws.running_job() is None
    assert reports and reports[-1][0] == {'INFO'} and "Cube_weathered" in reports[-1][1]
