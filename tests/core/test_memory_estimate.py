"""core.core.estimate against the memory jobs really use. The estimate decides whether a job runs dense
or in tiles and refuses a job that would not fit (the operator, the file command), so it must be an upper
bound on the job's peak memory, and not so loose that it refuses jobs that would fit.

Each job runs in a child Python of its own: the imports and a small warm-up job first, then the peak
resident set is reset (``/proc/self/clear_refs``) and the job's peak measured as VmHWM less the VmRSS at
its start. Peak RSS is the memory the machine really had to give, whatever numpy allocated lazily.

The factors, from measuring these jobs on the reference 2-core machine under load (bpy 5.3: Python
3.13, numpy 2.5; bpy 4.2: Python 3.11, numpy 1.26): the estimate was 1.17 to 3.8 times the measured
peak: 1.17-1.33 over 14 runs for the box at radius 3 with three iterations, the hungriest per voxel
found (its peak varies by 15 % from run to run with how the sub-voxel distance's thread overlaps the
weathering; one run on numpy 1.26 measured every job a quarter lower, the box at 1.64); 1.4-2.7 for the
sphere and the kept steps; 2.1-3.8 for the tiled torus, whose boxes are counted whole and whose fixed
64 MiB dominates. Required: estimate >= LOWER (1) × measured, an upper bound as the refusal needs, and
estimate <= UPPER (5) × measured.

The tiled figures count two tiles at once (``core.estimate`` gives ``estimate_tiled`` its default
of two workers) while the job runs ``core.parallel.THREADS`` (up to 8) tiles at once: on a machine
with more cores the tiled jobs here use more (the torus in tiles of 64: 80 MiB with 2 threads, 144 MiB
with 8), and a job with bigger tiles may exceed its estimate there.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

import core

ROOT = Path(__file__).resolve().parents[2]
LOWER, UPPER = 1.0, 5.0
MIB = 2**20

CHILD = r"""
import json, sys
import numpy as np
import core


def status(key):
    with open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024


arrays = np.load(sys.argv[1])
settings = core.settings_from_dict(json.loads(sys.argv[2]))
budget = json.loads(sys.argv[3])
v, t = arrays["vertices"], arrays["triangles"]
# the modules every step imports when it first runs, before the measurement (a tiny job, and what the
# tiles add)
core.weather_mesh(v, t, core.WeatherSettings(resolution=16, radius=1, iterations=1, smoothing=0.5))
import scipy.sparse.csgraph  # noqa: E402, F401
with open("/proc/self/clear_refs", "w", encoding="ascii") as f:
    f.write("5")  # VmHWM := VmRSS
start = status("VmRSS")
result = core.weather_mesh(v, t, settings, memory_budget=budget)
print(json.dumps({"peak": status("VmHWM") - start, "grid_shape": list(result.stats["grid_shape"]),
                  "tiles": result.stats.get("tiles", {}).get("size"), "steps": len(result.steps)}))
"""


def box():
    return trimesh.creation.box((2.0, 1.5, 1.0))


def sphere():
    return trimesh.creation.icosphere(4, 1.0)


def torus():
    return trimesh.creation.torus(1.0, 0.4, major_sections=64, minor_sections=32)


S = core.WeatherSettings
# (name, mesh, settings, memory budget or None, tile size the job runs in: None dense); each a few seconds
JOBS = [
    ("dense sphere", sphere, S(resolution=128, radius=2, iterations=1), None, None),
    ("dense box r3 x3", box, S(resolution=180, radius=3, iterations=3), None, None),
    ("dense box, steps kept", box, S(resolution=128, radius=2, iterations=4, keep_steps=True), None, None),
    # 176 x 176 x 176 voxels, past plan.BAND_FROM: the band engine, estimated at its own bytes per voxel
    ("band sphere", sphere, S(resolution=176, radius=3, iterations=1), None, None),
    ("tiled torus", torus, S(resolution=192, radius=2, iterations=1, tile_size=64), None, 64),
    ("torus tiled for its budget", torus, S(resolution=192, radius=2, iterations=1), 150 * 10**6, "auto"),
]


def measure(tmp_path, mesh, settings, budget) -> dict:
    import dataclasses

    arrays = tmp_path / "mesh.npz"
    np.savez(arrays, vertices=np.asarray(mesh.vertices, np.float64), triangles=np.asarray(mesh.faces))
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("STONE_WEATHERING_MEMORY_LIMIT", None)
    proc = subprocess.run([sys.executable, "-c", CHILD, str(arrays), json.dumps(dataclasses.asdict(settings)),
                           json.dumps(budget if budget is not None else 2**40)],
                          capture_output=True, text=True, timeout=300, cwd=str(ROOT), env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(not os.path.exists("/proc/self/clear_refs"), reason="the peak RSS is read from Linux's /proc")
@pytest.mark.parametrize("name, make, settings, budget, tiled", JOBS, ids=[j[0] for j in JOBS])
def test_the_estimate_bounds_the_peak_memory_of_the_job(tmp_path, name, make, settings, budget, tiled):
    mesh = make()
    lower, upper = core.face_bounds(mesh.vertices, mesh.faces)
    est = core.estimate(lower, upper, settings, budget=budget if budget is not None else 2**40)
    got = measure(tmp_path, mesh, settings, budget)
    assert tuple(got["grid_shape"]) == est.grid_shape
    if tiled is None:
        assert got["tiles"] is None, "the job was meant to run dense"
    else:
        assert got["tiles"] is not None and tiled in ("auto", got["tiles"]), "the job was meant to run in tiles"
    if settings.keep_steps:
        assert got["steps"] == settings.iterations - 1
    ratio = est.peak_bytes / got["peak"]
    print(f"{name}: grid {got['grid_shape']}, tiles {got['tiles']}, measured {got['peak'] / MIB:.1f} MiB, "
          f"estimate {est.peak_bytes / MIB:.1f} MiB, ratio {ratio:.2f}")
    assert LOWER * got["peak"] <= est.peak_bytes, f"{name}: the job used more than its estimate ({ratio:.2f})"
    assert est.peak_bytes <= UPPER * got["peak"], f"{name}: the estimate is {ratio:.2f} times the peak"
    if budget is not None:  # a job tiled for its budget is estimated within it, and stays within it
        assert got["peak"] <= est.peak_bytes <= budget
