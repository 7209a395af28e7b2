"""A file on a disk that fills up: what a sink's ``open_file`` hands back in the tests of
a full disk (the MCAP log, the telemetry robustness suite)."""

from __future__ import annotations

import errno
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


class DiskFile:
    """A binary file whose writes fail with ENOSPC while ``full()`` says so.

    ``full`` is asked once per write, so it may count the writes. With ``partial`` a
    failing write first puts a third of its data on the disk, as a short write does. With
    no ``path`` there is no file at all: every write must fail, and ``fileno`` has no
    descriptor to give.
    """

    def __init__(
        self, path: Path | None, full: Callable[[], bool], *, partial: bool = False
    ) -> None:
        self.fh = None if path is None else open(path, "xb", buffering=0)
        self.full, self.partial = full, partial

    def write(self, data: Any) -> int:
        if self.full() or self.fh is None:
            if self.partial and self.fh is not None:
                self.fh.write(bytes(data)[: len(data) // 3])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n: int = self.fh.write(data)
        return n

    def flush(self) -> None:
        pass

    def fileno(self) -> int:
        if self.fh is None:
            raise OSError(errno.EBADF, "no descriptor")
        return self.fh.fileno()

    def close(self) -> None:
        if self.fh is not None:
            self.fh.close()
