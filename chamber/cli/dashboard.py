"""`chamber dashboard --chamber ID` and `chamber replay FILE.mcap` (docs/contract.md §4.9): a
running chamber, or a recorded run, in the Rerun viewer (chamber.ui).

Both show it in the local viewer, or with ``--serve`` in a web viewer on 127.0.0.1 whose
URL is printed, or with ``--save FILE.rrd`` write a recording that replaces FILE only when
the command succeeds (an existing file that is no Rerun recording is replaced only with
``--force``). A viewer that cannot be started or a log that cannot be read is one line on
stderr, exit 2. Flag values (ports, seconds, the chamber id, endpoints) are checked while
parsing, so that a bad one is a usage error before anything starts.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import math
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from chamber.common import ids, inputs, outputs
from chamber.config import ConfigError

if TYPE_CHECKING:
    from chamber.cli.parser import Subcommands
    from chamber.ui import Output, StopOn, Viewer


def _output(args: argparse.Namespace) -> Output:
    """Where the recording goes; a --save target checked (chamber.common.outputs) before
    anything starts."""
    from chamber import ui

    if args.save is not None:
        own = outputs.starts_with(ui.RRD_MAGIC)
        path = outputs.target(args.save, "--save", force=args.force, own=own)
        return ui.Output("save", path=path)
    if args.serve:
        return ui.Output("serve", web_port=args.web_port, grpc_port=args.grpc_port)
    return ui.Output("spawn", grpc_port=args.grpc_port)


@contextlib.contextmanager
def _recording(output: Output) -> Iterator[Output]:
    """``output``, a --save recording going to a temporary file beside its target that
    replaces the target only when the block succeeds."""
    if output.kind != "save" or output.path is None:
        yield output
        return
    with outputs.temporary(output.path) as tmp:
        yield dataclasses.replace(output, path=tmp)


@contextlib.contextmanager
def _shown(output: Output, name: str) -> Iterator[tuple[Viewer, StopOn]]:
    """The viewer for the block, its URL printed when it is served, and the stop signal
    (SIGTERM, Ctrl-C). The viewer is closed inside the recording's block, so rerun has
    flushed and closed a --save file before it is renamed into place."""
    from chamber import ui

    with _recording(output) as out, ui.StopOn() as stop, ui.Viewer(out, name=name) as v:
        if v.url is not None and output.kind == "serve":
            print(v.url, flush=True)
        yield v, stop


def cmd_dashboard(args: argparse.Namespace) -> int:
    from chamber import ui

    output = _output(args)
    endpoints = args.connect or [ui.DEFAULT_ENDPOINT]
    try:
        with _shown(output, f"chamber {args.chamber}") as (v, stop):
            dash = ui.Dashboard(v.rec)
            ui.run_live(
                dash, args.chamber, endpoints, mode=args.mode, duration_s=args.duration, stop=stop
            )
    except ui.DashboardError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from chamber import ui

    problem = inputs.problem(args.file)
    if problem is not None:
        raise ConfigError(args.file, "", problem)
    output = _output(args)
    try:
        records = ui.mcap_records(args.file)
        with _shown(output, Path(args.file).name) as (v, stop):
            n = ui.run_replay(ui.Dashboard(v.rec), records)
            print(f"chamber replay: {n} records from {args.file}", file=sys.stderr)
            ui.keep_serving(v, stop, args.duration)
    except ui.DashboardError as exc:
        print(f"chamber: {exc}", file=sys.stderr)
        return 2
    return 0


# ---------------------------------------------------------------------- flag values


def _seconds(text: str) -> float:
    """A duration in seconds: finite and > 0."""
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


def add_commands(sub: Subcommands) -> None:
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


__all__ = ["add_commands", "cmd_dashboard", "cmd_replay"]
