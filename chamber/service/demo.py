"""What `chamber demo` adds to `chamber run`: its defaults and its live dashboard.

The demo runs the embedded default config at ``DEMO_SPEED`` unless ``--speed`` says
otherwise, and always keeps its logs (in ``DEMO_LOG_DIR`` unless ``--log-dir`` or the
file's ``[service] log_dir`` names another directory). With zenoh on, it starts
`chamber dashboard` in a child process that follows it over zenoh as any dashboard
would: ``--dashboard viewer`` the local Rerun viewer (a desktop), ``web`` a web viewer on
127.0.0.1 whose address is printed, ``auto`` the viewer when there is a display and the
web viewer otherwise, ``off`` none. The child's lines go to stderr; it is stopped when the
demo ends.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
from typing import TextIO

from chamber.config import LoopConfig

# An hour of chamber time in a minute of real time.
DEMO_SPEED = 60.0
DEMO_LOG_DIR = "logs"


class DemoDashboard:
    """`chamber dashboard` in a child process, its output relayed to ``err``."""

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
    """``--dashboard``, with ``auto`` resolved: "viewer", "web" or "off"."""
    kind = getattr(args, "dashboard", None) or "auto"
    if kind == "auto":
        kind = "viewer" if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY") else "web"
    return str(kind)


def start_dashboard(
    cfg: LoopConfig, args: argparse.Namespace, chamber_id: str, err: TextIO
) -> DemoDashboard | None:
    """The demo's dashboard following the service on its first listen endpoint, or None
    when the file turns zenoh off or ``--dashboard off`` asks for none."""
    kind = dashboard_kind(args)
    if not cfg.telemetry.zenoh or kind == "off":
        return None
    return DemoDashboard(kind, chamber_id, cfg.telemetry.listen[0], err)


__all__ = ["DEMO_LOG_DIR", "DEMO_SPEED", "DemoDashboard", "dashboard_kind", "start_dashboard"]
