"""`chamber run`, `chamber demo`, `chamber safe-off` and `chamber check-config`
(docs/contract.md §4.3 to §4.6): the service's commands, each a thin call of
chamber.service (``run``, ``check_config``, ``safe_off``) on the file loaded through
chamber.api. `chamber demo` runs the config embedded in the package (``load_default``).
"""

from __future__ import annotations

import argparse
import contextlib
from importlib import resources
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from chamber.cli.parser import Subcommands
    from chamber.config import LoopConfig

DEFAULT_CONFIG = "defaults/demo.toml"


def load_default() -> tuple[LoopConfig, str]:
    """The embedded default config (`chamber demo`'s) and the source its errors name."""
    from chamber import api

    text = resources.files("chamber").joinpath(DEFAULT_CONFIG).read_text(encoding="utf-8")
    source = f"<embedded {DEFAULT_CONFIG}>"
    return api.loads(text, source), source


def cmd_check_config(args: argparse.Namespace) -> int:
    from chamber import api
    from chamber.service import run as service

    cfg = api.load(args.file)
    # Exactly `run`'s checks (service.check); with --probe the driver is opened read only.
    for line in service.check_config(cfg, args.file, args, probe=args.probe):
        print(line)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    import faulthandler

    from chamber import api
    from chamber.service import run as service

    # A watchdog kill (SIGABRT) then leaves the stuck thread's traceback in the journal.
    # A stderr that is no file (a notebook, a captured stream) has nowhere to dump to.
    with contextlib.suppress(OSError, ValueError):
        faulthandler.enable()
    cfg = api.load(args.file)
    return service.run(cfg, args.file, args)


def cmd_safe_off(args: argparse.Namespace) -> int:
    from chamber import api
    from chamber.service import safe_off

    cfg = api.load(args.file)
    return safe_off.safe_off(cfg, args.file)


def cmd_demo(args: argparse.Namespace) -> int:
    from chamber.service import run as service

    cfg, source = load_default()
    return service.run(cfg, source, args, demo=True)


def _run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--speed",
        type=float,
        default=None,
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


def add_commands(sub: Subcommands) -> None:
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
    _run_flags(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("safe-off", help="drive the file's actuators to their safe state and exit")
    p.add_argument("file")
    p.set_defaults(func=cmd_safe_off)

    p = sub.add_parser("demo", help="`run` on the embedded default (the thermal chamber)")
    _run_flags(p)
    p.add_argument(
        "--dashboard",
        choices=("auto", "viewer", "web", "off"),
        default="auto",
        help="the live dashboard: the Rerun viewer (with a display), a web viewer on "
        "127.0.0.1 (without one), or none",
    )
    p.set_defaults(func=cmd_demo)


__all__ = [
    "DEFAULT_CONFIG",
    "add_commands",
    "cmd_check_config",
    "cmd_demo",
    "cmd_run",
    "cmd_safe_off",
    "load_default",
]
