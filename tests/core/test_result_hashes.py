"""The fixed jobs of scripts/result_hashes.py give the results recorded before the redesign, byte for byte:
a refactor that changes a voxel, a vertex or an attribute fails here (record again only for a change of
behaviour that is meant, and say so in its commit)."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
spec = importlib.util.spec_from_file_location("result_hashes", ROOT / "scripts" / "result_hashes.py")
result_hashes = importlib.util.module_from_spec(spec)
spec.loader.exec_module(result_hashes)


def test_every_fixed_job_gives_the_recorded_result():
    recorded = json.loads(result_hashes.HASHES.read_text())
    env = result_hashes.environment()
    if env not in recorded:
        pytest.skip(f"no hashes recorded for {env}")
    now = result_hashes.compute()
    assert set(now) == set(recorded[env])
    changed = sorted(name for name in now if now[name] != recorded[env][name])
    assert not changed, f"these jobs no longer give the recorded result: {changed}"
