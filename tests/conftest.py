"""pytest hooks and fixtures only; the shared helpers live in tests/helpers
(``from tests.helpers import simple_chair, requires_shared, ...``)."""

from __future__ import annotations

import pytest

from vizcraft.geometry import Shape

from tests.helpers import simple_chair


@pytest.fixture
def chair() -> Shape:
    return simple_chair()


def pytest_terminal_summary(terminalreporter):
    """Print the run summaries tests recorded with ``record_property("run_summary", text)``."""
    for report in terminalreporter.stats.get("passed", []) + terminalreporter.stats.get("failed", []):
        for key, value in getattr(report, "user_properties", []):
            if key == "run_summary" and report.when == "call":
                terminalreporter.write_sep("-", f"summary: {report.nodeid}")
                terminalreporter.write_line(str(value))
