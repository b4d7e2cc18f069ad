"""Hashes of a fixed set of weathering jobs, to prove a refactor left every result bit-identical.

    python scripts/result_hashes.py record     write benchmarks/result_hashes.json for this environment
    python scripts/result_hashes.py check      recompute and compare; exit 1 naming each job that changed

Each job runs ``weather_mesh`` (the one entry point every adapter calls) on shapes made here and hashes
the vertices, faces and every attribute it returns, byte for byte. Floating point may differ between numpy
builds, so the file keeps one set of hashes per environment (Python and numpy version); `check` compares
with the set recorded for the environment it runs in. A few seconds in all.
"""
from __future__ import annotations

import hashlib
import json
import platform
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

HASHES = ROOT / "benchmarks" / "result_hashes.json"


def _icosphere(subdivisions: int = 3, radius: float = 1.0, bumps: float = 0.08):
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    v = np.asarray(sphere.vertices, dtype=np.float64)
    # A displaced sphere: a compact stone with relief, deterministic.
    v = v * (1.0 + bumps * np.sin(5 * v[:, :1]) * np.cos(4 * v[:, 1:2]) * np.sin(3 * v[:, 2:3]))
    return v, np.asarray(sphere.faces, dtype=np.int64)


def _box(extents=(2.0, 1.2, 1.0)):
    import trimesh

    box = trimesh.creation.box(extents=extents)
    return np.asarray(box.vertices, dtype=np.float64), np.asarray(box.faces, dtype=np.int64)


def _jobs():
    from core.settings import MaterialSource, WeatherSettings

    S, M = WeatherSettings, MaterialSource
    sphere, box = _icosphere(), _box()
    rng = np.random.default_rng(7)
    slices = [rng.random((24, 24)) for _ in range(6)]
    mask = np.clip(sphere[0][:, 0] + 0.5, 0.0, 1.0)  # weathers the +x side only
    return {
        "dense": (sphere, S(resolution=48, radius=3.0, iterations=2, seed=3), None),
        "tiled": (sphere, S(resolution=48, radius=3.0, iterations=1, seed=3, tile_size=20), None),
        "image_stack": (box, S(resolution=40, radius=2.5, seed=1,
                               material=M(kind="image_stack", images=slices, permute=True)), None),
        "bricks": (box, S(resolution=48, radius=2.0, seed=2,
                          material=M(kind="bricks", brick_size=(0.4, 0.2, 0.15), mortar=0.05)), None),
        "strata_noise": (box, S(resolution=40, radius=2.0, seed=4, correlation_length=0.0,
                                material=M(kind="strata", scale=0.1, jitter=0.4)), None),
        "masked": (sphere, S(resolution=48, radius=3.0, seed=5), mask),
        "exposure": (box, S(resolution=40, radius=2.5, seed=6, exposure_strength=1.0,
                            exposure_direction=(0.3, 0.0, 1.0), accessibility=True), None),
        "spheroidal": (box, S(resolution=40, mode="spheroidal", steps=8, bubble_radius=3.0, seed=1), None),
        "cavernous": (sphere, S(resolution=40, mode="cavernous", steps=8, bubble_radius=3.0, seed=1), mask),
        "sequence": (sphere, S(resolution=40, radius=2.5, iterations=3, seed=8, keep_steps=True), None),
    }


def _digest(result) -> str:
    h = hashlib.sha256()
    for name in ("vertices", "faces", "mineral_index", "colours", "depth", "accessibility"):
        value = getattr(result, name)
        if value is not None:
            array = np.ascontiguousarray(value)
            h.update(f"{name}:{array.dtype.str}:{array.shape}".encode())
            h.update(array.tobytes())
    h.update(repr(tuple(result.mineral_names)).encode())
    for step in result.steps:
        h.update(_digest(step).encode())
    return h.hexdigest()


def compute() -> dict[str, str]:
    import core

    out = {}
    for name, ((v, t), settings, mask) in _jobs().items():
        # The memory budget is fixed so "automatic" decides the same way on every machine.
        result = core.weather_mesh(v, t, settings, point_mask=mask, memory_budget=8 * 2**30)
        out[name] = _digest(result)
    return out


def environment() -> str:
    import scipy

    return (f"python {sys.version_info[0]}.{sys.version_info[1]} numpy {np.__version__} "
            f"scipy {scipy.__version__} {platform.machine()}")


def main(argv) -> int:
    if not argv or argv[0] not in ("record", "check"):
        print(__doc__)
        return 2
    stored = json.loads(HASHES.read_text()) if HASHES.exists() else {}
    env = environment()
    now = compute()
    if argv[0] == "record":
        stored[env] = now
        HASHES.write_text(json.dumps(stored, indent=1, sort_keys=True) + "\n")
        print(f"recorded {len(now)} jobs for {env} in {HASHES.relative_to(ROOT)}")
        return 0
    if env not in stored:
        print(f"no hashes recorded for {env}; run `record` on the code before the change")
        return 2
    changed = [name for name in stored[env] if now.get(name) != stored[env][name]]
    missing = sorted(set(stored[env]) - set(now))
    for name in sorted(now):
        print(f"{name:14s} {'identical' if name not in changed else 'CHANGED'}")
    if changed or missing:
        print(f"changed: {', '.join(changed + missing)}")
        return 1
    print(f"every job identical ({env})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
