"""What `chamber run` checks before it starts, beyond the config itself, and the probe of
`chamber check-config --probe`.

``check_outputs`` raises a one-line ConfigError (exit 2) for what the service would write
to or listen on but cannot, because of the configuration or the machine's setup:

- ``service.state_file``: a directory or some other non-file; its directory missing, or
  unable to take a new file (tried, by creating and removing a temporary file there:
  permission bits say nothing for root, and a read-only mount refuses everyone);
- the log directory (``--log-dir`` or ``service.log_dir``): unable to take a new file
  when it exists; when it does not (`run` creates it), its nearest existing ancestor not
  a directory or unable to take one;
- ``[telemetry]`` with zenoh on: an endpoint that is no endpoint (chamber.telemetry.zenoh.session
  ``check_endpoint``: protocol, host, port), a client without one to connect to, an auth
  user or password file that cannot be used.

What may come and go while the service runs (a port another process holds, a router that
is down, a full disk) is not a configuration problem: the service starts and reports it
as a runtime fault (chamber.runtime.health).

``open_failed`` turns a driver that could not be opened into one line: a ConfigError
(exit 2) when the device is not there at all (``DeviceMissing``: no such port, not a
serial port, no NI-DAQmx, no such DAQ device), else the line on ``err`` and exit 1 (a
device that is there but fails: no answer, the wrong device, a port in use).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, TextIO

from chamber.compose import drivers as hardware
from chamber.config import ConfigError, LoopConfig
from chamber.telemetry.zenoh import session as zenoh_session
from drivers.base import Driver, Probe
from drivers.faults import DeviceMissing, DriverFault

if TYPE_CHECKING:
    from chamber.service.run import RunOptions


def driver_key(cfg: LoopConfig) -> str:
    """The config key that names the device: what a device error is reported under
    (the driver factory's, chamber.compose.drivers ``DRIVERS``)."""
    return hardware.device_key(cfg)


def _one_line(text: str) -> str:
    return " ".join(text.split())


def _takes_a_file(directory: Path) -> str | None:
    """None when a new file can be made in ``directory`` (made and removed), else why."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".chamber-check-", dir=directory)
    except OSError as exc:
        return exc.strerror or str(exc)
    os.close(fd)
    try:
        os.unlink(probe)
    except OSError:
        pass
    return None


def _check_state_file(raw: str, source: str) -> None:
    key = "service.state_file"
    path = Path(raw)
    where = repr(str(path))
    if path.is_dir():
        raise ConfigError(source, key, f"{where} is a directory")
    if path.exists() and not path.is_file():
        raise ConfigError(source, key, f"{where} is not a regular file")
    parent = path.parent
    if not parent.exists():
        raise ConfigError(source, key, f"directory {str(parent)!r} does not exist")
    if not parent.is_dir():
        raise ConfigError(source, key, f"{str(parent)!r} is not a directory")
    why = _takes_a_file(parent)
    if why is not None:
        raise ConfigError(source, key, f"directory {str(parent)!r} cannot take a file: {why}")


def log_dir_error(flag: str, source: str, problem: str) -> ConfigError:
    """A problem of the log directory, named as it was given: by its flag (``--log-dir``)
    or by its key in the file (``service.log_dir``)."""
    if flag == "--log-dir":
        return ConfigError(flag, "", problem)
    return ConfigError(source, flag, problem)


def _check_log_dir(opts: RunOptions, source: str) -> None:
    log_dir = opts.log_dir
    if log_dir is None:
        return
    existing = log_dir
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise log_dir_error(
            opts.log_dir_from,
            source,
            f"cannot write a log in {str(log_dir)!r}: {str(existing)!r} is not a directory",
        )
    why = _takes_a_file(existing)
    if why is not None:
        raise log_dir_error(
            opts.log_dir_from, source, f"cannot write a log in {str(log_dir)!r}: {why}"
        )


def _check_telemetry(cfg: LoopConfig, source: str) -> None:
    tel = cfg.telemetry
    if not tel.zenoh:
        return
    if tel.mode != "client":  # a client never listens (chamber.telemetry.zenoh.session)
        for i, ep in enumerate(tel.listen):
            problem = zenoh_session.check_endpoint(ep, listen=True)
            if problem is not None:
                raise ConfigError(source, f"telemetry.listen[{i}]", problem)
    for i, ep in enumerate(tel.connect):
        problem = zenoh_session.check_endpoint(ep)
        if problem is not None:
            raise ConfigError(source, f"telemetry.connect[{i}]", problem)
    usrpwd = None
    if tel.auth is not None:
        try:
            usrpwd = zenoh_session.credentials(tel.auth.user, tel.auth.password_file)
        except zenoh_session.SessionError as exc:
            key = "user" if str(exc).startswith("user ") else "password_file"
            raise ConfigError(source, f"telemetry.auth.{key}", str(exc)) from None
    try:
        zenoh_session.make_config(
            zenoh_session.config_dict(
                mode=tel.mode, listen=tel.listen, connect=tel.connect, usrpwd=usrpwd
            )
        )
    except zenoh_session.SessionError as exc:
        key = "telemetry.connect" if "connect" in str(exc) else "telemetry"
        raise ConfigError(source, key, str(exc)) from None


def check_outputs(cfg: LoopConfig, opts: RunOptions, source: str, *, telemetry: bool) -> None:
    """Everything the service writes to or listens on, as far as the config decides it
    (see the module docstring); ``telemetry`` False: zenoh is not used, not checked."""
    if cfg.service.state_file is not None:
        _check_state_file(cfg.service.state_file, source)
    _check_log_dir(opts, source)
    if telemetry:
        _check_telemetry(cfg, source)


def open_failed(cfg: LoopConfig, source: str, exc: DriverFault, err: TextIO) -> int:
    """A driver whose ``open`` raised: ConfigError when it is missing, else 1 and a line."""
    key = driver_key(cfg)
    problem = _one_line(str(exc)) or type(exc).__name__
    if isinstance(exc, DeviceMissing):
        raise ConfigError(source, key, problem) from None
    err.write(f"chamber: {source}: {key}: {problem}\n")
    err.flush()
    return 1


def probe(cfg: LoopConfig, driver: Driver, source: str) -> str:
    """What the driver finds, in one line (``drivers.base.Probe``); any failure is a
    one-line ConfigError naming the device's key. Read only: see each driver's probe."""
    key = driver_key(cfg)
    if not isinstance(driver, Probe):
        raise ConfigError(source, key, f"a {cfg.driver.type} driver cannot be probed")
    try:
        return _one_line(driver.probe())
    except DriverFault as exc:
        raise ConfigError(source, key, _one_line(str(exc))) from None
    except Exception as exc:
        raise ConfigError(source, key, _one_line(f"{type(exc).__name__}: {exc}")) from None


__all__ = ["check_outputs", "driver_key", "log_dir_error", "open_failed", "probe"]
