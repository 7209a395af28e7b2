"""`chamber log recover FILE [-o OUT] [--force]` and `chamber log info FILE`
(docs/contract.md §4.9): MCAP logs after the fact (chamber.telemetry.mcap.tools). A log that
cannot be read or written is one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from chamber.cli.parser import Subcommands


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


def add_commands(sub: Subcommands) -> None:
    p = sub.add_parser("log", help="MCAP logs: recover one whose writer was killed, describe one")
    actions = p.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    q = actions.add_parser("recover", help="rewrite a log without a footer as a valid MCAP file")
    q.add_argument("file", metavar="FILE.mcap")
    q.add_argument(
        "-o", "--output", default=None, metavar="OUT.mcap", help="default: FILE-recovered.mcap"
    )
    q.add_argument(
        "--force", action="store_true", help="replace an existing OUT that is no MCAP file"
    )
    q.set_defaults(func=cmd_log_recover)
    q = actions.add_parser("info", help="topics, message counts and times of a log")
    q.add_argument("file", metavar="FILE.mcap")
    q.set_defaults(func=cmd_log_info)


__all__ = ["add_commands", "cmd_log_info", "cmd_log_recover"]
