"""The `chamber` command line (docs/contract.md §4).

Exit status: 0 on success, 2 on bad input (one line on stderr naming the file, the key
or the flag and the problem; nothing half-written), 1 on an unexpected failure, 130 on
Ctrl-C. An unexpected failure is one line too, ``chamber: COMMAND: internal error: TYPE:
MESSAGE``, naming the crash file that holds its traceback (chamber.cli.crash); ``--debug``
also prints the traceback. A command that drives hardware has made its outputs safe
before such an error reaches ``main`` (the loop's and the service's own finally blocks).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import sys
import traceback
import warnings
from collections.abc import Iterator, Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from chamber import api
from chamber.cli import crash
from chamber.common import ids, inputs, outputs
from chamber.common.errors import one_line
from chamber.config import ConfigError, LoopConfig, load, parse

if TYPE_CHECKING:
    from chamber.ui.dashboard import Output

DEFAULT_CONFIG = "defaults/demo.toml"


def _load(path: str) -> LoopConfig:
    return load(path)


def load_default() -> tuple[LoopConfig, str]:
    text = resources.files("chamber").joinpath(DEFAULT_CONFIG).read_text(encoding="utf-8")
    source = f"<embedded {DEFAULT_CONFIG}>"
    return parse(text, source), source


def _emit(obj: Any) -> None:
    sys.stdout.write(json.dumps(obj, allow_nan=False) + "\n")


def cmd_design(args: argparse.Namespace) -> int:
    info = api.design(_load(args.file)).info
    if args.json:
        _emit(info)
    else:
        for key, value in info.items():
            print(f"{key}: {value}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    # The target first: a bad --csv fails in one line before any work. The run is
    # streamed chunk by chunk into a temporary file that replaces the target only at the
    # end, so memory stays bounded whatever the duration and a failed run leaves no file.
    target = None
    if args.csv is not None:
        own = outputs.starts_with(b"t,")
        target = outputs.target(args.csv, "--csv", force=args.force, own=own)
    cfg = _load(args.file)
    if target is None:
        out = api.simulate(cfg, keep=False).metrics
    else:
        with outputs.atomic(target, "w", encoding="utf-8", newline="") as fh:
            out = api.simulate(cfg, csv=fh, keep=False).metrics
    if args.json:
        _emit(out)
    else:
        for key, value in out.items():
            print(f"{key}: {value}")
    return 0


def cmd_check_config(args: argparse.Namespace) -> int:
    from chamber.service import run as service

    cfg = _load(args.file)
    # Exactly `run`'s checks (service.check); with --probe the driver is opened read only.
    for line in service.check_config(cfg, args.file, args, probe=args.probe):
        print(line)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import faulthandler

    from chamber.service import run as service

    # A watchdog kill (SIGABRT) then leaves the stuck thread's traceback in the journal.
    # A stderr that is no file (a notebook, a captured stream) has nowhere to dump to.
    with contextlib.suppress(OSError, ValueError):
        faulthandler.enable()
    cfg = _load(args.file)
    return service.run(cfg, args.file, args)


def cmd_safe_off(args: argparse.Namespace) -> int:
    from chamber.service import safe_off

    cfg = _load(args.file)
    return safe_off.safe_off(cfg, args.file)


def cmd_demo(args: argparse.Namespace) -> int:
    from chamber.service import run as service

    cfg, source = load_default()
    return service.run(cfg, source, args, demo=True)


def cmd_log_recover(args: argparse.Namespace) -> int:
    from chamber.telemetry.mcap import tools as logtools

    try:
        result = logtools.recover(args.file, args.output, force=args.force)
    except logtools.LogError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    print(result.line())
    return 0


def cmd_log_info(args: argparse.Namespace) -> int:
    from chamber.telemetry.mcap import tools as logtools

    try:
        lines = logtools.info(args.file)
    except logtools.LogError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    print("\n".join(lines))
    return 0


def _dashboard_output(args: argparse.Namespace) -> Output:
    """Where the recording goes; a --save target checked (chamber.common.outputs) before anything
    starts: an existing file that is no Rerun recording is replaced only with --force."""
    from chamber.ui import dashboard

    if args.save is not None:
        own = outputs.starts_with(dashboard.RRD_MAGIC)
        path = outputs.target(args.save, "--save", force=args.force, own=own)
        return dashboard.Output("save", path=path)
    if args.serve:
        return dashboard.Output("serve", web_port=args.web_port, grpc_port=args.grpc_port)
    return dashboard.Output("spawn", grpc_port=args.grpc_port)


@contextlib.contextmanager
def _recording(output: Output) -> Iterator[Output]:
    """``output``, a --save recording going to a temporary file beside its target that
    replaces the target only when the block succeeds. The Viewer is closed inside the
    block, so rerun has flushed and closed the file before it is renamed."""
    if output.kind != "save" or output.path is None:
        yield output
        return
    with outputs.temporary(output.path) as tmp:
        yield dataclasses.replace(output, path=tmp)


def cmd_dashboard(args: argparse.Namespace) -> int:
    from chamber.ui import dashboard

    output = _dashboard_output(args)
    endpoints = args.connect or [dashboard.DEFAULT_ENDPOINT]
    try:
        with (
            _recording(output) as out,
            dashboard.StopOn() as stop,
            dashboard.Viewer(out, name=f"chamber {args.chamber}") as v,
        ):
            if v.url is not None and output.kind == "serve":
                print(v.url, flush=True)
            dash = dashboard.Dashboard(v.rec)
            dashboard.run_live(
                dash, args.chamber, endpoints, mode=args.mode, duration_s=args.duration, stop=stop
            )
    except dashboard.DashboardError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from chamber.ui import dashboard

    problem = inputs.problem(args.file)
    if problem is not None:
        raise ConfigError(args.file, "", problem)
    output = _dashboard_output(args)
    try:
        records = dashboard.mcap_records(args.file)
        with (
            _recording(output) as out,
            dashboard.StopOn() as stop,
            dashboard.Viewer(out, name=Path(args.file).name) as v,
        ):
            if v.url is not None and output.kind == "serve":
                print(v.url, flush=True)
            n = dashboard.run_replay(dashboard.Dashboard(v.rec), records)
            print(f"chamber replay: {n} records from {args.file}", file=sys.stderr)
            dashboard.keep_serving(v, stop, args.duration)
    except dashboard.DashboardError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    return 0


# ------------------------------------------------------------------ flag values
# Checked while parsing, so that a bad value is a usage error before anything starts.


def _seconds(text: str) -> float:
    """A duration or a timeout in seconds: finite and > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number of seconds > 0")
    return value


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 1 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: a port is 1..65535")
    return value


def _chamber_id(text: str) -> str:
    problem = ids.problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def _endpoint(text: str) -> str:
    from chamber.telemetry.zenoh import session as zenoh_session

    problem = zenoh_session.check_endpoint(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return text


def _viewer_flags(p: argparse.ArgumentParser) -> None:
    out = p.add_mutually_exclusive_group()
    out.add_argument(
        "--serve", action="store_true", help="serve a web viewer on 127.0.0.1 (prints its URL)"
    )
    out.add_argument("--save", default=None, metavar="FILE.rrd", help="write a Rerun recording")
    p.add_argument(
        "--force",
        action="store_true",
        help="--save: replace an existing file that is no Rerun recording",
    )
    p.add_argument("--web-port", type=_port, default=9090, metavar="N", help="--serve: HTTP port")
    p.add_argument(
        "--grpc-port",
        type=_port,
        default=9876,
        metavar="N",
        help="the data port: of the --serve web viewer, or of the local viewer",
    )


def cmd_cmd(args: argparse.Namespace) -> int:
    from chamber.cli import cmd

    return cmd.run(
        args.verb,
        args.value,
        chamber=args.chamber,
        connect=args.connect,
        timeout_s=args.timeout,
        mode=args.mode,
        user=args.user,
        password_file=args.password_file,
        tls_ca=args.tls_ca,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
    )


def cmd_router(args: argparse.Namespace) -> int:
    from chamber.telemetry.zenoh import router

    return router.run(args.config)


def _run_flags(p: argparse.ArgumentParser, speed_default: float | None) -> None:
    p.add_argument(
        "--speed",
        type=float,
        default=speed_default,
        metavar="N",
        help="run the emulated plant N times faster than real time (run: 1, demo: 60)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="T",
        help="stop cleanly after T of plant time (the file's time unit); default: "
        "the [scenario]'s duration, or until SIGTERM/Ctrl-C without one",
    )
    p.add_argument("--id", default=None, metavar="ID", help="the chamber's id")
    p.add_argument("--log-dir", default=None, metavar="DIR", help="where logs go")


DEBUG_FLAG = "--debug"


class _Parser(argparse.ArgumentParser):
    """argparse with the CLI's one-line errors: ``chamber: COMMAND: problem (see chamber
    COMMAND --help)``, exit 2, instead of the usage and an error line. Also takes the
    global ``--debug`` after the command (``chamber simulate FILE --debug``)."""

    def error(self, message: str) -> NoReturn:
        name = self.prog.removeprefix("chamber").strip()
        where = f"chamber: {name}: " if name else "chamber: "
        self.exit(2, f"{where}{' '.join(message.split())} (see {self.prog} --help)\n")

    def parse_known_args(  # type: ignore[override]
        self, args: Sequence[str] | None = None, namespace: argparse.Namespace | None = None
    ) -> tuple[argparse.Namespace, list[str]]:
        ns, extras = super().parse_known_args(args, namespace)
        if DEBUG_FLAG in extras:
            extras = [a for a in extras if a != DEBUG_FLAG]
            ns.debug = True
        if extras and self._subparsers is None:
            # A command's own parser: what it does not know is an error of that command,
            # named as such (the top level would only say "chamber").
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns, extras


def parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="chamber",
        description="Dead-time-compensating control of a laboratory thermal chamber.",
    )
    ap.add_argument(
        DEBUG_FLAG,
        action="store_true",
        help="on an unexpected error, print its traceback too (it always goes to a crash "
        f"file: ${crash.ENV_DIR}, else $XDG_STATE_HOME/chamber/crash or "
        "~/.local/state/chamber/crash)",
    )
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    p = sub.add_parser("design", help="design the file's controller and print it")
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("simulate", help="run the file's scenario as fast as possible")
    p.add_argument("file")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--csv", default=None, metavar="OUT.csv", help="write every step")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace an existing file that is not a simulate CSV",
    )
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("check-config", help="validate a file without running it")
    p.add_argument("file")
    p.add_argument(
        "--probe",
        action="store_true",
        help="also open the device read only and say what answered (no output is driven)",
    )
    p.set_defaults(func=cmd_check_config)

    p = sub.add_parser("run", help="the real-time service")
    p.add_argument("file")
    _run_flags(p, None)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("safe-off", help="drive the file's actuators to their safe state and exit")
    p.add_argument("file")
    p.set_defaults(func=cmd_safe_off)

    p = sub.add_parser("demo", help="`run` on the embedded default (the thermal chamber)")
    _run_flags(p, None)
    p.add_argument(
        "--dashboard",
        choices=("auto", "viewer", "web", "off"),
        default="auto",
        help="the live dashboard: the Rerun viewer (with a display), a web viewer on "
        "127.0.0.1 (without one), or none",
    )
    p.set_defaults(func=cmd_demo)

    p = sub.add_parser("log", help="MCAP logs: recover one whose writer was killed, describe one")
    log_sub = p.add_subparsers(
        dest="log_command", required=True, metavar="ACTION", parser_class=_Parser
    )
    q = log_sub.add_parser("recover", help="rewrite a log without a footer as a valid MCAP file")
    q.add_argument("file", metavar="FILE.mcap")
    q.add_argument(
        "-o", "--output", default=None, metavar="OUT.mcap", help="default: FILE-recovered.mcap"
    )
    q.add_argument(
        "--force", action="store_true", help="replace an existing OUT that is no MCAP file"
    )
    q.set_defaults(func=cmd_log_recover)
    q = log_sub.add_parser("info", help="topics, message counts and times of a log")
    q.add_argument("file", metavar="FILE.mcap")
    q.set_defaults(func=cmd_log_info)

    p = sub.add_parser("dashboard", help="show a running chamber in the Rerun viewer")
    p.add_argument(
        "--chamber", required=True, type=_chamber_id, metavar="ID", help="the chamber's id"
    )
    p.add_argument(
        "--connect",
        action="append",
        type=_endpoint,
        default=None,
        metavar="ENDPOINT",
        help="zenoh endpoint of the service or a router (default tcp/127.0.0.1:7447)",
    )
    p.add_argument("--mode", choices=("peer", "client"), default="peer", help="zenoh mode")
    p.add_argument(
        "--duration", type=_seconds, default=None, metavar="S", help="stop after S wall seconds"
    )
    _viewer_flags(p)
    p.set_defaults(func=cmd_dashboard)

    p = sub.add_parser("replay", help="show a recorded run (MCAP log) in the Rerun viewer")
    p.add_argument("file", metavar="FILE.mcap")
    p.add_argument(
        "--duration", type=_seconds, default=None, metavar="S", help="--serve: stop after S seconds"
    )
    _viewer_flags(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser(
        "cmd",
        help="send one operator command to a running chamber over zenoh",
        description="Exit 0: accepted; 1: refused; 2: bad usage; 3: no chamber answered.",
    )
    p.add_argument("verb", metavar="VERB", help="setpoint, mode, controller, program, reset-alarm")
    p.add_argument("value", metavar="VALUE", nargs="?", default=None, help="JSON or plain text")
    p.add_argument("--chamber", required=True, metavar="ID", help="the chamber's id")
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="where the chamber (or a router) listens; default tcp/127.0.0.1:7447",
    )
    p.add_argument("--timeout", type=float, default=5.0, metavar="S", help="seconds (default 5)")
    p.add_argument("--mode", default="client", choices=("client", "peer"), help="session mode")
    p.add_argument("--user", default=None, metavar="U", help="user name for a router")
    p.add_argument("--password-file", default=None, metavar="F", help="the user's password")
    p.add_argument("--tls-ca", default=None, metavar="F", help="tls/: the router's CA (PEM)")
    p.add_argument("--tls-cert", default=None, metavar="F", help="mutual TLS: this client's cert")
    p.add_argument("--tls-key", default=None, metavar="F", help="mutual TLS: this client's key")
    p.set_defaults(func=cmd_cmd)

    p = sub.add_parser("router", help="run a zenoh router with users and roles")
    p.add_argument("config", metavar="CONFIG", help="the router's TOML file")
    p.set_defaults(func=cmd_router)
    return ap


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
    # The reader went away (`chamber log info F | head -1`): the interpreter's last flush
    # of the dead pipe would print an error of its own.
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
