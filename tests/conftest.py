"""Suite-wide fixtures: real test data, slow-test opt-in, and failing on unexpected error logs."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
# The real photos live beside the repository (../shared/data); CI lays shared/ beside its clone too.
SHARED_DATA = Path(os.environ.get("CISKIT_SHARED_DATA", REPO.parent / "shared" / "data"))


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--runslow", action="store_true", help="run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def shared_data() -> Path:
    """The real test photos; the test is skipped, saying why, where the folder is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real test data not found at {SHARED_DATA} (set CISKIT_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _fail_on_unexpected_error_logs(caplog: pytest.LogCaptureFixture, request: pytest.FixtureRequest):
    """A test that logs an ERROR it did not expect fails; mark it `expected_errors` when it means to."""
    yield
    if request.node.get_closest_marker("expected_errors"):
        return
    errors = [r for r in caplog.get_records("call") if r.levelno >= logging.ERROR]
    if errors:
        pytest.fail("unexpected error logged: " + "; ".join(r.getMessage() for r in errors))


@pytest.fixture(autouse=True)
def _scratch_home(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> None:
    """Rerun and matplotlib write under HOME; keep them off the real one and offline."""
    home = tmp_path_factory.getbasetemp() / "home"
    home.mkdir(exist_ok=True)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("RERUN_ANALYTICS", "0")
    monkeypatch.setenv("MPLBACKEND", "Agg")
