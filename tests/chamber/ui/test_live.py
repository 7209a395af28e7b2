"""``chamber dashboard``: the live dashboard, fed from zenoh, as a process.

It runs against a zenoh session of the test's own on a free loopback port (``Publisher``:
the service's side, a config queryable and a publishing thread) or against the service's
own zenoh sink, and saves an .rrd that is read back (support.rrd): what arrived must be
exactly what was published.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import subprocess
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import zenoh
from rerun.chunk import RrdReader
from support import CHAMBER
from support.net import free_endpoint, free_port
from support.proc_lines import chamber_process
from support.rrd import Rrd, plant_ns, read_rrd
from support.telemetry_run import WALL0, Run

from chamber.telemetry import records
from chamber.telemetry.zenoh.sink import ZenohSink

PROC_TIMEOUT_S = 60.0


class Publisher:
    """The service's side of zenoh, played by the test: a peer listening on a free
    loopback port, a config queryable, and a thread publishing telemetry."""

    def __init__(self, run: Run, chamber_id: str) -> None:
        self.port = free_port()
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


@contextlib.contextmanager
def _dashboard(
    chamber_id: str, endpoint: str, out: Path, duration_s: float
) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """``chamber dashboard`` as a process, and the line it says it is subscribed with."""
    argv = ["dashboard", "--chamber", chamber_id, "--connect", endpoint, "--save", str(out)]
    with chamber_process(*argv, "--duration", str(duration_s), timeout_s=PROC_TIMEOUT_S) as proc:
        assert proc.stderr is not None
        ready = proc.stderr.readline()
        assert f"subscribed to chamber/{chamber_id}/**" in ready, ready
        yield proc, ready


def _saved(proc: subprocess.Popen[str], out: Path) -> Rrd:
    """The recording of a ``chamber dashboard`` process, once it has ended cleanly."""
    _, err = proc.communicate(timeout=PROC_TIMEOUT_S)
    assert proc.returncode == 0, err
    return read_rrd(out)


def _expect_measured(rrd: Rrd, sent: Mapping[int, tuple[float, float]], run: Run) -> None:
    """Enough samples arrived, each with its published value at its plant time; ``sent``
    maps k to the published (t, y)."""
    got = rrd.scalars("/temperature/measured")
    assert len(got) >= 20, f"{len(got)} of {len(sent)} samples arrived"
    for k, t_ns, _, y in got:
        assert (t_ns, y) == (plant_ns(sent[k][0], run.cfg), sent[k][1]), k


def test_chamber_dashboard_saves_what_it_received(run: Run, tmp_path: Path) -> None:
    pub = Publisher(run, "X")
    out = tmp_path / "out.rrd"
    try:
        with _dashboard("X", f"tcp/127.0.0.1:{pub.port}", out, 3.0) as (proc, ready):
            assert "no config" not in ready  # it asked for the config and got it
            pub.start()  # publish once the dashboard is subscribed
            rrd = _saved(proc, out)
    finally:
        pub.close()
    sent = {s["k"]: s for s in pub.sent}
    _expect_measured(rrd, {k: (s["t"], s["y"][0]) for k, s in sent.items()}, run)
    duty = {k: v for k, _, _, v in rrd.scalars("/duty/heater/applied")}
    assert all(duty[k] == sent[k]["u"][0] for k, *_ in rrd.scalars("/temperature/measured"))
    # Raised by the event; cleared by the next sample, whose alarm list is empty.
    assert [text for _, _, text in rrd.texts("/alarms")] == [
        "ALARM high_limit: hot",
        "cleared high_limit",
    ]


def test_chamber_dashboard_reads_the_zenoh_sink(run: Run, tmp_path: Path) -> None:
    # The service's own publisher, on a free port: its topics, its config and status
    # queryables and its liveliness token are what the dashboard must understand.
    port = free_port()
    meta = dataclasses.replace(run.meta, chamber_id="Z")
    sink = ZenohSink(meta, listen=[f"tcp/127.0.0.1:{port}"])
    sink.open()
    out = tmp_path / "sink.rrd"
    sent: dict[int, tuple[float, float]] = {}
    try:
        with _dashboard("Z", f"tcp/127.0.0.1:{port}", out, 3.0) as (proc, ready):
            assert "no config" not in ready
            for what, i in run.order[:400]:
                if proc.poll() is not None:
                    break
                sink.write(run.item(what, i))
                if what == "tick":
                    tick = run.ticks[i]
                    sent[tick.k] = (tick.t, float(tick.y[0]))
                    time.sleep(0.005)
            rrd = _saved(proc, out)
    finally:
        sink.close()
    _expect_measured(rrd, sent, run)
    assert "service alive" in [text for _, _, text in rrd.texts("/events")]


def test_chamber_dashboard_without_a_service_still_writes_a_recording(tmp_path: Path) -> None:
    out = tmp_path / "empty.rrd"
    argv = ["dashboard", "--chamber", "nobody", "--connect", free_endpoint(), "--duration", "0.5"]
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


def test_stop_on_sigterm_ends_a_live_dashboard(run: Run, tmp_path: Path) -> None:
    out = tmp_path / "term.rrd"
    argv = ["dashboard", "--chamber", "Y", "--connect", free_endpoint(), "--save", str(out)]
    with chamber_process(*argv, timeout_s=PROC_TIMEOUT_S) as proc:
        assert proc.stderr is not None
        assert "subscribed" in proc.stderr.readline()
        proc.terminate()
        assert proc.wait(timeout=PROC_TIMEOUT_S) == 0
    assert RrdReader(out).recordings()
