"""`python -m bench telemetry`: what a tick costs each telemetry sink, and how fast and how
completely it reaches a zenoh subscriber on loopback.

    python -m bench telemetry                  the three parts below
    python -m bench telemetry --seconds 20     the fleet run's length (BENCH_TELEMETRY_SECONDS)
    python -m bench telemetry --records 5000 --samples 2000 --chambers 100

Ticks are real: deploy/emulated.toml's loop (scenario noise on), composed as ``chamber run``
does, on a VirtualClock (part 1) or on a ScaledClock at 100 Hz (part 2). Every session is on
127.0.0.1, on a port found free by binding port 0, with multicast scouting off; every
subscriber, and every publisher of part 3, is a separate process (``python -m
bench.telemetry subscribe|publish``), killed in a ``finally`` whatever happens.

1. Sink cost (µs a tick): ``write()`` of ZenohSink (peer on loopback, no subscriber, then
   one subscriber process attached), McapSink (a temporary directory, fsync off) and the
   console TickPrinter (to /dev/null; it runs on the loop thread, the others on the bus
   thread), one write every 0.5 ms over ``--records`` ticks. Sparser writes find colder
   caches and cost more (about twice as much at one every 5 ms on a 2-CPU VM), so these
   are lower bounds for a 12 s tick. Then the payload's pieces, back to back:
   records.telemetry's dict, the zenoh sink's JSON encoding, the MCAP sink's protobuf
   encoding, a zenoh put. Last, zenoh + MCAP together per tick as the service's bus runs
   them, in three variants that take turns tick by tick on the same two sinks (class
   ``Variants``): each sink building records.telemetry itself (now); the dict built once
   per tick and shared; and that with the zenoh sink's JSON encoder trying plain
   ``json.dumps`` before its value-cleaning walk.
2. Latency, tick to a remote subscriber: the loop at 100 Hz, ``on_tick`` stamps the wall
   clock and submits to the real Bus + ZenohSink (peer, listening); a client process
   subscribed to chamber/<id>/telemetry stamps each sample on arrival. Shown: arrival −
   submit (the whole path), arrival − the payload's wall_time (which the sink stamps when
   it builds the payload on the bus thread) and their difference (queue and build).
3. Fleet: chamber.telemetry.zenoh.router's Router in this process (user/password auth and its access
   control: the chambers are role ``service``, the subscriber ``viewer``); ``--chambers``
   ZenohSinks in client mode, 50 to a process, chamber/bench<N>/telemetry at 10 Hz with
   k as the sequence number (status heartbeats, queryables and liveliness tokens as in the
   service); one subscriber process on chamber/*/telemetry counting per-chamber sequence
   gaps. After a 2 s warm-up (while the subscription reaches every publisher; not
   counted) the run lasts ``--seconds``; sent, received, lost and latency (arrival − the
   payload's wall_time, stamped in write()) are over that window.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import itertools
import json
import math
import os
import queue
import secrets
import select
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from chamber.compose import app
from chamber.config import LoopConfig, load
from chamber.runtime.clock import Clock, ScaledClock, VirtualClock
from chamber.runtime.loop import Loop, Tick
from chamber.service import run as service
from chamber.service.console import TickPrinter
from chamber.telemetry import records
from chamber.telemetry.bus import Bus, Item
from chamber.telemetry.mcap import codec as mcap_sink
from chamber.telemetry.mcap.writer import McapSink
from chamber.telemetry.zenoh import router
from chamber.telemetry.zenoh import session as zenoh_session
from chamber.telemetry.zenoh import sink as zenoh_sink
from chamber.telemetry.zenoh.sink import ZenohSink

__all__ = ["bench_telemetry", "take_options"]

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "deploy" / "emulated.toml"

DEFAULT_RECORDS = 5000
DEFAULT_SAMPLES = 2000
DEFAULT_CHAMBERS = 100
DEFAULT_SECONDS = 20.0
WRITE_PERIOD_S = 0.0005  # part 1: one write every 0.5 ms
E2E_RATE_HZ = 100.0  # part 2
E2E_WARMUP = 50  # part 2: ticks before the measured ones
FLEET_RATE_HZ = 10.0  # part 3
FLEET_WARMUP_S = 2.0
CHAMBERS_PER_PROCESS = 50
START_TIMEOUT_S = 60.0  # a child that is not ready by then has failed
CHILD_MAX_S = 600.0  # no child outlives this, whatever its parent does


@dataclass(frozen=True)
class Options:
    records: int
    samples: int
    chambers: int
    seconds: float


def _env_seconds() -> float:
    raw = os.environ.get("BENCH_TELEMETRY_SECONDS", "")
    return float(raw) if raw.strip() else DEFAULT_SECONDS


_options: Options | None = None


def take_options(argv: list[str]) -> list[str]:
    """Take this benchmark's options out of ``argv``; the benchmark names are left."""
    global _options
    p = argparse.ArgumentParser(prog="python -m bench telemetry", add_help=False)
    p.allow_abbrev = False
    p.add_argument("--records", type=int, default=DEFAULT_RECORDS, help="part 1: ticks")
    p.add_argument("--samples", type=int, default=DEFAULT_SAMPLES, help="part 2: ticks")
    p.add_argument("--chambers", type=int, default=DEFAULT_CHAMBERS, help="part 3")
    p.add_argument("--seconds", type=float, default=None, help="part 3: measured seconds")
    ns, rest = p.parse_known_args(argv)
    seconds = ns.seconds if ns.seconds is not None else _env_seconds()
    if ns.records < 10 or ns.samples < 10 or ns.chambers < 1:
        raise SystemExit("bench telemetry: --records, --samples >= 10 and --chambers >= 1")
    if not (math.isfinite(seconds) and 1.0 <= seconds <= CHILD_MAX_S / 2):
        raise SystemExit(f"bench telemetry: --seconds must be in [1, {CHILD_MAX_S / 2:g}]")
    _options = Options(ns.records, ns.samples, ns.chambers, seconds)
    return rest


# --------------------------------------------------------------------------- the chamber


@dataclass(frozen=True)
class Chamber:
    cfg: LoopConfig
    meta: records.Meta
    body: dict[str, Any]  # the config payload
    u_min: np.ndarray
    u_max: np.ndarray


def chamber(chamber_id: str | None = None) -> Chamber:
    cfg = load(CONFIG)
    src = str(CONFIG)
    built = app.build(cfg, src)
    parts = app.build_service(cfg, built, src)
    p = built.model.n_outputs
    meta = records.Meta(
        chamber_id or cfg.service.id,
        cfg.time_unit,
        cfg.sample_time,
        tuple(parts.channel_names),
        tuple(parts.actuator_names),
        tuple(c.unit for c in cfg.channels) or ("",) * p,
    )
    body = service.config_body(cfg, src, built, parts)
    return Chamber(cfg, meta, body, built.u_min, built.u_max)


def make_loop(cfg: LoopConfig, clock: Clock, on_tick: Callable[[Tick], None], **kw: Any) -> Loop:
    """deploy/emulated.toml's loop, composed as `chamber run` composes it."""
    return service.compose(cfg, str(CONFIG), clock=clock, on_tick=on_tick, **kw).loop


def real_ticks(cfg: LoopConfig, n: int) -> list[Tick]:
    """Ticks k = 0 .. n-1 of the loop on a VirtualClock (at once)."""
    ticks: list[Tick] = []
    make_loop(cfg, VirtualClock(), ticks.append).run((n - 1) * cfg.sample_time)
    if len(ticks) < n:
        raise RuntimeError(f"bench telemetry: the loop gave {len(ticks)} of {n} ticks")
    return ticks[:n]


# --------------------------------------------------------------------------- helpers


def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def figures(x: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    a = np.asarray(x, dtype=float)
    return float(np.median(a)), float(np.percentile(a, 99)), float(a.max())


def row(label: str, x: Sequence[float] | np.ndarray, note: str = "", width: int = 46) -> None:
    med, p99, mx = figures(x)
    print(f"  {label:<{width}}{med:9.2f}{p99:9.2f}{mx:10.2f}  {note}".rstrip())


def paced(n: int, period_s: float) -> Iterator[int]:
    """0 .. n-1, each at its absolute deadline (no bursts to catch up: late is late)."""
    t0 = time.perf_counter()
    for i in range(n):
        delay = t0 + i * period_s - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        yield i


def timed_writes(write: Callable[[Item], object], items: Sequence[Item]) -> list[float]:
    """µs of each write, one every WRITE_PERIOD_S."""
    clock = time.perf_counter_ns
    out: list[float] = []
    for i in paced(len(items), WRITE_PERIOD_S):
        t0 = clock()
        write(items[i])
        out.append((clock() - t0) / 1e3)
    return out


def per_call_us(fn: Callable[[Any], object], args: Sequence[Any], passes: int = 3) -> list[float]:
    """µs of each call fn(a) for a in args, back to back, after a warm-up pass."""
    clock = time.perf_counter_ns
    for a in args[:500]:
        fn(a)
    out: list[float] = []
    for _ in range(passes):
        for a in args:
            t0 = clock()
            fn(a)
            out.append((clock() - t0) / 1e3)
    return out


VARIANTS = ("now", "built once", "built once + fast JSON")


class Variants:
    """records.telemetry and the zenoh sink's encoder behind switches, so that variants run
    on the same sinks, tick by tick in turn (no order or warm-up bias between them).

    ``shared``: records.telemetry is a per-tick memo: built once, and each caller gets a
    copy with its own wall_time, as a bus that built the payload once per tick would do.
    ``fast_json``: the encoder tries json.dumps(allow_nan=False) first and walks the value
    (``_clean``) only when that raises (a NaN, a numpy int or bool, an unknown type).
    """

    def __init__(self) -> None:
        self.shared = False
        self.fast_json = False
        self._telemetry = records.telemetry
        self._dumps: Callable[[Any], bytes] | None = getattr(zenoh_sink, "_dumps", None)
        self._last: list[Any] = [None, None, None]  # tick, meta, payload

    @property
    def names(self) -> tuple[str, ...]:
        return VARIANTS if self._dumps is not None else VARIANTS[:2]

    def select(self, name: str) -> None:
        self.shared = name != "now"
        self.fast_json = name == "built once + fast JSON"
        self._last[:] = [None, None, None]  # a new tick for this variant

    def telemetry(
        self, tick: Tick, meta: records.Meta, wall_time: float | None = None
    ) -> dict[str, Any]:
        if not self.shared:
            return self._telemetry(tick, meta, wall_time)
        last = self._last
        if last[0] is not tick or last[1] is not meta:
            last[:] = [tick, meta, self._telemetry(tick, meta, 0.0)]
        out = dict(last[2])
        out["wall_time"] = time.time() if wall_time is None else wall_time
        return out

    def dumps(self, obj: Any) -> bytes:
        assert self._dumps is not None
        if self.fast_json:
            try:
                return json.dumps(obj, allow_nan=False).encode("utf-8")
            except (TypeError, ValueError):
                pass
        return self._dumps(obj)

    def __enter__(self) -> Variants:
        records.telemetry = self.telemetry  # type: ignore[assignment]
        if self._dumps is not None:
            zenoh_sink._dumps = self.dumps  # type: ignore[attr-defined]
        return self

    def __exit__(self, *exc: object) -> None:
        records.telemetry = self._telemetry  # type: ignore[assignment]
        if self._dumps is not None:
            zenoh_sink._dumps = self._dumps  # type: ignore[attr-defined]


class Child:
    """``python -m bench.telemetry ARGS``: lines from its stdout, text to its stdin."""

    def __init__(self, name: str, args: Sequence[str]) -> None:
        self.name = name
        self._err = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.telemetry", *args],
            cwd=ROOT,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._err,
            text=True,
            bufsize=1,
        )
        self._lines: queue.Queue[str | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put(None)

    def stderr_tail(self) -> str:
        self._err.seek(0)
        text = self._err.read().decode("utf-8", "replace").strip().splitlines()
        return " | ".join(text[-5:]) or "(no stderr)"

    def expect(self, word: str, timeout_s: float) -> str:
        """The rest of the next line that starts with ``word``."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self._lines.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise RuntimeError(f"{self.name}: no {word!r} in {timeout_s:g} s") from None
            if line is None:
                raise RuntimeError(f"{self.name} exited: {self.stderr_tail()}")
            if line.startswith(word):
                return line[len(word) :].strip()

    def send(self, text: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=5.0)
        for f in (self.proc.stdin, self.proc.stdout):
            with contextlib.suppress(OSError):
                if f is not None:
                    f.close()
        self._reader.join(timeout=1.0)
        self._err.close()


@contextlib.contextmanager
def children() -> Iterator[list[Child]]:
    started: list[Child] = []
    try:
        yield started
    finally:
        for c in started:
            c.kill()


def subscriber_args(connect: str, key: str, auth: tuple[str, str] | None = None) -> list[str]:
    args = ["subscribe", "--connect", connect, "--key", key]
    if auth is not None:
        args += ["--user", auth[0], "--password-file", auth[1]]
    return args


# --------------------------------------------------------------------------- part 1


def bench_sinks(ch: Chamber, ticks: list[Tick]) -> None:
    n = len(ticks)
    items = [Item("tick", t) for t in ticks]
    print(
        f"1. Sink cost per tick, us ({n} ticks of {CONFIG.name}; pieces back to back, "
        f"writes one every {WRITE_PERIOD_S * 1e3:g} ms)"
    )
    print(f"  {'':<46}{'median':>9}{'p99':>9}{'max':>10}")
    payloads, dumps = _encoding_rows(ch, ticks)
    with tempfile.TemporaryDirectory(prefix="bench-telemetry-") as tmp:
        _zenoh_rows(ch, items)
        _mcap_row(ch, items, tmp)
        _printer_row(ch, items)
        _pair_rows(ch, items, payloads, dumps, tmp)


def _encoding_rows(
    ch: Chamber, ticks: list[Tick]
) -> tuple[list[dict[str, Any]], Callable[[Mapping[str, Any]], bytes] | None]:
    """The pieces of a tick's telemetry: the dict, its JSON, its protobuf, a bare put."""
    meta = ch.meta

    row("records.telemetry() (the dict)", per_call_us(lambda t: records.telemetry(t, meta), ticks))
    payloads = [records.telemetry(t, meta) for t in ticks]
    dumps = getattr(zenoh_sink, "_dumps", None)  # the sink's own encoder, while it has one
    if dumps is not None:
        row("  its JSON, as ZenohSink encodes it (_dumps)", per_call_us(dumps, payloads))
    row(
        "  its JSON, json.dumps(allow_nan=False) alone",
        per_call_us(lambda d: json.dumps(d, allow_nan=False).encode(), payloads),
    )
    row("  its protobuf, mcap_sink.encode_tick", per_call_us(mcap_sink.encode_tick, payloads))
    session = zenoh_session.open_session(mode="peer", listen=[free_endpoint()])
    pub = None
    try:
        pub = session.declare_publisher(
            "chamber/bench-put/telemetry",
            encoding=zenoh_sink.JSON,
            congestion_control=zenoh.CongestionControl.DROP,
        )
        encoded = [json.dumps(d, allow_nan=False).encode() for d in payloads]
        row("  its zenoh put(), no subscriber", per_call_us(pub.put, encoded))
    finally:
        zenoh_session.close_quietly(pub, session)
    return payloads, dumps


def _zenoh_rows(ch: Chamber, items: list[Item]) -> None:
    """ZenohSink.write without and with a subscriber process."""
    meta, n = ch.meta, len(items)
    endpoint = free_endpoint()
    sink = ZenohSink(meta, listen=[endpoint], config_payload=ch.body)
    sink.open()
    try:
        for it_ in items[:500]:
            sink.write(it_)
        row("ZenohSink.write, peer, no subscriber", timed_writes(sink.write, items))
        with children() as kids:
            sub = Child("subscriber", subscriber_args(endpoint, sink.key("telemetry")))
            kids.append(sub)
            sub.expect("ready", START_TIMEOUT_S)
            time.sleep(0.5)  # the subscription reaches the sink's session
            for it_ in items[:500]:
                sink.write(it_)
            time.sleep(0.2)
            costs = timed_writes(sink.write, items)
            time.sleep(0.5)
            sub.send("stop")
            got = json.loads(sub.expect("result", 60.0))["samples"]
        row(
            "ZenohSink.write, peer, 1 subscriber process",
            costs,
            f"{len(got)} of {500 + n} written arrived",
        )
    finally:
        sink.close()


def _mcap_row(ch: Chamber, items: list[Item], tmp: str) -> None:
    meta = ch.meta
    mcap = McapSink(tmp, meta.chamber_id, meta, rotate_mb=64.0, config_payload=ch.body)
    mcap.open()
    try:
        for it_ in items[:500]:
            mcap.write(it_)
        row("McapSink.write, temp dir, fsync off", timed_writes(mcap.write, items))
    finally:
        mcap.close()


def _printer_row(ch: Chamber, items: list[Item]) -> None:
    meta = ch.meta
    with open(os.devnull, "w", encoding="utf-8") as devnull:
        printer = TickPrinter(
            devnull,
            n_outputs=len(meta.channels),
            n_inputs=len(meta.actuators),
            ts=meta.ts,
            time_unit=meta.time_unit,
            u_min=ch.u_min,
            u_max=ch.u_max,
        )
        row(
            "TickPrinter, /dev/null (on the loop thread)",
            timed_writes(lambda item: printer(item.tick), items),  # type: ignore[arg-type]
        )


def _pair_rows(
    ch: Chamber,
    items: list[Item],
    payloads: list[dict[str, Any]],
    dumps: Callable[[Mapping[str, Any]], bytes] | None,
    tmp: str,
) -> None:
    """zenoh + MCAP per tick, as the service's bus runs them, in every variant."""
    meta, n = ch.meta, len(items)
    # zenoh + MCAP per tick, as the service's bus runs them (zenoh first); the
    # variants take turns on every tick, in a rotating order.
    zs = ZenohSink(meta, listen=[free_endpoint()], config_payload=ch.body)
    ms = McapSink(Path(tmp) / "pair", meta.chamber_id, meta, config_payload=ch.body)
    zs.open()
    ms.open()
    clock = time.perf_counter_ns
    try:
        with Variants() as var:
            names = var.names
            cost: dict[str, list[float]] = {name: [] for name in names}
            for i in paced(len(names) * (n + 500), WRITE_PERIOD_S):
                r, j = divmod(i, len(names))
                name = names[(j + r) % len(names)]
                item = items[(r - 500) % n]
                var.select(name)
                t0 = clock()
                zs.write(item)
                ms.write(item)
                if r >= 500:  # the first 500 rounds warm up
                    cost[name].append((clock() - t0) / 1e3)
            var.select(names[-1])
            same = sum(var.dumps(d) == dumps(d) for d in payloads) if dumps else 0
    finally:
        zs.close()
        ms.close()
    base = statistics.median(cost["now"])
    for name in names:
        med = statistics.median(cost[name])
        note = "" if name == "now" else f"median {med - base:+.1f} us vs now"
        if name == "built once + fast JSON":
            note += f"; same bytes for {same} of {n} payloads"
        row(f"zenoh + MCAP a tick: {name}", cost[name], note)
    saved = base - statistics.median(cost["built once"])
    print(
        f"  -> building the dict once per tick saves {saved:.1f} us of {base:.1f} "
        f"({100.0 * saved / base:.0f} %) a tick on the bus thread; a tick lasts "
        f"{ch.cfg.sample_time * ch.cfg.seconds_per_unit:g} s"
    )


# --------------------------------------------------------------------------- part 2


def bench_latency(ch: Chamber, samples: int) -> None:
    cfg = ch.cfg
    speed = cfg.sample_time * cfg.seconds_per_unit * E2E_RATE_HZ
    total = E2E_WARMUP + samples
    print(
        f"2. Tick to remote subscriber, ms ({samples} ticks at {E2E_RATE_HZ:g} Hz after "
        f"{E2E_WARMUP} warm-up; loop -> Bus -> ZenohSink peer -> client process)"
    )
    endpoint = free_endpoint()
    sink = ZenohSink(ch.meta, listen=[endpoint], config_payload=ch.body)
    bus = Bus([sink])
    submitted: dict[int, float] = {}
    stop = threading.Event()
    with children() as kids:
        bus.start()
        try:
            if sink.error is not None:
                raise RuntimeError(sink.error)
            sub = Child("subscriber", subscriber_args(endpoint, sink.key("telemetry")))
            kids.append(sub)
            sub.expect("ready", START_TIMEOUT_S)
            time.sleep(0.5)

            def on_tick(tick: Tick) -> None:
                submitted[tick.k] = time.time()
                bus.submit(Item("tick", tick))

            loop = make_loop(cfg, ScaledClock(speed), on_tick, stop=stop)
            guard = threading.Timer(2.0 * total / E2E_RATE_HZ + 10.0, stop.set)
            guard.start()
            try:
                summary = loop.run((total - 1) * cfg.sample_time)
            finally:
                guard.cancel()
            time.sleep(0.5)
            sub.send("stop")
            got = json.loads(sub.expect("result", 60.0))["samples"]
        finally:
            bus.close()
    arrivals = {int(k): (recv, wall) for _id, k, recv, wall in got}
    measured = [k for k in sorted(submitted) if k >= E2E_WARMUP]
    whole, wire, queued = [], [], []
    for k in measured:
        if k in arrivals:
            recv, wall = arrivals[k]
            whole.append((recv - submitted[k]) * 1e3)
            wire.append((recv - wall) * 1e3)
            queued.append((wall - submitted[k]) * 1e3)
    print(f"  {'':<46}{'median':>9}{'p99':>9}{'max':>10}")
    lost = len(measured) - len(whole)
    if whole:
        row("submit -> arrival (the whole path)", whole, f"received {len(whole)}, lost {lost}")
        row("wall_time -> arrival (zenoh + subscriber)", wire)
        row("submit -> wall_time (bus queue + build)", queued)
    else:
        print(f"  nothing arrived of {len(measured)} ticks")
    print(
        f"  loop: {summary.ticks} ticks, {summary.overruns} skipped, bus dropped "
        f"{bus.dropped}, sink errors {bus.stats[0].errors}"
    )


# --------------------------------------------------------------------------- part 3

ROUTER_TOML = """
listen = ["{endpoint}"]

[users]
bench-service = {{ password_file = "service.password" }}
bench-viewer = {{ password_file = "viewer.password" }}

[roles]
service = ["bench-service"]
viewer = ["bench-viewer"]
"""


def bench_fleet(n_chambers: int, seconds: float) -> None:
    n_procs = math.ceil(n_chambers / CHAMBERS_PER_PROCESS)
    warmup = round(FLEET_WARMUP_S * FLEET_RATE_HZ)
    print(
        f"3. Fleet: {n_chambers} chambers at {FLEET_RATE_HZ:g} Hz in {n_procs} process(es) "
        f"-> in-process router (auth + ACL) -> 1 subscriber process; {seconds:g} s after a "
        f"{FLEET_WARMUP_S:g} s warm-up"
    )
    with tempfile.TemporaryDirectory(prefix="bench-fleet-") as tmp:
        d = Path(tmp)
        for user in ("service", "viewer"):
            (d / f"{user}.password").write_text(secrets.token_hex(16) + "\n", encoding="utf-8")
        endpoint = free_endpoint()
        cfg = router.parse(ROUTER_TOML.format(endpoint=endpoint), "<bench fleet>", d)
        rt = router.Router(cfg)
        rt.start()
        try:
            with children() as kids:
                t_setup = time.monotonic()
                viewer = ("bench-viewer", str(d / "viewer.password"))
                sub = Child("subscriber", subscriber_args(endpoint, "chamber/*/telemetry", viewer))
                kids.append(sub)
                sub.expect("ready", START_TIMEOUT_S)
                pubs = []
                for i in range(n_procs):
                    first = i * CHAMBERS_PER_PROCESS
                    count = min(CHAMBERS_PER_PROCESS, n_chambers - first)
                    args = ["publish", "--connect", endpoint, "--user", "bench-service"]
                    args += ["--password-file", str(d / "service.password")]
                    args += ["--first", str(first), "--count", str(count)]
                    args += ["--total", str(n_chambers), "--seconds", repr(seconds)]
                    pubs.append(Child(f"publisher {i + 1}", args))
                    kids.append(pubs[-1])
                for p in pubs:
                    p.expect("ready", START_TIMEOUT_S + 2.0 * CHAMBERS_PER_PROCESS)
                setup_s = time.monotonic() - t_setup
                t0 = time.time() + 0.5
                for p in pubs:
                    p.send(f"go {t0!r}")
                results = [
                    json.loads(p.expect("result", FLEET_WARMUP_S + seconds + 60.0)) for p in pubs
                ]
                time.sleep(1.0)  # what is still on its way arrives
                sub.send("stop")
                got = json.loads(sub.expect("result", 120.0))["samples"]
        finally:
            rt.close()
    _fleet_report(results, got, warmup, setup_s)


def _fleet_report(
    results: list[dict[str, Any]], got: list[list[Any]], warmup: int, setup_s: float
) -> None:
    """What the fleet's publishers sent and its subscriber received: losses, gaps,
    duplicates, order, lag and latency after the warm-up."""
    sent: dict[str, int] = {}
    lag_ms: list[float] = []
    errors = 0
    for r in results:
        sent.update(r["sent"])
        lag_ms.append(r["lag_ms_max"])
        errors += r["errors"]
    per: dict[str, list[int]] = {cid: [] for cid in sent}
    latency: list[float] = []
    stray = 0
    for cid, k, recv, wall in got:
        if cid not in per:
            stray += 1
            continue
        if k >= warmup:
            per[cid].append(int(k))
            latency.append((recv - wall) * 1e3)
    n_sent = sum(sent.values())
    n_recv = sum(len(v) for v in per.values())
    gaps = dup = reordered = 0
    worst = ("", 0)
    for cid, ks in per.items():
        seen = set(ks)
        dup += len(ks) - len(seen)
        reordered += sum(1 for a, b in itertools.pairwise(ks) if b < a)
        expected = set(range(warmup, warmup + sent[cid]))
        missing = len(expected - seen)
        gaps += missing
        if missing > worst[1]:
            worst = (cid, missing)
    lost = n_sent - n_recv + dup
    print(
        f"  set-up {setup_s:.1f} s; sent {n_sent}, received {n_recv}, lost {lost} "
        f"({100.0 * lost / max(n_sent, 1):.3f} %; target 0); missing sequence numbers "
        f"{gaps} (worst chamber {worst[0] or '-'}: {worst[1]}), duplicates {dup}, "
        f"out of order {reordered}, write errors {errors}, others' samples {stray}"
    )
    print(f"  publishers' worst lag behind their schedule: {max(lag_ms):.1f} ms")
    if latency:
        print(f"  {'':<46}{'median':>9}{'p99':>9}{'max':>10}")
        row("latency, payload wall_time -> arrival, ms", latency)


# --------------------------------------------------------------------------- the bench


def bench_telemetry() -> None:
    opts = _options or Options(DEFAULT_RECORDS, DEFAULT_SAMPLES, DEFAULT_CHAMBERS, _env_seconds())
    ch = chamber()
    print(f"Telemetry: {CONFIG.name}, chamber {ch.meta.chamber_id}, {os.cpu_count()} CPUs")
    bench_sinks(ch, real_ticks(ch.cfg, opts.records))
    print()
    bench_latency(ch, opts.samples)
    print()
    bench_fleet(opts.chambers, opts.seconds)


# --------------------------------------------------------------------------- children


def _wait_line(deadline: float) -> str | None:
    """The next stdin line before ``deadline`` (monotonic); None at EOF or the deadline,
    or once the parent is gone."""
    parent = os.getppid()
    while time.monotonic() < deadline and os.getppid() == parent:
        ready, _, _ = select.select([sys.stdin], [], [], 0.2)
        if ready:
            line = sys.stdin.readline()
            return line.strip() if line else None
    return None


def _usrpwd(ns: argparse.Namespace) -> zenoh_session.UsrPwd | None:
    if ns.user is None:
        return None
    return zenoh_session.credentials(ns.user, ns.password_file)


def child_subscribe(ns: argparse.Namespace) -> int:
    """Subscribe; on "stop", print every sample as [id, k, arrival, wall_time]."""
    session = zenoh_session.open_session(mode="client", connect=[ns.connect], usrpwd=_usrpwd(ns))
    got: list[tuple[float, bytes]] = []
    now = time.time

    def on_sample(sample: Any) -> None:
        got.append((now(), sample.payload.to_bytes()))

    sub = session.declare_subscriber(ns.key, on_sample)
    try:
        print("ready", flush=True)
        deadline = time.monotonic() + CHILD_MAX_S
        while True:
            line = _wait_line(deadline)
            if line is None or line == "stop":
                break
        sub.undeclare()
        out = []
        for recv, raw in list(got):
            d = json.loads(raw)
            out.append([d.get("id"), d.get("k"), recv, d.get("wall_time")])
        print("result " + json.dumps({"samples": out}), flush=True)
    finally:
        zenoh_session.close_quietly(session)
    return 0


def child_publish(ns: argparse.Namespace) -> int:
    """ZenohSinks bench<first> .. bench<first+count-1>; on "go T0", each writes a tick
    every 1/FLEET_RATE_HZ s from T0 (staggered by chamber), k = 0, 1, ..."""
    auth = _usrpwd(ns)
    template = chamber()
    ticks = real_ticks(template.cfg, 600)
    ids = [f"bench{n}" for n in range(ns.first, ns.first + ns.count)]
    sinks: list[ZenohSink] = []

    def refuse(verb: str, value: Any) -> tuple[bool, str]:
        return False, "a benchmark chamber takes no commands"

    try:
        for cid in ids:
            meta = dataclasses.replace(template.meta, chamber_id=cid)
            sink = ZenohSink(
                meta,
                mode="client",
                listen=[],
                connect=[ns.connect],
                auth=auth,
                command_handler=refuse,
                config_payload=template.body,
            )
            sink.open()
            sinks.append(sink)
        print("ready", flush=True)
        line = _wait_line(time.monotonic() + CHILD_MAX_S)
        if line is None or not line.startswith("go "):
            return 1
        t0 = float(line[3:])
        period = 1.0 / FLEET_RATE_HZ
        rounds = round((FLEET_WARMUP_S + ns.seconds) * FLEET_RATE_HZ)
        offsets = [(ns.first + j) / ns.total * period for j in range(ns.count)]
        sent = [0] * ns.count
        errors = 0
        lag = 0.0
        ts = template.meta.ts
        warmup = round(FLEET_WARMUP_S * FLEET_RATE_HZ)
        hard_stop = t0 + 2.0 * (FLEET_WARMUP_S + ns.seconds) + 10.0
        for k in range(rounds):
            base = ticks[k % len(ticks)]
            if time.time() > hard_stop:
                break
            for j, sink in enumerate(sinks):
                due = t0 + k * period + offsets[j]
                delay = due - time.time()
                if delay > 0:
                    time.sleep(delay)
                else:
                    lag = max(lag, -delay)
                tick = dataclasses.replace(base, k=k, t=k * ts)
                try:
                    sink.write(Item("tick", tick))
                except Exception:
                    errors += 1
                else:
                    sent[j] += k >= warmup
        result = {
            "sent": dict(zip(ids, sent, strict=True)),
            "errors": errors,
            "lag_ms_max": lag * 1e3,
        }
        print("result " + json.dumps(result), flush=True)
    finally:
        for sink in sinks:
            with contextlib.suppress(Exception):
                sink.close()
    return 0


def child_main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.telemetry")
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("subscribe")
    s.add_argument("--connect", required=True)
    s.add_argument("--key", required=True)
    s.add_argument("--user")
    s.add_argument("--password-file")
    q = sub.add_parser("publish")
    q.add_argument("--connect", required=True)
    q.add_argument("--user")
    q.add_argument("--password-file")
    q.add_argument("--first", type=int, required=True)
    q.add_argument("--count", type=int, required=True)
    q.add_argument("--total", type=int, required=True)
    q.add_argument("--seconds", type=float, required=True)
    ns = p.parse_args(argv)
    return child_subscribe(ns) if ns.what == "subscribe" else child_publish(ns)


if __name__ == "__main__":
    raise SystemExit(child_main(sys.argv[1:]))
