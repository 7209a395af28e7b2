"""Loopback endpoints for the tests that open sockets or zenoh sessions (127.0.0.1 only)."""

from __future__ import annotations

import contextlib
import socket
from collections.abc import Iterator


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listened on a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def free_endpoint() -> str:
    """A zenoh endpoint on a ``free_port``: ``tcp/127.0.0.1:PORT``."""
    return f"tcp/127.0.0.1:{free_port()}"


@contextlib.contextmanager
def taken_port() -> Iterator[int]:
    """A TCP port on 127.0.0.1 that a plain socket listens on for the block's duration."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        yield int(s.getsockname()[1])
