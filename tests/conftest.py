"""Suite-wide rules. Under ``STONE_WEATHERING_STRICT=1`` (set by ``scripts/dev.py test``) or ``CI=true``,
a skipped test fails: a missing bpy, an unreachable package index or an absent library must not let a
run pass on less than it claims."""
from __future__ import annotations

import os

import pytest

STRICT = os.environ.get("STONE_WEATHERING_STRICT") == "1" or os.environ.get("CI", "").lower() == "true"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if STRICT and report.skipped and not hasattr(report, "wasxfail"):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = f"skipped under STONE_WEATHERING_STRICT / CI, which counts as a failure: {reason}"
