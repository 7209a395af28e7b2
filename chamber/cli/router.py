"""`chamber cmd VERB [VALUE] --chamber ID` and `chamber router CONFIG` (docs/contract.md §4.7,
§4.8): the operator's one-shot command over zenoh (chamber.cli.cmd) and the lab's zenoh
router with users and roles (chamber.telemetry.zenoh.router).
"""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from chamber.cli.parser import Subcommands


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


def add_commands(sub: Subcommands) -> None:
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


__all__ = ["add_commands", "cmd_cmd", "cmd_router"]
