"""Cost of directable weathering (issue 13) on the paper's 230³ bell. Prints ratios; not a test.

    python benchmarks/bench_directable.py             # 230³, best of 5 interleaved runs (~1 min on 2 cores)
    python benchmarks/bench_directable.py --quick     # 128³, best of 3

Baseline, in the same run: the plain operator, ``weather(bell, material, minerals, 6)`` with the three
minerals of bench_weather.py (radius 6, spread 2) on a dense grain material. Measured against it:

1. ``directional_exposure(bell, rain from above)`` alone;
2. ``weather(..., intensity=exposure)`` alone (the masked blend);
3. both together — the issue's budget: ≤ 1.5× the plain operator;
4. for information, an oblique direction and a painted ramp mask, and the same with a ``MaterialField``
   (the pipeline's path, which evaluates the material only in the band);
5. with ``--pipeline``, the whole ``core.weather_mesh`` as the operator runs it on the bell's mesh at
   resolution n: plain, against a painted per-vertex mask (a ramp up the bell, carried to the surface voxels
   by the nearest-surface query) with rain from above at strength 1 — voxelising and meshing included.

Runs are interleaved (plain, exposure, masked, plain, ...) so a change in the machine's load hits every
variant alike; each takes its fastest run, as timeit does, and the median ratio is printed beside it. The
CPU time of all threads is printed too: on a shared machine it shows what the code costs when other jobs
take the cores (wall time then includes waiting for them).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from types import SimpleNamespace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from core.weathering import exposure  # noqa: E402
from core.volume import shapes  # noqa: E402
from core.volume.grid import Grid  # noqa: E402
from core.material.field import MaterialField  # noqa: E402
from core.weathering.minerals import Mineral  # noqa: E402
from core.weathering.opening import weather  # noqa: E402

BUDGET = 1.5
RADIUS = 6.0
GRAIN = 8.0
SEED = 1
MINERALS = [Mineral("hard", 0.0, 0.40, 5.0, 2.0), Mineral("mid", 0.40, 0.75, 6.0, 2.0),
            Mineral("soft", 0.75, 1.0, 8.0, 2.0)]
RAIN = (0.0, 0.0, 1.0)
OBLIQUE = (0.5, 0.3, 1.0)


def timed(fn):
    """((wall seconds, CPU seconds of every thread of this process), result)."""
    c, t = time.process_time(), time.perf_counter()
    out = fn()
    return (time.perf_counter() - t, time.process_time() - c), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="128³ bell, best of 3")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--pipeline", action="store_true", help="also time core.weather_mesh with a mask and rain")
    args = ap.parse_args()
    n = 128 if args.quick else 230
    reps = args.repeats or (3 if args.quick else 5)
    radius = RADIUS * n / 230
    scale = n / 230
    minerals = [Mineral(m.name, m.lower, m.upper, m.radius * scale, m.spread * scale) for m in MINERALS]
    try:
        head = subprocess.run(["git", "-C", ROOT, "log", "-1", "--format=%h"], capture_output=True, text=True).stdout
    except OSError:
        head = "?"
    print(f"Directable weathering benchmark: bell {n}³, radius {radius:g}, best of {reps} interleaved runs")
    print(f"repo {head.strip()}; python {sys.version.split()[0]}, numpy {np.__version__}; cpus {os.cpu_count()}; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")

    bell = shapes.bell(n)
    field = MaterialField(Grid((0.0, 0.0, 0.0), 1.0, bell.shape), SimpleNamespace(kind="grains", scale=GRAIN * scale),
                          seed=SEED)
    material = field.volume()
    ramp = np.broadcast_to(np.linspace(0, 1, n, dtype=np.float32)[None, None, :], bell.shape)
    kw = dict(seed=SEED, correlation_length=GRAIN * scale)

    def plain(m=material):
        return weather(bell, m, minerals, radius, **kw)

    def rain():
        return exposure.directional_exposure(bell, RAIN)

    def masked(e, m=material):
        return weather(bell, m, minerals, radius, intensity=e, **kw)

    plain()  # warm-up: lazy imports, first-touch page faults
    e = rain()
    masked(e)
    keys = ("plain", "exposure", "masked", "both", "oblique", "ramp", "plain_field", "both_field")
    times = {k: [] for k in keys}
    for _ in range(reps):
        t, w = timed(plain)
        times["plain"].append(t)
        t, e = timed(rain)
        times["exposure"].append(t)
        t, wm = timed(lambda: masked(e))
        times["masked"].append(t)
        times["both"].append(tuple(x + y for x, y in zip(times["exposure"][-1], t)))
        t, _ = timed(lambda: masked(exposure.directional_exposure(bell, OBLIQUE)))
        times["oblique"].append(t)
        t, _ = timed(lambda: masked(ramp))
        times["ramp"].append(t)
        t, _ = timed(lambda: plain(field))
        times["plain_field"].append(t)
        t, _ = timed(lambda: masked(rain(), field))
        times["both_field"].append(t)

    wall = {k: np.array([x[0] for x in v]) for k, v in times.items()}
    cpu = {k: np.array([x[1] for x in v]) for k, v in times.items()}
    base_of = {k: ("plain_field" if "field" in k else "plain") for k in keys}
    best = {k: float(v.min()) for k, v in wall.items()}
    med = {k: float(np.median(wall[k] / wall[base_of[k]])) for k in keys}
    cpu_ratio = {k: float(np.median(cpu[k] / cpu[base_of[k]])) for k in keys}
    removed_plain = int((bell & ~w).sum())
    removed_masked = int((bell & ~wm).sum())
    half = n // 2
    top = int((bell & ~wm)[:, :, half:].sum())
    bottom = int((bell & ~wm)[:, :, :half].sum())
    print(f"\nplain weather: removes {removed_plain} voxels; with rain from above {removed_masked} "
          f"({top} in the top half, {bottom} in the bottom half)")
    print(f"\n{'variant':46s} {'best':>8s} {'/ plain':>8s} {'median ratio':>13s} {'CPU ratio':>10s}")
    rows = [
        ("plain weather (baseline)", "plain", "plain"),
        ("directional_exposure, rain from above", "exposure", "plain"),
        ("weather(intensity=exposure)", "masked", "plain"),
        ("exposure + masked weather (the budget)", "both", "plain"),
        ("(info) oblique rain, exposure + masked", "oblique", "plain"),
        ("(info) a painted ramp, masked weather", "ramp", "plain"),
        ("(info) plain weather, MaterialField", "plain_field", "plain_field"),
        ("(info) exposure + masked, MaterialField", "both_field", "plain_field"),
    ]
    for label, key, base in rows:
        print(f"{label:46s} {best[key]:7.3f}s {best[key] / best[base]:7.2f}x {med[key]:12.2f}x {cpu_ratio[key]:9.2f}x")
    ratio = best["both"] / best["plain"]
    print(f"\nexposure + masked weather / plain weather = {ratio:.2f}x (budget <= {BUDGET}x): "
          f"{'PASS' if ratio <= BUDGET else 'MISS'}; median of the per-run ratios {med['both']:.2f}x, "
          f"in CPU time {cpu_ratio['both']:.2f}x")
    if args.pipeline:
        pipeline_budget(bell, n, reps)
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def pipeline_budget(bell, n, reps):
    """Item 5 of the docstring: the operator's whole job, plain against painted mask + rain."""
    import dataclasses

    from skimage.measure import marching_cubes

    import core

    from core.settings import MaterialSource, WeatherSettings

    verts, faces, _, _ = marching_cubes(np.pad(bell, 1).astype(np.float32), 0.5)
    verts = verts / n
    settings = WeatherSettings(resolution=n, radius=RADIUS * n / 230, seed=SEED,
                                        material=MaterialSource("grains", scale=GRAIN / 230))
    directed = dataclasses.replace(settings, exposure_strength=1.0, exposure_direction=RAIN)
    mask = np.clip((verts[:, 2] - verts[:, 2].min()) / np.ptp(verts[:, 2]), 0, 1).astype(np.float32)
    core.weather_mesh(verts, faces, settings)  # warm-up
    plain, both = [], []
    for _ in range(reps):
        t, a = timed(lambda: core.weather_mesh(verts, faces, settings))
        plain.append(t[0])
        t, b = timed(lambda: core.weather_mesh(verts, faces, directed, point_mask=mask))
        both.append(t[0])
    ratio = min(both) / min(plain)
    print(f"\ncore.weather_mesh on the bell's mesh ({len(faces)} triangles) at resolution {n}:")
    print(f"{'plain (baseline)':46s} {min(plain):7.3f}s")
    print(f"{'painted mask + rain from above':46s} {min(both):7.3f}s {ratio:7.2f}x "
          f"{float(np.median(np.array(both) / np.array(plain))):12.2f}x")
    print(f"voxels removed: plain {a.stats['voxels_before'] - a.stats['voxels_after']}, "
          f"directed {b.stats['voxels_before'] - b.stats['voxels_after']}")
    print(f"mask + rain through the pipeline / plain = {ratio:.2f}x (budget <= {BUDGET}x): "
          f"{'PASS' if ratio <= BUDGET else 'MISS'}")


if __name__ == "__main__":
    main()
