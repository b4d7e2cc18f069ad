"""scripts/main_job.py --quick: every scene runs through the operator, renders and sheets are valid PNGs,
paper.blend holds every result, timings.txt has a line per step; the doll is worn but keeps its face, the
one-click result keeps the operator's defaults and material, and the directed scene's figures point the
right way (rain wears what faces up, not what faces down; tafoni hollow the block; only the painted half
of Suzanne weathers); the strata scene's cliff and limestone block carry the preset's settings, its
figures are printed, and the runoff's water streaks the block's faces, not its underside.

The job runs in a subprocess with this interpreter (the bpy module's Python), as the README's command does.
No pixel-exact checks: renders are only required to be real, non-blank pictures.
"""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "main_job.py"

RENDERS = ["bell", "opening", "weathering", "iteration_1", "iteration_2", "castle", "castle_weathered",
           "castle_detail", "castle_weathered_detail", "doll", "doll_weathered", "defaults",
           "asset_source", "asset_high_textured", "asset_high", "asset_low", "aging_1", "aging_2",
           "directed_rain_none", "directed_rain", "directed_rain_none_below", "directed_rain_below",
           "directed_tafoni", "directed_painted", "strata_cliff_ball", "strata_cliff", "strata_limestone_dry",
           "strata_limestone"]
SHEETS = ["sheet_opening_vs_weathering", "sheet_iterations", "sheet_castle", "sheet_doll", "sheet_asset",
          "sheet_directed", "sheet_strata", "sheet_all"]
INPUTS = ("Bell", "Castle", "Doll", "Suzanne", "Ground", "Column", "Column_baked", "Sandstone block",
          "Suzanne (painted)", "Sandstone cliff", "Limestone block")


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--out", str(out)], capture_output=True,
                          text=True, timeout=600, cwd=str(ROOT), env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc.stdout


def _png(path: Path):
    from PIL import Image

    assert path.is_file(), f"{path.name} missing"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    with Image.open(path) as im:
        im.load()
        return np.asarray(im.convert("RGB"), dtype=np.float32)


@pytest.mark.parametrize("name", RENDERS)
def test_renders_are_real_pictures(job, name):
    out, _ = job
    pixels = _png(out / "renders" / f"{name}.png")
    assert pixels.shape[0] >= 64 and pixels.shape[1] >= 64
    assert pixels.std() > 3.0, f"{name}.png is blank"
    # The stone is in the picture: the middle differs from the top row (the background).
    h, w, _ = pixels.shape
    middle = pixels[h // 3: 2 * h // 3, w // 3: 2 * w // 3].mean(axis=(0, 1))
    assert np.abs(middle - pixels[:4].mean(axis=(0, 1))).max() > 2.0, f"{name}.png shows no object"


@pytest.mark.parametrize("name", SHEETS)
def test_contact_sheets(job, name):
    out, _ = job
    pixels = _png(out / f"{name}.png")
    assert pixels.shape[1] > 2 * 96, "a contact sheet puts pictures side by side"


def test_timings(job):
    out, stdout = job
    text = (out / "timings.txt").read_text()
    steps = [line for line in text.splitlines() if line.startswith("step ")]
    assert len(steps) >= 12, text
    assert all(line.endswith(" s") for line in steps)
    assert any(line.startswith("total ") for line in text.splitlines())
    assert "step opening" in stdout and "step render bell" in stdout


@pytest.fixture
def paper(job):
    """paper.blend opened (the scene fixture opens a fresh file again for the next test)."""
    import bpy

    out, _ = job
    bpy.ops.wm.open_mainfile(filepath=str(out / "paper.blend"))
    return bpy.data


def _volume_above(vertices, triangles, z0):
    """Volume of the closed mesh above the plane z = z0: the divergence theorem with F = (0, 0, z - z0),
    whose flux through the cut is zero, summed over the triangles above the plane."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    area_z = 0.5 * np.cross(b - a, c - a)[:, 2]
    height = (a[:, 2] + b[:, 2] + c[:, 2]) / 3.0 - z0
    above = height > 0
    return float((height[above] * area_z[above]).sum())


def test_doll_is_worn_but_keeps_its_face(paper, ext):
    # Both results were made from the same Doll, so their meshes share its local space (the layout in
    # the .blend only moved the objects).
    original = paper.objects["Doll (voxelised, sandstone)"]
    weathered = paper.objects["Doll weathered"]
    v0, t0 = ext.operators.mesh_io.mesh_arrays(original.data)
    v1, t1 = ext.operators.mesh_io.mesh_arrays(weathered.data)
    lower, upper = v0.min(axis=0), v0.max(axis=0)
    voxel = (upper - lower).max() / weathered.stone_weathering.resolution
    # Weathering never grows the stone (the smoothed surface may move by part of a voxel).
    assert np.all(v1.min(axis=0) >= lower - voxel) and np.all(v1.max(axis=0) <= upper + voxel)
    below = lower[2] - 1.0  # a plane under the whole doll: the volume above it is all of it
    volume, worn = _volume_above(v0, t0, below), _volume_above(v1, t1, below)
    assert 0.6 * volume < worn < 0.99 * volume, (worn, volume)
    # The head (the top 40 % of the height) is worn, not erased.
    head = lower[2] + 0.6 * (upper[2] - lower[2])
    assert _volume_above(v1, t1, head) > 0.5 * _volume_above(v0, t0, head)


def test_one_click_result_has_the_defaults_and_the_operators_material(paper):
    (result,) = [o for o in paper.objects if o.type == "MESH" and o.stone_weathering.source == "Suzanne"]
    assert [m.name for m in result.data.materials] == ["StoneWeathering"]
    record = result.stone_weathering
    for name in ("resolution", "radius", "iterations", "seed", "material_source", "scale", "smoothing",
                 "drop_fragments", "target_faces"):
        default = record.bl_rna.properties[name].default
        expected = pytest.approx(default) if isinstance(default, float) else default
        assert getattr(record, name) == expected, name
    assert len(result.data.polygons) > 1000


def test_blend_holds_every_result(job):
    out, _ = job
    blend = out / "paper.blend"
    head = blend.read_bytes()[:7]
    # Plain, zstd-compressed (Blender 5.0 saves compressed by default) or gzip-compressed .blend.
    assert head == b"BLENDER" or head[:4] == b"\x28\xb5\x2f\xfd" or head[:2] == b"\x1f\x8b", head
    import bpy

    bpy.ops.wm.open_mainfile(filepath=str(blend))
    try:
        names = set(bpy.data.objects.keys())
        for expected in ("Bell", "Castle", "Doll", "Bell (voxelised, solid texture)", "Bell weathered 2x (r 1.5)",
                         "Castle weathered", "Doll weathered", "Suzanne_weathered", "Bell under rain (2x, r 1.5)",
                         "Sandstone block with tafoni", "Suzanne weathered where painted"):
            assert expected in names, sorted(names)
        opened = [n for n in names if n.startswith("Bell opened")]
        weathered = [n for n in names if n.startswith("Bell weathered (")]
        assert opened and weathered, sorted(names)
        for name in names:
            obj = bpy.data.objects[name]
            # The inputs, the ground and the game asset's low-poly columns (the source and its baked copy).
            if obj.type == "MESH" and name not in INPUTS:
                assert len(obj.data.polygons) > 100, name
                assert "mineral_colour" in obj.data.attributes, name
                assert "weathering_depth" in obj.data.attributes, name
    finally:
        bpy.ops.wm.read_homefile(app_template="")


def test_game_asset_is_baked_onto_its_low_poly_and_ages_along_the_timeline(job, paper):
    out, _ = job
    for key in ("normal", "occlusion", "colour", "depth"):
        assert (out / "textures" / f"Column_baked_{key}.png").is_file(), key  # named after the baked copy
    text = (out / "timings.txt").read_text()
    difference = [line for line in text.splitlines() if "mean absolute difference" in line]
    assert len(difference) == 1, text
    high = paper.objects["Column_weathered"]
    assert "UVMap" in high.data.uv_layers and [m.name for m in high.data.materials] == ["Column limestone"]
    low = paper.objects["Column_baked"]
    assert len(low.data.polygons) == len(paper.objects["Column"].data.polygons)
    steps = sorted(o.name for o in paper.collections["Column_aging"].objects)
    assert steps == ["Column_aging_1", "Column_aging_2"]


def _directed():
    from scripts import directed_scenes

    return directed_scenes


def _depths(ext, obj):
    mesh_io = ext.operators.mesh_io
    vertices, triangles = mesh_io.mesh_arrays(obj.data)
    return vertices, triangles, mesh_io.read_attribute(obj.data, mesh_io.DEPTH_ATTRIBUTE).astype(np.float64)


def test_rain_from_above_wears_what_faces_up_and_keeps_the_underside(paper, ext):
    d = _directed()
    rain = paper.objects["Bell under rain (2x, r 1.5)"]
    record = rain.stone_weathering
    assert record.exposure_strength == pytest.approx(1.0) and tuple(record.exposure_direction) == (0, 0, 1)
    assert record.iterations == 2 and record.mode == 'MORPHOLOGICAL'
    under_rain = d.facing_depths(*_depths(ext, rain))
    plain = d.facing_depths(*_depths(ext, paper.objects["Bell weathered 2x (r 1.5)"]))
    # Without exposure every side wears alike; under rain the underside is kept and the top is worn.
    assert plain["down"] > 0.5 * plain["up"] > 0, plain
    assert under_rain["up"] > 0 and under_rain["down"] < 0.2 * under_rain["up"], under_rain
    assert under_rain["down"] < 0.2 * plain["down"] and under_rain["side"] < plain["side"], (under_rain, plain)


def test_tafoni_hollow_the_sandstone_block(paper, ext):
    d = _directed()
    from scripts.make_presets import PRESETS

    result = paper.objects["Sandstone block with tafoni"]
    record = result.stone_weathering
    preset = PRESETS["desert_tafoni"]
    assert record.mode == 'CAVERNOUS' and record.steps == preset["steps"]
    assert record.bubble_radius == pytest.approx(preset["bubble_radius"])
    assert [m.name for m in record.minerals] == [m[0] for m in preset["minerals"]]
    v0, t0 = ext.operators.mesh_io.mesh_arrays(paper.objects["Sandstone block"].data)
    v1, t1, depth = _depths(ext, result)
    voxel = max(d.BLOCK_SIZE) / record.resolution
    assert np.all(v1.min(axis=0) >= v0.min(axis=0) - voxel) and np.all(v1.max(axis=0) <= v0.max(axis=0) + voxel)
    kept = d.volume(v1, t1) / d.volume(v0, t0)
    assert 0.3 < kept < 0.97, kept
    hollows = d.pits(v1, t1, depth, threshold=float(np.median(depth)) + record.bubble_radius * voxel)
    assert hollows["count"] >= 3 and hollows["max_depth"] > 2 * record.bubble_radius * voxel, hollows


def test_only_the_painted_half_of_suzanne_weathers(paper, ext):
    d = _directed()
    source = paper.objects["Suzanne (painted)"]
    assert d.PAINTED_GROUP in source.vertex_groups
    result = paper.objects["Suzanne weathered where painted"]
    assert result.stone_weathering.mask == d.PAINTED_GROUP and not result.stone_weathering.invert_mask
    vertices, _, depth = _depths(ext, result)
    halves = d.half_depths(vertices, depth)
    assert halves["painted"] > 0 and halves["unpainted"] < 0.1 * halves["painted"], halves


def test_strata_scene_weathers_the_cliff_along_its_beds_and_the_limestone_where_the_water_runs(job, paper, ext):
    from scripts import strata_scenes
    from scripts.make_presets import PRESETS

    out, stdout = job
    # the figures are computed, printed and kept (docs/main_job.md quotes the full run's)
    lines = (out / "timings.txt").read_text().splitlines()
    for kind in ("strata: cliff anisotropy", "strata: limestone runoff"):
        figures = [line for line in lines if line.startswith(kind)]
        assert len(figures) == 2 and all(line in stdout for line in figures), lines
    preset = PRESETS["bedded_sandstone_cliff"]
    cliff = paper.objects["Sandstone cliff, anisotropy 3"].stone_weathering
    assert cliff.anisotropy == pytest.approx(3.0) and cliff.bedding_source == preset["bedding_source"]
    assert cliff.joint_sets == preset["joint_sets"] and cliff.material_source == "STRATA"
    assert paper.objects["Sandstone cliff, anisotropy 1"].stone_weathering.anisotropy == pytest.approx(1.0)
    block = paper.objects["Limestone block, runoff 1"]
    assert block.stone_weathering.runoff == pytest.approx(1.0) and block.stone_weathering.wetness
    mesh_io = ext.operators.mesh_io
    vertices, triangles = mesh_io.mesh_arrays(block.data)
    wet = mesh_io.read_attribute(block.data, mesh_io.WETNESS_ATTRIBUTE)
    normal_z = _directed().vertex_normals(vertices, triangles)[:, 2]
    # rain from above runs down the leaning face and the sides; the underside gets none (away from its
    # edges: the rills eat back into the foot of the face, and their water drips off where they end)
    x, y, _ = vertices.T
    underside = (normal_z < -0.9) & (x > 0.3) & (x < 0.85) & (np.abs(y) < 0.45)
    assert underside.sum() > 20 and wet[underside].max() == 0
    assert wet[normal_z > 0.3].mean() > 0.05
    v0, _ = mesh_io.mesh_arrays(paper.objects["Limestone block"].data)
    depth_map = strata_scenes.face_depth_map(vertices, max(strata_scenes.BLOCK) / block.stone_weathering.resolution)
    assert np.isfinite(depth_map).mean() > 0.8 and np.nanmean(depth_map) > 0
    np.testing.assert_allclose(v0.max(axis=0), np.array(strata_scenes.BLOCK) * (1, 0.5, 1), atol=1e-6)
