"""The command line run in-process (``chamber.cli.main.main``) and the one-line error rule
its bad-input tests check: exactly one line on stderr, ``chamber: FILE: key: problem``, no
traceback, nothing on stdout."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import pytest

from chamber.cli import main as cli


def write_config(tmp_path: Path, text: str, name: str = "loop.toml") -> Path:
    """``text`` as the file ``tmp_path/name``."""
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def edit_once(text: str, old: str, new: str) -> str:
    """``text`` with its one occurrence of ``old`` replaced (an edit that finds nothing to
    edit, or more than one place, fails the test instead of testing the unedited file)."""
    assert text.count(old) == 1, old
    return text.replace(old, new)


def run_main(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, list[str], list[str]]:
    """`chamber ARGV` in-process: the exit status and the stdout and stderr lines."""
    rc = cli.main(list(argv))
    got = capsys.readouterr()
    return rc, got.out.splitlines(), got.err.splitlines()


def one_error_line(err: list[str]) -> str:
    """The only stderr line, which says ``chamber: ...`` without a traceback."""
    assert len(err) == 1, err
    assert "Traceback" not in err[0] and err[0].startswith("chamber: "), err[0]
    return err[0]


def assert_one_line_error(err: str, out: str, cfg: Path, needles: Iterable[str]) -> None:
    """Nothing on stdout; one stderr line that starts with ``chamber: CFG: `` and holds
    every needle."""
    assert out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert err.startswith(f"chamber: {cfg}: "), err
    for needle in needles:
        assert needle in err, (needle, err)
