"""The service's telemetry sinks (chamber.service.sinks) and its systemd status line."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from support import DEPLOY

import chamber
from chamber.config import LoopConfig
from chamber.runtime.clock import VirtualClock
from chamber.service import run as service
from chamber.service import sinks
from chamber.service.console import status_line
from chamber.telemetry.mcap.writer import McapSink

EMULATED = DEPLOY / "emulated.toml"


def _refused(verb: str, value: object) -> tuple[bool, str]:
    return False, "no"


def _parts(log_dir: Path | None) -> tuple[LoopConfig, service.RunOptions, service.Composed]:
    cfg = chamber.load(EMULATED)
    args = argparse.Namespace(log_dir=None if log_dir is None else str(log_dir))
    checked = service.check(cfg, str(EMULATED), args, clock=VirtualClock(), telemetry=False)
    return cfg, checked.opts, checked.comp


def test_without_zenoh_and_a_log_directory_the_bus_has_no_sinks() -> None:
    cfg, opts, comp = _parts(None)
    meta = sinks.chamber_meta(cfg, opts.chamber_id, comp.parts, comp.built.model.n_outputs)
    bus = sinks.make_bus(cfg, opts, meta, {}, _refused, telemetry=False)
    assert bus.sinks == [] and sinks.mcap_files(bus) == []


def test_a_log_directory_adds_the_mcap_sink(tmp_path: Path) -> None:
    cfg, opts, comp = _parts(tmp_path)
    meta = sinks.chamber_meta(cfg, opts.chamber_id, comp.parts, comp.built.model.n_outputs)
    body = sinks.config_body(cfg, str(EMULATED), comp.built, comp.parts)
    bus = sinks.make_bus(cfg, opts, meta, body, _refused, telemetry=False)
    (mcap,) = bus.sinks
    assert isinstance(mcap, McapSink)
    assert body["controllers"] == list(comp.parts.controllers)
    assert body["driver"] == "emulated" and body["source"] == str(EMULATED)
    assert meta.chamber_id == opts.chamber_id and len(meta.units) == len(meta.channels)


def test_the_status_line() -> None:
    cfg, _, comp = _parts(None)
    summary = comp.loop.run(0.0)
    tick = summary.last
    assert tick is not None
    line = status_line(tick, cfg.time_unit, ["telemetry.zenoh"])
    assert line.startswith(f"{tick.mode}: t = 0 {cfg.time_unit}, r = ")
    assert f"y = {np.asarray(tick.y)[0]:.4g}" in line
    assert line.endswith("0 skipped, faults: telemetry.zenoh")
