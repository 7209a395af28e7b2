"""chamber.runtime.sdnotify against a real AF_UNIX datagram socket standing in for systemd.

No sleeping: the watchdog gate is driven with explicit ``now`` values.
"""

from __future__ import annotations

import itertools
import logging
import os
import socket
import subprocess
import sys
import uuid
from collections.abc import Iterator
from importlib import resources

import pytest

from chamber.runtime import sdnotify
from chamber.runtime.sdnotify import Notifier, WatchdogGate
from chamber.service import run as service

RECV_TIMEOUT_S = 2.0


def _receiver(address: str) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(address)
    sock.settimeout(RECV_TIMEOUT_S)
    return sock


@pytest.fixture
def path_socket(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, socket.socket]]:
    """A socket bound to a file (AF_UNIX paths are short: a short temp dir)."""
    path = tmp_path_factory.mktemp("n") / "notify"
    assert len(str(path)) < 100
    sock = _receiver(str(path))
    try:
        yield str(path), sock
    finally:
        sock.close()


@pytest.fixture
def abstract_socket() -> Iterator[tuple[str, socket.socket]]:
    """A socket with an abstract name: '@name' in NOTIFY_SOCKET, "\\0name" to bind."""
    name = f"chamber-test-{os.getpid()}-{uuid.uuid4().hex[:12]}"
    sock = _receiver("\0" + name)
    try:
        yield "@" + name, sock
    finally:
        sock.close()


def _drain(sock: socket.socket) -> list[bytes]:
    sock.setblocking(False)
    got = []
    try:
        while True:
            got.append(sock.recv(4096))
    except BlockingIOError:
        pass
    finally:
        sock.settimeout(RECV_TIMEOUT_S)
    return got


@pytest.mark.parametrize("kind", ["path_socket", "abstract_socket"])
def test_every_notification_arrives_exactly(kind: str, request: pytest.FixtureRequest) -> None:
    name, sock = request.getfixturevalue(kind)
    n = Notifier({"NOTIFY_SOCKET": name})
    assert n.enabled
    assert n.ready()
    assert n.status("running: t = 1.2 min, y = 25.9 degC")
    assert n.watchdog()
    assert n.stopping()
    assert [sock.recv(4096) for _ in range(4)] == [
        b"READY=1",
        b"STATUS=running: t = 1.2 min, y = 25.9 degC",
        b"WATCHDOG=1",
        b"STOPPING=1",
    ]
    assert _drain(sock) == []
    assert (n.sent, n.failures) == (4, 0)
    n.close()


def test_status_is_one_line(path_socket: tuple[str, socket.socket]) -> None:
    name, sock = path_socket
    n = Notifier({"NOTIFY_SOCKET": name})
    # A newline would start a second assignment (here a bogus READY=1).
    n.status("fault\nREADY=1")
    assert sock.recv(4096) == b"STATUS=fault READY=1"


def test_without_notify_socket_everything_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_socket(*args: object, **kwargs: object) -> None:
        raise AssertionError("no socket may be made without NOTIFY_SOCKET")

    monkeypatch.setattr(sdnotify.socket, "socket", no_socket)
    n = Notifier({"WATCHDOG_USEC": "60000000"})
    assert not n.enabled
    assert n.watchdog_interval() is None
    assert [n.ready(), n.status("x"), n.watchdog(), n.stopping()] == [False] * 4
    assert (n.sent, n.failures) == (0, 0)
    gate = WatchdogGate(n)
    assert not gate.enabled
    assert not gate.tick_completed(0.0)


def test_reads_the_process_environment_by_default(
    monkeypatch: pytest.MonkeyPatch, path_socket: tuple[str, socket.socket]
) -> None:
    name, sock = path_socket
    monkeypatch.setenv("NOTIFY_SOCKET", name)
    monkeypatch.setenv("WATCHDOG_USEC", "60000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    n = Notifier()
    assert n.watchdog_interval() == 60.0
    assert n.ready()
    assert sock.recv(4096) == b"READY=1"


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ({"WATCHDOG_USEC": "60000000"}, 60.0),  # WATCHDOG_PID unset: meant for us
        ({"WATCHDOG_USEC": "60000000", "WATCHDOG_PID": "4242"}, 60.0),
        ({"WATCHDOG_USEC": "1500"}, 0.0015),
        ({"WATCHDOG_USEC": "60000000", "WATCHDOG_PID": "4243"}, None),  # another process
        ({"WATCHDOG_USEC": "60000000", "WATCHDOG_PID": "main"}, None),
        ({"WATCHDOG_USEC": "0"}, None),
        ({"WATCHDOG_USEC": "-5"}, None),
        ({"WATCHDOG_USEC": "60s"}, None),
        ({"WATCHDOG_USEC": ""}, None),
        ({}, None),
    ],
)
def test_watchdog_interval(
    env: dict[str, str], expected: float | None, path_socket: tuple[str, socket.socket]
) -> None:
    name, _ = path_socket
    n = Notifier({"NOTIFY_SOCKET": name, **env}, pid=4242)
    assert n.watchdog_interval() == expected


@pytest.mark.parametrize("value", ["relative/notify", "@", "vsock:2:1234"])
def test_an_unusable_notify_socket_is_reported_once_and_ignored(
    value: str, caplog: pytest.LogCaptureFixture
) -> None:
    with caplog.at_level(logging.WARNING, logger="chamber.runtime.sdnotify"):
        n = Notifier({"NOTIFY_SOCKET": value, "WATCHDOG_USEC": "60000000"})
        assert not n.enabled
        assert not n.ready()
        assert n.watchdog_interval() is None
    assert n.failures == 1
    assert len(caplog.records) == 1
    assert value in caplog.records[0].getMessage()


def test_send_failures_are_counted_logged_once_and_never_raise(
    tmp_path_factory: pytest.TempPathFactory, caplog: pytest.LogCaptureFixture
) -> None:
    path = tmp_path_factory.mktemp("n") / "gone"  # nothing listens here
    with caplog.at_level(logging.WARNING, logger="chamber.runtime.sdnotify"):
        n = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "60000000"})
        assert n.enabled
        assert [n.ready(), n.watchdog(), n.status("x"), n.stopping()] == [False] * 4
    assert (n.sent, n.failures) == (0, 4)
    assert n.last_error is not None and "STOPPING" in n.last_error
    assert len(caplog.records) == 1
    assert "READY" in caplog.records[0].getMessage()

    # systemd's socket comes back: the next notification goes through.
    sock = _receiver(str(path))
    try:
        assert n.watchdog()
        assert sock.recv(4096) == b"WATCHDOG=1"
    finally:
        sock.close()
    assert (n.sent, n.failures) == (1, 4)


def test_a_failing_socket_call_never_raises(
    monkeypatch: pytest.MonkeyPatch, path_socket: tuple[str, socket.socket]
) -> None:
    name, _ = path_socket

    def refuse(*args: object, **kwargs: object) -> None:
        raise PermissionError("socket(AF_UNIX) denied")

    monkeypatch.setattr(sdnotify.socket, "socket", refuse)
    n = Notifier({"NOTIFY_SOCKET": name})
    assert not n.watchdog()
    assert n.failures == 1


# ---------------------------------------------------------------------- the watchdog gate


class _Pets:
    def __init__(self, interval_s: float | None) -> None:
        self.interval_s = interval_s
        self.count = 0

    def watchdog(self) -> bool:
        self.count += 1
        return True

    def watchdog_interval(self) -> float | None:
        return self.interval_s


def test_gate_pets_at_most_every_half_interval() -> None:
    pets = _Pets(60.0)
    gate = WatchdogGate(pets)
    assert gate.pet_every_s == 30.0
    # Ticks every 12 s: a pet on the first, then on the first tick 30 s or more later.
    petted = [t for t in (0.0, 12.0, 24.0, 36.0, 48.0, 60.0, 72.0) if gate.tick_completed(t)]
    assert petted == [0.0, 36.0, 72.0]
    assert pets.count == gate.pets == 3


def test_gate_stops_petting_when_ticks_stop_completing() -> None:
    pets = _Pets(60.0)
    gate = WatchdogGate(pets)
    assert gate.tick_completed(0.0)
    assert not gate.tick_completed(12.0)
    # The loop hangs inside the tick after t = 12: time passes, nothing completes. The
    # tick at 12 still earns one pet once it is due; nothing after it.
    petted = [now for now in (29.0, 30.0, 42.0, 60.0, 61.0, 600.0) if gate.poll(now)]
    assert petted == [30.0]
    assert pets.count == 2  # systemd kills the service 60 s after t = 30
    # A restarted loop pets again on its first completed tick.
    assert gate.tick_completed(612.0)
    assert pets.count == 3


def test_gate_poll_pets_once_for_a_tick_completed_before_the_pet_was_due() -> None:
    pets = _Pets(60.0)
    gate = WatchdogGate(pets)
    gate.tick_completed(0.0)
    assert not gate.tick_completed(20.0)  # completed, but not due until 30
    assert not gate.poll(29.0)
    assert gate.poll(30.0)  # the tick at 20 counts
    assert not gate.poll(60.0)  # ...once: no tick since
    assert not gate.poll(90.0)
    assert pets.count == 2


def test_gate_keeps_a_watchdog_fed_by_12_s_ticks() -> None:
    """WatchdogSec=60 with 12 s ticks (deploy/chamber.service): pets <= 42 s apart."""
    pets = _Pets(60.0)
    gate = WatchdogGate(pets)
    times = [12.0 * k for k in range(301)]  # an hour
    petted = [t for t in times if gate.tick_completed(t)]
    gaps = [b - a for a, b in itertools.pairwise(petted)]
    assert max(gaps) <= 30.0 + 12.0 < 60.0
    assert gate.covers_period(12.0)
    assert not gate.covers_period(30.0)


def test_gate_treats_a_clock_that_went_backwards_as_due() -> None:
    pets = _Pets(60.0)
    gate = WatchdogGate(pets)
    gate.tick_completed(1000.0)
    assert gate.tick_completed(5.0)
    assert pets.count == 2


def test_gate_without_a_watchdog_never_pets() -> None:
    pets = _Pets(None)
    gate = WatchdogGate(pets)
    assert not gate.enabled
    assert gate.covers_period(1e9)
    assert not any(gate.tick_completed(12.0 * k) for k in range(10))
    assert pets.count == 0


def test_gate_interval_override_and_validation() -> None:
    assert WatchdogGate(_Pets(None), interval_s=10.0).pet_every_s == 5.0
    with pytest.raises(ValueError):
        WatchdogGate(_Pets(0.0))


def test_gate_sends_watchdog_datagrams(path_socket: tuple[str, socket.socket]) -> None:
    name, sock = path_socket
    n = Notifier({"NOTIFY_SOCKET": name, "WATCHDOG_USEC": "60000000", "WATCHDOG_PID": "7"}, pid=7)
    gate = WatchdogGate(n)
    for now in (100.0, 112.0, 124.0, 136.0):
        gate.tick_completed(now)
    assert _drain(sock) == [b"WATCHDOG=1", b"WATCHDOG=1"]  # at 100 and at 136


def test_socket_address_forms() -> None:
    assert sdnotify.socket_address("/run/systemd/notify") == "/run/systemd/notify"
    assert sdnotify.socket_address("@abc") == "\0abc"
    assert sdnotify.socket_address("@") is None
    assert sdnotify.socket_address("run/notify") is None


# ---------------------------------------------------------------------- `chamber run`


def _service_notifies() -> bool:
    return getattr(service, "Notifier", None) is Notifier


@pytest.mark.realtime
@pytest.mark.skipif(
    not _service_notifies(), reason="chamber.service.run does not notify systemd yet"
)
def test_run_notifies_systemd(path_socket: tuple[str, socket.socket]) -> None:
    name, sock = path_socket
    demo = str(resources.files("chamber").joinpath("defaults/demo.toml"))
    env = {**os.environ, "NOTIFY_SOCKET": name, "WATCHDOG_USEC": "60000000"}
    env.pop("WATCHDOG_PID", None)
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "chamber.cli",
            "run",
            demo,
            "--speed",
            "1000",
            "--duration",
            "1",
        ],
        capture_output=True,
        text=True,
        timeout=30,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    got = [m.decode() for m in _drain(sock)]
    assert got[0] == "READY=1"
    assert got[-1] == "STOPPING=1"
    assert got.count("READY=1") == 1
    statuses = [m for m in got if m.startswith("STATUS=")]
    assert len(statuses) == 6  # ticks k = 0 .. 5
    assert statuses[-1].startswith("STATUS=run: t = 1 min, r = 26, y = ")
    # The whole run takes well under 30 s of wall time: one pet, on the first tick.
    assert got.count("WATCHDOG=1") == 1
    assert len(got) == 1 + 6 + 1 + 1
