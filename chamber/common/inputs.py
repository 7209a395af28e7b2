"""Input files named on the command line (an MCAP log, a router config, a password file).

Checked before they are opened: a FIFO would block the command until some writer
appeared, a directory or a device gives an error message about something else
(``no such file``, a decoding error), so each is refused by what it is.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path


def problem(path: str | Path) -> str | None:
    """Why ``path`` cannot be read as an input file, on one line; None for a regular file."""
    if str(path) == "":
        return "an empty path"
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return "no such file"
    except OSError as exc:
        return f"cannot read: {exc.strerror or exc}"
    if stat.S_ISDIR(st.st_mode):
        return "is a directory"
    if not stat.S_ISREG(st.st_mode):
        return "is not a regular file (a device, FIFO or socket)"
    return None


__all__ = ["problem"]
