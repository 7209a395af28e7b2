"""A live (or replayed) view of one chamber in the Rerun viewer.

``Dashboard`` turns the service's JSON payloads (``chamber.telemetry.records``: telemetry,
config, status, event) into Rerun entities on one ``RecordingStream``::

    /<channel>/{setpoint,measured,prediction,true}   Scalars, per output channel
    /duty/<actuator>/{requested,applied}            Scalars, per input
    /mode                                           Scalars (MODE_CODES) + TextLog on change
    /alarms                                         TextLog: raised (ERROR) and cleared (INFO)
    /events                                         TextLog: the service's events (but mode
                                                    changes), controller and program changes,
                                                    the service's liveliness
    /loop/lateness/{now,mean,p99,max}               Scalars, milliseconds
    /loop/overruns                                  Scalars, ticks skipped so far
    /status, /config                                TextDocument (the latest payload as JSON)

Channel and actuator names, units and the time unit come from the config payload; without
one they are inferred from the first telemetry sample (``y1``, ``y2`` …, ``u1`` …) and the
layout is rebuilt when a config arrives. Every entry is logged on three timelines:
``plant_time`` (a duration: t × seconds per unit of the config's ``time_unit``), ``tick``
(the loop's k) and ``wall_time`` (the sample's wall clock). A blueprint lays the views out
and is part of the recording.

Where the recording goes (``Output``): a local viewer (spawned, or reused when one already
listens), a web viewer served on 127.0.0.1 only, or an ``.rrd`` file.

``run_live`` feeds a Dashboard from zenoh (``chamber dashboard``), ``run_replay`` from an
MCAP log (``chamber replay``). Rerun's per-thread time cursor is why every payload is logged
from the one thread that calls ``feed``: zenoh callbacks only queue what they receive.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib
import importlib.util
import itertools
import json
import math
import os
import queue
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, Literal

import rerun as rr
import rerun.blueprint as rrb

from chamber.common.units import SECONDS_PER_UNIT
from chamber.telemetry.records import (
    CONFIG_SCHEMA,
    EVENT_SCHEMA,
    STATUS_SCHEMA,
    TELEMETRY_SCHEMA,
)

APPLICATION_ID = "chamber-dashboard"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
LOOPBACK = "127.0.0.1"
# What an .rrd file written by this rerun-sdk begins with: how `--save` tells a recording
# it may replace from an unrelated file (chamber.common.outputs).
RRD_MAGIC = b"RRF2"
# A local viewer that cannot open a window (no display, no GPU) binds its port and exits
# within milliseconds; one still running after this long has its window.
SPAWN_GRACE_S = 1.0
NO_VIEWER_HINT = "use --serve for a web viewer or --save FILE.rrd"

PLANT_TIME = "plant_time"
TICK = "tick"
WALL_TIME = "wall_time"


# In lifecycle order (docs/architecture.md: IDLE → MONITOR → RUN → SAFE; MANUAL beside RUN).
MODE_CODES = {"idle": 0, "monitor": 1, "run": 2, "manual": 3, "safe": 4}
UNKNOWN_MODE = -1

# Roles of the series in a channel's plot, and their colours (RGB).
SIGNALS = (
    ("setpoint", "r", (90, 90, 90)),
    ("measured", "y", (31, 119, 180)),
    ("prediction", "y_pred", (255, 127, 14)),
    ("true", "y_true", (44, 160, 44)),
)
DUTY_COLOURS = ((214, 39, 40), (148, 103, 189), (140, 86, 75), (227, 119, 194))
LATENESS = ("now", "mean", "p99", "max")

# Event kinds the loop emits (chamber.runtime.loop) and the level their log entry gets; the rest
# (mode, command, …) are INFO.
EVENT_LEVELS = {"alarm": "ERROR", "safe_failed": "CRITICAL", "bad_reading": "WARN"}

# A constrained controller's path each tick (controllers/qp.py, the snapshot's qp_status)
# and what the event log says when it changes.
QP_PATHS = {
    0: ("solved", "INFO", "QP solved with every limit hard"),
    1: ("softened", "WARN", "QP infeasible: output limits softened"),
    2: ("fallback", "WARN", "QP fallback: the unconstrained move, clipped to the input limits"),
}

# The top-level entities of the layout, which no channel may shadow.
RESERVED = frozenset({"duty", "mode", "alarms", "events", "loop", "status", "config", "controller"})


def _path(*parts: str) -> str:
    return "/" + "/".join(rr.escape_entity_path_part(p) for p in parts)


def _float(x: Any) -> float | None:
    """A finite number, or None (JSON null, a missing entry, NaN, a non-number)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return None
    v = float(x)
    return v if math.isfinite(v) else None


def _entry(values: Any, i: int) -> float | None:
    if not isinstance(values, Sequence) or isinstance(values, str) or i >= len(values):
        return None
    return _float(values[i])


# --------------------------------------------------------------------------- layout


@dataclasses.dataclass(frozen=True)
class Layout:
    """What the entity tree and the blueprint are built from."""

    channels: tuple[str, ...]
    actuators: tuple[str, ...]
    units: tuple[str, ...] = ()
    time_unit: str = "s"
    inferred: bool = False  # names made up from a telemetry sample, not from a config
    qp: bool = False  # the controller reports a QP path (a constrained predictive one)

    @property
    def seconds_per_unit(self) -> float:
        return SECONDS_PER_UNIT.get(self.time_unit, 1.0)

    def unit(self, i: int) -> str:
        return self.units[i] if i < len(self.units) and self.units[i] else ""

    @classmethod
    def from_config(cls, payload: Mapping[str, Any]) -> Layout:
        channels = tuple(str(c) for c in payload.get("channels") or ())
        actuators = tuple(str(a) for a in payload.get("actuators") or ())
        units = tuple(str(u) for u in payload.get("units") or ())
        return cls(
            channels=channels,
            actuators=actuators,
            units=units,
            time_unit=str(payload.get("time_unit") or "s"),
        )

    @classmethod
    def infer(cls, telemetry: Mapping[str, Any]) -> Layout:
        def width(*keys: str) -> int:
            return max((len(v) for k in keys if isinstance(v := telemetry.get(k), list)), default=0)

        n = width("y", "r", "y_true", "y_pred")
        m = width("u", "u_req", "saturated")
        return cls(
            channels=tuple(f"y{i + 1}" for i in range(n)),
            actuators=tuple(f"u{j + 1}" for j in range(m)),
            time_unit=str(telemetry.get("time_unit") or "s"),
            inferred=True,
        )

    def covering(self, telemetry: Mapping[str, Any]) -> Layout:
        """This layout, with made-up names for entries of the sample it does not name (a
        config without [[channels]] sends none)."""
        seen = Layout.infer(telemetry)
        if len(seen.channels) <= len(self.channels) and len(seen.actuators) <= len(self.actuators):
            return self
        return dataclasses.replace(
            self,
            channels=self.channels + seen.channels[len(self.channels) :],
            actuators=self.actuators + seen.actuators[len(self.actuators) :],
        )

    def channel_root(self, i: int) -> str:
        name = self.channels[i]
        # A channel called like one of the fixed entities gets a path of its own.
        return _path(f"channel_{name}" if name in RESERVED else name)

    def channel_path(self, i: int, role: str) -> str:
        return f"{self.channel_root(i)}/{rr.escape_entity_path_part(role)}"

    def duty_path(self, j: int, role: str) -> str:
        return _path("duty", self.actuators[j], role)


def _plot(origin: str, name: str, *, legend: bool = True) -> rrb.TimeSeriesView:
    # The whole run up to the time cursor: a live view then grows from the start, and
    # scrubbing back in time shows the run as it was then.
    whole_run = rr.TimeRange(
        start=rr.TimeRangeBoundary.infinite(), end=rr.TimeRangeBoundary.cursor_relative()
    )
    return rrb.TimeSeriesView(
        origin=origin,
        name=name,
        axis_x=rrb.TimeAxis(view_range=whole_run),
        plot_legend=rrb.PlotLegend(corner="LeftTop") if legend else rrb.PlotLegend(visible=False),
    )


def blueprint(layout: Layout) -> rrb.Blueprint:
    """Plots of every channel with its set-point and prediction, the duties, mode and
    alarms, and the loop's timing; plant time on the time panel."""
    channel_views: list[rrb.View | rrb.Container] = [
        _plot(layout.channel_root(i), f"{name} [{layout.unit(i)}]" if layout.unit(i) else name)
        for i, name in enumerate(layout.channels)
    ] or [rrb.TextDocumentView(origin="/config", name="config")]
    duties = _plot("/duty", "duty: requested and applied")
    codes = ", ".join(f"{c} {m}" for m, c in MODE_CODES.items())
    mode = _plot("/mode", f"mode ({codes})", legend=False)
    alarms = rrb.TextLogView(origin="/alarms", name="alarms")
    events = rrb.TextLogView(origin="/", contents=["/events", "/mode"], name="events and mode")
    lateness = _plot("/loop/lateness", "loop lateness [ms]")
    overruns = _plot("/loop/overruns", "overruns", legend=False)
    timing: list[rrb.View] = [lateness, overruns]
    if layout.qp:
        paths = ", ".join(f"{c} {name}" for c, (name, _, _) in QP_PATHS.items())
        timing.append(_plot("/controller/qp_status", f"QP path ({paths})", legend=False))
    root = rrb.Vertical(
        rrb.Horizontal(*channel_views),
        duties,
        rrb.Horizontal(mode, alarms, events, column_shares=[1.0, 1.0, 1.2]),
        rrb.Horizontal(*timing, column_shares=[2.0, 1.0, 1.0][: len(timing)]),
        row_shares=[3.0, 2.0, 1.5, 1.2],
    )
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=PLANT_TIME, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        auto_views=False,
    )


# --------------------------------------------------------------------------- dashboard


class Dashboard:
    """Logs chamber payloads to a RecordingStream. Not thread-safe: feed it from one thread."""

    def __init__(self, rec: rr.RecordingStream, config: Mapping[str, Any] | None = None) -> None:
        self.rec = rec
        self.layout: Layout | None = None
        self.t: float = 0.0  # the latest plant time, for entries that carry none
        self.k: int | None = None
        self.counts: dict[str, int] = {}
        self._mode: str | None = None
        self._controller: str | None = None
        self._program: str | None = None
        self._alarms: set[str] = set()
        self._alarm_text: dict[str, str] = {}
        self._qp_path: int | None = None
        if config is not None:
            self.config(config)

    # -- dispatch

    def feed(self, payload: Mapping[str, Any]) -> bool:
        """Log one payload by its ``schema``; False for a payload this does not know."""
        schema = payload.get("schema")
        handler: Callable[[Mapping[str, Any]], None] | None = {
            TELEMETRY_SCHEMA: self.telemetry,
            CONFIG_SCHEMA: self.config,
            STATUS_SCHEMA: self.status,
            EVENT_SCHEMA: self.event,
        }.get(str(schema))
        if handler is None:
            return False
        handler(payload)
        self.counts[str(schema)] = self.counts.get(str(schema), 0) + 1
        return True

    def flush(self) -> None:
        self.rec.flush()

    # -- time

    def _time(self, t: float | None, wall: Any, k: int | None = None) -> None:
        if t is not None:
            self.t = t
        spu = self.layout.seconds_per_unit if self.layout is not None else 1.0
        self.rec.set_time(PLANT_TIME, duration=self.t * spu)
        if k is not None:
            self.k = k
        if self.k is not None:
            self.rec.set_time(TICK, sequence=self.k)
        w = _float(wall)
        self.rec.set_time(WALL_TIME, timestamp=w if w is not None else time.time())

    # -- layout

    def _set_layout(self, layout: Layout) -> None:
        if layout == self.layout:
            return
        self.layout = layout
        for i in range(len(layout.channels)):
            unit = f" [{layout.unit(i)}]" if layout.unit(i) else ""
            for role, _key, colour in SIGNALS:
                self.rec.log(
                    layout.channel_path(i, role),
                    rr.SeriesLines(
                        names=f"{role}{unit}",
                        colors=[colour],
                        widths=2.5 if role == "measured" else 1.5,
                    ),
                    static=True,
                )
        for j, name in enumerate(layout.actuators):
            colour = DUTY_COLOURS[j % len(DUTY_COLOURS)]
            faint = tuple(int(c + (255 - c) * 0.55) for c in colour)
            for role, c, w in (("requested", faint, 1.5), ("applied", colour, 2.5)):
                self.rec.log(
                    layout.duty_path(j, role),
                    rr.SeriesLines(names=f"{name} {role}", colors=[c], widths=w),
                    static=True,
                )
        self.rec.log(
            "/mode",
            rr.SeriesLines(names="mode", colors=[(23, 190, 207)], widths=2.0),
            static=True,
        )
        for name, colour in zip(
            LATENESS, ((127, 127, 127), (31, 119, 180), (255, 127, 14), (214, 39, 40)), strict=True
        ):
            self.rec.log(
                _path("loop", "lateness", name),
                rr.SeriesLines(names=f"{name} [ms]", colors=[colour]),
                static=True,
            )
        self.rec.log(
            "/loop/overruns", rr.SeriesLines(names="overruns", colors=[(214, 39, 40)]), static=True
        )
        if layout.qp:
            self.rec.log(
                "/controller/qp_status",
                rr.SeriesLines(names="QP path", colors=[(188, 189, 34)], widths=2.0),
                static=True,
            )
        self.rec.send_blueprint(blueprint(layout), make_active=True, make_default=True)

    # -- payloads

    def config(self, payload: Mapping[str, Any]) -> None:
        layout = Layout.from_config(payload)
        if self.layout is not None and self.layout.qp:
            layout = dataclasses.replace(layout, qp=True)  # seen in telemetry already
        self._set_layout(layout)
        self.rec.log("/config", _document(payload), static=True)

    def telemetry(self, payload: Mapping[str, Any]) -> None:
        layout = Layout.infer(payload) if self.layout is None else self.layout.covering(payload)
        internals = payload.get("internals")
        qp_path = _float(internals.get("qp_status")) if isinstance(internals, Mapping) else None
        if qp_path is not None and not layout.qp:
            layout = dataclasses.replace(layout, qp=True)
        self._set_layout(layout)
        t = _float(payload.get("t"))
        k = payload.get("k")
        self._time(t, payload.get("wall_time"), k if isinstance(k, int) else None)

        for i in range(len(layout.channels)):
            for role, key, _ in SIGNALS:
                v = _entry(payload.get(key), i)
                if v is not None:
                    self.rec.log(layout.channel_path(i, role), rr.Scalars(v))
        for j in range(len(layout.actuators)):
            for role, key in (("requested", "u_req"), ("applied", "u")):
                v = _entry(payload.get(key), j)
                if v is not None:
                    self.rec.log(layout.duty_path(j, role), rr.Scalars(v))

        lateness = payload.get("lateness")
        stats = lateness if isinstance(lateness, Mapping) else {}
        for name in LATENESS:
            v = _float(payload.get("lateness_s") if name == "now" else stats.get(name))
            if v is not None:
                self.rec.log(_path("loop", "lateness", name), rr.Scalars(v * 1e3))
        overruns = _float(payload.get("overruns"))
        if overruns is not None:
            self.rec.log("/loop/overruns", rr.Scalars(overruns))

        mode = payload.get("mode")
        if isinstance(mode, str):
            self.rec.log("/mode", rr.Scalars(float(MODE_CODES.get(mode, UNKNOWN_MODE))))
            self._mode_changed(mode)
        alarms = payload.get("alarms")
        if isinstance(alarms, list):
            self._alarms_now({str(a) for a in alarms})
        controller = payload.get("controller")
        if isinstance(controller, str) and controller and controller != self._controller:
            if self._controller is not None:
                self._log_event(f"controller {self._controller} → {controller}", "INFO")
            self._controller = controller
        if qp_path is not None:
            self._qp_path_now(int(qp_path))
        program = payload.get("program")
        text = None if program is None else json.dumps(program, sort_keys=True, default=str)
        if text != self._program:
            if text is not None:
                self._log_event(f"program {text}", "INFO")
            elif self._program is not None:
                self._log_event("program ended", "INFO")
            self._program = text

    def status(self, payload: Mapping[str, Any]) -> None:
        self._time(None, payload.get("wall_time"))
        self.rec.log("/status", _document(payload))
        mode = payload.get("mode")
        if isinstance(mode, str):
            self._mode_changed(mode)
        alarms = payload.get("alarms")
        if isinstance(alarms, list):
            codes = set()
            for a in alarms:
                code = str(a.get("code")) if isinstance(a, Mapping) else str(a)
                if isinstance(a, Mapping) and a.get("message"):
                    self._alarm_text.setdefault(code, str(a["message"]))
                codes.add(code)
            self._alarms_now(codes)

    def event(self, payload: Mapping[str, Any]) -> None:
        data = payload.get("data")
        data = data if isinstance(data, Mapping) else {}
        self._time(_float(data.get("t")), payload.get("wall_time"))
        kind = str(payload.get("kind", "event"))
        if kind == "alarm":
            code = str(data.get("code", "alarm"))
            if data.get("message"):
                self._alarm_text[code] = str(data["message"])
            self._alarms_now(self._alarms | {code})
        if kind == "mode":  # the mode log has it, from every sample's mode
            return
        detail = ", ".join(f"{k}={v}" for k, v in data.items() if k != "t")
        self._log_event(f"{kind}: {detail}" if detail else kind, EVENT_LEVELS.get(kind, "INFO"))

    def liveliness(self, alive: bool) -> None:
        """The service's liveliness token appeared (True) or vanished (False)."""
        self._time(None, None)
        self._log_event("service alive" if alive else "service gone", "INFO" if alive else "WARN")

    # -- helpers

    def _qp_path_now(self, path: int) -> None:
        """The QP path as a series; a change of path (or a first tick off the hard
        path) in the event log."""
        self.rec.log("/controller/qp_status", rr.Scalars(float(path)))
        if path != self._qp_path and (self._qp_path is not None or path != 0):
            _, level, text = QP_PATHS.get(path, ("", "WARN", f"QP path {path}"))
            self._log_event(text, level)
        self._qp_path = path

    def _log_event(self, text: str, level: str) -> None:
        self.rec.log("/events", rr.TextLog(text, level=level))

    def _mode_changed(self, mode: str) -> None:
        if mode == self._mode:
            return
        before = self._mode
        self._mode = mode
        level = "WARN" if mode == "safe" else "INFO"
        text = f"mode {mode}" if before is None else f"mode {before} → {mode}"
        self.rec.log("/mode", rr.TextLog(text, level=level))

    def _alarms_now(self, active: set[str]) -> None:
        for code in sorted(active - self._alarms):
            message = self._alarm_text.get(code)
            text = f"ALARM {code}: {message}" if message else f"ALARM {code}"
            self.rec.log("/alarms", rr.TextLog(text, level="ERROR"))
        for code in sorted(self._alarms - active):
            self.rec.log("/alarms", rr.TextLog(f"cleared {code}", level="INFO"))
        self._alarms = set(active)


def _document(payload: Mapping[str, Any]) -> rr.TextDocument:
    body = json.dumps(payload, indent=2, sort_keys=True, default=str)
    return rr.TextDocument(f"```json\n{body}\n```", media_type="text/markdown")


# --------------------------------------------------------------------------- outputs


class DashboardError(RuntimeError):
    """A dashboard could not start (no viewer binary, a port in use, …)."""


@dataclasses.dataclass(frozen=True)
class Output:
    """Where the recording goes: ``spawn`` a local viewer, ``serve`` a web viewer on
    127.0.0.1, or ``save`` an .rrd file."""

    kind: Literal["spawn", "serve", "save"] = "spawn"
    path: Path | None = None
    web_port: int = 9090
    grpc_port: int = 9876  # the web viewer's data (serve) or the local viewer's port (spawn)


def free_port(host: str = LOOPBACK) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        port: int = s.getsockname()[1]
        return port


def _listening(port: int, host: str = LOOPBACK) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.2)
        return s.connect_ex((host, port)) == 0


def _wait_listening(port: int, proc: subprocess.Popen[bytes] | None, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not _listening(port):
        if proc is not None and proc.poll() is not None:
            raise DashboardError(f"the rerun viewer exited with status {proc.returncode}")
        if time.monotonic() > deadline:
            raise DashboardError(f"nothing listens on {LOOPBACK}:{port} after {timeout_s:g} s")
        time.sleep(0.05)


def _wait_running(proc: subprocess.Popen[bytes], grace_s: float) -> None:
    """DashboardError when ``proc`` exits within ``grace_s``."""
    try:
        rc = proc.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        return
    raise DashboardError(f"the rerun viewer exited with status {rc}")


def no_display() -> str | None:
    """Why no native window can open here (on Linux: neither X11 nor Wayland is named in
    the environment), or None when one may."""
    if not sys.platform.startswith("linux"):
        return None
    if any(os.environ.get(v) for v in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")):
        return None
    return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"


def rerun_executable() -> str:
    """The viewer binary of the installed rerun-sdk (``rerun_cli/rerun``, or
    ``RERUN_CLI_PATH``), else ``rerun`` beside this interpreter or on PATH.

    The binary itself rather than the venv's ``rerun`` script, which runs it as a child
    of its own: stopping the script would leave the viewer serving."""
    override = os.environ.get("RERUN_CLI_PATH")
    candidates = [Path(override)] if override else []
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        candidates.append(Path(spec.origin).parent / "rerun")
    candidates.append(Path(sys.executable).parent / "rerun")
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
    found = shutil.which("rerun")
    if found is None:
        raise DashboardError("the rerun viewer (the `rerun` command of rerun-sdk) is not installed")
    return found


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Stop a child started in its own session, and whatever it started."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


class Viewer:
    """The RecordingStream and whatever it streams to. ``close`` flushes and stops what
    this process started (a detached local viewer is left running for the operator)."""

    def __init__(
        self,
        output: Output,
        *,
        recording_id: str | None = None,
        name: str | None = None,
    ) -> None:
        self.output = output
        self.url: str | None = None  # the web page (serve) or the viewer's gRPC address
        self._web: subprocess.Popen[bytes] | None = None
        # A fresh id each time (rerun's default is one per process): two runs shown in one
        # viewer are two recordings.
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id or uuid.uuid4())
        if name:
            self.rec.send_recording_name(name)
        try:
            if output.kind == "save":
                if output.path is None:
                    raise DashboardError("--save needs a file name")
                self.rec.save(output.path)
            elif output.kind == "serve":
                self._serve()
            else:
                self._spawn()
        except BaseException:
            self.close()
            raise

    def _serve(self) -> None:
        # The data: a gRPC server in this process, on the loopback interface only.
        web_port, grpc_port = self.output.web_port, self.output.grpc_port
        for port in (web_port, grpc_port):
            if _listening(port):
                raise DashboardError(f"port {LOOPBACK}:{port} is in use")
        origins = [f"http://{host}:{web_port}" for host in (LOOPBACK, "localhost")]
        # RelayServerSink since rerun 0.47, GrpcServerSink before
        server_sink = getattr(rr, "RelayServerSink", None) or rr.GrpcServerSink
        sink = server_sink(bind_ip=LOOPBACK, port=grpc_port, cors_allow_origin=origins)
        self.rec.set_sinks(sink)
        # The page: rerun's web viewer, also on loopback only. `rr.serve_web_viewer` would
        # bind every interface, so it runs as `rerun --serve-web --bind`.
        self._web = subprocess.Popen(
            [
                rerun_executable(),
                "--serve-web",
                "--bind",
                LOOPBACK,
                "--web-viewer-port",
                str(web_port),
                sink.uri,
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # Ctrl-C is ours to handle; close() stops its group
            env={**os.environ, "RERUN_APP_ONLY": "true"},
        )
        _wait_listening(web_port, self._web, timeout_s=20.0)
        query = urllib.parse.urlencode({"url": sink.uri})
        self.url = f"http://{LOOPBACK}:{web_port}/?{query}"

    def _spawn(self) -> None:
        port = self.output.grpc_port
        if not _listening(port):
            missing = no_display()
            if missing is not None:
                raise DashboardError(f"no local viewer can start: {missing}; {NO_VIEWER_HINT}")
            # Detached, so the window stays open for the operator after this command ends.
            # Not rr.spawn: it binds every interface, and when the viewer cannot start it
            # waits about 10 s, only logs a warning and returns as if it had (the data then
            # goes nowhere until a gRPC flush fails).
            proc = subprocess.Popen(
                [rerun_executable(), "--bind", LOOPBACK, "--port", str(port), "--expect-data-soon"],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
                env={**os.environ, "RERUN_APP_ONLY": "true"},
            )
            try:
                _wait_listening(port, proc, timeout_s=20.0)
                # Listening is not running: a viewer without a window exits right after
                # binding its port.
                _wait_running(proc, SPAWN_GRACE_S)
            except DashboardError as exc:
                raise DashboardError(f"{exc} (no display? {NO_VIEWER_HINT})") from None
        self.url = f"rerun+http://{LOOPBACK}:{port}/proxy"
        self.rec.connect_grpc(self.url)

    def close(self) -> None:
        try:
            self.rec.flush(timeout_sec=10.0)
            self.rec.disconnect()  # writes the .rrd footer, stops the gRPC server
        finally:
            if self._web is not None:
                _stop(self._web)
                self._web = None

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --------------------------------------------------------------------------- stopping


class StopOn:
    """A stop flag set by SIGTERM and SIGINT while in use (main thread only), or by hand."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self._old: dict[int, Any] = {}

    def set(self) -> None:
        self.event.set()

    def is_set(self) -> bool:
        return self.event.is_set()

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        self.event.set()

    def __enter__(self) -> StopOn:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)
        self._old.clear()


def _wait(stop: StopOn, deadline: float | None) -> None:
    while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
        stop.event.wait(0.2 if deadline is None else min(0.2, deadline - time.monotonic()))


# --------------------------------------------------------------------------- live


def zenoh_config(endpoints: Sequence[str], mode: str = "peer") -> Any:
    """A session that connects to ``endpoints``, listens nowhere, and does not scout."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(endpoints)))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


def open_session(endpoints: Sequence[str], mode: str = "peer") -> Any:
    """The project's session factory (chamber.telemetry.zenoh.session) when present, else a plain
    zenoh session configured by ``zenoh_config``; DashboardError when it cannot open."""
    import zenoh

    try:
        zs = importlib.import_module("chamber.telemetry.zenoh.session")
    except ImportError:
        zs = None
    try:
        if zs is not None:
            return zs.open_session(mode=mode, connect=list(endpoints))
        return zenoh.open(zenoh_config(endpoints, mode))
    except (ValueError, zenoh.ZError) as exc:  # zenoh_session.SessionError is a ValueError
        raise DashboardError(f"zenoh {', '.join(endpoints)}: {exc}") from None


def _decode(raw: bytes) -> dict[str, Any] | None:
    try:
        obj = json.loads(raw)
    except (ValueError, UnicodeDecodeError):
        return None
    return obj if isinstance(obj, dict) else None


def query_latest(
    session: Any, chamber_id: str, leaf: str, schema: str, timeout_s: float
) -> dict[str, Any] | None:
    """The latest payload from the service's queryable ``chamber/<id>/<leaf>`` (the zenoh
    sink answers ``config`` and ``status``), or None without one."""
    try:
        for reply in session.get(f"chamber/{chamber_id}/{leaf}", timeout=timeout_s):
            sample = reply.ok
            if sample is None:
                continue
            payload = _decode(sample.payload.to_bytes())
            if payload is not None and payload.get("schema") == schema:
                return payload
    except Exception:  # no queryable, a router that refuses queries: wait for a sample
        return None
    return None


def run_live(
    dashboard: Dashboard,
    chamber_id: str,
    endpoints: Sequence[str],
    *,
    mode: str = "peer",
    duration_s: float | None = None,
    stop: StopOn | None = None,
    query_timeout_s: float = 2.0,
    log: Callable[[str], None] | None = None,
) -> int:
    """Feed ``dashboard`` from ``chamber/<id>/**`` until ``stop`` or ``duration_s`` of wall
    time; returns the number of payloads logged."""
    import zenoh

    say = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
    stop = stop or StopOn()
    inbox: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=100_000)

    def on_sample(sample: Any) -> None:
        try:
            inbox.put_nowait(("sample", sample.payload.to_bytes()))
        except queue.Full:  # the viewer cannot keep up: drop, never block zenoh
            pass

    def on_alive(sample: Any) -> None:
        inbox.put(("alive", sample.kind == zenoh.SampleKind.PUT))

    deadline = None if duration_s is None else time.monotonic() + duration_s
    fed = 0
    session = open_session(endpoints, mode)
    key = f"chamber/{chamber_id}/**"
    declared: list[Any] = []
    try:
        declared.append(session.declare_subscriber(key, on_sample))
        declared.append(
            session.liveliness().declare_subscriber(
                f"chamber/{chamber_id}/alive", on_alive, history=True
            )
        )
        # A late joiner asks for what the service published before it came.
        config = query_latest(session, chamber_id, "config", CONFIG_SCHEMA, query_timeout_s)
        status = query_latest(session, chamber_id, "status", STATUS_SCHEMA, query_timeout_s)
        for payload in (config, status):
            if payload is not None and dashboard.feed(payload):
                fed += 1
        say(
            f"chamber dashboard: subscribed to {key} via {', '.join(endpoints)}"
            + ("" if config is not None else " (no config yet: names inferred until one comes)")
        )
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            wait = 0.2 if deadline is None else max(0.0, min(0.2, deadline - time.monotonic()))
            try:
                what, data = inbox.get(timeout=wait)
            except queue.Empty:
                continue
            if what == "alive":
                dashboard.liveliness(bool(data))
                continue
            payload = _decode(data)
            if payload is not None and dashboard.feed(payload):
                fed += 1
    finally:
        for obj in declared:
            obj.undeclare()
        session.close()
    return fed


# --------------------------------------------------------------------------- replay


def mcap_records(path: str | Path) -> Iterator[dict[str, Any]]:
    """The payloads of an MCAP log, read by ``chamber.telemetry.mcap.sink.iter_records``.

    The reader is looked up when called (not at import), so that the dashboard works
    without the MCAP sink, and a missing one is reported before anything is written.
    """
    try:
        mcap_sink = importlib.import_module("chamber.telemetry.mcap.sink")
    except ImportError as exc:
        raise DashboardError(
            f"{path}: reading MCAP logs needs chamber.telemetry.mcap.sink"
        ) from exc
    iter_records: Callable[[str | Path], Iterable[dict[str, Any]]] = mcap_sink.iter_records
    records = iter(iter_records(path))
    # The first record is read here, so that a file that is no MCAP log is refused before
    # any output is opened.
    try:
        first = next(records)
    except StopIteration:
        return iter(())
    except ValueError as exc:  # mcap_sink.NotMcapError
        raise DashboardError(str(exc)) from None
    return itertools.chain([first], records)


def run_replay(dashboard: Dashboard, records: Iterable[Mapping[str, Any]]) -> int:
    """Log every record; returns how many were logged."""
    fed = 0
    for record in records:
        if dashboard.feed(record):
            fed += 1
    return fed


def keep_serving(viewer: Viewer, stop: StopOn, duration_s: float | None) -> None:
    """For ``--serve``: the web viewer lives as long as this process does."""
    if viewer.output.kind != "serve":
        return
    deadline = None if duration_s is None else time.monotonic() + duration_s
    _wait(stop, deadline)


__all__ = [
    "APPLICATION_ID",
    "DEFAULT_ENDPOINT",
    "MODE_CODES",
    "NO_VIEWER_HINT",
    "PLANT_TIME",
    "RRD_MAGIC",
    "SPAWN_GRACE_S",
    "TICK",
    "WALL_TIME",
    "Dashboard",
    "DashboardError",
    "Layout",
    "Output",
    "StopOn",
    "Viewer",
    "blueprint",
    "free_port",
    "keep_serving",
    "mcap_records",
    "no_display",
    "open_session",
    "query_latest",
    "run_live",
    "run_replay",
    "zenoh_config",
]
