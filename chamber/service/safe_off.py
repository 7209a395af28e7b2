"""`chamber safe-off FILE`: drive the file's actuators to their safe state and exit.

This is what systemd runs after the service has stopped, however it stopped
(ExecStopPost= in deploy/chamber.service): after a clean stop it is a second, harmless
safe(); after a crash, a watchdog kill or SIGKILL it is the only one. It builds the
driver as `chamber run` does (the controller is designed on the way but never run), never
starts the loop, never reads or writes, and never hangs: each driver call
runs in a daemon thread and is given up on after ``timeout_s`` (three calls at most, so
the whole command is bounded by about 3 × ``timeout_s`` plus start-up, well inside the
unit's TimeoutStopSec=).

Order: open() (the outputs of a driver that was never opened may be unreachable), then
safe() whether or not open() worked (a half-open device may still take it), then close().

Result: exit 0 and one line on stdout naming what was made safe when all three calls
succeed; otherwise exit 1 and one line on stderr saying which call failed and why. A bad
config raises ConfigError (the CLI's exit 2), as for every command; any other failure to
build the driver is exit 1 with one line, like a failed open().
"""

from __future__ import annotations

import sys
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TextIO

import numpy as np

from chamber.compose import app
from chamber.compose import drivers as hardware
from chamber.config import ConfigError, LoopConfig
from drivers.base import Driver, Vec

# Per driver call. USB and serial opens take well under a second when the device is
# there; one that takes longer is not coming back in time to matter.
DEFAULT_TIMEOUT_S = 3.0


@dataclass(frozen=True)
class Target:
    """A driver to make safe, and what to call it in the report."""

    driver: Driver
    what: str


def build_target(cfg: LoopConfig, source: str) -> Target:
    """The driver the file's loop would use, built as `chamber run` builds it.

    The same steps as chamber.service.run up to its driver, through the same factory
    (chamber.compose.drivers; the scenario's disturbance and noise play no part in making
    outputs safe and are left out); nothing is opened.
    """
    built = app.build(cfg, source)
    parts = app.build_service(cfg, built, source)
    driver = hardware.make_driver(cfg, built, parts, None, source)
    at = cfg.driver.address
    head = f"{cfg.driver.type} driver" + (f" {at}" if at else "")
    return Target(driver, f"{head} ({_values(parts.actuator_names, parts.u_safe)})")


def _values(names: Sequence[str], u_safe: Vec) -> str:
    return ", ".join(f"{n} = {v:g}" for n, v in zip(names, u_safe, strict=True))


def describe(driver: Driver) -> str:
    """A driver given directly: its class, and its safe values when it tells them."""
    name = type(driver).__name__
    u_safe = getattr(driver, "u_safe", None)
    if u_safe is None:
        return name
    u = np.asarray(u_safe, dtype=float).reshape(-1)
    return f"{name} ({_values([f'u{j + 1}' for j in range(u.size)], u)})"


def _bounded(call: Callable[[], None], timeout_s: float) -> str | None:
    """Run ``call`` with a time limit: None when it returned, else what went wrong."""
    failure: list[str] = []

    def target() -> None:
        try:
            call()
        except BaseException as exc:
            failure.append(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)

    # A daemon thread: one stuck in a driver call does not keep the process alive.
    worker = threading.Thread(target=target, name="safe-off", daemon=True)
    worker.start()
    worker.join(timeout_s)
    if worker.is_alive():
        return f"no answer within {timeout_s:g} s"
    return failure[0] if failure else None


def safe_off(
    cfg: LoopConfig,
    source: str,
    *,
    timeout_s: float = DEFAULT_TIMEOUT_S,
    driver: Driver | None = None,
    out: TextIO | None = None,
    err: TextIO | None = None,
) -> int:
    """Make the file's actuators safe; 0 when done, 1 when it could not be confirmed.

    ``driver`` replaces the one built from ``cfg`` (tests, and callers that already
    hold one); ``out`` and ``err`` default to stdout and stderr.
    """
    if not timeout_s > 0:
        raise ValueError("timeout_s must be > 0")
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    if driver is not None:
        target = Target(driver, describe(driver))
    else:
        try:
            target = build_target(cfg, source)
        except ConfigError:
            raise
        except Exception as exc:
            err.write(
                f"chamber: safe-off {source}: cannot build the driver "
                f"({type(exc).__name__}: {exc}); the actuators may be on\n"
            )
            err.flush()
            return 1
    drv, what = target.driver, target.what

    open_failure = _bounded(drv.open, timeout_s)
    safe_failure = _bounded(drv.safe, timeout_s)
    close_failure = _bounded(drv.close, timeout_s)

    if open_failure is None and safe_failure is None and close_failure is None:
        out.write(f"chamber: safe-off {source}: made safe: {what}\n")
        out.flush()
        return 0

    if open_failure is not None:
        sent = "safe() sent anyway" if safe_failure is None else f"safe() failed ({safe_failure})"
        problem = f"cannot open the driver ({open_failure}); {sent}; the actuators may be on"
    elif safe_failure is not None:
        problem = f"safe() failed ({safe_failure}); the actuators may be on"
    else:
        problem = f"safe() done, but close() failed ({close_failure})"
    err.write(f"chamber: safe-off {source}: {what}: {problem}\n")
    err.flush()
    return 1


__all__ = ["DEFAULT_TIMEOUT_S", "Target", "build_target", "describe", "safe_off"]
