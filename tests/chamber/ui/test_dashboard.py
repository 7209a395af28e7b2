"""The Rerun dashboard: what it logs is what the service published.

A real Loop runs deploy/emulated.toml on a VirtualClock (the composition of `chamber run`,
as in test_operation.py) through two manual excursions, the second at full heat, which
trips a 30 °C high limit. Its ticks and events become the service's JSON payloads
(chamber.telemetry.records) and are fed to a ``Dashboard`` saving an .rrd, which is read
back with Rerun's own reader (``rerun.chunk.RrdReader``): every series must hold exactly
the published values at the right plant times, the alarm and mode logs their entries,
and the recording its blueprint. ``chamber dashboard`` runs as a process against a zenoh
session of the test's own on a free loopback port; ``chamber replay`` on an MCAP log that
chamber.telemetry.mcap.sink wrote from the same run.
"""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rerun.chunk import RrdReader
from support import ROOT

from chamber.cli import main as cli
from chamber.compose import app
from chamber.compose import drivers as hardware
from chamber.config import LoopConfig, load
from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Loop, Tick
from chamber.runtime.safety import Safety
from chamber.service import run as service
from chamber.telemetry import records
from chamber.ui import dashboard
from chamber.ui.dashboard import MODE_CODES, PLANT_TIME, TICK, WALL_TIME, Dashboard, Output, Viewer

DEPLOY = ROOT / "deploy" / "emulated.toml"
CHAMBER = str(Path(sys.executable).with_name("chamber"))
WALL0 = 1_750_000_000.0  # the wall clock of tick 0 in the synthetic run (epoch seconds)
NS = 1e9
PROC_TIMEOUT_S = 60.0
ROW_ID = "rerun.controls.RowId"


# --------------------------------------------------------------------------- the run


@dataclasses.dataclass
class Run:
    cfg: LoopConfig
    meta: records.Meta
    ticks: list[Tick]
    events: list[tuple[str, dict[str, Any]]]
    order: list[tuple[str, int]]  # ("tick", i) and ("event", j) as the loop produced them

    @property
    def telemetry(self) -> list[dict[str, Any]]:
        return [
            records.telemetry(t, self.meta, wall_time=WALL0 + i) for i, t in enumerate(self.ticks)
        ]

    @property
    def config(self) -> dict[str, Any]:
        return records.config(self.meta, {"controller": "sdtc"})

    def event_payloads(self) -> list[dict[str, Any]]:
        return [records.event(self.meta, kind, data) for kind, data in self.events]

    def stream(self) -> list[dict[str, Any]]:
        """What the service publishes: the config, then ticks and events in their order
        (an event raised during a tick comes before that tick's telemetry)."""
        tel, ev = self.telemetry, self.event_payloads()
        return [self.config] + [tel[i] if what == "tick" else ev[i] for what, i in self.order]


def _meta(cfg: LoopConfig, chamber_id: str = "chamber1") -> records.Meta:
    return records.Meta(
        chamber_id=chamber_id,
        time_unit=cfg.time_unit,
        ts=cfg.sample_time,
        channels=tuple(c.name for c in cfg.channels),
        actuators=tuple(a.name for a in cfg.actuators),
        units=tuple(c.unit for c in cfg.channels),
    )


@pytest.fixture(scope="module")
def run() -> Run:
    """120 min of the emulated chamber: manual 0.5 at 20-30 min, then from 70 min manual at
    full heat, which passes a high limit of 30 °C (the file's is 45) and trips: SAFE."""
    cfg = load(DEPLOY)
    src = str(DEPLOY)
    built = app.build(cfg, src)
    scenario = app.build_scenario(cfg, built, src)
    parts = app.build_service(cfg, built, src)
    r0 = np.asarray(scenario.setpoint.at(0.0), dtype=float)
    ticks: list[Tick] = []
    events: list[tuple[str, dict[str, Any]]] = []
    order: list[tuple[str, int]] = []
    holder: list[Loop] = []
    actions = {
        100: ("mode", "manual 0.5"),
        150: ("mode", "run"),
        350: ("mode", "manual 1.0"),
    }

    def on_tick(tick: Tick) -> None:
        order.append(("tick", len(ticks)))
        ticks.append(tick)
        if tick.k in actions:
            ok, msg = holder[0].command(*actions[tick.k])
            assert ok, msg

    def on_event(kind: str, data: Mapping[str, Any]) -> None:
        order.append(("event", len(events)))
        events.append((kind, dict(data)))

    loop = Loop(
        driver=hardware.make_driver(cfg, built, parts, scenario, src),
        controller=built.controller,
        clock=VirtualClock(),
        ts=cfg.sample_time,
        seconds_per_unit=cfg.seconds_per_unit,
        u_min=built.u_min,
        u_max=built.u_max,
        u_safe=parts.u_safe,
        setpoint=scenario.setpoint.at,
        on_tick=on_tick,
        on_event=on_event,
        controllers=parts.controllers,
        safety=Safety(dataclasses.replace(parts.safety, high_limit=[30.0]), 1),
        max_overruns=cfg.service.max_overruns,
        rate_limit=service.rate_limit(cfg, r0, src),
        programs=service.build_programs(cfg, built.model.n_outputs, src),
        max_bad_readings=cfg.safety.max_bad_readings,
    )
    holder.append(loop)
    loop.run(120.0)
    assert [t.mode for t in ticks[:300]].count("manual") == 50
    assert any(t.alarms == ("high_limit",) for t in ticks), "full heat must trip"
    assert any(kind == "alarm" for kind, _ in events)
    return Run(cfg, _meta(cfg), ticks, events, order)


# --------------------------------------------------------------------------- reading an rrd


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


def _rows(stream: Any) -> dict[str, list[dict[str, Any]]]:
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
    for rows in out.values():
        rows.sort(key=lambda row: row[ROW_ID])
    return out


def read_rrd(path: Path) -> Rrd:
    reader = RrdReader(path)
    [recording] = reader.recordings()
    blueprints = reader.blueprints()
    assert len(blueprints) >= 1, "the blueprint is part of the recording"
    return Rrd(
        entities=_rows(reader.stream()),
        blueprint=_rows(reader.stream(store=blueprints[-1])),
        application_id=recording.application_id,
    )


def _ns(t: float, cfg: LoopConfig) -> int:
    return round(t * cfg.seconds_per_unit * NS)


def _expect_series(
    rrd: Rrd, path: str, payloads: list[dict[str, Any]], key: str, i: int, cfg: LoopConfig
) -> None:
    want = [
        (p["k"], p["t"], p["wall_time"], p[key][i])
        for p in payloads
        if p.get(key) is not None and p[key][i] is not None
    ]
    got = rrd.scalars(path)
    assert len(got) == len(want) > 0, path
    for (k, plant_ns, wall_ns, v), (k0, t0, wall0, v0) in zip(got, want, strict=True):
        assert k == k0
        assert abs(plant_ns - _ns(t0, cfg)) <= 1, (path, k)  # ns rounding only
        assert abs(wall_ns - round(wall0 * NS)) <= 1000
        assert v == v0, (path, k)  # float64 in, float64 out: exactly


# --------------------------------------------------------------------------- Dashboard


@pytest.fixture(scope="module")
def saved(run: Run, tmp_path_factory: pytest.TempPathFactory) -> Rrd:
    path = tmp_path_factory.mktemp("dash") / "run.rrd"
    with Viewer(Output("save", path=path)) as viewer:
        dash = Dashboard(viewer.rec)
        for payload in run.stream():
            assert dash.feed(payload)
        alarm = next(data for kind, data in run.events if kind == "alarm")
        status = records.status(run.meta, "safe", [alarm], {"reason": "high_limit"})
        assert dash.feed(status)
    assert path.stat().st_size > 0
    return read_rrd(path)


def test_the_rrd_holds_every_series_at_its_plant_time(run: Run, saved: Rrd) -> None:
    tel = run.telemetry
    cfg = run.cfg
    assert saved.application_id == dashboard.APPLICATION_ID
    _expect_series(saved, "/temperature/setpoint", tel, "r", 0, cfg)
    _expect_series(saved, "/temperature/measured", tel, "y", 0, cfg)
    _expect_series(saved, "/temperature/prediction", tel, "y_pred", 0, cfg)
    _expect_series(saved, "/duty/heater/requested", tel, "u_req", 0, cfg)
    _expect_series(saved, "/duty/heater/applied", tel, "u", 0, cfg)
    # The emulated driver does not report a noise-free output: no series, only its style.
    assert all(p["y_true"] is None for p in tel)
    assert saved.scalars("/temperature/true") == []
    # Spot check against the ticks themselves (t = k Ts, in minutes; the duration in ns).
    k, plant_ns, _, y = saved.scalars("/temperature/measured")[350]
    assert (k, y) == (350, float(run.ticks[350].y[0]))
    assert plant_ns == pytest.approx(350 * 0.2 * 60 * NS, abs=1)


def test_mode_lateness_and_overruns_are_series_too(run: Run, saved: Rrd) -> None:
    modes = [v for *_, v in saved.scalars("/mode")]
    assert modes == [float(MODE_CODES[t.mode]) for t in run.ticks]
    assert modes[101:151] == [3.0] * 50 and modes[0] == 2.0 and modes[-1] == 4.0
    now = saved.scalars("/loop/lateness/now")
    assert [v for *_, v in now] == [t.lateness * 1e3 for t in run.ticks]
    assert [v for *_, v in saved.scalars("/loop/lateness/p99")] == [
        t.stats.p99 * 1e3 for t in run.ticks
    ]
    assert [v for *_, v in saved.scalars("/loop/overruns")] == [0.0] * len(run.ticks)


def test_the_alarm_log_says_when_and_why(run: Run, saved: Rrd) -> None:
    alarm = next(data for kind, data in run.events if kind == "alarm")
    trip = next(t for t in run.ticks if t.alarms)
    entries = saved.texts("/alarms")
    assert entries == [
        (_ns(alarm["t"], run.cfg), "ERROR", f"ALARM high_limit: {alarm['message']}"),
    ]
    assert alarm["t"] == trip.t and "30" in alarm["message"]
    # Every event is in the event log, at its plant time, the alarm as an error.
    events = saved.texts("/events")
    assert [text.split(":")[0] for _, _, text in events] == [
        kind
        for kind, _ in run.events
        if kind != "mode"  # those are in the mode log
    ]
    assert {"command", "alarm"} <= {kind for kind, _ in run.events}
    assert (_ns(alarm["t"], run.cfg), "ERROR") in [(t, lvl) for t, lvl, _ in events]
    # The latest status is a document on the status entity.
    [row] = [r for r in saved.entities["/status"] if r.get("TextDocument:text")]
    assert '"mode": "safe"' in row["TextDocument:text"][0]


def test_the_mode_log_has_every_change(run: Run, saved: Rrd) -> None:
    texts = [(t, text) for t, _, text in saved.texts("/mode")]
    first_safe = next(t for t in run.ticks if t.mode == "safe")
    assert texts == [
        (0, "mode run"),
        (_ns(run.ticks[101].t, run.cfg), "mode run → manual"),
        (_ns(run.ticks[151].t, run.cfg), "mode manual → run"),
        (_ns(run.ticks[351].t, run.cfg), "mode run → manual"),
        (_ns(first_safe.t, run.cfg), "mode manual → safe"),
    ]
    assert [lvl for _, lvl, _ in saved.texts("/mode")][-1] == "WARN"


def test_series_carry_the_config_names_and_units(saved: Rrd) -> None:
    assert saved.static("/temperature/measured", "SeriesLines:names") == ["measured [°C]"]
    assert saved.static("/temperature/setpoint", "SeriesLines:names") == ["setpoint [°C]"]
    assert saved.static("/duty/heater/applied", "SeriesLines:names") == ["heater applied"]
    assert saved.static("/duty/heater/requested", "SeriesLines:names") == ["heater requested"]
    [doc] = saved.static("/config", "TextDocument:text")
    assert json.loads(doc.removeprefix("```json\n").removesuffix("\n```"))["channels"] == [
        "temperature"
    ]


def test_the_blueprint_is_in_the_recording(saved: Rrd) -> None:
    bp = saved.blueprint
    views = {
        rows[0]["ViewBlueprint:space_origin"][0]: (
            rows[0]["ViewBlueprint:class_identifier"][0],
            rows[0]["ViewBlueprint:display_name"][0],
        )
        for path, rows in bp.items()
        if path.startswith("/view/") and rows[0].get("ViewBlueprint:class_identifier")
    }
    assert views["/temperature"] == ("TimeSeries", "temperature [°C]")
    assert views["/duty"] == ("TimeSeries", "duty: requested and applied")
    assert views["/mode"][0] == "TimeSeries" and "4 safe" in views["/mode"][1]
    assert views["/alarms"] == ("TextLog", "alarms")
    assert views["/loop/lateness"][0] == "TimeSeries"
    assert views["/loop/overruns"][0] == "TimeSeries"
    assert views["/"] == ("TextLog", "events and mode")
    # The time panel shows plant time; the root container holds the four rows.
    assert bp["/time_panel"][0]["TimePanelBlueprint:timeline"] == [PLANT_TIME]
    [root] = bp["/viewport"][0]["ViewportBlueprint:root_container"]
    top = bp[f"/container/{uuid.UUID(bytes=bytes(root))}"][0]
    rows = top["ContainerBlueprint:contents"]
    assert len(rows) == 4  # channels, duties, mode and logs, loop timing
    [channels] = bp[f"/{rows[0]}"]
    assert channels["ContainerBlueprint:contents"] == [
        f"view/{vid}" for vid, (origin, _) in _view_ids(bp).items() if origin == "/temperature"
    ]


def _view_ids(bp: dict[str, list[dict[str, Any]]]) -> dict[str, tuple[str, str]]:
    return {
        path.removeprefix("/view/"): (
            rows[0]["ViewBlueprint:space_origin"][0],
            rows[0]["ViewBlueprint:class_identifier"][0],
        )
        for path, rows in bp.items()
        if path.startswith("/view/") and rows[0].get("ViewBlueprint:class_identifier")
    }


# --------------------------------------------------------------------------- inference


def _save(tmp_path: Path, payloads: list[Mapping[str, Any]], name: str = "x.rrd") -> Rrd:
    path = tmp_path / name
    with Viewer(Output("save", path=path)) as viewer:
        dash = Dashboard(viewer.rec)
        for p in payloads:
            dash.feed(p)
    return read_rrd(path)


def test_without_a_config_the_names_are_inferred_then_replaced(run: Run, tmp_path: Path) -> None:
    tel = run.telemetry[:20]
    rrd = _save(tmp_path, [*tel[:10], run.config, *tel[10:]])
    assert [k for k, *_ in rrd.scalars("/y1/measured")] == list(range(10))
    assert [k for k, *_ in rrd.scalars("/u1/applied")] == []  # duties live under /duty
    assert [k for k, *_ in rrd.scalars("/duty/u1/applied")] == list(range(10))
    assert [k for k, *_ in rrd.scalars("/temperature/measured")] == list(range(10, 20))
    # A plant time in seconds when nothing says otherwise; here the sample says minutes.
    assert rrd.scalars("/y1/measured")[1][1] == _ns(tel[1]["t"], run.cfg)


def test_a_config_without_channel_names_still_shows_every_series(tmp_path: Path) -> None:
    # The embedded demo config has no [[channels]]: its config payload names none.
    meta = records.Meta("demo", "min", 0.2, (), ())
    sample = {"schema": records.TELEMETRY_SCHEMA, "k": 0, "t": 0.0, "y": [20.5], "u": [0.25]}
    rrd = _save(tmp_path, [records.config(meta, {}), sample])
    assert [v for *_, v in rrd.scalars("/y1/measured")] == [20.5]
    assert [v for *_, v in rrd.scalars("/duty/u1/applied")] == [0.25]


def test_a_channel_named_like_a_fixed_entity_does_not_shadow_it(tmp_path: Path) -> None:
    meta = records.Meta("m", "s", 1.0, ("mode",), ("heater",))
    sample = {"schema": records.TELEMETRY_SCHEMA, "k": 0, "t": 0.0, "y": [1.5], "mode": "run"}
    rrd = _save(tmp_path, [records.config(meta, {}), sample])
    assert [v for *_, v in rrd.scalars("/channel_mode/measured")] == [1.5]
    assert [v for *_, v in rrd.scalars("/mode")] == [2.0]


def test_a_second_output_gets_its_own_plot(tmp_path: Path) -> None:
    meta = records.Meta("m", "s", 1.0, ("temperature", "humidity"), ("heater", "fan"), ("°C", "%"))
    sample = {
        "schema": records.TELEMETRY_SCHEMA,
        "k": 3,
        "t": 3.0,
        "wall_time": WALL0,
        "r": [25.0, 40.0],
        "y": [24.5, None],  # a null (a NaN the service could not send) is a gap, not a zero
        "y_pred": [None, 41.0],
        "u": [0.5, 0.25],
        "u_req": [0.75, 0.25],
        "mode": "run",
        "alarms": [],
    }
    rrd = _save(tmp_path, [records.config(meta, {}), sample])
    assert rrd.scalars("/humidity/setpoint") == [(3, 3 * 10**9, round(WALL0 * NS), 40.0)]
    assert rrd.scalars("/humidity/measured") == []
    assert [v for *_, v in rrd.scalars("/humidity/prediction")] == [41.0]
    assert [v for *_, v in rrd.scalars("/duty/fan/applied")] == [0.25]
    assert [v for *_, v in rrd.scalars("/duty/heater/requested")] == [0.75]
    views = [rows[0].get("ViewBlueprint:display_name") for rows in rrd.blueprint.values()]
    assert ["humidity [%]"] in views and ["temperature [°C]"] in views


def test_alarms_from_status_and_telemetry_are_raised_and_cleared_once(tmp_path: Path) -> None:
    meta = records.Meta("m", "s", 1.0, ("temperature",), ("heater",), ("°C",))

    def tel(k: int, alarms: list[str]) -> dict[str, Any]:
        return {"schema": records.TELEMETRY_SCHEMA, "k": k, "t": float(k), "y": [1.0]} | {
            "alarms": alarms,
            "mode": "safe" if alarms else "monitor",
        }

    stuck = {"code": "stuck", "message": "sensor frozen", "t": 2.0, "channel": 1}
    rrd = _save(
        tmp_path,
        [
            tel(1, []),
            records.status(meta, "safe", [stuck], {}),
            tel(2, ["stuck"]),
            tel(3, ["stuck", "sensor_range"]),
            tel(4, []),
        ],
    )
    assert [(lvl, text) for _, lvl, text in rrd.texts("/alarms")] == [
        ("ERROR", "ALARM stuck: sensor frozen"),
        ("ERROR", "ALARM sensor_range"),
        ("INFO", "cleared sensor_range"),
        ("INFO", "cleared stuck"),
    ]


def test_a_constrained_controller_s_qp_path_is_a_series_and_its_changes_events(
    tmp_path: Path,
) -> None:
    # controllers/qp.py: qp_status 0 solved, 1 softened, 2 fallback, in the internals.
    meta = records.Meta("m", "min", 0.2, ("humidity", "temperature"), ("hum", "heat"))

    def tel(k: int, internals: dict[str, float]) -> dict[str, Any]:
        return {
            "schema": records.TELEMETRY_SCHEMA,
            "k": k,
            "t": 0.2 * k,
            "y": [50.0, 25.0],
            "internals": internals,
        }

    plain = [tel(k, {"u_c_1": 0.5}) for k in range(2)]
    path = [0, 0, 1, 1, 0, 2, 0]
    constrained = [tel(2 + k, {"qp_status": float(p), "qp_iter": 1.0}) for k, p in enumerate(path)]
    rrd = _save(tmp_path, [records.config(meta, {}), *plain, *constrained])
    assert [(k, v) for k, _, _, v in rrd.scalars("/controller/qp_status")] == [
        (2 + k, float(p)) for k, p in enumerate(path)
    ]
    assert [(lvl, text) for _, lvl, text in rrd.texts("/events")] == [
        ("WARN", "QP infeasible: output limits softened"),
        ("INFO", "QP solved with every limit hard"),
        ("WARN", "QP fallback: the unconstrained move, clipped to the input limits"),
        ("INFO", "QP solved with every limit hard"),
    ]
    # The blueprint is sent again with the QP plot once a sample reports a path.
    assert "QP path (0 solved, 1 softened, 2 fallback)" in _view_names(tmp_path / "x.rrd")


def _view_names(path: Path) -> set[str]:
    """The display names of the views of every blueprint the recording holds."""
    reader = RrdReader(path)
    return {
        name
        for store in reader.blueprints()
        for rows in _rows(reader.stream(store=store)).values()
        for row in rows
        for name in row.get("ViewBlueprint:display_name") or ()
    }


def test_no_qp_path_plot_for_a_controller_without_one(run: Run, tmp_path: Path) -> None:
    rrd = _save(tmp_path, [run.config, *run.telemetry[:5]])
    assert rrd.scalars("/controller/qp_status") == []
    names = _view_names(tmp_path / "x.rrd")
    assert "duty: requested and applied" in names
    assert not any(n.startswith("QP path") for n in names)


def test_unknown_payloads_are_ignored(tmp_path: Path) -> None:
    path = tmp_path / "x.rrd"
    with Viewer(Output("save", path=path)) as viewer:
        dash = Dashboard(viewer.rec)
        assert not dash.feed({"schema": "something.else/1", "t": 1})
        assert not dash.feed({"t": 1})
        assert dash.counts == {}


# --------------------------------------------------------------------------- chamber dashboard


def _free_port() -> int:
    return dashboard.free_port()


def _nowhere() -> str:
    """An endpoint where no service listens."""
    return f"tcp/127.0.0.1:{_free_port()}"


class Publisher:
    """The service's side of zenoh, played by the test: a peer listening on a free
    loopback port, a config queryable, and a thread publishing telemetry."""

    def __init__(self, run: Run, chamber_id: str) -> None:
        import zenoh

        self.port = _free_port()
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.prefix = f"chamber/{chamber_id}"
        meta = dataclasses.replace(run.meta, chamber_id=chamber_id)
        self.config = records.config(meta, {})
        self.samples = [
            records.telemetry(t, meta, wall_time=WALL0 + i) for i, t in enumerate(run.ticks)
        ]
        self.alarm = records.event(
            meta, "alarm", {"code": "high_limit", "message": "hot", "t": 1.0}
        )
        self.sent: list[dict[str, Any]] = []
        self.stop = threading.Event()
        self._queryable = self.session.declare_queryable(f"{self.prefix}/config", self._answer)
        self._thread = threading.Thread(target=self._publish, daemon=True)

    def _answer(self, query: Any) -> None:
        query.reply(f"{self.prefix}/config", json.dumps(self.config))

    def _publish(self) -> None:
        pub = self.session.declare_publisher(f"{self.prefix}/telemetry")
        events = self.session.declare_publisher(f"{self.prefix}/event")
        for i, sample in enumerate(self.samples):
            if self.stop.is_set():
                break
            pub.put(json.dumps(sample))
            self.sent.append(sample)
            if i == 20:
                events.put(json.dumps(self.alarm))
            time.sleep(0.01)
        pub.undeclare()
        events.undeclare()

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self.stop.set()
        self._thread.join(5.0)
        self._queryable.undeclare()
        self.session.close()


def _dashboard(chamber_id: str, endpoint: str, out: Path, duration_s: float) -> tuple[Any, str]:
    """``chamber dashboard`` as a process, and the line it says it is subscribed with."""
    argv = ["dashboard", "--chamber", chamber_id, "--connect", endpoint, "--save", str(out)]
    proc = subprocess.Popen(
        [CHAMBER, *argv, "--duration", str(duration_s)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    ready = proc.stderr.readline()
    assert f"subscribed to chamber/{chamber_id}/**" in ready, ready
    return proc, ready


def test_chamber_dashboard_saves_what_it_received(run: Run, tmp_path: Path) -> None:
    pub = Publisher(run, "X")
    out = tmp_path / "out.rrd"
    try:
        proc, ready = _dashboard("X", f"tcp/127.0.0.1:{pub.port}", out, 3.0)
        assert "no config" not in ready  # it asked for the config and got it
        pub.start()  # publish once the dashboard is subscribed
        _, err = proc.communicate(timeout=PROC_TIMEOUT_S)
    finally:
        pub.close()
    assert proc.returncode == 0, err
    rrd = read_rrd(out)
    got = rrd.scalars("/temperature/measured")
    sent = {s["k"]: s for s in pub.sent}
    assert len(got) >= 20, f"{len(got)} of {len(sent)} samples arrived"
    for k, plant_ns, _, y in got:
        assert y == sent[k]["y"][0]
        assert plant_ns == _ns(sent[k]["t"], run.cfg)
    duty = {k: v for k, _, _, v in rrd.scalars("/duty/heater/applied")}
    assert all(duty[k] == sent[k]["u"][0] for k, *_ in got)
    # Raised by the event; cleared by the next sample, whose alarm list is empty.
    assert [text for _, _, text in rrd.texts("/alarms")] == [
        "ALARM high_limit: hot",
        "cleared high_limit",
    ]


def test_chamber_dashboard_reads_the_zenoh_sink(run: Run, tmp_path: Path) -> None:
    zenoh_sink = pytest.importorskip(
        "chamber.telemetry.zenoh.sink", reason="the zenoh sink is not there"
    )
    from chamber.telemetry.bus import Item

    # The service's own publisher, on a free port: its topics, its config and status
    # queryables and its liveliness token are what the dashboard must understand.
    port = _free_port()
    meta = dataclasses.replace(run.meta, chamber_id="Z")
    sink = zenoh_sink.ZenohSink(meta, listen=[f"tcp/127.0.0.1:{port}"])
    sink.open()
    out = tmp_path / "sink.rrd"
    try:
        proc, ready = _dashboard("Z", f"tcp/127.0.0.1:{port}", out, 3.0)
        assert "no config" not in ready
        sent = []
        for what, i in run.order[:400]:
            if proc.poll() is not None:
                break
            if what == "tick":
                sink.write(Item("tick", tick=run.ticks[i]))
                sent.append(run.ticks[i])
                time.sleep(0.005)
            else:
                kind, data = run.events[i]
                sink.write(Item("event", data={"kind": kind, "data": data}))
        _, err = proc.communicate(timeout=PROC_TIMEOUT_S)
    finally:
        sink.close()
    assert proc.returncode == 0, err
    rrd = read_rrd(out)
    got = rrd.scalars("/temperature/measured")
    by_k = {t.k: t for t in sent}
    assert len(got) >= 20, f"{len(got)} of {len(sent)} ticks arrived"
    assert all(y == float(by_k[k].y[0]) for k, _, _, y in got)
    assert all(plant_ns == _ns(by_k[k].t, run.cfg) for k, plant_ns, _, _ in got)
    assert "service alive" in [text for _, _, text in rrd.texts("/events")]


def test_chamber_dashboard_without_a_service_still_writes_a_recording(tmp_path: Path) -> None:
    out = tmp_path / "empty.rrd"
    argv = ["dashboard", "--chamber", "nobody", "--connect", _nowhere(), "--duration", "0.5"]
    res = subprocess.run(
        [CHAMBER, *argv, "--save", str(out)],
        capture_output=True,
        text=True,
        timeout=PROC_TIMEOUT_S,
    )
    assert res.returncode == 0, res.stderr
    assert "no config yet" in res.stderr
    assert RrdReader(out).recordings()


def test_chamber_dashboard_refuses_a_missing_directory(tmp_path: Path) -> None:
    res = subprocess.run(
        [CHAMBER, "dashboard", "--chamber", "X", "--save", str(tmp_path / "no" / "x.rrd")],
        capture_output=True,
        text=True,
        timeout=PROC_TIMEOUT_S,
    )
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        f"chamber: --save: directory {str(tmp_path / 'no')!r} does not exist"
    ]
    assert not (tmp_path / "no").exists()


# --------------------------------------------------------------------------- chamber replay


def test_replay_without_the_mcap_reader_says_so_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "chamber.telemetry.mcap.sink", None)  # import fails
    log = tmp_path / "run.mcap"
    log.write_bytes(b"")
    out = tmp_path / "replay.rrd"
    assert cli.main(["replay", str(log), "--save", str(out)]) == 2
    assert "needs chamber.telemetry.mcap.sink" in capsys.readouterr().err
    assert not out.exists()


def test_replay_of_a_file_that_is_no_mcap_log_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("chamber.telemetry.mcap.sink")
    log = tmp_path / "notes.mcap"
    log.write_text("not a log\n")
    out = tmp_path / "x.rrd"
    assert cli.main(["replay", str(log), "--save", str(out)]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert not out.exists()


def test_a_viewer_that_cannot_start_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The local viewer needs a display; one that exits at once stands in for its absence
    # (a display named in the environment, or the command would not even try).
    monkeypatch.setenv("RERUN_CLI_PATH", "/bin/false")
    monkeypatch.setenv("DISPLAY", ":99")
    argv = ["dashboard", "--chamber", "X", "--grpc-port", str(_free_port()), "--duration", "1"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("chamber: the rerun viewer exited with status 1")
    assert "use --serve for a web viewer or --save FILE.rrd" in err


def test_replay_of_a_missing_file_is_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["replay", str(tmp_path / "none.mcap"), "--save", str(tmp_path / "x.rrd")]) == 2
    assert capsys.readouterr().err.strip() == f"chamber: {tmp_path / 'none.mcap'}: no such file"
    assert not (tmp_path / "x.rrd").exists()


def test_replay_shows_an_mcap_log_as_it_was_recorded(run: Run, tmp_path: Path) -> None:
    mcap_sink = pytest.importorskip(
        "chamber.telemetry.mcap.sink",
        reason="the MCAP sink (chamber.telemetry.mcap.sink) is not there",
    )
    from chamber.telemetry.bus import Item

    # The log the service writes: the MCAP sink fed the run's ticks and events in order.
    sink = mcap_sink.McapSink(tmp_path / "logs", "chamber1", run.meta, config_payload=run.config)
    sink.open()
    for what, i in run.order:
        if what == "tick":
            sink.write(Item("tick", tick=run.ticks[i]))
        else:
            kind, data = run.events[i]
            sink.write(Item("event", data={"kind": kind, "data": data}))
    sink.close()
    [log] = sink.files
    logged = list(mcap_sink.iter_records(log))
    tel = [r for r in logged if r["schema"] == records.TELEMETRY_SCHEMA]
    assert len(tel) == len(run.ticks)

    out = tmp_path / "replay.rrd"
    res = subprocess.run(
        [CHAMBER, "replay", str(log), "--save", str(out)],
        capture_output=True,
        text=True,
        timeout=PROC_TIMEOUT_S,
    )
    assert res.returncode == 0, res.stderr
    assert f"{len(logged)} records" in res.stderr
    rrd = read_rrd(out)
    # The names come from the config at the head of the log; values from the ticks.
    _expect_series(rrd, "/temperature/setpoint", tel, "r", 0, run.cfg)
    _expect_series(rrd, "/temperature/measured", tel, "y", 0, run.cfg)
    _expect_series(rrd, "/duty/heater/applied", tel, "u", 0, run.cfg)
    assert [v for *_, v in rrd.scalars("/temperature/measured")] == [
        float(t.y[0]) for t in run.ticks
    ]
    alarm = next(data for kind, data in run.events if kind == "alarm")
    assert rrd.texts("/alarms") == [
        (_ns(alarm["t"], run.cfg), "ERROR", f"ALARM high_limit: {alarm['message']}")
    ]


# --------------------------------------------------------------------------- outputs


def test_serve_binds_the_loopback_interface_only(run: Run) -> None:
    web, grpc = _free_port(), _free_port()
    with Viewer(Output("serve", web_port=web, grpc_port=grpc)) as viewer:
        assert viewer.url is not None
        assert viewer.url.startswith(f"http://127.0.0.1:{web}/?url=")
        # rerun names its gRPC endpoint /proxy before 0.47 and /relay since; both are accepted
        assert re.search(rf"127\.0\.0\.1%3A{grpc}%2F(proxy|relay)\b", viewer.url)
        Dashboard(viewer.rec, run.config).feed(run.telemetry[0])
        listening = _listeners()
        if listening is None:
            pytest.skip("cannot list listening sockets (no /proc/net/tcp)")
        assert listening[web] == "127.0.0.1" and listening[grpc] == "127.0.0.1"
    assert web not in (_listeners() or {})


def _listeners() -> dict[int, str] | None:
    """Listening TCP ports and their addresses, from /proc/net/tcp (IPv4)."""
    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return None
    out = {}
    for line in lines:
        fields = line.split()
        local, state = fields[1], fields[3]
        if state != "0A":  # LISTEN
            continue
        addr, port = local.split(":")
        ip = ".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0))
        out[int(port, 16)] = ip
    return out


def test_a_serve_port_in_use_is_refused() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(dashboard.DashboardError, match="in use"):
            Viewer(Output("serve", web_port=port, grpc_port=_free_port()))


def test_stop_on_sigterm_ends_a_live_dashboard(run: Run, tmp_path: Path) -> None:
    out = tmp_path / "term.rrd"
    proc = subprocess.Popen(
        [CHAMBER, "dashboard", "--chamber", "Y", "--connect", _nowhere(), "--save", str(out)],
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stderr is not None
    assert "subscribed" in proc.stderr.readline()
    proc.terminate()
    assert proc.wait(timeout=PROC_TIMEOUT_S) == 0
    assert RrdReader(out).recordings()
