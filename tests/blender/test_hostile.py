"""Hostile input: what a careless or malicious user can hand the operator and the file command.

Every case ends one of two ways, and each test says which:

* a result: closed (trimesh's is_watertight), facing outward as Blender shows it (the divergence theorem on
  Blender's own world-space face normals gives a positive volume) and inside the original's bounds;
* a refusal: one line, a ``WeatheringError`` report that names the object (or the setting) it is about
  and says what to change.

Either way the original is unchanged and nothing else is left in ``bpy.data``. Add new cases here.
"""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import bpy
import numpy as np
import pytest
import trimesh

ROOT = Path(__file__).resolve().parents[2]
CUBE_SIZE = 2.0  # the default cube


# --- helpers --------------------------------------------------------------------------------------------

def add_mesh(name, vertices, faces, select=True):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata([tuple(map(float, v)) for v in vertices], [], [tuple(f) for f in faces])
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    if select:
        for other in bpy.context.scene.objects:
            other.select_set(False)
        obj.select_set(True)
        bpy.context.view_layer.objects.active = obj
    return obj


def box(lower, upper):
    """Corners and outward-wound quads of an axis-aligned box."""
    (x0, y0, z0), (x1, y1, z1) = lower, upper
    corners = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
               (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    return corners, quads


def world_surface(obj):
    """(world vertices, triangles, world unit normals of the triangles as Blender shades them).

    The normals are Blender's own (from the local winding), carried to world space by the normal matrix,
    which is how the viewport, the renderers and the exporters see a transformed (even mirrored) object.
    """
    mesh = obj.data
    mesh.calc_loop_triangles()
    co = np.empty(len(mesh.vertices) * 3)
    mesh.vertices.foreach_get("co", co)
    tris = np.empty(len(mesh.loop_triangles) * 3, dtype=np.int64)
    mesh.loop_triangles.foreach_get("vertices", tris)
    local_normals = np.empty(len(mesh.loop_triangles) * 3)
    mesh.loop_triangles.foreach_get("normal", local_normals)
    m = np.array([tuple(r) for r in obj.matrix_world])
    world = co.reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    normals = local_normals.reshape(-1, 3) @ np.linalg.inv(m[:3, :3])  # (M^-T n) as rows
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return world, tris.reshape(-1, 3), normals


def outward_volume(obj):
    """The divergence theorem with Blender's world normals: V = 1/3 Σ area · (n · centroid).

    Positive when the faces point out of the solid they enclose; negative for an inside-out result.
    """
    world, tris, normals = world_surface(obj)
    a, b, c = world[tris[:, 0]], world[tris[:, 1]], world[tris[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    centroid = (a + b + c) / 3
    return float(np.sum(area * np.einsum("ij,ij->i", normals, centroid)) / 3)


def assert_good_result(obj, lower, upper, voxel):
    """Closed, facing outward, with positive volume, and inside [lower, upper] up to a voxel."""
    world, tris, _ = world_surface(obj)
    assert len(tris) >= 4
    assert trimesh.Trimesh(world, tris, process=True).is_watertight, f"{obj.name} is not closed"
    volume = outward_volume(obj)
    assert volume > 0, f"{obj.name} is inside-out (volume {volume:.4g} by its world normals)"
    assert np.all(world.min(axis=0) >= np.asarray(lower) - voxel), (world.min(axis=0), lower)
    assert np.all(world.max(axis=0) <= np.asarray(upper) + voxel), (world.max(axis=0), upper)
    return volume


def data_names():
    return {kind: sorted(block.name for block in getattr(bpy.data, kind))
            for kind in ("objects", "meshes", "materials", "images", "node_groups", "textures")}


def weathered(state, **props):
    """Run the operator on the selection and check that it finished and that the only change to bpy.data
    is the results: a new object and mesh each (or, replacing, the original's mesh swapped for the
    result's) and the shared material; every other object is as it was."""
    originals = [o.name for o in bpy.context.selected_objects]
    old_meshes = {bpy.data.objects[n].data.name for n in originals}
    before, names = state(), data_names()
    assert bpy.ops.object.weather_stone(**props) == {'FINISHED'}
    after, now = state(), data_names()
    keep = props.get("keep_original", True)
    results = [bpy.data.objects[f"{n}_weathered" if keep else n] for n in originals]
    result_meshes = {r.data.name for r in results}
    assert now["objects"] == sorted(names["objects"] + ([f"{n}_weathered" for n in originals] if keep else []))
    expected = set(names["meshes"]) | result_meshes if keep else (set(names["meshes"]) - old_meshes) | result_meshes
    assert set(now["meshes"]) == expected and len(result_meshes) == len(originals), (now["meshes"], expected)
    assert set(now["materials"]) - set(names["materials"]) <= {"StoneWeathering"}
    for kind in ("images", "node_groups", "textures"):
        assert now[kind] == names[kind], kind
    for name, state_before in before["states"].items():
        if keep or name not in originals:
            assert after["states"][name] == state_before, f"{name} changed"
    return results


def refused(state, match, **props):
    """The operator refuses with one line that matches `match`, and changes nothing at all."""
    before, names = state(), data_names()
    with pytest.raises(RuntimeError) as caught:
        bpy.ops.object.weather_stone(**props)
    message = str(caught.value).strip()
    # bpy prefixes the report with "Error: "; what the user reads is the rest, on one line.
    assert message.startswith("Error: ") and "\n" not in message, message
    assert "Traceback" not in message
    assert re.search(match, message), message
    # (repr: a NaN the case put in compares equal to itself there)
    assert repr(state()) == repr(before) and data_names() == names
    return message.removeprefix("Error: ")


# --- 1. mirrored objects ----------------------------------------------------------------------------------

@pytest.mark.parametrize("scale", [(-1, 1, 1), (-1, -1, -1), (1, -2, 0.5)])
@pytest.mark.parametrize("keep", [True, False])
def test_a_mirrored_object_comes_out_facing_outward(settings, state, scale, keep):
    cube = bpy.data.objects["Cube"]
    cube.scale = scale
    bpy.context.view_layer.update()
    half = np.abs(scale) * CUBE_SIZE / 2
    (result,) = weathered(state, resolution=24, radius=1.0, keep_original=keep)
    volume = assert_good_result(result, -half, half, CUBE_SIZE * max(np.abs(scale)) / 24)
    assert volume > 0.8 * np.prod(2 * half)  # the cube, a little worn: not a sliver, not inside out
    # the result keeps the mirrored transform (it is not baked away to hide the problem)
    assert np.linalg.det(np.array([tuple(r) for r in result.matrix_world])[:3, :3]) == pytest.approx(np.prod(scale))


# --- 2. a slab about a voxel thick on a plane of voxel centres ----------------------------------------------

SLAB_VOXEL = 1 / 32  # the unit square at resolution 32


@pytest.mark.parametrize("voxels", [0.3, 0.6, 1.0])
def test_a_slab_on_voxel_centres_is_refused_with_the_resolution_as_the_fix(settings, state, voxels):
    """From z = 0 (a plane of voxel centres) up to under a voxel: the voxels it holds all sit on its
    surface, so there is no solid to mesh at this resolution. One line, not scikit-image's traceback."""
    add_mesh("Slab", *box((0, 0, 0), (1, 1, voxels * SLAB_VOXEL)))
    message = refused(state, "nothing is left to mesh", resolution=32, radius=0.0)
    assert message.startswith("'Slab': ") and "nowhere thicker than about a voxel" in message
    assert "raise the resolution" in message


def test_the_same_slab_weathers_at_a_resolution_that_holds_it(settings, state):
    add_mesh("Slab", *box((0, 0, 0), (1, 1, 0.6 * SLAB_VOXEL)))
    (result,) = weathered(state, resolution=128, radius=0.0)
    volume = assert_good_result(result, (0, 0, 0), (1, 1, 0.6 * SLAB_VOXEL), 1 / 128)
    assert volume == pytest.approx(0.6 * SLAB_VOXEL, rel=0.2)


def test_a_slab_straddling_voxel_centres_keeps_its_thickness(settings, state):
    add_mesh("Slab", *box((0, 0, -0.3 * SLAB_VOXEL), (1, 1, 0.3 * SLAB_VOXEL)))
    (result,) = weathered(state, resolution=32, radius=0.0)
    volume = assert_good_result(result, (0, 0, -0.3 * SLAB_VOXEL), (1, 1, 0.3 * SLAB_VOXEL), SLAB_VOXEL)
    assert volume == pytest.approx(0.6 * SLAB_VOXEL, rel=0.2)


def test_a_sub_voxel_slab_worn_away_is_told_the_resolution_is_the_limit(settings, state):
    add_mesh("Slab", *box((0, 0, -0.3 * SLAB_VOXEL), (1, 1, 0.3 * SLAB_VOXEL)))
    message = refused(state, "weathering removed the whole object", resolution=32, radius=2.0)
    assert message.startswith("'Slab': ") and "it is at most about 1.6 voxels thick" in message
    assert "raise the resolution at least 3×" in message and "lower the radius" not in message
    refused(state, "weathering removed the whole object", resolution=64, radius=2.0)  # 2× is not enough


def test_a_slab_no_resolution_can_hold_is_told_to_get_thickness(settings, state):
    # 0.6 voxel thick at resolution 1024, on voxel centres; a radius of 4 needs more than 8× that
    add_mesh("Slab", *box((0, 0, 0), (1, 0.01, 0.6 / 1024)))
    message = refused(state, "weathering removed the whole object", resolution=1024, radius=4.0)
    assert "even the highest resolution (2048) is too coarse; give it thickness (Solidify)" in message


def test_a_thin_plate_worn_away_may_also_lower_the_radius(settings, state):
    add_mesh("Plate", *box((0, 0, -1.5 * SLAB_VOXEL), (1, 1, 1.5 * SLAB_VOXEL)))  # three voxels thick
    message = refused(state, "weathering removed the whole object", resolution=32, radius=3.0)
    assert "at most about 4 voxels thick" in message and "at least 2×" in message
    assert "lower the radius below 1.5" in message


# --- 3. an infinite memory limit ----------------------------------------------------------------------------

@pytest.mark.parametrize("limit", ["inf", "Infinity", "+inf"])
def test_an_infinite_memory_limit_means_no_limit(ext, settings, state, monkeypatch, limit):
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", limit)
    assert ext.core.job.memory.memory_limit() is None
    estimate, budget = ext.operators.inputs.active_estimate(bpy.context)  # the panel's path
    assert budget is None and estimate.peak_bytes > 0
    (result,) = weathered(state, resolution=24, radius=1.0)
    assert_good_result(result, (-1, -1, -1), (1, 1, 1), CUBE_SIZE / 24)


def test_an_infinite_memory_preference_caps_nothing(ext):
    # Blender's property stores a huge finite number; a script calling the helper may pass infinity.
    assert ext.core.job.memory.memory_limit(math.inf, available=123456) == 123456
    assert ext.core.job.memory.memory_limit(math.inf, available=None) is None


# --- 4. loose vertices --------------------------------------------------------------------------------------

@pytest.mark.parametrize("loose, resolution", [([(100, 0, 0)], 64), ([(5, 5, 5), (6, 6, 6)], 32)])
def test_loose_vertices_do_not_set_the_voxel_size(ext, settings, state, select, loose, resolution):
    """A cube with stray vertices weathers exactly as the same cube without them: loose vertices are never
    voxelised, so they must not size the grid (the operator's inputs, its estimate, the panel's, core)."""
    corners, quads = box((-1, -1, -1), (1, 1, 1))
    settings.resolution = resolution  # the panel's estimate reads the scene's settings
    plain = add_mesh("Plain", corners, quads, select=False)
    stray = add_mesh("Stray", corners + loose, quads)
    (result,) = weathered(state, radius=1.0, seed=3)
    assert_good_result(result, (-1, -1, -1), (1, 1, 1), CUBE_SIZE / resolution)

    bpy.context.view_layer.objects.active = plain
    panel_plain = ext.operators.inputs.active_estimate(bpy.context)[0]
    bpy.context.view_layer.objects.active = stray
    panel_stray = ext.operators.inputs.active_estimate(bpy.context)[0]
    assert panel_stray.grid_shape == panel_plain.grid_shape
    assert panel_stray.voxel_size == pytest.approx(CUBE_SIZE / resolution)

    select(plain)
    (reference,) = weathered(state, radius=1.0, seed=3)
    np.testing.assert_array_equal(world_surface(result)[0], world_surface(reference)[0])


def test_core_ignores_loose_vertices_too(ext):
    corners, quads = box((-1, -1, -1), (1, 1, 1))
    triangles = [(q[0], q[1], q[2]) for q in quads] + [(q[0], q[2], q[3]) for q in quads]
    settings = ext.core.WeatherSettings(resolution=16, radius=0.0)
    plain = ext.core.weather_mesh(np.array(corners), np.array(triangles), settings)
    stray = ext.core.weather_mesh(np.array(corners + [(100, 0, 0), (np.nan, 0, 0)]), np.array(triangles), settings)
    np.testing.assert_array_equal(plain.vertices, stray.vertices)
    assert stray.stats["voxel_size"] == pytest.approx(CUBE_SIZE / 16)


# --- 5. objects of very different sizes weathered together --------------------------------------------------

def test_an_object_too_small_for_the_shared_voxel_size_gets_its_own(ext, settings, state, capfd):
    bpy.data.objects.remove(bpy.data.objects["Cube"])
    big = add_mesh("Big", *box((0, 0, 0), (100, 100, 100)))
    add_mesh("Small", *box((200, 0, 0), (200.01, 0.01, 0.01)))
    big.select_set(True)
    capfd.readouterr()
    big_result, small_result = sorted(weathered(state, resolution=32, radius=1.0), key=lambda o: o.name)
    assert_good_result(big_result, (0, 0, 0), (100, 100, 100), 100 / 32)
    assert_good_result(small_result, (200, 0, 0), (200.01, 0.01, 0.01), 0.01 / 32)
    report = capfd.readouterr().out
    assert ("'Small' was weathered at its own voxel size (0.000312): at the one it would share with 'Big' "
            "(3.12) it would be only 0.0032 voxels across") in report
    assert "'Big' was weathered at its own" not in report


def test_objects_a_resolution_can_hold_together_still_share_one_voxel_size(ext, settings, select):
    bpy.ops.mesh.primitive_cube_add(size=2.0 * 24 / 8, location=(10, 0, 0))  # the cube is 8 voxels across
    select(bpy.data.objects["Cube"], bpy.context.active_object)
    job = ext.operators.inputs.prepare_job(bpy.context, bpy.context.scene.stone_weathering)
    assert all(item.voxel_size is None and not item.note for item in job.inputs)
    assert {round(item.estimate.voxel_size, 12) for item in job.inputs} == {round(6.0 / 24, 12)}


def test_a_refusal_caused_by_the_shared_voxel_size_says_to_weather_it_alone(settings, state):
    bpy.data.objects.remove(bpy.data.objects["Cube"])
    big = add_mesh("Big", *box((0, 0, 0), (10, 10, 10)))
    # 12.8 voxels across and 0.03 thick at the shared size, between two planes of voxel centres
    add_mesh("Plate", *box((20, 0, 0.05), (24, 4, 0.06)))
    big.select_set(True)
    message = refused(state, "encloses no voxel centre", resolution=32, radius=1.0)
    assert message.startswith("'Plate': ") and "raise the resolution" in message
    assert message.endswith("it shares the voxel size of 'Big' (0.312); weathered on its own it gets a finer one")


# --- 6. NaN and infinite coordinates ------------------------------------------------------------------------

@pytest.mark.parametrize("bad", [(math.nan, 0, 0), (0, math.inf, 0), (-math.inf, math.nan, 1)])
def test_non_finite_vertices_are_refused_by_name_with_their_count(ext, settings, state, bad):
    corners, quads = box((-1, -1, -1), (1, 1, 1))
    corners[0] = bad
    corners[6] = bad
    add_mesh("Broken", corners, quads)
    message = refused(state, "non-finite", resolution=24, radius=1.0)
    assert message.startswith("'Broken': ") and "at 2 of the 8 vertices" in message
    assert "delete or fix them" in message
    with pytest.raises(ext.core.errors.WeatheringError, match="'Broken': .*at 2 of the 8"):
        ext.operators.inputs.active_estimate(bpy.context)  # the panel says the same


def test_a_loose_non_finite_vertex_is_ignored_like_any_loose_vertex(settings, state):
    corners, quads = box((-1, -1, -1), (1, 1, 1))
    add_mesh("Stray", corners + [(math.nan, 0, 0)], quads)
    (result,) = weathered(state, resolution=24, radius=1.0)
    assert_good_result(result, (-1, -1, -1), (1, 1, 1), CUBE_SIZE / 24)


def test_a_non_finite_transform_is_refused_by_name(settings, state):
    bpy.data.objects["Cube"].location = (math.nan, 0, 0)
    bpy.context.view_layer.update()
    message = refused(state, "transform that is not finite", resolution=24, radius=1.0)
    assert message.startswith("'Cube' ") and "fix its transform" in message


# --- 7. a face target far below what the shape needs --------------------------------------------------------

@pytest.mark.parametrize("target", [1, 4])
def test_a_face_target_too_low_is_raised_until_the_stone_stays_closed_and_inside(settings, state, capfd, target):
    capfd.readouterr()
    (result,) = weathered(state, resolution=24, radius=1.0, target_faces=target)
    volume = assert_good_result(result, (-1, -1, -1), (1, 1, 1), CUBE_SIZE / 24)
    faces = len(result.data.polygons)
    assert target < faces < 200  # raised as far as needed, not to the full mesh
    assert volume > 0.1 * CUBE_SIZE ** 3  # a solid, not the sheet collapsing gave
    assert not result.modifiers and {"mineral_colour"} <= set(result.data.color_attributes.keys())
    report = capfd.readouterr().out
    assert f"'Cube': Target Faces {target} is too few to keep it closed and inside the original; it has {faces} faces" in report


def test_a_reachable_face_target_is_kept_and_says_nothing(settings, state, capfd):
    capfd.readouterr()
    (result,) = weathered(state, resolution=24, radius=1.0, target_faces=400)
    assert 300 <= len(result.data.polygons) <= 420
    assert_good_result(result, (-1, -1, -1), (1, 1, 1), CUBE_SIZE / 24)
    assert "Target Faces" not in capfd.readouterr().out


# --- 8. smaller ones ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("gap", [1e-7, 1e-4, 0.1])
def test_a_mineral_gap_is_shown_with_digits_that_tell_its_ends_apart(settings, state, gap):
    rows = [{"name": "a", "lower": 0.0, "upper": 0.5, "radius_scale": 1.0, "spread_scale": 0.3,
             "colour": (0.5, 0.5, 0.5)},
            {"name": "b", "lower": 0.5 + gap, "upper": 1.0, "radius_scale": 1.0, "spread_scale": 0.3,
             "colour": (0.5, 0.5, 0.5)}]
    message = refused(state, "gap between 'a' and 'b'", resolution=24, radius=1.0, minerals=rows)
    low, high = re.search(r"material values from (\S+) to (\S+) belong", message).groups()
    stored = np.float32(0.5 + gap)  # what Blender's float property holds
    assert float(low) == 0.5 and float(high) != 0.5
    assert np.float32(float(high)) == stored  # the very value the table shows, not a rounded neighbour


def test_a_mineral_overlap_is_shown_with_digits_that_tell_its_ends_apart(settings, state):
    rows = [{"name": "a", "lower": 0.0, "upper": 0.5 + 1e-7, "radius_scale": 1.0, "spread_scale": 0.3,
             "colour": (0.5, 0.5, 0.5)},
            {"name": "b", "lower": 0.5, "upper": 1.0, "radius_scale": 1.0, "spread_scale": 0.3,
             "colour": (0.5, 0.5, 0.5)}]
    message = refused(state, "overlap", resolution=24, radius=1.0, minerals=rows)
    assert "'a' [0, 0.5000001) and 'b' [0.5, 1) overlap" in message


# --- 9. a resolution out of range from a script (issue 19, item 15) -----------------------------------------

@pytest.mark.parametrize("resolution", [100000, 2049, 7, 0, -5])
def test_a_resolution_out_of_range_from_a_script_is_refused_naming_the_range(settings, state, monkeypatch,
                                                                            resolution):
    """Not clamped to the nearest end: 100000 would start a 2048³ job, 7 would weather at 8 without a word.
    (The budget makes a clamped 2048 a memory refusal in a moment rather than a job of half an hour.)"""
    monkeypatch.setenv("STONE_WEATHERING_MEMORY_LIMIT", str(256 * 2**20))
    message = refused(state, "resolution", resolution=resolution)
    assert message == f"resolution must be a whole number from 8 to 2048 voxels, got {resolution}"


def test_the_operators_resolution_slider_keeps_the_panels_range(scene):
    operator = bpy.ops.object.weather_stone.get_rna_type().properties["resolution"]
    panel = scene.stone_weathering.bl_rna.properties["resolution"]
    assert (operator.soft_min, operator.soft_max, operator.default) == (panel.soft_min, panel.soft_max,
                                                                      panel.default) == (8, 512, 128)
    assert (panel.hard_min, panel.hard_max) == (8, 2048)  # the panel cannot even hold a value out of range


# --- the file command ----------------------------------------------------------------------------------------

def weather_file(*args, timeout=180):
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "weather_file.py"), *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, cwd=str(ROOT), env=env)
    return proc.returncode, proc.stdout, proc.stderr


def one_error_line(stdout, stderr):
    """The command's own error: exactly one line on stderr, and no traceback anywhere."""
    assert "Traceback" not in stdout + stderr, stdout[-2000:] + stderr[-2000:]
    ours = [line for line in stderr.splitlines() if line.startswith("weather_file.py:")]
    assert len(ours) == 1 and "weather_file.py: error: " in ours[0], stderr
    return ours[0].removeprefix("weather_file.py: error: ")


@pytest.fixture(scope="module")
def cube_stl(tmp_path_factory):
    path = tmp_path_factory.mktemp("hostile") / "cube.stl"
    trimesh.creation.box((2.0, 2.0, 2.0)).export(path)
    return path


def test_the_file_command_refuses_the_slab_in_one_line(tmp_path):
    slab = trimesh.creation.box((1.0, 1.0, 0.6 * SLAB_VOXEL))
    slab.apply_translation((0.5, 0.5, 0.3 * SLAB_VOXEL))
    slab.export(tmp_path / "slab.stl")
    out = tmp_path / "out.stl"
    code, stdout, stderr = weather_file(tmp_path / "slab.stl", out, "--resolution", 32, "--radius", 0, "--quiet")
    assert code == 4 and not out.exists()
    message = one_error_line(stdout, stderr)
    assert message.startswith("weathering 'slab' failed: nothing is left to mesh") and "raise the resolution" in message
    assert message.count("'slab'") == 1


@pytest.mark.parametrize("option, value, expected", [
    ("--resolution", "1", "--resolution must be a whole number from 8 to 2048, got 1"),
    ("--resolution", "-5", "--resolution must be a whole number from 8 to 2048, got -5"),
    ("--resolution", "4096", "--resolution must be a whole number from 8 to 2048, got 4096"),
    ("--radius", "nan", "--radius must be a number from 0 to 512, got nan"),
    ("--radius", "-1", "--radius must be a number from 0 to 512, got -1"),
    ("--iterations", "0", "--iterations must be a whole number from 1 to 64, got 0"),
    ("--target-faces", "-3", "--target-faces must be a whole number ≥ 0, got -3"),
    ("--seed", "-1", "--seed must be a whole number ≥ 0, got -1"),
    ("--scale", "inf", "--scale must be a number ≥ 1e-06, got inf"),
    ("--smoothing", "99", "--smoothing must be a number from 0 to 32, got 99"),
    ("--drop-fragments", "2", "--drop-fragments must be a number from 0 to 1, got 2"),
    ("--mineral", "a:0:2:1", "--mineral a: UPPER must be a number from 0 to 1, got 2"),
    ("--mineral", "a:0:1:1:0.3:2,0,0", "--mineral a: R,G,B must be 3 numbers from 0 to 1, got 2 0 0"),
])
def test_out_of_range_options_are_refused_by_name_in_one_line(cube_stl, tmp_path, option, value, expected):
    out = tmp_path / "out.stl"
    code, stdout, stderr = weather_file(cube_stl, out, option, value, timeout=60)
    assert code == 2 and not out.exists()
    assert one_error_line(stdout, stderr) == expected


@pytest.mark.parametrize("args, expected", [
    ((), "INPUT and OUTPUT are required"),
    (("in.stl", "out.stl", "--radius", "lots"), "argument --radius: invalid float value: 'lots'"),
    (("in.stl", "out.stl", "--no-such-option"), "unrecognized arguments: --no-such-option"),
    (("in.stl", "out.stl", "--mineral", "a:b"), "NAME:LOWER:UPPER:RADIUS_SCALE"),
])
def test_usage_errors_are_one_line(args, expected):
    code, stdout, stderr = weather_file(*args, timeout=60)
    assert code == 2
    message = one_error_line(stdout, stderr)
    assert expected in message and "usage: weather_file.py INPUT OUTPUT" in message
