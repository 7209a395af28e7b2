"""`chamber run` and `chamber demo`: config → app.build → driver → loop → console and log.

The plant is the emulated one for now: the file's [plant] (or the model itself) behind an
EmulatedDriver whose physical input range is the controller's [u_min, u_max], with the
[scenario]'s input disturbance and measurement noise fed in at the driver.

Time: every time in the file and on the command line is in the file's ``time_unit``.
The loop ticks every ``sample_time`` of plant time, on a clock that runs ``--speed`` times
faster than real time (real time without --speed; ``chamber demo`` defaults to 60x, an
hour of chamber time a minute).

When it stops, in order of precedence:
- ``--duration T``: after the tick at t = T (ticks k = 0 .. round(T / Ts));
- otherwise, when the file has a [scenario], at the scenario's duration, as simulate does;
- otherwise it runs until stopped.
SIGTERM and SIGINT stop it the same clean way at any time: the current tick finishes,
the actuators go to their safe value, the log is closed, exit 0. A second signal while
stopping raises KeyboardInterrupt (the outputs are made safe on that path too).

Without a [scenario] the set-point holds the first valid measurement until an operator
sets one: starting the service moves nothing.

Output: a header and one line a tick on stdout (chamber.service.console); a one-line summary on
stderr at the end. With ``--log-dir DIR`` (or ``[service] log_dir``, relative to the
working directory) a CSV tick log is written there (chamber.runtime.ticklog).

Start-up, in order: ``check`` (the config, the flags, the state file's and the logs'
directories, the telemetry endpoints and credentials: one-line ConfigError, exit 2; it is
all `chamber check-config` does), then the driver is opened, and only then does anything
else start: the CSV and MCAP logs, the state writer, the telemetry session, the demo's
dashboard. The device goes first, rather than the logs being made lazily at the first
tick, so that a start that fails on its device leaves nothing at all behind: no empty
log, no zenoh session announcing a chamber that never ran, no dashboard process. A
device that is not there (no port, no NI-DAQmx, no such device) is exit 2, one that is
there but fails exit 1, each one line naming the config key (chamber.service.startup).

At run time, whatever fails without stopping the loop (a telemetry port already taken, a
router that is down, a full disk under the logs, a state file that cannot be saved) is a
fault in one registry (chamber.runtime.health): a warning line when it starts, repeated at most
once a minute while it lasts, a line when it clears, and the failing sources in the
status payload's ``faults`` and in the systemd status line.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np

from chamber.compose import app
from chamber.config import ConfigError, LoopConfig
from chamber.runtime import program
from chamber.runtime.clock import Clock, MonotonicClock, ScaledClock, StopSignal, VirtualClock
from chamber.runtime.health import Health
from chamber.runtime.loop import Loop, LoopFault, ProgramRunner, State, Tick
from chamber.runtime.safety import Safety
from chamber.runtime.sdnotify import Notifier, WatchdogGate
from chamber.runtime.state import (
    PowerFailPolicy,
    StartDecision,
    StateStore,
    StateWriter,
    decide_start,
)
from chamber.runtime.ticklog import TickLog
from chamber.service import startup
from chamber.service.console import TickPrinter, banner
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item, Sink
from chamber.telemetry.mcap.sink import McapSink
from drivers.base import Driver
from drivers.faults import DriverFault

# An hour of chamber time in a minute of real time.
DEMO_SPEED = 60.0
DEMO_LOG_DIR = "logs"

_ID = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class RunOptions:
    """The validated command-line flags, merged with the file's [service] section."""

    speed: float | None  # None: real time
    duration: float | None  # plant time, the file's unit; None: until stopped
    duration_from: str  # "--duration", "scenario" or ""
    chamber_id: str
    log_dir: Path | None
    log_dir_from: str = "--log-dir"  # or "service.log_dir", for error messages


def _positive(flag: str, value: float | None) -> float | None:
    if value is None:
        return None
    if not (math.isfinite(value) and value > 0):
        raise ConfigError(flag, "", f"must be a finite number > 0, got {value:g}")
    return float(value)


def _log_dir_error(flag: str, source: str, problem: str) -> ConfigError:
    if flag == "--log-dir":
        return ConfigError(flag, "", problem)
    return ConfigError(source, flag, problem)


def options(
    cfg: LoopConfig, args: argparse.Namespace, demo: bool = False, source: str = "<config>"
) -> RunOptions:
    """Validate the flags; every problem is a one-line ConfigError naming the flag."""
    from chamber.common import ids

    speed = _positive("--speed", getattr(args, "speed", None))
    if speed is None and demo:
        speed = DEMO_SPEED
    duration = _positive("--duration", getattr(args, "duration", None))
    duration_from = "--duration" if duration is not None else ""
    if duration is None and cfg.scenario is not None:
        duration, duration_from = cfg.scenario.duration, "scenario"
    # `--id ''` is a given id (and a bad one), not an absent flag.
    given_id = getattr(args, "id", None)
    chamber_id = cfg.service.id if given_id is None else given_id
    id_problem = ids.problem(chamber_id)
    if id_problem is not None:
        if given_id is None:
            raise ConfigError(source, "service.id", id_problem)
        raise ConfigError("--id", "", id_problem)
    raw_dir = getattr(args, "log_dir", None)
    flag = "--log-dir"
    if raw_dir is None and cfg.service.log_dir is not None:
        raw_dir, flag = cfg.service.log_dir, "service.log_dir"
    if raw_dir is None and demo:
        raw_dir = DEMO_LOG_DIR  # the demo always keeps its run, and says where
    log_dir = None
    if raw_dir is not None:
        if str(raw_dir) == "":  # Path("") is the working directory: never meant
            raise _log_dir_error(flag, source, "an empty path")
        log_dir = Path(raw_dir)
        if log_dir.exists() and not log_dir.is_dir():
            raise _log_dir_error(flag, source, f"{str(log_dir)!r} is not a directory")
    return RunOptions(speed, duration, duration_from, chamber_id, log_dir, flag)


def build_programs(cfg: LoopConfig, n: int, source: str) -> dict[str, Callable[[], ProgramRunner]]:
    out: dict[str, Callable[[], ProgramRunner]] = {}
    for name, section in cfg.programs.items():
        try:
            prog = program.from_spec(section.segments, n, repeat=section.repeat)
        except program.ProgramSpecError as exc:
            raise ConfigError(source, f"programs.{name}.{exc.where}", exc.problem) from None
        out[name] = functools.partial(program.ProgramRunner, prog)
    return out


def rate_limit(cfg: LoopConfig, r0: np.ndarray, source: str) -> program.RateLimiter | None:
    rate = cfg.service.setpoint_rate
    if rate is None:
        return None
    rates = rate if isinstance(rate, list) else [rate]
    if len(rates) != r0.size:
        raise ConfigError(
            source, "service.setpoint_rate", f"needs {r0.size} value(s), got {len(rates)}"
        )
    if any(not x > 0 for x in rates):
        raise ConfigError(source, "service.setpoint_rate", "must be > 0")
    return program.RateLimiter(rates, r0, 0.0)


def config_body(
    cfg: LoopConfig, source: str, built: app.Built, parts: app.ServiceParts
) -> dict[str, Any]:
    """What the config topic and the MCAP header say about this loop."""
    return {
        "source": source,
        "controller": cfg.controller.type,
        "controllers": list(parts.controllers),
        "design": built.design,
        "u_min": [float(x) for x in built.u_min],
        "u_max": [float(x) for x in built.u_max],
        "driver": cfg.driver.type,
        "programs": list(cfg.programs),
    }


def make_bus(
    cfg: LoopConfig,
    opts: RunOptions,
    meta: records.Meta,
    body: dict[str, Any],
    loop_ref: list[Loop],
    telemetry: bool,
    health: Health | None = None,
) -> Bus:
    """The sinks the file asks for, behind one bounded queue (chamber.telemetry.bus),
    their faults and the queue's reported to ``health`` as ``telemetry.<sink>``."""
    sinks: list[Sink] = []
    tel = cfg.telemetry

    def command(verb: str, value: Any) -> tuple[bool, str]:
        if not loop_ref:
            return False, "the loop is not running yet"
        return loop_ref[0].command(verb, value)

    if telemetry and tel.zenoh:
        from chamber.telemetry.zenoh.sink import ZenohSink

        sinks.append(
            ZenohSink(
                meta,
                listen=tel.listen,
                connect=tel.connect,
                mode=tel.mode,
                auth=tel.auth,
                command_handler=command,
                config_payload=body,
            )
        )
    if opts.log_dir is not None and tel.mcap:
        rotate_s = None if tel.rotate_after is None else tel.rotate_after * cfg.seconds_per_unit
        sinks.append(
            McapSink(
                opts.log_dir,
                meta.chamber_id,
                meta,
                rotate_mb=tel.rotate_mb,
                rotate_after_s=rotate_s,
                config_payload=body,
            )
        )
    report = None
    if health is not None:
        faults = health

        def report(name: str, problem: str | None) -> None:
            faults.set(f"telemetry.{name}", problem)

    bus = Bus(sinks, maxsize=tel.queue, report=report)
    return bus


class DemoDashboard:
    """`chamber demo`'s live dashboard: `chamber dashboard` in a child process.

    "viewer" spawns the local Rerun viewer (a desktop), "web" serves one on 127.0.0.1 and
    prints its address; either way the child follows the demo over zenoh, as any
    dashboard would, and is stopped when the demo ends.
    """

    def __init__(self, kind: str, chamber_id: str, endpoint: str, err: TextIO) -> None:
        self.kind = kind
        self.err = err
        argv = [sys.executable, "-m", "chamber.cli", "dashboard", "--chamber", chamber_id]
        argv += ["--connect", endpoint]
        if kind == "web":
            argv.append("--serve")
        self.proc = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
        )
        self._reader = threading.Thread(target=self._relay, daemon=True)
        self._reader.start()

    def _relay(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            text = line.strip()
            if text.startswith("http://"):
                text = f"dashboard: open {text}"
            self.err.write(f"chamber: {text}\n")
            self.err.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)
        self._reader.join(timeout=1.0)


def dashboard_kind(args: argparse.Namespace) -> str:
    kind = getattr(args, "dashboard", None) or "auto"
    if kind == "auto":
        kind = "viewer" if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") else "web"
    return str(kind)


def status_line(tick: Tick, unit: str, faults: Sequence[str] = ()) -> str:
    """One line for `systemctl status`: the mode, the time, r, y, u, any alarms and any
    runtime faults (chamber.runtime.health's sources)."""

    def vec(v: np.ndarray) -> str:
        return ", ".join(f"{x:.4g}" for x in np.asarray(v).reshape(-1))

    alarms = f", alarms: {', '.join(tick.alarms)}" if tick.alarms else ""
    failing = f", faults: {', '.join(faults)}" if faults else ""
    return (
        f"{tick.mode}: t = {tick.t:g} {unit}, r = {vec(tick.r)}, y = {vec(tick.y)}, "
        f"u = {vec(tick.u_applied)}, {tick.overruns} skipped{alarms}{failing}"
    )


def make_clock(speed: float | None) -> Clock:
    return MonotonicClock() if speed is None or speed == 1.0 else ScaledClock(speed)


class _Signals:
    """SIGTERM/SIGINT set the stop flag; a second one interrupts the stopping itself."""

    def __init__(self, stop: threading.Event) -> None:
        self.stop = stop
        self.name: str | None = None

    def handle(self, signum: int, frame: FrameType | None) -> None:
        if self.stop.is_set():
            raise KeyboardInterrupt
        self.name = signal.Signals(signum).name
        self.stop.set()

    @contextmanager
    def installed(self) -> Iterator[None]:
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {s: signal.signal(s, self.handle) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


@dataclass
class Composed:
    """One loop as `chamber run` composes it, before anything runs."""

    built: app.Built
    parts: app.ServiceParts
    scenario: app.Scenario | None
    driver: Driver
    loop: Loop


def compose(
    cfg: LoopConfig,
    source: str,
    *,
    clock: Clock,
    decision: StartDecision | None = None,
    stop: StopSignal | None = None,
    on_tick: Callable[[Tick], None] | None = None,
    on_event: Callable[[str, Mapping[str, Any]], None] | None = None,
    wrap_driver: Callable[[Driver], Driver] | None = None,
) -> Composed:
    """The file's loop: model, controllers, driver, safety, programs, set-point limits.

    ``decision`` is the power-fail decision (chamber.runtime.state); without one the loop starts
    in the configured start mode. ``wrap_driver`` puts an adapter around the driver (a
    benchmark's timing probe). The one place the service's loop is put together: the
    service, its tests and the benchmarks all go through here.
    """
    built = app.build(cfg, source)
    scenario = app.build_scenario(cfg, built, source) if cfg.scenario is not None else None
    p = built.model.n_outputs
    y_rest = built.y0.copy()
    setpoint: Callable[[float], np.ndarray] = (
        scenario.setpoint.at if scenario is not None else (lambda t: y_rest)
    )
    parts = app.build_service(cfg, built, source)
    programs = build_programs(cfg, p, source)
    limiter = rate_limit(cfg, np.asarray(setpoint(0.0), dtype=float), source)
    if decision is None:
        decision = decide_start(None, cfg.service.start_mode, PowerFailPolicy())
    start_alarm = decision.alarm
    if decision.mode == "safe" and start_alarm is None:
        start_alarm = "the service restarted while SAFE; reset the alarm to resume"
    from chamber.compose import drivers as hardware  # the one driver factory; drivers load lazily

    device = hardware.make_driver(cfg, built, parts, scenario, source)
    driver = device if wrap_driver is None else wrap_driver(device)
    loop = Loop(
        driver=driver,
        controller=built.controller,
        clock=clock,
        ts=cfg.sample_time,
        seconds_per_unit=cfg.seconds_per_unit,
        u_min=built.u_min,
        u_max=built.u_max,
        u_safe=parts.u_safe,
        setpoint=setpoint,
        stop=stop,
        on_tick=on_tick,
        truth=getattr(device, "true_output", None),
        controllers=parts.controllers,
        safety=Safety(parts.safety, p),
        max_overruns=cfg.service.max_overruns,
        start_mode=State(decision.mode) if decision.mode != "safe" else State.MONITOR,
        start_alarm=start_alarm,
        restored=decision.restored,
        rate_limit=limiter,
        programs=programs,
        max_bad_readings=cfg.safety.max_bad_readings,
        hold_first=scenario is None,
        on_event=on_event,
    )
    return Composed(built, parts, scenario, driver, loop)


@dataclass
class Checked:
    """A loop that passed every check `chamber run` makes before it opens anything."""

    opts: RunOptions
    store: StateStore | None
    decision: StartDecision
    comp: Composed


def check(
    cfg: LoopConfig,
    source: str,
    args: argparse.Namespace,
    demo: bool = False,
    *,
    clock: Clock | None = None,
    stop: StopSignal | None = None,
    on_tick: Callable[[Tick], None] | None = None,
    on_event: Callable[[str, Mapping[str, Any]], None] | None = None,
    telemetry: bool = True,
) -> Checked:
    """Every check `run` makes before it opens anything, and the loop it composes.

    The flags (``options``), the saved state and the power-fail decision (read, never
    written), the loop (``compose``: model, controllers, programs, set-point limits,
    safety, the driver built but not opened) and what the service will write to or
    listen on (chamber.service.startup.check_outputs). `chamber check-config` is this call with
    a virtual clock and nothing after it, so the two cannot disagree. Raises a one-line
    ConfigError; prints nothing (the state file's warning is ``store.warning``).
    """
    opts = options(cfg, args, demo, source)
    store = None if cfg.service.state_file is None else StateStore(cfg.service.state_file)
    policy = PowerFailPolicy(
        cfg.service.power_fail.policy, cfg.service.power_fail.max_outage * cfg.seconds_per_unit
    )
    decision = decide_start(None if store is None else store.load(), cfg.service.start_mode, policy)
    clock = make_clock(opts.speed) if clock is None else clock
    comp = compose(
        cfg, source, clock=clock, decision=decision, stop=stop, on_tick=on_tick, on_event=on_event
    )
    startup.check_outputs(cfg, opts, source, telemetry=telemetry)
    return Checked(opts, store, decision, comp)


def check_config(
    cfg: LoopConfig, source: str, args: argparse.Namespace, *, probe: bool = False
) -> list[str]:
    """`chamber check-config`: ``check`` on a virtual clock, and with ``probe`` the
    driver's one-line probe (chamber.service.startup.probe). The lines to print."""
    comp = check(cfg, source, args, clock=VirtualClock()).comp
    built, parts = comp.built, comp.parts
    lines = [
        f"{source}: ok ({cfg.controller.type}, {built.model.n_outputs} output(s) x "
        f"{built.model.n_inputs} input(s), {cfg.driver.type} driver "
        f"{type(comp.driver).__name__}, controllers: {', '.join(parts.controllers)})"
    ]
    if probe:
        lines.append(f"{source}: probe: {startup.probe(cfg, comp.driver, source)}")
    return lines


# What each runtime fault costs, said with its warning lines (chamber.runtime.health).
FAULT_EFFECTS = {
    "telemetry.zenoh": "no telemetry, status or operator commands over zenoh until it clears",
    "telemetry.mcap": "the MCAP log misses what comes meanwhile",
    "telemetry.queue": "telemetry items are being lost",
    "service.state_file": "power-fail recovery is off until it clears",
    "service.log_dir": "the CSV tick log misses these ticks",
}


def run(
    cfg: LoopConfig,
    source: str,
    args: argparse.Namespace,
    demo: bool = False,
    *,
    clock: Clock | None = None,
    out: TextIO | None = None,
    err: TextIO | None = None,
    stop: threading.Event | None = None,
    telemetry: bool = True,
    fault_clock: Callable[[], float] | None = None,
) -> int:
    """Run the loop the file describes; 0 when it ends or is stopped, 1 on a fault.

    ``clock``, ``out``, ``err`` and ``stop`` are for tests (a VirtualClock runs the
    whole thing at once); by default: the wall clock at --speed, stdout, stderr.
    ``fault_clock`` times the repeats of runtime-fault warnings (monotonic wall time by
    default; a test passes its own).
    """
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    stop = threading.Event() if stop is None else stop
    loop_ref: list[Loop] = []
    bus_ref: list[Bus] = []

    def on_event(kind: str, data: Mapping[str, Any]) -> None:
        if bus_ref:
            bus_ref[0].submit(Item("event", data={"kind": kind, "data": dict(data)}))

    ready = False
    log_failing = False

    def on_tick(tick: Tick) -> None:
        nonlocal ready, log_failing
        if log is not None:
            # A full disk under the CSV log is a fault to report, never a stopped loop.
            try:
                log(tick)
            except OSError as exc:
                log_failing = True
                health.set("service.log_dir", f"{log.path}: {exc.strerror or exc}")
            else:
                if log_failing:
                    log_failing = False
                    health.set("service.log_dir", None)
        printer(tick)
        # Stamped here, once: every sink puts the same wall time on the tick.
        bus_ref[0].submit(Item("tick", tick, data={"wall_time": time.time()}))
        if writer is not None:
            writer.submit(persisted(False))
        if not ready:
            ready = notifier.ready() or not notifier.enabled
        notifier.status(status_line(tick, cfg.time_unit, health.sources()))
        gate.tick_completed(time.monotonic())

    checked = check(
        cfg,
        source,
        args,
        demo,
        clock=clock,
        stop=stop,
        on_tick=on_tick,
        on_event=on_event,
        telemetry=telemetry,
    )
    opts, store, comp = checked.opts, checked.store, checked.comp
    if store is not None and store.warning:
        err.write(f"chamber: {store.warning}\n")
    built, parts, loop = comp.built, comp.parts, comp.loop
    loop_ref.append(loop)
    who = f"chamber: {opts.chamber_id}"

    say_lock = threading.Lock()

    def say(line: str) -> None:
        with say_lock:
            err.write(f"{who}: {line}\n")
            err.flush()

    def faults_changed(active: list[dict[str, Any]]) -> None:
        if bus_ref:
            bus_ref[0].submit(Item("status", data={"faults": active}))
            bus_ref[0].submit(Item("event", data={"kind": "faults", "data": {"active": active}}))

    health = Health(
        say,
        effects=FAULT_EFFECTS,
        clock=time.monotonic if fault_clock is None else fault_clock,
        on_change=faults_changed,
    )
    p, m = built.model.n_outputs, built.model.n_inputs
    printer = TickPrinter(
        out,
        n_outputs=p,
        n_inputs=m,
        ts=cfg.sample_time,
        time_unit=cfg.time_unit,
        u_min=built.u_min,
        u_max=built.u_max,
    )
    log: TickLog | None = None
    writer: StateWriter | None = None
    bus: Bus | None = None
    dash: DemoDashboard | None = None
    signals = _Signals(stop)
    summary = None
    ran = False
    notifier = Notifier()
    gate = WatchdogGate(notifier)

    def persisted(clean: bool) -> dict[str, object]:
        return dict(loop.persistent_state(), wall_time=time.time(), clean_exit=clean)

    # The device first: no file, session or thread exists yet, so a failed open leaves nothing
    # behind; from here on the `finally` below makes the outputs safe and closes it.
    try:
        loop.open()
    except DriverFault as exc:
        loop.close()
        return startup.open_failed(cfg, source, exc, err)
    except BaseException:
        loop.close()
        raise

    try:
        if opts.log_dir is not None:
            try:
                opts.log_dir.mkdir(parents=True, exist_ok=True)
                log = TickLog.create(opts.log_dir, opts.chamber_id, p, m)
            except OSError as exc:
                problem = f"cannot write a log in {str(opts.log_dir)!r}: {exc.strerror or exc}"
                raise _log_dir_error(opts.log_dir_from, source, problem) from None
        if store is not None:
            writer = StateWriter(
                store, report=lambda problem: health.set("service.state_file", problem)
            )

        # systemd (Type=notify): READY=1 after the first completed tick, one STATUS= line
        # a tick, and the watchdog petted by completed ticks only, on the wall clock.
        tick_wall_s = cfg.sample_time * cfg.seconds_per_unit / (opts.speed or 1.0)
        if not gate.covers_period(tick_wall_s):
            err.write(
                f"{who}: warning: a tick every {tick_wall_s:g} s is more than half the "
                f"systemd watchdog ({gate.interval_s:g} s); raise WatchdogSec\n"
            )

        meta = records.Meta(
            opts.chamber_id,
            cfg.time_unit,
            cfg.sample_time,
            tuple(parts.channel_names),
            tuple(parts.actuator_names),
            tuple(c.unit for c in cfg.channels) or ("",) * p,
        )
        body = config_body(cfg, source, built, parts)
        bus = make_bus(cfg, opts, meta, body, loop_ref, telemetry, health)
        bus_ref.append(bus)
        bus.start()
        if demo and telemetry and cfg.telemetry.zenoh and dashboard_kind(args) != "off":
            dash = DemoDashboard(
                dashboard_kind(args), opts.chamber_id, cfg.telemetry.listen[0], err
            )
        # Handlers go in before the first line is printed: from then on a signal stops
        # the run the clean way, whatever it is doing.
        with signals.installed():
            if demo:
                for line in banner(
                    cfg,
                    source,
                    chamber_id=opts.chamber_id,
                    speed=DEMO_SPEED if opts.speed is None else opts.speed,
                    duration=opts.duration,
                    duration_from=opts.duration_from,
                    log_path=None if log is None else str(log.path.parent),
                    design=built.design,
                ):
                    out.write(line + "\n")
            elif log is not None:
                err.write(f"{who}: logging to {log.path}\n")
            printer.write_header()
            ran = True
            summary = loop.run(opts.duration)
    except LoopFault as exc:
        err.write(f"{who}: stopped: {exc}; outputs safe\n")
        return 1
    except BrokenPipeError:
        # The reader went away (`chamber demo | head`): the loop has made the outputs
        # safe; silence the interpreter's last flush of the dead pipe.
        if out is sys.stdout:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        return 0
    finally:
        if not ran:
            loop.close()  # opened above, never run: outputs safe, the driver closed
        notifier.stopping()
        notifier.close()
        if bus is not None:
            bus.close()
        if dash is not None:
            dash.close()
        if log is not None:
            log.close()
        if writer is not None:
            # A clean stop: the next start follows the start mode, not the power-fail
            # policy. A start that failed is no clean stop: the saved state stays as it was.
            writer.close(persisted(True) if summary is not None else None)

    assert summary is not None and bus is not None
    unit = cfg.time_unit
    at = "" if summary.last is None else f" at t = {summary.last.t:g} {unit}"
    how = f"stopped by {signals.name}" if summary.reason == "stopped" else "done"
    if summary.reason == "stopped" and signals.name is None:
        how = "stopped"
    alarms = ""
    if summary.alarms:
        first = summary.alarms[0]
        alarms = f"; SAFE since t = {first.t:g} {unit}: " + "; ".join(
            f"{a.code}: {a.message}" for a in summary.alarms
        )
    mcap = next((x for x in bus.sinks if isinstance(x, McapSink)), None)
    if mcap is not None and mcap.files:
        err.write(f"{who}: MCAP log: {', '.join(str(f) for f in mcap.files)}\n")
    dropped = f", {bus.dropped} telemetry items dropped" if bus.dropped else ""
    failing = health.sources()
    still = f"; still failing: {', '.join(failing)}" if failing else ""
    err.write(
        f"{who}: {how}{at} ({summary.ticks} ticks, {summary.overruns} skipped{dropped})"
        f"{alarms}{still}; outputs safe\n"
    )
    err.flush()
    return 1 if summary.alarms else 0


__all__ = [
    "DEMO_SPEED",
    "Checked",
    "RunOptions",
    "check",
    "check_config",
    "make_clock",
    "options",
    "run",
]
