"""Where a recording goes, and how long it is shown.

``Output`` names the destination and ``Viewer`` opens it on a fresh ``RecordingStream``:

- ``spawn``: a native viewer on 127.0.0.1:``grpc_port``, reused when one already listens
  there, otherwise started detached (its window stays open after the command ends). With
  no display it cannot start, which is said at once rather than after a timeout.
- ``serve``: the data on a gRPC server in this process and rerun's web viewer, both bound
  to 127.0.0.1 only; ``Viewer.url`` is the page to open. It lives as long as the command
  (``keep_serving``).
- ``save``: an ``.rrd`` file (the command line writes it beside its target and renames it
  when done: chamber.common.outputs).

Every child process runs in a session of its own so that Ctrl-C is the command's to
handle, and ``close`` stops what this process started (a spawned viewer excepted).
``StopOn`` turns SIGTERM and SIGINT into a stop flag for the command's wait loops.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.parse
import uuid
from pathlib import Path
from types import FrameType
from typing import Any, Literal

import rerun as rr

APPLICATION_ID = "chamber-dashboard"
LOOPBACK = "127.0.0.1"
# What an .rrd file written by this rerun-sdk begins with: how `--save` tells a recording
# it may replace from an unrelated file (chamber.common.outputs).
RRD_MAGIC = b"RRF2"
# A local viewer that cannot open a window (no display, no GPU) binds its port and exits
# within milliseconds; one still running after this long has its window.
SPAWN_GRACE_S = 1.0
NO_VIEWER_HINT = "use --serve for a web viewer or --save FILE.rrd"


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


def keep_serving(viewer: Viewer, stop: StopOn, duration_s: float | None) -> None:
    """For ``--serve``: the web viewer lives as long as this process does."""
    if viewer.output.kind != "serve":
        return
    deadline = None if duration_s is None else time.monotonic() + duration_s
    _wait(stop, deadline)


__all__ = [
    "APPLICATION_ID",
    "LOOPBACK",
    "NO_VIEWER_HINT",
    "RRD_MAGIC",
    "SPAWN_GRACE_S",
    "DashboardError",
    "Output",
    "StopOn",
    "Viewer",
    "free_port",
    "keep_serving",
    "no_display",
    "rerun_executable",
]
