"""The command line: one parser, one thin module per command group, one top-level guard.

The console script ``chamber`` and ``python -m chamber.cli`` run ``chamber.cli.main.main``."""
