"""Rerun recordings read back: an .rrd as rows per entity path (rerun.chunk.RrdReader),
and the checks the dashboard tests make of them."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from rerun.chunk import RrdReader

from chamber.config import LoopConfig
from chamber.ui.layout import PLANT_TIME, TICK, WALL_TIME

NS = 1e9
ROW_ID = "rerun.controls.RowId"


def _column(col: Any) -> list[Any]:
    """A pyarrow column as Python values; timestamps and durations as int nanoseconds."""
    if str(col.type).startswith(("timestamp[", "duration[")):
        col = col.cast("int64")
    values: list[Any] = col.to_pylist()
    return values


@dataclasses.dataclass
class Rrd:
    """An .rrd as rows per entity path, read with rerun.chunk.RrdReader."""

    entities: dict[str, list[dict[str, Any]]]
    blueprint: dict[str, list[dict[str, Any]]]
    application_id: str

    def scalars(self, path: str) -> list[tuple[int, int, int, float]]:
        """(tick, plant_time ns, wall_time ns, value), in tick order."""
        out = [
            (row[TICK], row[PLANT_TIME], row[WALL_TIME], row["Scalars:scalars"][0])
            for row in self.entities.get(path, [])
            if row.get("Scalars:scalars") is not None
        ]
        return sorted(out)

    def texts(self, path: str) -> list[tuple[int, str, str]]:
        """(plant_time ns, level, text) of the TextLog entries, in the order logged."""
        return [
            (row[PLANT_TIME], row["TextLog:level"][0], row["TextLog:text"][0])
            for row in self.entities.get(path, [])
            if row.get("TextLog:text") is not None
        ]

    def static(self, path: str, component: str) -> Any:
        for row in self.entities.get(path, []):
            if row.get("static") and row.get(component) is not None:
                return row[component]
        return None


def rows(stream: Any) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for chunk in stream:
        rb = chunk.to_record_batch()
        names = rb.schema.names
        cols = [_column(c) for c in rb.columns]
        for i in range(rb.num_rows):
            row = {n: c[i] for n, c in zip(names, cols, strict=True)}
            row["static"] = chunk.is_static
            out.setdefault(chunk.entity_path, []).append(row)
    # Chunks come in any order; a row id (a TUID: time, then a counter) orders the rows as
    # they were logged.
    for entity_rows in out.values():
        entity_rows.sort(key=lambda row: row[ROW_ID])
    return out


def read_rrd(path: Path) -> Rrd:
    reader = RrdReader(path)
    [recording] = reader.recordings()
    blueprints = reader.blueprints()
    assert len(blueprints) >= 1, "the blueprint is part of the recording"
    return Rrd(
        entities=rows(reader.stream()),
        blueprint=rows(reader.stream(store=blueprints[-1])),
        application_id=recording.application_id,
    )


def plant_ns(t: float, cfg: LoopConfig) -> int:
    return round(t * cfg.seconds_per_unit * NS)


def expect_series(
    rrd: Rrd, path: str, payloads: list[dict[str, Any]], key: str, i: int, cfg: LoopConfig
) -> None:
    want = [
        (p["k"], p["t"], p["wall_time"], p[key][i])
        for p in payloads
        if p.get(key) is not None and p[key][i] is not None
    ]
    got = rrd.scalars(path)
    assert len(got) == len(want) > 0, path
    for (k, t_ns, wall_ns, v), (k0, t0, wall0, v0) in zip(got, want, strict=True):
        assert k == k0
        assert abs(t_ns - plant_ns(t0, cfg)) <= 1, (path, k)  # ns rounding only
        assert abs(wall_ns - round(wall0 * NS)) <= 1000
        assert v == v0, (path, k)  # float64 in, float64 out: exactly


def view_names(path: Path) -> set[str]:
    """The display names of the views of every blueprint the recording holds."""
    reader = RrdReader(path)
    return {
        name
        for store in reader.blueprints()
        for entity_rows in rows(reader.stream(store=store)).values()
        for row in entity_rows
        for name in row.get("ViewBlueprint:display_name") or ()
    }


__all__ = ["NS", "Rrd", "expect_series", "plant_ns", "read_rrd", "rows", "view_names"]
