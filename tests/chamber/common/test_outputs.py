"""chamber.common.outputs: the one rule for the files a command writes. The target is
checked before any work; the content replaces it only when the command succeeded, with
its permission bits kept; a failed command leaves no file behind, not even a temporary
one."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from chamber.common import outputs
from chamber.common.errors import ConfigError

CSV = outputs.starts_with(b"t,")


def _refusal(path: str | Path, *, force: bool = False) -> str:
    with pytest.raises(ConfigError) as info:
        outputs.target(path, "--csv", force=force, own=CSV)
    return str(info.value)


def test_a_new_file_in_an_existing_directory_is_a_target(tmp_path: Path) -> None:
    assert outputs.target(tmp_path / "run.csv", "--csv", own=CSV) == tmp_path / "run.csv"
    assert list(tmp_path.iterdir()) == []  # the write test left nothing behind


def test_a_file_of_the_commands_own_kind_is_replaced_without_force(tmp_path: Path) -> None:
    mine = tmp_path / "run.csv"
    mine.write_text("t,r,y\n0,1,0\n", encoding="utf-8")
    assert outputs.target(mine, "--csv", own=CSV) == mine


def test_any_other_file_only_with_force(tmp_path: Path) -> None:
    notes = tmp_path / "notes.txt"
    notes.write_text("my notes\n", encoding="utf-8")
    why = _refusal(notes)
    assert why == (
        f"--csv: {str(notes)!r} exists and is not a file this command writes; "
        "give --force to replace it"
    )
    assert outputs.target(notes, "--csv", force=True, own=CSV) == notes
    assert notes.read_text(encoding="utf-8") == "my notes\n"  # checked, not touched


@pytest.mark.parametrize("force", [False, True])
def test_a_directory_a_fifo_or_a_device_is_refused_even_with_force(
    tmp_path: Path, force: bool
) -> None:
    assert _refusal(tmp_path, force=force) == f"--csv: {str(tmp_path)!r} is a directory"
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert _refusal(fifo, force=force).endswith("is not a regular file (a device, FIFO or socket)")
    assert _refusal("/dev/null", force=force).startswith("--csv: '/dev/null' is not a regular")


def test_a_missing_directory_or_an_empty_path_is_refused(tmp_path: Path) -> None:
    missing = tmp_path / "nope" / "run.csv"
    assert _refusal(missing) == f"--csv: directory {str(tmp_path / 'nope')!r} does not exist"
    assert _refusal("") == "--csv: an empty path"


def test_a_symlink_is_followed_to_the_file_it_names(tmp_path: Path) -> None:
    real = tmp_path / "data" / "run.csv"
    real.parent.mkdir()
    real.write_text("t,r\n", encoding="utf-8")
    link = tmp_path / "latest.csv"
    link.symlink_to(real)
    assert outputs.target(link, "--csv", own=CSV) == real  # the link itself stays a link
    dangling = tmp_path / "gone.csv"
    dangling.symlink_to(tmp_path / "nowhere" / "run.csv")
    why = _refusal(dangling)
    assert "is a symlink to" in why and why.endswith("whose directory is missing")


def test_atomic_replaces_the_target_on_success_keeping_its_mode(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    path.write_text("t,old\n", encoding="utf-8")
    path.chmod(0o640)
    with outputs.atomic(path, "w", encoding="utf-8") as fh:
        fh.write("t,new\n")
        assert path.read_text(encoding="utf-8") == "t,old\n"  # not yet: a reader sees the old
    assert path.read_text(encoding="utf-8") == "t,new\n"
    assert stat.S_IMODE(path.stat().st_mode) == 0o640
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv"]


def test_a_new_file_gets_the_umasks_mode(tmp_path: Path) -> None:
    old = os.umask(0o027)
    try:
        with outputs.atomic(tmp_path / "new.csv", "w") as fh:
            fh.write("t\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.csv").stat().st_mode) == 0o640


def test_a_failed_command_leaves_the_target_as_it_was_and_nothing_beside_it(
    tmp_path: Path,
) -> None:
    path = tmp_path / "run.csv"
    with pytest.raises(RuntimeError), outputs.atomic(path, "w") as fh:
        fh.write("t,half")
        raise RuntimeError("the disk filled up")
    assert list(tmp_path.iterdir()) == []
    path.write_text("t,old\n", encoding="utf-8")
    with pytest.raises(RuntimeError), outputs.temporary(path) as tmp:
        tmp.write_text("t,new\n", encoding="utf-8")
        raise RuntimeError("the recording failed")
    assert path.read_text(encoding="utf-8") == "t,old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv"]


def test_temporary_is_a_path_beside_the_target_that_replaces_it(tmp_path: Path) -> None:
    path = tmp_path / "out.rrd"
    with outputs.temporary(path) as tmp:
        assert tmp.parent == tmp_path and tmp != path
        tmp.write_bytes(b"RRF2")
    assert path.read_bytes() == b"RRF2" and sorted(p.name for p in tmp_path.iterdir()) == [
        "out.rrd"
    ]


def test_starts_with_recognises_a_file_by_its_first_bytes(tmp_path: Path) -> None:
    csv, other = tmp_path / "a.csv", tmp_path / "b.csv"
    csv.write_bytes(b"t,r,y\n")
    other.write_bytes(b"x")
    assert CSV(csv) and not CSV(other)
    assert not CSV(tmp_path / "missing.csv") and not CSV(tmp_path)  # unreadable: not ours
