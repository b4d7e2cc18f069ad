"""Cost of bedding and runoff (issue 24) on the paper's 230³ bell. Prints ratios; not a test.

    python benchmarks/bench_strata.py               # 230³, best of 3 interleaved runs
    python benchmarks/bench_strata.py --quick       # 128³
    python benchmarks/bench_strata.py --oblique     # also one run with the bedding off the grid's axes
    python benchmarks/bench_strata.py --pipeline    # also core.weather_mesh on the bell's mesh

Baseline, in the same run: the plain operator ``weather(bell, material, minerals, 6)`` with bench_directable's
three minerals (radius 6, spread 2) on a dense grain material. Measured against it:

1. ``weather(..., anisotropy=3)`` with horizontal bedding (the distance transform with scaled spacing);
2. the runoff's intensity alone: ``directional_exposure`` (rain from above), ``surface_flow`` on it and
   ``runoff_factor(runoff_wetness, 1)`` on the surface voxels, as ``directing_intensity`` makes it;
3. both together, ellipsoid and runoff-directed (masked) weathering: the issue's budget ≤ 1.5× the plain job;
4. with ``--oblique``: the ellipsoid with the bedding tilted (1, 0, 2) (brute force over the offsets), once;
5. with ``--pipeline``: ``core.weather_mesh`` at resolution n, plain against anisotropy 3 + runoff 1;
6. with ``--iterations k`` (k > 1): the rills' feedback — k passes of the runoff-directed ellipsoidal
   operator, each reading the water on the surface the last one left (``weather(redirect=...)``, what the
   job runs), against k plain passes and k passes under the first pass's water alone; with ``--pipeline``
   the whole job with k iterations too.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import subprocess
import sys
from types import SimpleNamespace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402

from core.material.field import MaterialField  # noqa: E402
from core.volume import shapes  # noqa: E402
from core.volume.grid import Grid  # noqa: E402
from core.volume.morphology import squared_distance_to_background  # noqa: E402
from core.weathering.exposure import directional_exposure  # noqa: E402
from core.weathering.minerals import Mineral  # noqa: E402
from core.weathering.opening import weather  # noqa: E402
from core.weathering.runoff import RILL_SPREAD, runoff_factor, runoff_wetness, surface_flow  # noqa: E402

# The directed bell's set-up (its budget, ball, grains and minerals), so the two benchmarks time one stone.
from bench_directable import BUDGET, GRAIN, MINERALS, RADIUS, SEED, timed  # noqa: E402,F401

ANISOTROPY = 3.0


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--oblique", action="store_true")
    ap.add_argument("--pipeline", action="store_true")
    ap.add_argument("--iterations", type=int, default=1, help="also time the rills' feedback over this many passes")
    args = ap.parse_args()
    n = 128 if args.quick else 230
    scale = n / 230
    radius = RADIUS * scale
    minerals = [Mineral(m.name, m.lower, m.upper, m.radius * scale, m.spread * scale) for m in MINERALS]
    try:
        head = subprocess.run(["git", "-C", ROOT, "log", "-1", "--format=%h"], capture_output=True, text=True).stdout
    except OSError:
        head = "?"
    print(f"Bedding and runoff benchmark: bell {n}³, radius {radius:g}, anisotropy {ANISOTROPY:g}, "
          f"best of {args.repeats} interleaved runs")
    print(f"repo {head.strip()}; python {sys.version.split()[0]}, numpy {np.__version__}; cpus {os.cpu_count()}; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    bell = shapes.bell(n)
    material = MaterialField(Grid((0.0, 0.0, 0.0), 1.0, bell.shape),
                             SimpleNamespace(kind="grains", scale=GRAIN * scale), seed=SEED).volume()
    kw = dict(seed=SEED, correlation_length=GRAIN * scale)

    # As the dense job does: one distance transform of the stone, made first, serves what can use it.
    def plain():
        return weather(bell, material, minerals, radius, distance=squared_distance_to_background(bell), **kw)

    def bedded():
        return weather(bell, material, minerals, radius, anisotropy=ANISOTROPY,
                       distance=squared_distance_to_background(bell), **kw)

    def runoff_intensity(d2=None):
        d2 = squared_distance_to_background(bell) if d2 is None else d2
        surface = bell & (d2 <= 4)
        rain = directional_exposure(bell, (0, 0, 1))
        wet = runoff_wetness(surface_flow(bell, rain=rain, distance=d2, spread=RILL_SPREAD))
        return np.where(surface, runoff_factor(wet, 1.0), 0).astype(np.float32)

    def both():
        d2 = squared_distance_to_background(bell)
        return weather(bell, material, minerals, radius, anisotropy=ANISOTROPY, intensity=runoff_intensity(d2),
                       distance=d2, **kw)

    plain()
    times = {k: [] for k in ("plain", "bedded", "runoff", "both")}
    for _ in range(args.repeats):
        t, w = timed(plain)
        times["plain"].append(t)
        t, wb = timed(bedded)
        times["bedded"].append(t)
        t, _ = timed(runoff_intensity)
        times["runoff"].append(t)
        t, wr = timed(both)
        times["both"].append(t)
    best = {k: min(x[0] for x in v) for k, v in times.items()}
    cpu = {k: min(x[1] for x in v) for k, v in times.items()}
    print(f"\nvoxels removed: plain {int((bell & ~w).sum())}, anisotropy {int((bell & ~wb).sum())}, "
          f"anisotropy + runoff {int((bell & ~wr).sum())}")
    print(f"\n{'variant':46s} {'best':>8s} {'/ plain':>8s} {'CPU / plain':>12s}")
    for label, key in (("plain weather (baseline)", "plain"), (f"anisotropy {ANISOTROPY:g}, bedding z", "bedded"),
                       ("runoff intensity (exposure + flow)", "runoff"), ("anisotropy + runoff (the budget)", "both")):
        print(f"{label:46s} {best[key]:7.3f}s {best[key] / best['plain']:7.2f}x {cpu[key] / cpu['plain']:11.2f}x")
    ratio = best["both"] / best["plain"]
    print(f"\nanisotropy + runoff / plain = {ratio:.2f}x (budget <= {BUDGET}x): {'PASS' if ratio <= BUDGET else 'MISS'}")
    if args.oblique:
        t, _ = timed(lambda: weather(bell, material, minerals, radius, anisotropy=ANISOTROPY, bedding=(1, 0, 2), **kw))
        print(f"(info) bedding (1, 0, 2), brute force: {t[0]:.1f}s = {t[0] / best['plain']:.1f}x plain")
    if args.iterations > 1:
        feedback(bell, material, minerals, radius, kw, args.iterations, args.repeats, runoff_intensity)
    if args.pipeline:
        pipeline(bell, n, args.repeats)
        if args.iterations > 1:
            pipeline(bell, n, args.repeats, iterations=args.iterations)
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def feedback(bell, material, minerals, radius, kw, k, reps, runoff_intensity):
    from core.weathering.directing import directing_intensity

    settings = SimpleNamespace(exposure_strength=0.0, runoff=1.0, invert_mask=False, exposure_direction=(0, 0, 1))

    def plain():
        return weather(bell, material, minerals, radius, iterations=k, distance=squared_distance_to_background(bell),
                       **kw)

    def fixed():
        d2 = squared_distance_to_background(bell)
        return weather(bell, material, minerals, radius, iterations=k, anisotropy=ANISOTROPY,
                       intensity=runoff_intensity(d2), distance=d2, **kw)

    def rills():
        d2 = squared_distance_to_background(bell)
        return weather(bell, material, minerals, radius, iterations=k, anisotropy=ANISOTROPY,
                       intensity=directing_intensity(bell, d2, None, None, None, None, settings), distance=d2,
                       redirect=lambda stone, d: directing_intensity(stone, d, None, None, None, None, settings), **kw)

    best = {}
    for _ in range(reps):
        for key, fn in (("plain", plain), ("fixed", fixed), ("rills", rills)):
            best[key] = min(best.get(key, np.inf), timed(fn)[0][0])
    print(f"\n{k} passes: plain {best['plain']:.2f}s; anisotropy + runoff under the first pass's water "
          f"{best['fixed']:.2f}s = {best['fixed'] / best['plain']:.2f}x; with the rills' feedback (each pass its own "
          f"water) {best['rills']:.2f}s = {best['rills'] / best['plain']:.2f}x")


def pipeline(bell, n, reps, iterations=1):
    from skimage.measure import marching_cubes

    from core.job.run import weather_mesh
    from core.settings import MaterialSource, WeatherSettings

    verts, faces, _, _ = marching_cubes(np.pad(bell, 1).astype(np.float32), 0.5)
    verts = verts / n
    settings = WeatherSettings(resolution=n, radius=RADIUS * n / 230, seed=SEED, iterations=iterations,
                               material=MaterialSource("grains", scale=GRAIN / 230))
    strata = dataclasses.replace(settings, anisotropy=ANISOTROPY, runoff=1.0)
    weather_mesh(verts, faces, settings)
    a, b = [], []
    for _ in range(reps):
        a.append(timed(lambda: weather_mesh(verts, faces, settings))[0][0])
        b.append(timed(lambda: weather_mesh(verts, faces, strata))[0][0])
    print(f"\ncore.weather_mesh at resolution {n}, {iterations} iteration(s): plain {min(a):.2f}s, anisotropy + runoff {min(b):.2f}s "
          f"= {min(b) / min(a):.2f}x (budget <= {BUDGET}x)")


if __name__ == "__main__":
    main()
