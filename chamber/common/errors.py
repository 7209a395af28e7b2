"""The one error a bad input becomes: ``FILE: key: problem`` on one line."""

from __future__ import annotations


def one_line(text: str) -> str:
    """``text`` with every control character escaped: a message that quotes a key or a
    value from a file (a TOML key may hold a newline) stays one line."""
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else repr(ch)[1:-1] for ch in text)


class ConfigError(Exception):
    """A bad configuration: str() is the one-line message 'FILE: key: problem'."""

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        where = f"{source}: {key}: " if key else f"{source}: "
        super().__init__(one_line(where + problem))


__all__ = ["ConfigError", "one_line"]
