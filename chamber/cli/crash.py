"""Crash reports: what `chamber` keeps of an exception no command expected (chamber.cli.main).

The user sees one line; the traceback goes to a file, so that a bug can be reported
without running the command again under ``--debug``:

- the directory is ``$CHAMBER_CRASH_DIR`` when set, else ``$XDG_STATE_HOME/chamber/crash``
  (an absolute ``XDG_STATE_HOME`` only, as the XDG spec says), else
  ``~/.local/state/chamber/crash``; when that cannot be created, a private directory of
  this user in the system temp dir;
- a report is ``crash-<UTC time>-<pid>.txt``, holding the command line, the versions of
  Python and of the native-code packages, and the traceback;
- at most ``KEEP`` reports are kept in a directory: writing one removes the oldest.

Nothing here may raise: a report that cannot be written is reported as such, and the
command still exits with its one line.
"""

from __future__ import annotations

import datetime as dt
import os
import platform
import shlex
import stat
import sys
import tempfile
import traceback
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

ENV_DIR = "CHAMBER_CRASH_DIR"
KEEP = 20
PREFIX = "crash-"
SUFFIX = ".txt"
# The distributions whose versions a report names: the project, and those with native
# code under it (where a crash that is no bug of ours most often comes from).
VERSIONS = ("chamber", "numpy", "scipy", "eclipse-zenoh", "rerun-sdk", "mcap")
_MESSAGE_CHARS = 300


@dataclass(frozen=True)
class Report:
    """Where the report went (``path``), or why it could not be written (``problem``)."""

    path: Path | None
    problem: str = ""


def directories(env: Mapping[str, str] | None = None) -> list[Path]:
    """Where a report may go, in order of preference."""
    env = os.environ if env is None else env
    out: list[Path] = []
    explicit = env.get(ENV_DIR)
    if explicit:
        out.append(Path(explicit))
    else:
        state = env.get("XDG_STATE_HOME")
        if state and Path(state).is_absolute():
            out.append(Path(state) / "chamber" / "crash")
        else:
            try:
                out.append(Path.home() / ".local" / "state" / "chamber" / "crash")
            except RuntimeError:  # no HOME and no password entry: only the fallback is left
                pass
    out.append(_fallback())
    return out


def _fallback() -> Path:
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"chamber-crash-{uid}"


def _usable(directory: Path) -> bool:
    """Create ``directory`` (private) if need be; in the shared temp dir, also make sure it
    is a real directory of this user, not something another user planted there."""
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    if directory != _fallback():
        return directory.is_dir()
    st = os.lstat(directory)
    mine = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return stat.S_ISDIR(st.st_mode) and mine


def one_line(exc: BaseException) -> str:
    """``Type: message`` on one line, the message cut to a readable length."""
    name = type(exc).__name__
    try:
        text = " ".join(str(exc).split())
    except Exception:  # an exception whose __str__ fails: its type is all there is
        text = ""
    if len(text) > _MESSAGE_CHARS:
        text = text[: _MESSAGE_CHARS - 3] + "..."
    return f"{name}: {text}" if text else name


def _versions() -> list[str]:
    lines = [f"python: {sys.version.split()[0]} ({sys.executable})"]
    for dist in VERSIONS:
        try:
            version = metadata.version(dist)
        except Exception:
            version = "not installed"
        lines.append(f"{dist}: {version}")
    lines.append(f"platform: {platform.platform()}")
    return lines


def _traceback(exc: BaseException) -> str:
    if isinstance(exc, MemoryError):
        # The frames' locals may hold what filled the memory; the traceback needs only
        # their code and line numbers.
        traceback.clear_frames(exc.__traceback__)
    try:
        return "".join(traceback.format_exception(exc))
    except Exception:  # out of memory again, a broken __str__, …
        return f"(the traceback could not be formatted)\n{one_line(exc)}\n"


def text(exc: BaseException, argv: Sequence[str], now: dt.datetime) -> str:
    """The report's content."""
    head = [
        "chamber crash report",
        f"time: {now.isoformat(timespec='microseconds')}",
        f"argv: {shlex.join(['chamber', *argv])}",
        f"pid: {os.getpid()}",
        *_versions(),
        "",
    ]
    return "\n".join(head) + "\n" + _traceback(exc)


def _name(now: dt.datetime, n: int) -> str:
    # Fixed width, so that names sort as the reports were written; microseconds, so that
    # two reports of one process (tests, a library caller) do not collide.
    stamp = now.strftime("%Y%m%dT%H%M%S.%fZ")
    extra = f"-{n}" if n else ""
    return f"{PREFIX}{stamp}-{os.getpid()}{extra}{SUFFIX}"


def prune(directory: Path, keep: int = KEEP) -> None:
    """Remove all but the ``keep`` newest reports of ``directory``."""
    reports = sorted(p for p in directory.glob(f"{PREFIX}*{SUFFIX}") if p.is_file())
    for old in reports[: max(len(reports) - keep, 0)]:
        try:
            old.unlink()
        except OSError:
            pass


def write(
    exc: BaseException,
    argv: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    keep: int = KEEP,
) -> Report:
    """Write the report of ``exc`` to the first usable directory; never raises."""
    now = dt.datetime.now(dt.UTC)
    try:
        body = text(exc, argv, now)
    except Exception as err:
        body = f"chamber crash report\n(incomplete: {one_line(err)})\n{one_line(exc)}\n"
    problems: list[str] = []
    for directory in directories(env):
        try:
            if not _usable(directory):
                problems.append(f"{directory}: not a directory of this user")
                continue
            for n in range(100):
                path = directory / _name(now, n)
                try:
                    # Exclusive and private: a report names paths and arguments.
                    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
                except FileExistsError:
                    continue
                try:
                    with os.fdopen(fd, "w", encoding="utf-8", errors="replace") as fh:
                        fh.write(body)
                except OSError:
                    path.unlink(missing_ok=True)  # a full disk: no half report left behind
                    raise
                prune(directory, keep)
                return Report(path)
            problems.append(f"{directory}: no free report name")
        except OSError as err:
            problems.append(f"{directory}: {err.strerror or err}")
        except Exception as err:
            problems.append(f"{directory}: {one_line(err)}")
    return Report(None, "; ".join(problems) or "nowhere to write it")


__all__ = ["ENV_DIR", "KEEP", "Report", "directories", "one_line", "prune", "text", "write"]
