"""Tiled against dense weathering (issue 14): time and peak RSS, each job in a fresh child process. Not a test.

    .venv-bpy53/bin/python benchmarks/bench_tiles.py            # 256 sections and the 1024 icosphere
    .venv-bpy53/bin/python benchmarks/bench_tiles.py --quick    # the 256 sections and the 512 pair
    .venv-bpy53/bin/python benchmarks/bench_tiles.py --only-big --big 1024 2048  # the big jobs (long)

Jobs: ``core.weather_mesh`` (dense) and ``core.job.tiled.driver.weather_tiled`` (tiles) with the default
settings (grains, three minerals, smoothing 1) at radius 4 voxels, one iteration, seed 0, on

* an icosphere (trimesh, 5 subdivisions: 20 480 faces, radius 1) at resolution 256, 1024, 2048;
* a rod of radius 0.06 and length √3 along the diagonal of its bounding cube (a 32-sided cylinder, its
  faces as long as the rod) at resolution 256: 99 % of the grid is air;
* the paper's bell (``core.volume.shapes.bell(230)`` meshed by marching cubes, 2 units across) at resolution 230,
  tiled with skipping and with skipping turned off (every tile processed), which is what skipping gains;
* two icospheres of radius 0.1 at opposite corners of a unit cube at 256 and 512: dense (the automatic
  mode's sparse choice turned off) against automatic, which tiles them (``core.job.plan.sparse_plan``).

Each job runs in a child process that builds its mesh, resets its high-water mark (``/proc/self/clear_refs``
= 5) and reads ``VmHWM`` after the job; ``MALLOC_MMAP_THRESHOLD_=131072`` gives every large array its own
mapping, so memory freed while building the mesh is not reused unseen. The child also reports the mesh's
vertex count, so the tiled and dense results can be seen to agree (tests/core/test_tiles.py checks the
vertices themselves). Wall-clock seconds on a shared 2-core machine move with its load (printed).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)


def load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def make_mesh(shape: str):
    import numpy as np

    if shape == "icosphere":
        import trimesh
        m = trimesh.creation.icosphere(5, 1.0)
        return np.asarray(m.vertices), np.asarray(m.faces)
    if shape == "rod":
        import trimesh
        rod = trimesh.creation.cylinder(0.06, 3 ** 0.5, sections=32)
        rod.apply_transform(trimesh.geometry.align_vectors((0, 0, 1), (1, 1, 1)))
        return np.asarray(rod.vertices), np.asarray(rod.faces)
    if shape == "bell":
        from skimage.measure import marching_cubes

        from core.volume import shapes
        n = 230
        verts, faces, _, _ = marching_cubes(np.pad(shapes.bell(n), 2).astype(np.float32), 0.5)
        return verts * (2.0 / n), faces[:, ::-1].copy()
    if shape == "pair":
        import trimesh
        a = trimesh.creation.icosphere(4, 0.1)
        b = a.copy()
        b.apply_translation((1.0, 1.0, 1.0))
        pair = trimesh.util.concatenate([a, b])
        return np.asarray(pair.vertices), np.asarray(pair.faces)
    raise SystemExit(f"unknown shape {shape}")


def peak() -> int:
    """This process's peak RSS (VmHWM) in bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    return 0


def child(shape: str, resolution: int, tile: int, skip: bool, budget: int) -> dict:
    import core.job.run
    from core.job.run import weather_mesh
    from core.job.tiled.driver import weather_tiled
    from bench_band import reset_peak
    from core.settings import WeatherSettings

    vertices, faces = make_mesh(shape)
    settings = WeatherSettings(resolution=resolution, radius=4.0, iterations=1)
    reset_peak()
    start = time.perf_counter()
    cpu = time.process_time()
    if tile == -1:
        # dense: the automatic mode's choice of tiles for a sparse scene turned off
        core.job.run.sparse_plan = lambda *args, **kw: None  # where weather_mesh looks it up
        result = weather_mesh(vertices, faces, settings)
    elif tile == -2:
        result = weather_mesh(vertices, faces, settings)  # automatic, as the operator runs it
    else:
        # progress on stderr (with the peak so far), for watching a long job: --child ... 2> log
        def progress(fraction, message):
            print(f"{time.perf_counter() - start:8.1f} s {fraction:6.3f} {message} peak {peak() / 2**30:.2f} GiB",
                  file=sys.stderr, flush=True)

        result = weather_tiled(vertices, faces, settings, progress, tile_size=tile, skip=skip, budget=budget or None)
    seconds = time.perf_counter() - start
    cpu = time.process_time() - cpu
    return {"seconds": seconds, "cpu": cpu, "peak": peak(), "vertices": len(result.vertices),
            "voxels_after": result.stats["voxels_after"], "grid": list(result.stats["grid_shape"]),
            "tiles": result.stats.get("tiles")}


def run_child(script: str, *args) -> dict:
    """`script --child args...` in a fresh process (its peak memory its own): the JSON of its last printed
    line, or {'error': its last error line}."""
    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="131072")
    out = subprocess.run([sys.executable, os.path.abspath(script), "--child", *map(str, args)], env=env,
                         capture_output=True, text=True)
    if out.returncode:
        return {"error": out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}"}
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(shape, resolution, tile, skip=True, budget=0) -> dict:
    return run_child(__file__, shape, resolution, tile, "1" if skip else "0", int(budget))


def show(label, r, base=None):
    if "error" in r:
        print(f"  {label:34s} FAILED: {r['error']}")
        return
    t = r.get("tiles") or {}
    extra = (f"  tiles {t['size']}+{t['halo']}: {t['processed']} run, {t['stone']} stone, "
             f"{t['count'] - t['processed'] - t['stone']} air of {t['count']}") if t else ""
    ratio = f"  {r['seconds'] / base['seconds']:.2f}x dense" if base and "seconds" in base else ""
    print(f"  {label:34s} {r['seconds']:7.1f} s (cpu {r['cpu']:6.1f})  peak {r['peak'] / 2**30:5.2f} GiB  "
          f"{r['vertices']:>9,} vertices{ratio}{extra}", flush=True)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the 256 sections and the 512 pair only")
    parser.add_argument("--big", type=int, nargs="*", default=[1024], help="icosphere resolutions beyond 256")
    parser.add_argument("--budget", type=float, default=4.0,
                        help="GiB the big jobs may use: the automatic tile size fits it (4, the issue's bound)")
    parser.add_argument("--only-big", action="store_true", help="skip the 256 sections")
    parser.add_argument("--child", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        shape, res, tile, skip, budget = args.child
        print(json.dumps(child(shape, int(res), int(tile), skip == "1", int(budget))))
        return
    print(f"load at start: {load()}")
    if not args.only_big:
        small()
    if not args.quick:
        print(f"[4] big icosphere jobs (automatic tile size for a budget of {args.budget:g} GiB)")
        for res in args.big:
            show(f"icosphere {res}", run("icosphere", res, 0, budget=args.budget * 2**30))
    print(f"load at end: {load()}")


def small():
    print("[1] icosphere at 256: dense against tiles")
    dense = run("icosphere", 256, -1)
    show("dense", dense)
    for tile in (256, 128, 64):
        show(f"tiles of {tile}", run("icosphere", 256, tile), dense)
    show("one tile over the whole grid", run("icosphere", 256, 512), dense)
    print("[2] a thin rod along the grid's diagonal at 256: mostly air, which the tiles skip")
    dense = run("rod", 256, -1)
    show("dense", dense)
    for tile in (96, 64):
        show(f"tiles of {tile}", run("rod", 256, tile), dense)
    print("[3] bell 230^3: what skipping gains")
    dense = run("bell", 230, -1)
    show("dense", dense)
    for tile in (128, 64):
        show(f"tiles of {tile}, skipping", run("bell", 230, tile), dense)
        show(f"tiles of {tile}, every tile run", run("bell", 230, tile, skip=False), dense)
    print("[5] two stones at opposite corners of their grid: the automatic mode tiles them")
    for res in (256, 512):
        dense = run("pair", res, -1)
        show(f"pair {res}, dense", dense)
        show(f"pair {res}, automatic", run("pair", res, -2), dense)


if __name__ == "__main__":
    main()
