"""scripts/weather_file.py --bake and --sequence (issue 12): the low-poly with its maps, one file per step.

The script runs in a subprocess with this interpreter, as a pipeline runs it; its glTF output is read back
with trimesh (an independent reader) and the JSON of the glTF itself.
"""
from __future__ import annotations

import json
import os

import bpy
import pytest
import trimesh

from tests.blender.file_command import FAST, run


@pytest.fixture
def cube_obj(tmp_path):
    """Blender's default cube with its UV map, as an OBJ file (its object is called Cube)."""
    path = tmp_path / "cube.obj"
    for obj in bpy.context.view_layer.objects:
        obj.select_set(obj.name == "Cube")
    assert bpy.ops.wm.obj_export(filepath=str(path), export_selected_objects=True, export_uv=True,
                                 export_materials=False) == {'FINISHED'}
    return path


def test_bake_writes_the_low_poly_with_its_maps_as_gltf(cube_obj, tmp_path):
    out = tmp_path / "stone.gltf"
    code, stdout, stderr = run(cube_obj, out, *FAST, "--bake", "64")
    assert code == 0, stdout + stderr
    maps = tmp_path / "stone_maps"
    assert sorted(os.listdir(maps)) == sorted(f"Cube_baked_{k}.png" for k in ("colour", "depth", "normal", "occlusion"))
    gltf = json.loads(out.read_text())
    (material,) = gltf["materials"]
    assert {"normalTexture", "occlusionTexture"} <= set(material)
    assert "baseColorTexture" in material["pbrMetallicRoughness"]
    assert {image["uri"] for image in gltf["images"]} >= {"Cube_baked_normal.png", "Cube_baked_colour.png"}
    mesh = trimesh.load(out, force="mesh")
    assert len(mesh.faces) == 12  # the source's six quads, not the weathered high-poly
    assert mesh.visual.uv is not None


def test_sequence_writes_one_file_per_step(cube_obj, tmp_path):
    out = tmp_path / "aged.obj"
    code, stdout, stderr = run(cube_obj, out, *FAST, "--iterations", "2", "--sequence")
    assert code == 0, stdout + stderr
    assert not out.exists()
    steps = [trimesh.load(tmp_path / f"aged_{k}.obj", force="mesh") for k in (1, 2)]
    assert all(len(m.faces) > 100 for m in steps)
    assert steps[1].volume < steps[0].volume  # the second step is worn further


def test_sequence_and_bake_give_each_step_its_maps(cube_obj, tmp_path):
    out = tmp_path / "aged.glb"
    code, stdout, stderr = run(cube_obj, out, *FAST, "--iterations", "2", "--sequence", "--bake", "32")
    assert code == 0, stdout + stderr
    for k in (1, 2):
        assert (tmp_path / f"aged_{k}.glb").stat().st_size > 0
        # Each step baked onto a copy of its own, its maps named after it.
        baked = "Cube_baked" if k == 1 else "Cube_baked.001"
        assert (tmp_path / f"aged_{k}_maps" / f"{baked}_normal.png").is_file()


@pytest.mark.parametrize("args, message", [
    (["--bake", "64"], "cannot carry"),
    (["--bake", "4"], "from 8 to 16384"),
])
def test_bad_bake_options_are_refused_before_the_work(cube_obj, tmp_path, args, message):
    out = tmp_path / ("stone.ply" if message == "cannot carry" else "stone.glb")
    code, stdout, stderr = run(cube_obj, out, *FAST, *args)
    assert code == 2 and message in stderr and not out.exists()
