"""Replaying an MCAP log (``chamber replay``): the same view as the live dashboard.

The log's records (chamber.telemetry.mcap.reader: config, telemetry and events, equal to
what a live subscriber received) are fed to a ``Dashboard`` in file order, so the names
come from the config at the head of the file. A killed log replays up to its last
complete record. A file that is no MCAP log is refused before any output is opened.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from chamber.telemetry.mcap.reader import iter_records
from chamber.ui.dashboard import Dashboard
from chamber.ui.viewer import DashboardError


def mcap_records(path: str | Path) -> Iterator[dict[str, Any]]:
    """The payloads of an MCAP log; DashboardError at once for a file that is no log."""
    records = iter_records(path)
    # The first record is read here, so that a file that is no MCAP log is refused before
    # any output is opened.
    try:
        first = next(records)
    except StopIteration:
        return iter(())
    except ValueError as exc:  # NotMcapError, or a first record that does not decode
        raise DashboardError(str(exc)) from None
    return itertools.chain([first], records)


def run_replay(dashboard: Dashboard, records: Iterable[Mapping[str, Any]]) -> int:
    """Log every record; returns how many were logged."""
    fed = 0
    for record in records:
        if dashboard.feed(record):
            fed += 1
    return fed


__all__ = ["mcap_records", "run_replay"]
