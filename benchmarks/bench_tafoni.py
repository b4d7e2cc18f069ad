"""Speed of core.tafoni (issue 13): 30 steps on 128³ against the 10 s budget. Prints ratios; not a test.

    python benchmarks/bench_tafoni.py [--repeats N]

Cases: a 112³ cube in a 128³ grid (both modes) and the paper's bell at 128³ (spheroidal), bubble radius 4
and 6. Baseline, in the same run: 30 plain ``scipy.signal.fftconvolve(volume, ball, mode="same")`` calls
on the same 128³ grid, the one convolution a step has to make, so the ratio tafoni / baseline is the cost
of everything else in a step (surface, budgets, the FFT of the ball made once instead of every time).
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

from core.volume import morphology, shapes  # noqa: E402
from core.weathering.tafoni import tafoni  # noqa: E402

BUDGET = 10.0
STEPS = 30
N = 128


def best(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return min(times), out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    try:
        head = subprocess.run(["git", "-C", ROOT, "log", "-1", "--format=%h"], capture_output=True, text=True).stdout
    except OSError:
        head = "?"
    print(f"tafoni benchmark: {STEPS} steps on {N}³, best of {args.repeats}; repo {head.strip()}; "
          f"numpy {np.__version__}; cpus {os.cpu_count()}; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    cube = np.zeros((N, N, N), bool)
    cube[8:120, 8:120, 8:120] = True
    bell = shapes.bell(N)
    print(f"\n{'case':44s} {'time':>8s} {'/ budget':>9s} {'/ baseline':>11s} {'kept':>7s}")
    worst = 0.0
    for radius in (4, 6):
        se = morphology.ball(radius)
        kernel = np.zeros((2 * radius + 1,) * 3, np.float32)
        kernel[tuple((se + radius).T)] = 1
        volume = cube.astype(np.float32)
        base, _ = best(lambda: [signal.fftconvolve(volume, kernel, mode="same") for _ in range(STEPS)],
                       args.repeats)
        print(f"{f'baseline: {STEPS} fftconvolve, ball {radius}':44s} {base:7.2f}s {base / BUDGET:8.2f}x {1:10.2f}x")
        for name, shape, mode in (("cube", cube, "spheroidal"), ("cube", cube, "cavernous"),
                                  ("bell", bell, "spheroidal")):
            t, out = best(lambda: tafoni(shape, 1.0, mode=mode, steps=STEPS, bubble_radius=radius), args.repeats)
            worst = max(worst, t)
            label = f"{name} {mode}, bubble radius {radius}"
            print(f"{label:44s} {t:7.2f}s {t / BUDGET:8.2f}x {t / base:10.2f}x {out.sum() / shape.sum():6.1%}")
    print(f"\nslowest case {worst:.2f} s for {STEPS} steps on {N}³ (budget <= {BUDGET:g} s): "
          f"{'PASS' if worst <= BUDGET else 'MISS'}")
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
