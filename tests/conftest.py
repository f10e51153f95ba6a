"""Shared test helpers: make tests/oracles.py importable and report worst oracle errors.

Tests call the ``record_error`` fixture with a name and a measured error; the largest value per
name is printed in pytest's terminal summary, so a run shows how far the code is from each
independent oracle, not only that it passed.
"""

from __future__ import annotations

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

_WORST: dict[str, float] = {}


@pytest.fixture
def record_error():
    """record_error(name, value): keep the worst (largest) value measured under name."""

    def record(name: str, value: float) -> None:
        _WORST[name] = max(_WORST.get(name, 0.0), float(value))

    return record


def pytest_terminal_summary(terminalreporter):
    if not _WORST:
        return
    terminalreporter.section("worst error measured against each oracle")
    width = max(len(k) for k in _WORST)
    for name in sorted(_WORST):
        terminalreporter.write_line(f"{name:<{width}}  {_WORST[name]:.3g}")


# CI sets VSPLAN_NO_SKIP=1: its set-up installs everything the tests need, so a skip there means
# a missing install step, and it fails the run (xfails are not skips and are left alone).
def _fail_skip(report, what: str) -> None:
    if os.environ.get("VSPLAN_NO_SKIP") and report.skipped and not hasattr(report, "wasxfail"):
        report.outcome = "failed"
        report.longrepr = f"{what} skipped under VSPLAN_NO_SKIP=1 (CI runs every test): {report.longrepr}"


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    _fail_skip(outcome.get_result(), "test")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    outcome = yield
    _fail_skip(outcome.get_result(), "module")
