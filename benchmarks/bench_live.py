"""Issue 23's live update without a window: from a setting's change to the new mesh swapped in, in the bpy
module (no drawing), on the real-window check's stone.

    .venv-bpy53/bin/python benchmarks/bench_live.py [--previews 64,128] [--changes 7]

The stone is ``scripts/real_blender``'s `j` stone (a roughened, squashed icosphere of 20,480 faces), made
live with ``weather_stone(live=True)``; each change sets the result's seed (what a slider's release runs:
the property's update) and ``operators.live.wait()`` does what the window's timer would, at once. The time
is the change to the swapped mesh: the child job (weathering, meshing and the surface mapping) plus the
main thread's read and swap. What the window adds on top is its frames (the timer's first tick after the
change's redraw, and the frame the new mesh is drawn in), which `j` measures and this cannot.

The main thread's part is timed apart (``operators.live.step`` and ``apply``, summed per change), so the
child's share is the rest.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import bpy  # noqa: E402
import numpy as np  # noqa: E402

from scripts import blender_setup  # noqa: E402


def make_stone():
    """The `j` check's stone, by the same formula (scripts/real_blender/driver.py)."""
    bpy.ops.wm.read_homefile(app_template="")
    bpy.data.objects.remove(bpy.data.objects["Cube"])
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=6, radius=1.0)
    stone = bpy.context.view_layer.objects.active
    stone.name = "Stone"
    co = np.empty(3 * len(stone.data.vertices), np.float32)
    stone.data.vertices.foreach_get("co", co)
    x, y, z = co.reshape(-1, 3).T.astype(np.float64)
    f = 1.0 + 0.08 * np.sin(5 * x + 1) * np.sin(4 * y + 2) * np.sin(6 * z + 3)
    stone.data.vertices.foreach_set("co", np.stack([x * f, y * f * 0.8, z * f * 0.6], 1).astype(np.float32).ravel())
    stone.data.update()
    return stone


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--previews", default="64,128")
    parser.add_argument("--changes", type=int, default=7)
    args = parser.parse_args(argv)
    ext = blender_setup.extension_module()
    live = ext.operators.live
    main_thread = []
    step, apply = live.step, live.apply

    def timed(fn):
        def run(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                main_thread[-1] += time.perf_counter() - t
        return run

    live.step, live.apply = timed(step), timed(apply)
    print(f"bpy {bpy.app.version_string}, load {os.getloadavg()[0]:.1f}")
    for preview in (int(p) for p in args.previews.split(",")):
        make_stone()
        bpy.context.scene.stone_weathering.materials = "MINERALS"
        main_thread.append(0.0)
        assert bpy.ops.object.weather_stone(live=True, preview_resolution=preview) == {'FINISHED'}
        result = bpy.data.objects["Stone_weathered"]
        live.wait()
        took, ours = [], []
        for k in range(args.changes):
            main_thread.append(0.0)
            t = time.perf_counter()
            result.stone_weathering.seed = 100 + k
            swaps = live.wait()
            took.append(time.perf_counter() - t)
            ours.append(main_thread[-1])
            assert swaps == 1, swaps
        faces = len(result.data.polygons)
        print(f"preview {preview}: change -> swapped median {statistics.median(took):.3f} s "
              f"(min {min(took):.3f}, max {max(took):.3f}); main thread median {statistics.median(ours):.3f} s; "
              f"{faces} faces; load {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
