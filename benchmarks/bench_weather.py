"""Speed and memory of `core.weathering.opening.weather` on the paper's bell (issue 2). Prints ratios; not a test.

    python benchmarks/bench_weather.py           # full run (~2-3 min on 2 cores)
    python benchmarks/bench_weather.py --quick   # 128³ bell, no 512³ run, no scipy-fallback subprocess

The paper needed 90 minutes for one radius-6 opening of its 230³ bell. Measured here, in one run:

1. `weather` (radius 6, three minerals, spread 2) vs scipy.ndimage.binary_opening(bell, ball 6), and a
   voxel-for-voxel check that morphology.opening(bell, ball(6)) equals scipy's result;
2. the opening's distance-transform fast path vs the generic shift-and-combine definition on 64³;
3. `weather` at radius 3, 6, 12 (minerals scaled with the radius);
4. peak memory per voxel of the 230³ grid: tracemalloc (numpy allocations) and the peak-RSS rise of a
   fresh subprocess (which also sees the edt library's C++ buffers); the larger one counts;
5. the same with the edt library disabled (core.volume.morphology._edt = None, the scipy fallback);
6. a 512³ bell (time and peak memory, fresh subprocess).

A summary table of PASS/MISS against the issue's targets closes the output.
"""
from __future__ import annotations

import argparse
import cProfile
import gc
import json
import os
import pstats
import resource
import subprocess
import sys
import time
import tracemalloc
from types import SimpleNamespace

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

import numpy as np  # noqa: E402
from scipy import ndimage  # noqa: E402

from core.volume import morphology, shapes
from core.weathering.minerals import Mineral, MineralTable  # noqa: E402
from core.weathering.opening import weather  # noqa: E402

GRAIN = 8.0  # grain size in voxels; the ε correlation length follows it
SEED = 1
BASE_RADIUS = 6.0

# Targets of issue 2.
T_SPEEDUP = 10.0
T_RADIUS_RATIO = 1.5
T_BYTES_PER_VOXEL = 24.0
ISSUE_SCIPY_230 = 8.5  # s, the issue's figure for scipy's binary_opening(ball 6) on the 230³ bell, 2 cores


# --------------------------------------------------------------------------------------------- inputs

def minerals(radius: float = BASE_RADIUS):
    """Three minerals averaging radius 6 with spread 2 at radius 6, scaled proportionally otherwise."""
    f = radius / BASE_RADIUS
    return [
        Mineral("hard", 0.0, 0.40, 5.0 * f, 2.0 * f),
        Mineral("mid", 0.40, 0.75, 6.0 * f, 2.0 * f),
        Mineral("soft", 0.75, 1.0, 8.0 * f, 2.0 * f),
    ]


def material(shape, seed: int = SEED):
    """(float32 volume in [0, 1], description): core.material's Voronoi grains."""
    from core.volume.grid import Grid
    from core.material.field import MaterialField

    grid = Grid((0.0, 0.0, 0.0), 1.0, tuple(int(n) for n in shape))
    m = MaterialField(grid, SimpleNamespace(kind="grains", scale=GRAIN), seed=seed).volume()
    return m, f"core.material grains (MaterialField), grain {GRAIN:g}"


def ball_kernel(radius: float) -> np.ndarray:
    se = morphology.ball(radius)
    r = int(np.abs(se).max()) if len(se) else 0
    k = np.zeros((2 * r + 1,) * 3, dtype=bool)
    k[tuple((se + r).T)] = True
    return k


def run_weather(bell, mat, radius):
    return weather(bell, mat, minerals(radius), radius, seed=SEED, correlation_length=GRAIN)


def best_time(fn, repeats):
    """(smallest wall-clock time over `repeats` runs, last result). The CPU time of all threads in that
    fastest run is left in best_time.cpu (less sensitive to other work on the machine than wall time)."""
    best, out, cpu = np.inf, None, np.inf
    for _ in range(max(1, repeats)):
        gc.collect()
        c = time.process_time()
        t = time.perf_counter()
        out = fn()
        wall = time.perf_counter() - t
        if wall < best:
            best, cpu = wall, time.process_time() - c
    best_time.cpu = cpu
    return best, out


def traced_peak(fn):
    """Peak bytes of Python/numpy allocations made while fn runs (tracemalloc), above the start."""
    gc.collect()
    tracemalloc.start()
    tracemalloc.reset_peak()
    base = tracemalloc.get_traced_memory()[0]
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak - base


# --------------------------------------------------------------------------------- fresh subprocess

def _status():
    out = {}
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(("VmHWM:", "VmRSS:")):
                    out[line.split(":")[0]] = int(line.split()[1]) * 1024
    except OSError:
        pass
    return out


def _child(args):
    """Build the inputs, reset the peak-RSS mark, weather once; report time and the peak RSS rise.

    The parent starts this with MALLOC_MMAP_THRESHOLD_ fixed at 128 KiB so that every large array is its
    own mapping: memory freed while building the inputs cannot be silently reused, and the rise is the
    real peak of `weather` (numpy arrays and the edt library's C++ buffers alike)."""
    if args.no_edt:
        morphology._edt = None
    bell = shapes.bell(args.child_n)
    mat, _ = material(bell.shape)
    gc.collect()
    reset = True
    try:  # Linux: writing 5 resets VmHWM (and ru_maxrss) to the current RSS
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        reset = False
    st = _status()
    before = st.get("VmRSS", 0) if reset else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    t = time.perf_counter()
    out = run_weather(bell, mat, args.radius)
    elapsed = time.perf_counter() - t
    st = _status()
    peak = st.get("VmHWM") or resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(json.dumps({"time": elapsed, "rss_before": before, "rss_peak": peak, "rss_delta": peak - before,
                      "hwm_reset": reset, "kept": int(out.sum()), "edt": morphology._edt is not None}))


def in_subprocess(n, radius, *, no_edt=False):
    cmd = [sys.executable, os.path.abspath(__file__), "--child", str(n), "--radius", str(radius)]
    if no_edt:
        cmd.append("--no-edt")
    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="131072", MALLOC_TRIM_THRESHOLD_="131072")
    res = subprocess.run(cmd, capture_output=True, text=True, check=False, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"child failed (rc {res.returncode}):\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------------ main

def mb(b):
    return f"{b / 2**20:8.1f} MB"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="128³ bell, skip the 512³ run and the no-edt subprocess")
    ap.add_argument("--repeats", type=int, default=None, help="timing repeats (best of); default 3, quick 1")
    ap.add_argument("--child", dest="child_n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--radius", type=float, default=BASE_RADIUS, help=argparse.SUPPRESS)
    ap.add_argument("--no-edt", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_n:
        return _child(args)

    n = 128 if args.quick else 230
    reps = args.repeats or (1 if args.quick else 3)
    results = {}
    print(f"Stone Weathering benchmark  ({'quick' if args.quick else 'full'}; best of {reps})")
    try:
        head = subprocess.run(["git", "-C", ROOT, "log", "-1", "--format=%h %cI"], capture_output=True,
                              text=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--", "core"], capture_output=True,
                               text=True).stdout.strip()
        print(f"repo {head}; core/ {'has uncommitted changes' if dirty else 'clean'}")
    except OSError:
        pass
    print(f"python {sys.version.split()[0]}, numpy {np.__version__}, scipy {__import__('scipy').__version__}, "
          f"edt {'available' if morphology._edt is not None else 'NOT installed'}, "
          f"cpus {os.cpu_count()}, edt threads {morphology._THREADS}")
    print(f"load average at start: {' '.join(f'{v:.2f}' for v in os.getloadavg())} "
          f"(wall-clock timings; other work on the machine inflates them)")
    for var in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OMP_NUM_THREADS"):
        if os.environ.get(var):
            print(f"  {var}={os.environ[var]}")

    # ---------------------------------------------------------------- inputs
    t = time.perf_counter()
    bell = shapes.bell(n)
    t_bell = time.perf_counter() - t
    t = time.perf_counter()
    mat, mat_desc = material(bell.shape)
    t_mat = time.perf_counter() - t
    box = morphology.bounding_box(bell)
    box_shape = tuple(s.stop - s.start for s in box)
    print(f"\n[inputs] bell {n}³: {int(bell.sum())} voxels, occupied box {box_shape} "
          f"({np.prod(box_shape) / bell.size:.0%} of the grid), built in {t_bell:.2f} s")
    print(f"         material: {mat_desc}, {mat.dtype}, built in {t_mat:.2f} s (not counted below)")
    print("         minerals: " + ", ".join(f"{m.name} [{m.lower:g},{m.upper:g}) W={m.radius:g} s={m.spread:g}"
                                             for m in minerals()) + f"; averaged SE radius {BASE_RADIUS:g}")

    # ---------------------------------------------------------------- 1. weather vs scipy opening
    run_weather(bell, mat, BASE_RADIUS)  # warm-up (imports, page faults)
    t_w, w6 = best_time(lambda: run_weather(bell, mat, BASE_RADIUS), max(reps, 2 * reps - 1))
    c_w = best_time.cpu
    kern = ball_kernel(BASE_RADIUS)
    margin = min(min(s.start, N - s.stop) for s, N in zip(box, bell.shape))
    pad = 0 if margin > kern.shape[0] // 2 else kern.shape[0] // 2 + 1
    ref_in = np.pad(bell, pad) if pad else bell
    t_sp, ref = best_time(lambda: ndimage.binary_opening(ref_in, structure=kern), reps)
    c_sp = best_time.cpu
    if pad:
        ref = ref[(slice(pad, -pad),) * 3]
    t_op, op6 = best_time(lambda: morphology.opening(bell, morphology.ball(BASE_RADIUS)), reps)
    equal = bool(np.array_equal(op6, ref))
    inside = bool(not (w6 & ~op6).any())
    results["speedup"] = t_sp / t_w
    print(f"\n[1] radius {BASE_RADIUS:g}, {n}³ bell")
    print(f"    scipy.ndimage.binary_opening(ball {BASE_RADIUS:g}, {int(kern.sum())} offsets): {t_sp:8.3f} s"
          f"   (bell border margin {margin} voxels{'' if not pad else f', padded by {pad}'}; border_value=0)")
    print(f"    morphology.opening(bell, ball({BASE_RADIUS:g}))            : {t_op:8.3f} s   "
          f"{t_sp / t_op:6.1f}x faster; equal to scipy voxel for voxel: {equal}")
    print(f"    weather(radius {BASE_RADIUS:g}, 3 minerals, spread 2)           : {t_w:8.3f} s   "
          f"{t_sp / t_w:6.1f}x faster than scipy opening (target >= {T_SPEEDUP:g}x)")
    results["speedup_cpu"] = c_sp / c_w
    print(f"    CPU time (all threads): scipy {c_sp:.3f} s, weather {c_w:.3f} s: {c_sp / c_w:.1f}x "
          f"(work done, not time spent waiting for a busy core; weather's EDT threads add up)")
    if n == 230:
        print(f"    (against the issue's quoted {ISSUE_SCIPY_230:g} s for binary_opening on 2 cores: "
              f"{ISSUE_SCIPY_230 / t_w:.1f}x; against the paper's 90 min for one opening: {5400 / t_w:.0f}x)")
    print(f"    weather kept {int(w6.sum())} voxels, opening {int(op6.sum())}, bell {int(bell.sum())}; "
          f"weather ⊂ opening: {inside}")

    # where the time goes: cProfile of one weather call, functions of core/ and the EDT / index calls
    prof = cProfile.Profile()
    prof.enable()
    run_weather(bell, mat, BASE_RADIUS)
    prof.disable()
    st = pstats.Stats(prof)
    total = max(v[3] for v in st.stats.values())  # weather's own cumulative time
    rows = []
    for (fname, line, func), (cc, nc, tt, ct, _) in st.stats.items():
        interesting = fname.startswith(os.path.join(ROOT, "core") + os.sep) or any(
            w in func for w in ("edtsq", "distance_transform", "searchsorted"))
        if interesting and ct >= 0.01 * total:
            where = os.path.basename(fname) + ":" + func if fname != "~" else func
            rows.append((ct, tt, nc, where))
    print(f"    cProfile of one weather call ({total:.3f} s under the profiler), core/ functions >= 1% "
          f"cumulative (edt_squared's own time is the EDT library / scipy call):")
    print(f"      {'cumulative':>10s} {'own':>8s} {'calls':>6s}  function")
    for ct, tt, nc, where in sorted(rows, reverse=True)[:16]:
        print(f"      {ct:8.3f} s {tt:6.3f} s {nc:6d}  {where}  ({ct / total:.0%})")

    # EDT library vs scipy on the same mask
    m = np.ascontiguousarray(bell[box])
    if morphology._edt is not None:
        t_e, de = best_time(lambda: morphology._edt.edtsq(m.view(np.uint8), black_border=True,
                                                          parallel=morphology._THREADS), reps)
    else:
        t_e, de = float("nan"), None
    t_s, ds = best_time(lambda: np.rint(np.square(ndimage.distance_transform_edt(
        np.pad(m, 1))[1:-1, 1:-1, 1:-1])).astype(np.float32), 1)
    same = de is not None and bool(np.array_equal(de, ds))
    print(f"    one squared EDT of the box: edt.edtsq {t_e:.3f} s, scipy distance_transform_edt {t_s:.3f} s "
          f"({t_s / t_e:.1f}x), identical: {same}")
    de = ds = m = None  # freed before the next phase (a del would leave the lambdas above unbound)

    # ---------------------------------------------------------------- 2. fast path vs generic definition
    rng = np.random.default_rng(3)
    vol = ndimage.gaussian_filter(rng.random((64, 64, 64)), 3.0)
    vol = vol > np.median(vol)
    se = morphology.ball(BASE_RADIUS)
    t_fast, fast = best_time(lambda: morphology.opening(vol, se), reps)
    real = morphology._ball_radius_squared
    morphology._ball_radius_squared = lambda offsets: None  # same SE, literal shift-per-offset definition
    try:
        t_gen, gen = best_time(lambda: morphology.opening(vol, se), 1)
    finally:
        morphology._ball_radius_squared = real
    results["fastpath"] = t_gen / t_fast
    print(f"\n[2] opening with ball({BASE_RADIUS:g}) ({len(se)} offsets) on a 64³ blob volume "
          f"({int(vol.sum())} voxels)")
    print(f"    fast path (EDT) {t_fast:.4f} s, generic definition {t_gen:.3f} s: {t_gen / t_fast:.0f}x; "
          f"identical: {bool(np.array_equal(fast, gen))}")

    # ---------------------------------------------------------------- 3. radius 3, 6, 12
    print(f"\n[3] weather at radius 3, 6, 12 on the {n}³ bell (mineral radii and spreads scaled)")
    times = {}
    for r in (3.0, 6.0, 12.0):
        tr, out = best_time(lambda: run_weather(bell, mat, r), reps)
        times[r] = tr
        d2 = morphology.squared_distance_to_background(bell[box])
        tab = MineralTable(minerals(r))
        lo, hi = max(0.0, float(np.min(tab.radius - tab.spread))), float(np.max(tab.radius + tab.spread))
        nb = int(np.count_nonzero((d2 > lo * lo) & (d2 <= hi * hi)))
        del d2
        print(f"    radius {r:4g}: {tr:7.3f} s   kept {int(out.sum()):8d} of {int(bell.sum())} voxels; "
              f"ε band r in ({lo:g}, {hi:g}]: {nb} voxels")
    results["radius"] = times[12.0] / times[3.0]
    print(f"    t12 / t3 = {results['radius']:.2f} (target <= {T_RADIUS_RATIO:g}); t6 / t3 = {times[6.0] / times[3.0]:.2f}")
    # The bell's wall is ~18 voxels thick at 230³, so radius 12 removes almost all of it and the later
    # steps run on almost nothing. A solid ball that every radius leaves standing shows the cost proper.
    c = (n - 1) / 2.0
    i, j, k = np.ogrid[:n, :n, :n]
    solid = (i - c) ** 2 + (j - c) ** 2 + (k - c) ** 2 <= (0.42 * n) ** 2
    del i, j, k
    stimes = {}
    for r in (3.0, 12.0):
        tr, out = best_time(lambda: run_weather(solid, mat, r), reps)
        stimes[r] = tr
        print(f"    solid ball (radius {0.42 * n:.0f} voxels), weather radius {r:4g}: {tr:7.3f} s   "
              f"kept {int(out.sum())} of {int(solid.sum())}")
    results["radius_solid"] = stimes[12.0] / stimes[3.0]
    print(f"    solid ball t12 / t3 = {results['radius_solid']:.2f}")
    solid = out = None

    # ---------------------------------------------------------------- 4. peak memory
    voxels = bell.size
    print(f"\n[4] peak memory of weather(radius 6) on the {n}³ grid ({voxels} voxels; inputs excluded: "
          f"bell 1 B + material {mat.itemsize} B per voxel)")
    tm = traced_peak(lambda: run_weather(bell, mat, BASE_RADIUS))
    sp = in_subprocess(n, BASE_RADIUS)
    mem_bpv = max(tm, sp["rss_delta"]) / voxels
    results["memory"] = mem_bpv
    print(f"    tracemalloc peak (numpy allocations)  : {mb(tm)}  = {tm / voxels:5.1f} B/voxel")
    print(f"    fresh subprocess peak-RSS rise         : {mb(sp['rss_delta'])}  = {sp['rss_delta'] / voxels:5.1f} "
          f"B/voxel  (RSS {mb(sp['rss_before'])} with inputs built, peak {mb(sp['rss_peak']).strip()}; "
          f"weather {sp['time']:.3f} s)")
    print(f"    counted against the target: the larger, {mem_bpv:.1f} B/voxel (target <= {T_BYTES_PER_VOXEL:g})")

    # ---------------------------------------------------------------- 5. scipy fallback
    if morphology._edt is not None:
        print(f"\n[5] scipy fallback (core.volume.morphology._edt = None), radius 6, {n}³")
        saved = morphology._edt
        morphology._edt = None
        try:
            t_f, wf = best_time(lambda: run_weather(bell, mat, BASE_RADIUS), 1)
            tmf = traced_peak(lambda: run_weather(bell, mat, BASE_RADIUS))
        finally:
            morphology._edt = saved
        print(f"    weather {t_f:.3f} s ({t_sp / t_f:.1f}x faster than scipy opening; {t_f / t_w:.2f}x the edt "
              f"time); same voxels as with edt: {bool(np.array_equal(wf, w6))}")
        print(f"    tracemalloc peak {mb(tmf)} = {tmf / voxels:5.1f} B/voxel", end="")
        if not args.quick:
            spf = in_subprocess(n, BASE_RADIUS, no_edt=True)
            print(f"; subprocess peak-RSS rise {mb(spf['rss_delta'])} = {spf['rss_delta'] / voxels:5.1f} B/voxel")
            results["fallback_memory"] = max(tmf, spf["rss_delta"]) / voxels
        else:
            print()
            results["fallback_memory"] = tmf / voxels
        results["fallback_speedup"] = t_sp / t_f
        del wf
    bell = mat = w6 = op6 = ref = ref_in = None
    gc.collect()

    # ---------------------------------------------------------------- 6. 512³
    if not args.quick:
        print("\n[6] 512³ bell, radius 6 (scaled bell: same proportions), fresh subprocess")
        try:
            r512 = in_subprocess(512, BASE_RADIUS)
            results["512"] = r512
            print(f"    weather {r512['time']:.2f} s; peak-RSS rise {mb(r512['rss_delta'])} = "
                  f"{r512['rss_delta'] / 512**3:.1f} B/voxel of 512³ (RSS with inputs {mb(r512['rss_before']).strip()}, "
                  f"process peak {mb(r512['rss_peak']).strip()}); kept {r512['kept']} voxels")
        except Exception as exc:  # noqa: BLE001 - a failure is a result here
            results["512"] = None
            print(f"    FAILED: {exc}")

    # ---------------------------------------------------------------- summary
    print(f"\nload average at end: {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    note = "  (quick run: 128³, indicative only)" if args.quick else ""
    print(f"\nSummary{note}")
    print(f"  {'target':50s} {'measured':>14s}  result")

    def row(name, value, ok):
        print(f"  {name:50s} {value:>14s}  {'PASS' if ok else 'MISS'}")

    row(f"weather >= {T_SPEEDUP:g}x faster than binary_opening(ball 6)", f"{results['speedup']:.1f}x",
        results["speedup"] >= T_SPEEDUP)
    print(f"  {'(info) the same in CPU time':50s} {results['speedup_cpu']:13.1f}x")
    row(f"radius 12 costs <= {T_RADIUS_RATIO:g}x radius 3", f"{results['radius']:.2f}x",
        results["radius"] <= T_RADIUS_RATIO)
    row(f"<= {T_BYTES_PER_VOXEL:g} bytes per voxel at peak", f"{results['memory']:.1f} B",
        results["memory"] <= T_BYTES_PER_VOXEL)
    if "512" in results:
        r = results["512"]
        row("512³ completes on this machine", f"{r['time']:.1f} s" if r else "failed", r is not None)
    else:
        print(f"  {'512³ completes on this machine':50s} {'skipped':>14s}  -")
    print(f"  {'(info) radius 12 / radius 3 on a solid ball':50s} {results['radius_solid']:13.2f}x")
    print(f"  {'(info) opening fast path vs generic definition':50s} {results['fastpath']:13.0f}x")
    if "fallback_speedup" in results:
        print(f"  {'(info) scipy fallback: speedup / bytes per voxel':50s} "
              f"{results['fallback_speedup']:6.1f}x {results['fallback_memory']:5.1f} B")


if __name__ == "__main__":
    main()
