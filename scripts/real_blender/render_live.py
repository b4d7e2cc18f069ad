"""Check k's Blender side (issue 23: a render of a saved file uses its live results' full-resolution meshes).

`blender --background --python render_live.py -- make <file.blend> <made.json>`: a roughened icosphere
weathered with Live on (Resolution FULL, Preview Resolution PREVIEW), its seed changed so the live result
holds a preview mesh (``operators.live.wait``), the one-shot operator's full-resolution mesh for the same
settings as the reference (face count, vertex hash), Cycles at one sample on 16 × 16 pixels; saved.

`RENDER_LIVE_PROBE=<probe.json> blender -b <file.blend> --python render_live.py -o <frame_#> -F PNG -f 1`
(the path in the environment: Blender reads no option after ``--``, and -f must follow the script): writes
what the result holds before the frame and, from ``render_post``, what the frame was rendered with.
"""
from __future__ import annotations

import array
import hashlib
import json
import math
import os
import sys

import bpy

FULL, PREVIEW = 40, 16


def extension_module(name):
    return next(m for key, m in sys.modules.items() if key.endswith(".stone_weathering." + name))


def mesh_stats(obj) -> dict:
    co = array.array("f", [0.0]) * (3 * len(obj.data.vertices))
    obj.data.vertices.foreach_get("co", co)
    return {"faces": len(obj.data.polygons), "hash": hashlib.sha256(co.tobytes()).hexdigest()}


def write(path, data) -> None:
    with open(path, "w", encoding="utf-8") as f:
        json.dump(data, f)


def live_stone(resolution: int = FULL, preview: int = PREVIEW):
    """The default cube replaced by a roughened 5,120-face icosphere weathered with Live on, its seed then
    changed so the result holds a preview mesh: (the result, how many meshes the wait swapped in). Also
    the window's F12 check's (driver.py)."""
    scene = bpy.context.scene
    bpy.data.objects.remove(bpy.data.objects["Cube"])
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=4, radius=1.0)
    stone = bpy.context.view_layer.objects.active
    stone.name = "Stone"
    for v in stone.data.vertices:
        x, y, z = v.co
        f = 1.0 + 0.08 * math.sin(5 * x + 1) * math.sin(4 * y + 2) * math.sin(6 * z + 3)
        v.co = (x * f, y * f * 0.8, z * f * 0.6)
    settings = scene.stone_weathering
    settings.materials = "MINERALS"
    settings.resolution = resolution
    assert bpy.ops.object.weather_stone(live=True, preview_resolution=preview) == {"FINISHED"}
    result = bpy.data.objects["Stone_weathered"]
    result.stone_weathering.seed = 9
    return result, extension_module("operators.live").wait()


def make(blend: str, out: str) -> None:
    scene = bpy.context.scene
    settings, (result, swaps) = scene.stone_weathering, live_stone()
    stone = bpy.data.objects["Stone"]
    record = result.stone_weathering
    made = {"swaps": swaps, "saved": mesh_stats(result), "saved_resolution": record.live_resolution}
    extension_module("operators.properties").copy_settings(record, settings)
    (full,) = extension_module("operators.weather_stone").weather_objects(bpy.context, [stone], resolution=FULL,
                                                                          live=False)
    made["reference"] = mesh_stats(full)
    mesh = full.data
    bpy.data.objects.remove(full)
    bpy.data.meshes.remove(mesh)
    stone.hide_render = True  # the frame shows the result alone
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.cycles.device = "CPU"
    scene.cycles.use_denoising = False  # Debian's build has no OpenImageDenoise
    scene.render.resolution_x = scene.render.resolution_y = 16
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    write(out, made)


def probe(out: str) -> None:
    result = bpy.data.objects["Stone_weathered"]
    record = result.stone_weathering
    seen = {"before": mesh_stats(result), "before_resolution": record.live_resolution,
            "live": record.live, "resolution": record.resolution}

    def rendered(scene, *_args):
        # After operators.live's render_pre and the frame: the mesh the frame was made from (its original
        # data; render_pre ran before the render synced the scene), and the view layer's evaluated copy.
        obj = scene.objects["Stone_weathered"]
        seen["rendered"] = mesh_stats(obj)
        seen["rendered_resolution"] = obj.stone_weathering.live_resolution
        evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
        seen["evaluated_faces"] = len(evaluated.data.polygons)
        write(out, seen)

    bpy.app.handlers.render_post.append(rendered)
    write(out, seen)


if __name__ == "__main__":
    if "--" in sys.argv:
        make(*sys.argv[sys.argv.index("--") + 2:][:2])
    else:
        probe(os.environ["RENDER_LIVE_PROBE"])
