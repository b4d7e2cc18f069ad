"""Suite-wide rules. Under ``STONE_WEATHERING_STRICT=1`` (set by ``scripts/dev.py test``) or ``CI`` (``true``,
``1``, ``yes``; see tests/strict.py), a skipped test fails, and so does a test module skipped while it
is collected (a module-level ``pytest.importorskip``): a missing bpy, an unreachable package index or
an absent library must not let a run pass on less than it claims."""
from __future__ import annotations

import pytest

from tests.strict import STRICT

WHY = "skipped under STONE_WEATHERING_STRICT / CI, which counts as a failure"


def _reason(report) -> str:
    return report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if STRICT and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        report.longrepr = f"{WHY}: {_reason(report)}"


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    # A skip raised while a module is imported (pytest.importorskip at its top) skips every test in it
    # before any of them is run, so the hook above never sees them.
    outcome = yield
    report = outcome.get_result()
    if STRICT and report.skipped:
        report.outcome = "failed"
        report.longrepr = f"{WHY} (the whole module, while it was collected): {_reason(report)}"
