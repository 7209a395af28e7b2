"""chamber.common.inputs: an input file named on the command line is refused by what it
is before it is opened (a FIFO would block, a directory or a device gives a message about
something else)."""

from __future__ import annotations

import os
import socket
from pathlib import Path

from chamber.common import inputs


def test_a_regular_file_is_fine(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    path.write_bytes(b"")
    assert inputs.problem(path) is None
    assert inputs.problem(str(path)) is None


def test_a_symlink_to_a_regular_file_is_fine(tmp_path: Path) -> None:
    real = tmp_path / "run.mcap"
    real.write_bytes(b"x")
    (tmp_path / "latest.mcap").symlink_to(real)
    assert inputs.problem(tmp_path / "latest.mcap") is None


def test_a_missing_file_a_directory_or_an_empty_path(tmp_path: Path) -> None:
    assert inputs.problem(tmp_path / "missing.mcap") == "no such file"
    assert inputs.problem(tmp_path) == "is a directory"
    assert inputs.problem("") == "an empty path"


def test_a_fifo_a_socket_or_a_device_is_not_a_regular_file(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "pipe")
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind(str(tmp_path / "sock"))
        for path in (tmp_path / "pipe", tmp_path / "sock", Path("/dev/null")):
            assert inputs.problem(path) == "is not a regular file (a device, FIFO or socket)"


def test_a_path_through_a_file_cannot_be_read(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    assert inputs.problem(tmp_path / "afile" / "run.mcap") == "cannot read: Not a directory"
