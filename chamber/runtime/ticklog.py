"""The per-run CSV tick log of `chamber run`, one row per executed tick.

File: ``<log_dir>/<chamber id>-<UTC start, YYYYmmddTHHMMSSZ>.csv`` (``-2``, ``-3`` ... appended
if that name exists). Each row is written and flushed as its tick ends, so the file is
complete up to the last tick even if the process dies.

Columns, one loop input and output: ``t,r,y,ym,u_req,u,saturated``; otherwise every
channel numbered from 1 (``r_1..r_p, y_1..y_p, ym_1..ym_p, u_req_1..u_req_m, u_1..u_m,
saturated_1..saturated_m``). t is plant time in the config's unit, y the true output
when the driver knows it (the emulated plant does), else the measurement, ym the
measurement the controller saw, u_req the controller's request before saturation, u the
applied input and saturated 1 when the request lay outside [u_min, u_max].
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import TextIO

from chamber.runtime.loop import Tick


def columns(n_outputs: int, n_inputs: int) -> list[str]:
    names = [("r", n_outputs), ("y", n_outputs), ("ym", n_outputs)]
    names += [("u_req", n_inputs), ("u", n_inputs), ("saturated", n_inputs)]
    if n_outputs == 1 and n_inputs == 1:
        return ["t"] + [name for name, _ in names]
    cols = ["t"]
    for name, count in names:
        cols += [f"{name}_{i + 1}" for i in range(count)]
    return cols


def log_name(chamber_id: str, start: dt.datetime) -> str:
    return f"{chamber_id}-{start.astimezone(dt.UTC):%Y%m%dT%H%M%SZ}.csv"


class TickLog:
    """An open CSV tick log; call it with each Tick, close it at the end."""

    def __init__(self, fh: TextIO, path: Path, n_outputs: int, n_inputs: int) -> None:
        self._fh = fh
        self.path = path
        self._fh.write(",".join(columns(n_outputs, n_inputs)) + "\n")
        self._fh.flush()

    @classmethod
    def create(
        cls,
        log_dir: Path,
        chamber_id: str,
        n_outputs: int,
        n_inputs: int,
        start: dt.datetime | None = None,
    ) -> TickLog:
        """A new log file in log_dir (which must exist); never overwrites one."""
        start = start or dt.datetime.now(dt.UTC)
        base = log_name(chamber_id, start)
        for n in range(1, 1000):
            name = base if n == 1 else base.replace(".csv", f"-{n}.csv")
            path = log_dir / name
            try:
                fh = path.open("x", encoding="utf-8", newline="")
            except FileExistsError:
                continue
            return cls(fh, path, n_outputs, n_inputs)
        raise FileExistsError(f"too many logs named {base} in {log_dir}")

    def __call__(self, tick: Tick) -> None:
        y = tick.y if tick.y_true is None else tick.y_true
        values = [tick.t, *tick.r, *y, *tick.y, *tick.u_req, *tick.u_applied]
        row = [repr(float(x)) for x in values] + [str(int(s)) for s in tick.saturated]
        self._fh.write(",".join(row) + "\n")
        self._fh.flush()

    def close(self) -> None:
        self._fh.close()


__all__ = ["TickLog", "columns", "log_name"]
