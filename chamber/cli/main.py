"""The `chamber` command line's entry point (docs/contract.md §4): parse, run one command,
turn what it raised into an exit status.

Exit status: 0 on success, 2 on bad input (one line on stderr naming the file, the key
or the flag and the problem; nothing half-written), 1 on an unexpected failure, 130 on
Ctrl-C, 0 when the reader of stdout went away (``chamber log info F | head -1``). An
unexpected failure is one line too, ``chamber: COMMAND: internal error: TYPE: MESSAGE``,
naming the crash file that holds its traceback (chamber.cli.crash); ``--debug`` also
prints the traceback. A command that drives hardware has made its outputs safe before
such an error reaches ``main`` (the loop's and the service's own finally blocks).

Library warnings are one line each, ``chamber: warning: Category: message``; a command
that runs to an answer holds them to the end and drops them when its input is refused.

The commands and their flags are in chamber.cli.parser and one module per group:
chamber.cli.design, run, log, dashboard and router.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import traceback
import warnings
from collections.abc import Sequence
from typing import Any

from chamber.cli import crash
from chamber.cli.parser import DEBUG_FLAG, parser
from chamber.cli.run import load_default
from chamber.common.errors import one_line
from chamber.config import ConfigError


def _command(args: argparse.Namespace) -> str:
    """The command as typed: ``simulate``, ``log recover``."""
    words = [getattr(args, "command", None), getattr(args, "log_command", None)]
    return " ".join(w for w in words if w)


def _exit_status(code: object) -> int:
    """SystemExit's code as an exit status (argparse: 0 after --help, 2 on an error)."""
    if code is None:
        return 0
    return code if isinstance(code, int) else 1


def _silence_stdout() -> None:
    # The reader went away: the interpreter's last flush of the dead pipe would print an
    # error of its own.
    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _internal_error(exc: BaseException, command: str, argv: Sequence[str], debug: bool) -> int:
    """An exception no command expected: one line, the traceback in a crash file; 1."""
    report = crash.write(exc, argv)
    if debug:
        with contextlib.suppress(Exception):
            traceback.print_exception(exc, file=sys.stderr)
    if report.path is not None:
        where = f"traceback in {report.path}; --debug prints it"
    else:
        where = f"no crash file: {report.problem}; --debug prints the traceback"
    who = f"chamber: {command}: " if command else "chamber: "
    with contextlib.suppress(Exception):
        print(f"{who}internal error: {crash.one_line(exc)} ({where})", file=sys.stderr)
    return 1


# Commands that run to an answer: their warnings are held until the end and dropped when
# the input is refused (the one error line says what is wrong; a numerical library's
# complaint about the same bad model would only repeat it). A service says them at once.
_HOLD_WARNINGS = frozenset({"design", "simulate", "check-config"})


class _Warnings:
    """Library warnings as one line each (``chamber: warning: Category: message``)."""

    def __init__(self) -> None:
        self.hold = True
        self.held: list[str] = []

    def show(
        self,
        message: Warning | str,
        category: type[Warning],
        filename: str,
        lineno: int,
        file: Any = None,
        line: str | None = None,
    ) -> None:
        text = f"chamber: warning: {category.__name__}: {one_line(str(message))}"
        if self.hold:
            if text not in self.held and len(self.held) < 20:
                self.held.append(text)
        else:
            print(text, file=sys.stderr)

    def flush(self) -> None:
        for text in self.held:
            print(text, file=sys.stderr)
        self.held.clear()


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status. The one place an exception becomes a status."""
    words = list(sys.argv[1:] if argv is None else argv)
    said = _Warnings()
    with warnings.catch_warnings():
        warnings.showwarning = said.show
        rc = _main(words, said)
    if rc != 2:
        said.flush()
    return rc


def _main(words: list[str], said: _Warnings) -> int:
    command, debug = "", DEBUG_FLAG in words
    try:
        try:
            args = parser().parse_args(words)
        except SystemExit as exc:  # a usage error (already one line) or --help
            return _exit_status(exc.code)
        command, debug = _command(args), bool(args.debug)
        said.hold = command in _HOLD_WARNINGS
        rc: int = args.func(args)
        return rc
    except ConfigError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        _silence_stdout()
        return 0
    except Exception as exc:  # MemoryError and RecursionError included
        return _internal_error(exc, command, words, debug)


__all__ = ["load_default", "main", "parser"]
