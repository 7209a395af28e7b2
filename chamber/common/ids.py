"""The chamber id: one rule for `run --id`, `dashboard --chamber` and `cmd --chamber`.

An id is a segment of every zenoh key (``chamber/<id>/telemetry``) and the start of every
log file name (``<id>-<start>-<n>.mcap``), so it may hold no ``/``, no wildcard, no space
and nothing a file system treats specially. The file's ``[service] id`` follows the same
rule (chamber.config checks it with the same pattern and length).
"""

from __future__ import annotations

import re

PATTERN = r"[A-Za-z0-9_\-]+"
MAX_LENGTH = 64
RULE = "use letters, digits, '_' and '-' only"

_ID = re.compile(PATTERN)


def problem(value: str) -> str | None:
    """What is wrong with ``value`` as a chamber id, one line starting with its repr;
    None when it is fine."""
    if value == "":
        return "'': an id must not be empty"
    # fullmatch, not match with '$': '$' also matches before a trailing newline.
    if _ID.fullmatch(value) is None:
        return f"{value!r}: {RULE}"
    if len(value) > MAX_LENGTH:
        return f"{value[:16]!r}...: at most {MAX_LENGTH} characters"
    return None


__all__ = ["MAX_LENGTH", "PATTERN", "RULE", "problem"]
