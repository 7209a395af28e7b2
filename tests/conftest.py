from __future__ import annotations

import os
from collections.abc import Iterator

import pytest

pytest_plugins = ["support.hw_options"]


@pytest.fixture(autouse=True, scope="session")
def _crash_reports_stay_in_the_test_dirs(
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[None]:
    """A test that makes `chamber` fail unexpectedly (on purpose or not) leaves its crash
    report (chamber.cli.crash) under pytest's temp dir, not in the user's state directory;
    subprocesses inherit it."""
    old = os.environ.get("CHAMBER_CRASH_DIR")
    os.environ["CHAMBER_CRASH_DIR"] = str(tmp_path_factory.mktemp("crash-reports"))
    yield
    if old is None:
        os.environ.pop("CHAMBER_CRASH_DIR", None)
    else:
        os.environ["CHAMBER_CRASH_DIR"] = old
