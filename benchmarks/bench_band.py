"""The narrow-band weathering engine against the dense one (issue 21): the whole job on the compact stone,
time, per-step timings and peak RSS, each job in a fresh child process. Not a test.

    .venv-bpy53/bin/python benchmarks/bench_band.py                      # 512, dense then band
    .venv-bpy53/bin/python benchmarks/bench_band.py --sizes 512 1024 --engines dense band auto
    .venv-bpy53/bin/python benchmarks/bench_band.py --core               # the weathering core alone

The compact stone (``stone()``): trimesh's icosphere with 5 subdivisions (20 480 faces, radius 1), every
vertex moved along its radius by smooth noise (``core.material.noise.value_noise`` at two scales, ±8 %), so
it is a closed, consistently wound lumpy stone, the same at every run. Settings: the defaults (grains, three
minerals, smoothing 1) at radius 6 voxels (bench_operator's r), one iteration, seed 0.

Each job runs in a child process that builds the stone, resets its high-water mark (``/proc/self/clear_refs``
= 5), runs ``core.weather_mesh`` with ``engine=`` dense, band or automatic (None), and reads ``VmHWM``;
``MALLOC_MMAP_THRESHOLD_=131072`` gives every large array its own mapping, so freed memory is not reused
unseen. The child prints ``stats['timings']`` and the result's voxel count (dense and band must agree:
tests/core/test_band.py checks the voxels themselves). ``--core``: ``weather`` against ``weather_band`` on
the voxelised stone alone (the voxelising not timed). Wall-clock seconds on a shared 2-core machine move
with its load (printed at start and end).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from bench_tiles import peak, run_child  # noqa: E402  (this folder is the script's, so first on sys.path)

RADIUS_VOXELS = 6.0


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def stone():
    """(vertices, faces) of the compact stone: a displaced icosphere, 20 480 faces."""
    import numpy as np
    import trimesh

    from core.material.noise import value_noise

    m = trimesh.creation.icosphere(5, 1.0)
    v = np.asarray(m.vertices, dtype=np.float64)
    lattice = (v + 2.0) * 4.0  # noise lattice units: features about a quarter of the radius
    bump = 0.06 * value_noise(lattice, 1.0, seed=3) + 0.02 * value_noise(lattice, 0.35, seed=4)
    return v * (1.0 + bump.astype(np.float64))[:, None], np.asarray(m.faces)


def reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
    except OSError:
        pass


def child(resolution: int, engine: str, core_only: bool) -> dict:
    import numpy as np

    from core.job.run import weather_mesh
    from core.settings import WeatherSettings

    vertices, faces = stone()
    settings = WeatherSettings(resolution=resolution, radius=RADIUS_VOXELS, iterations=1)
    if core_only:
        return core_child(vertices, faces, settings, engine)
    reset_peak()
    start = time.perf_counter()
    cpu = time.process_time()
    result = weather_mesh(vertices, faces, settings, engine=None if engine == "auto" else engine)
    seconds = time.perf_counter() - start
    cpu = time.process_time() - cpu
    return {"seconds": seconds, "cpu": cpu, "peak": peak(), "vertices": len(result.vertices),
            "faces": len(result.faces), "voxels_after": result.stats["voxels_after"],
            "voxels_before": result.stats["voxels_before"], "grid": list(result.stats["grid_shape"]),
            "timings": result.stats["timings"], "engine": result.stats.get("engine"),
            "checksum": int(np.asarray(result.vertices).sum() * 1000)}


def core_child(vertices, faces, settings, engine):
    import numpy as np

    from core.job.units import core_minerals, correlation_voxels, voxel_size_for, face_bounds
    from core.material.field import MaterialField
    from core.volume import voxelise

    lower, upper = face_bounds(vertices, faces)
    h = voxel_size_for(lower, upper, settings)
    occupancy, grid, _ = voxelise.solid(vertices, faces, voxel_size=h)
    field = MaterialField(grid, settings.material, seed=0, image_box=(lower, upper))
    kw = dict(seed=0, iterations=1, correlation_length=correlation_voxels(settings, h),
              lattice_origin=grid.lattice_origin)
    reset_peak()
    start = time.perf_counter()
    if engine == "band":
        from core.weathering.band import weather_band
        out = weather_band(occupancy, field, core_minerals(settings), float(settings.radius), **kw)
    else:
        from core.weathering.opening import weather
        out = weather(occupancy, field, core_minerals(settings), float(settings.radius), **kw)
    seconds = time.perf_counter() - start
    return {"seconds": seconds, "cpu": 0.0, "peak": peak(), "voxels_after": int(np.count_nonzero(out)),
            "voxels_before": int(np.count_nonzero(occupancy)), "grid": list(occupancy.shape),
            "timings": {}, "engine": engine, "vertices": 0, "faces": 0, "checksum": 0}


def run(resolution: int, engine: str, core_only: bool) -> dict:
    return run_child(__file__, resolution, engine, "1" if core_only else "0")


def show(label, r, base=None):
    if "error" in r:
        print(f"  {label:22s} FAILED: {r['error']}", flush=True)
        return
    ratio = f"  {base['seconds'] / r['seconds']:.2f}x faster than dense" if base and "seconds" in base else ""
    steps = ", ".join(f"{k} {v:.1f}" for k, v in r["timings"].items())
    print(f"  {label:22s} {r['seconds']:7.1f} s (cpu {r['cpu']:6.1f})  peak {r['peak'] / 2**30:5.2f} GiB  "
          f"{r['voxels_after']:>12,} voxels kept of {r['voxels_before']:,}, {r['faces']:,} faces{ratio}"
          f"\n  {'':22s} steps (s): {steps}  grid {r['grid']}  engine {r.get('engine')}", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[512])
    parser.add_argument("--engines", nargs="*", default=["dense", "band"], choices=("dense", "band", "auto"))
    parser.add_argument("--core", action="store_true", help="the weathering core alone on the voxelised stone")
    parser.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        res, engine, core_only = args.child
        print(json.dumps(child(int(res), engine, core_only == "1")))
        return
    print(f"load at start: {load()}", flush=True)
    for res in args.sizes:
        base = None
        for engine in args.engines:
            r = run(res, engine, args.core)
            show(f"{res} {engine}", r, base if engine != "dense" else None)
            if engine == "dense" and "error" not in r:
                base = r
    print(f"load at end: {load()}")


if __name__ == "__main__":
    main()
