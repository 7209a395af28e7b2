"""`chamber run` in-process on a virtual clock (``service.run``, the command's own entry
below the argument parser), and deploy/emulated.toml with a state file and a power-fail
policy: for the power-fail, state-file and start-up suites."""

from __future__ import annotations

import argparse
import io
import re
import time
from pathlib import Path
from typing import Any

from chamber import config
from chamber.runtime.clock import VirtualClock
from chamber.service import run as service
from support import DEPLOY


def emulated_with_state(tmp_path: Path, *, policy: str = "resume", max_outage: float = 5.0) -> Path:
    """deploy/emulated.toml with a state file in tmp_path and the given power-fail policy,
    written to tmp_path/chamber.toml."""
    text = (DEPLOY / "emulated.toml").read_text(encoding="utf-8")
    state = tmp_path / "state.json"
    text, n = re.subn(r"(?m)^\[service\]$", f'[service]\nstate_file = "{state}"', text)
    assert n == 1
    text, n = re.subn(
        r"(?m)^power_fail = \{.*\}$",
        f'power_fail = {{ policy = "{policy}", max_outage = {max_outage} }}',
        text,
    )
    assert n == 1
    path = tmp_path / "chamber.toml"
    path.write_text(text, encoding="utf-8")
    return path


def unclean_state(
    setpoint: float, u_applied: float, outage_s: float, **keys: Any
) -> dict[str, Any]:
    """A state file's content as a service running the main controller in RUN leaves it
    when it is cut off (power cut, SIGKILL) ``outage_s`` seconds ago; ``keys`` override."""
    state = {
        "mode": "run",
        "setpoint": [setpoint],
        "controller": "main",
        "u_applied": [u_applied],
        "manual_u": None,
        "program": None,
        "t": 30.0,
        "wall_time": time.time() - outage_s,
        "clean_exit": False,
    }
    return state | keys


def run_args(duration: float | None = None, *, log_dir: Path | None = None) -> argparse.Namespace:
    """The command line of `chamber run FILE [--duration D] [--log-dir DIR]`, parsed."""
    return argparse.Namespace(
        speed=None, duration=duration, id=None, log_dir=None if log_dir is None else str(log_dir)
    )


def run_in_process(path: Path, duration: float) -> tuple[int, str, str]:
    """`chamber run path --duration duration` on a virtual clock: (rc, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    rc = service.run(
        config.load(path), str(path), run_args(duration), clock=VirtualClock(), out=out, err=err
    )
    return rc, out.getvalue(), err.getvalue()
