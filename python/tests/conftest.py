"""Shared by the package's tests: ``report`` collects measured values (e.g. robomimic's rollout
success rate) that the run prints at the end, since pytest hides a passing test's output."""

import pytest

_LINES = []


@pytest.fixture
def report():
    return _LINES.append


def pytest_terminal_summary(terminalreporter):
    if _LINES:
        terminalreporter.section("segbench measurements")
        for line in _LINES:
            terminalreporter.write_line(line)
