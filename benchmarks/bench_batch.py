"""A batch of 8 assets on a Dask LocalCluster of 1 against 2 worker processes (issue 14). Prints the ratio;
not a test.

    python benchmarks/bench_batch.py [--resolution 160] [--repeats 3] [--pool]

The assets are 8 small meshes (icospheres, boxes, a torus, a cylinder, a capsule) written as STL, PLY, OBJ
and GLB, weathered by scripts/weather_batch.py's run_batch (the file command without Blender, one task per
asset) at the same settings; the time is the batch's wall time with the cluster already up (its start-up is
printed apart); the two clusters are up together and their runs alternate, best of 3. ``--pool`` also
times the default executor (a process pool of 1 and 2 workers).
Each worker process has one Dask thread; core itself still spreads a job's big array operations over the
machine's cores (core.parallel), so on 2 cores two workers gain less than 2x.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))

import trimesh  # noqa: E402

import weather_batch  # noqa: E402

ASSETS = 8


def make_assets(folder: Path, resolution: int) -> Path:
    shapes = [
        ("sphere", trimesh.creation.icosphere(subdivisions=3, radius=1.0), "stl"),
        ("box", trimesh.creation.box((1.0, 0.7, 0.5)), "ply"),
        ("torus", trimesh.creation.torus(major_radius=1.0, minor_radius=0.35), "obj"),
        ("cylinder", trimesh.creation.cylinder(radius=0.5, height=1.5, sections=48), "glb"),
        ("capsule", trimesh.creation.capsule(height=1.0, radius=0.4), "stl"),
        ("slab", trimesh.creation.box((2.0, 1.0, 0.3)), "ply"),
        ("pebble", trimesh.creation.icosphere(subdivisions=2, radius=0.8), "obj"),
        ("block", trimesh.creation.box((0.8, 0.8, 0.8)), "glb"),
    ]
    lines = ["input,output,seed,resolution,radius,iterations"]
    for i, (name, mesh, ext) in enumerate(shapes[:ASSETS]):
        mesh.export(folder / f"{name}.{ext}")
        lines.append(f"{name}.{ext},out/{name}.ply,{i},{resolution},3,2")
    (folder / "out").mkdir(exist_ok=True)
    manifest = folder / "manifest.csv"
    manifest.write_text("\n".join(lines) + "\n")
    return manifest


def timed(manifest: Path, repeats: int, **kwargs) -> tuple[float, list]:
    best, assets = float("inf"), []
    for _ in range(repeats):
        t = time.perf_counter()
        code, run = weather_batch.run_batch(manifest, force=True, quiet=True, **kwargs)
        if time.perf_counter() - t < best:
            best, assets = time.perf_counter() - t, run
        if code != 0:
            failed = [f"{a['name']}: {a['reason']}" for a in run if a["status"] == "FAILED"]
            raise SystemExit(f"bench_batch: the batch failed: {'; '.join(failed)}")
    return best, assets


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--resolution", type=int, default=160)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--pool", action="store_true", help="also time the default process pool")
    args = ap.parse_args()
    from distributed import LocalCluster

    head = subprocess.run(["git", "-C", str(ROOT), "log", "-1", "--format=%h"], capture_output=True,
                          text=True).stdout.strip()
    import distributed
    import numpy

    print(f"batch benchmark: {ASSETS} assets at resolution {args.resolution}, radius 3, 2 iterations, best of "
          f"{args.repeats}; repo {head}; numpy {numpy.__version__}; distributed {distributed.__version__}; "
          f"cpus {os.cpu_count()}; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        manifest = make_assets(Path(tmp), args.resolution)
        t = time.perf_counter()
        # Both clusters up at once (idle workers cost nothing) and their runs interleaved, so a change in the
        # shared machine's load hits both sides alike rather than one.
        with LocalCluster(n_workers=1, processes=True, threads_per_worker=1, dashboard_address=":0") as one, \
                LocalCluster(n_workers=2, processes=True, threads_per_worker=1, dashboard_address=":0") as two:
            started = time.perf_counter() - t
            times, assets = {1: [], 2: []}, {}
            for _ in range(args.repeats):
                for workers, cluster in ((1, one), (2, two)):
                    seconds, assets[workers] = timed(manifest, 1, scheduler=cluster.scheduler_address)
                    times[workers].append(seconds)
        for workers in (1, 2):
            work = sum(a["result"]["seconds"] for a in assets[workers])
            print(f"  LocalCluster {workers} worker(s): {min(times[workers]):6.2f} s for the batch, best of "
                  f"{args.repeats} ({' '.join(f'{x:.2f}' for x in times[workers])}; the assets' own times "
                  f"add up to {work:.2f} s)")
        print(f"  clusters' start {started:.1f} s")
        print(f"  1 worker / 2 workers: {min(times[1]) / min(times[2]):.2f}x (best), "
              f"{sorted(times[1])[len(times[1]) // 2] / sorted(times[2])[len(times[2]) // 2]:.2f}x (median)")
        if args.pool:
            pool = {1: [], 2: []}
            for _ in range(args.repeats):
                for workers in (1, 2):
                    pool[workers].append(timed(manifest, 1, workers=workers)[0])
            for workers in (1, 2):
                print(f"  process pool {workers} worker(s): {min(pool[workers]):6.2f} s (with the pool's start)")
            print(f"  process pool 1 / 2 workers: {min(pool[1]) / min(pool[2]):.2f}x")
        print(f"  load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print("\n" + weather_batch.summary_table(assets[2]))


if __name__ == "__main__":
    main()
