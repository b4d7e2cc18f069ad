"""The compact stone far past one grid (issue 21): a job in tiles at 2048 or 4096 across, its time, peak RSS and
per-tile costs, and from those the wall time predicted on 8 and 64 Dask workers. Not a test.

    .venv-bpy50/bin/python benchmarks/bench_big.py --size 2048 --budget 16 --log big2048.json   # 7 minutes
    .venv-bpy50/bin/python benchmarks/bench_big.py --size 4096 --budget 23 --tile 256 --log big4096.json
    .venv-bpy53/bin/python benchmarks/bench_big.py --from big4096.json                          # the table again

The job is ``core.weather_mesh`` on bench_band's compact stone (a displaced icosphere, 20 k faces) at the voxel
size that puts N voxels across it, radius 6 voxels, one iteration, the default settings otherwise; it runs in
a child process whose peak RSS (``VmHWM``) is its own, with the tiles on this machine's two cores (two tiles
at a time, so a tile's seconds are about one core's), without a malloc setting, as the operator runs.

The child records every tile task: its phase (weather, or mesh for the tiles remeshed after fragments were
dropped across tiles), seconds, box voxels, engine, and the bytes a Dask worker would receive (the task's
triangles) and send back (the cube's bits, fragment links and mesh piece), and the driver's steps between
them from its progress reports. The prediction for W workers of one core each, as fast as these:

    planning + makespan(weather tiles on W) + fragments + makespan(remeshed tiles on W) + weld
    + (bytes in + bytes out) / the client's link

with each makespan the longest-first list schedule of the measured tile seconds (what Dask's scheduler does
with equal workers, within 4/3 of the best), and the link at 1 GB/s (10 Gbit Ethernet, the client's one
connection carries every task and result). The serial steps stay on the client as they are here.
"""
from __future__ import annotations

import argparse
import heapq
import json
import os
import pickle
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

LINK_BYTES_PER_SECOND = 1e9
WORKERS = (8, 64)


def child(size: int, budget_gib: float, log: str, tile: int) -> None:
    import numpy as np

    import core
    import core.job.tiled.driver as driver
    from bench_band import reset_peak, stone
    from bench_tiles import peak
    from core.job.units import face_bounds
    from core.settings import WeatherSettings

    v, f = stone()
    lower, upper = face_bounds(v, f)
    settings = WeatherSettings(voxel_size=float((upper - lower).max()) / size, radius=6.0, iterations=1,
                               tile_size=tile)
    tiles, steps = [], []
    run_tile = driver.run_tile

    def logged(task):
        r = run_tile(task)
        sent = sum(a.nbytes for a in (r.core, r.keys, r.vertices, r.faces, r.mineral, r.depth) if a is not None)
        sent += len(pickle.dumps(r.fragments))  # small: the labels that cross the cube's faces
        tiles.append({"index": list(task.index), "phase": task.phase, "seconds": r.seconds, "engine": r.engine,
                      "box_voxels": int(np.prod(np.subtract(task.box_hi, task.box_lo))),
                      "bytes_in": int(task.triangles.nbytes + (task.final.nbytes if task.final is not None else 0)),
                      "bytes_out": int(sent), "vertices": 0 if r.keys is None else len(r.keys)})
        return r

    driver.run_tile = logged
    reset_peak()
    start = time.perf_counter()
    cpu = time.process_time()

    def progress(fraction, message):
        steps.append((time.perf_counter() - start, fraction, message))
        print(f"{steps[-1][0]:8.1f} s {fraction:6.3f} {message} peak {peak() / 2**30:.2f} GiB", file=sys.stderr,
              flush=True)

    result = core.weather_mesh(v, f, settings, progress=progress, memory_budget=int(budget_gib * 2**30))
    seconds = time.perf_counter() - start
    out = {"size": size, "seconds": seconds, "cpu": time.process_time() - cpu, "peak": peak(),
           "grid": list(result.stats["grid_shape"]), "faces": len(result.faces), "vertices": len(result.vertices),
           "tiles_stats": result.stats.get("tiles"), "engine": result.stats.get("engine"), "tiles": tiles,
           "steps": steps, "budget_gib": budget_gib}
    with open(log, "w") as fh:
        json.dump(out, fh)
    print(json.dumps({k: out[k] for k in ("seconds", "cpu", "peak", "faces")}))


def makespan(seconds, workers: int) -> float:
    """Longest first onto the worker that frees first."""
    free = [0.0] * workers
    for s in sorted(seconds, reverse=True):
        heapq.heappush(free, heapq.heappop(free) + s)
    return max(free)


def phases(run: dict) -> dict:
    """The driver's serial steps from its progress reports: before the first tile's report, between the last
    weather tile and the first remeshed one (fragments), and the weld after the last tile."""
    steps = run["steps"]
    tile_times = [t for t, _, m in steps if m.startswith("tile")]
    remesh_times = [t for t, _, m in steps if m.startswith("remeshing")]
    weld = next((t for t, _, m in steps if m.startswith("welding")), run["seconds"])
    weather = [t for t in run["tiles"] if t["phase"] == "weather"]
    first_tile = min(t["seconds"] for t in weather) if weather else 0.0
    planning = max(0.0, (tile_times[0] if tile_times else 0.0) - first_tile)
    last_weather = tile_times[-1] if tile_times else planning
    fragments = max(0.0, (remesh_times[0] - max(t["seconds"] for t in run["tiles"] if t["phase"] == "mesh")
                          if remesh_times else weld) - last_weather)
    return {"planning": planning, "fragments": fragments, "weld": run["seconds"] - weld}


def predict(run: dict) -> None:
    tiles = run["tiles"]
    weather = [t["seconds"] for t in tiles if t["phase"] == "weather"]
    remesh = [t["seconds"] for t in tiles if t["phase"] == "mesh"]
    moved = sum(t["bytes_in"] + t["bytes_out"] for t in tiles)
    serial = phases(run)
    print(f"compact stone {run['size']} across: grid {' x '.join(map(str, run['grid']))}, "
          f"{run['faces']:,} faces, {run['seconds']:.0f} s wall ({run['cpu']:.0f} s CPU), "
          f"peak {run['peak'] / 2**30:.2f} GiB, budget {run['budget_gib']:g} GiB")
    t = run["tiles_stats"] or {}
    print(f"tiles: {t.get('size')} + halo {t.get('halo')}, {len(weather)} run ({t.get('band', '?')} on the band), "
          f"{t.get('stone')} all stone, {len(remesh)} remeshed; tile seconds {sum(weather) + sum(remesh):.0f} "
          f"(longest {max(weather + remesh, default=0):.1f}); bytes moved {moved / 2**30:.2f} GiB")
    print(f"serial on the client: planning {serial['planning']:.1f} s, fragments {serial['fragments']:.1f} s, "
          f"weld {serial['weld']:.1f} s")
    print("| workers | tiles (weather + remesh) | serial | transfer at 1 GB/s | predicted wall |")
    print("|---|---|---|---|---|")
    fixed = sum(serial.values())
    transfer = moved / LINK_BYTES_PER_SECOND
    for w in (2,) + WORKERS:
        span = makespan(weather, w) + makespan(remesh, w)
        extra = 0.0 if w == 2 else transfer
        label = "2 (this machine, measured: " + f"{run['seconds']:.0f} s)" if w == 2 else str(w)
        print(f"| {label} | {span:.0f} s | {fixed:.0f} s | {extra:.0f} s | {span + fixed + extra:.0f} s |")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=4096, help="voxels across the stone")
    parser.add_argument("--budget", type=float, default=16.0, help="GiB the job may use (the tile size fits it)")
    parser.add_argument("--tile", type=int, default=0,
                        help="the tile edge (voxels); 0 lets the budget choose it")
    parser.add_argument("--log", default="bench_big.json", help="where the child writes its record")
    parser.add_argument("--from", dest="source", help="print the table from a record instead of running")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.size, args.budget, args.log, args.tile)
        return
    if not args.source:
        with open("/proc/loadavg") as fh:
            print(f"load at start: {' '.join(fh.read().split()[:3])}", flush=True)
        subprocess.run([sys.executable, os.path.abspath(__file__), "--child", "--size", str(args.size),
                        "--budget", str(args.budget), "--tile", str(args.tile), "--log", args.log], check=True)
    with open(args.source or args.log) as fh:
        predict(json.load(fh))


if __name__ == "__main__":
    main()
