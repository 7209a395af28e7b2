"""Reading a config file: the text, the TOML, validation, and the one-line error every
problem becomes (docs/contract.md §2.1, §4.10).

``load`` reads the file (``read_text``: a FIFO, a directory or a device is refused by what
it is, before it is opened), ``parse`` the text: nesting bounded on the raw text
(``MAX_NESTING``), ``tomllib`` (a leading byte-order mark dropped), then
``LoopConfig.model_validate``, told the file's name in its context (the warning about a
renamed key names it: chamber.config.base.renamed_keys). The first error pydantic reports
becomes one ``ConfigError``, ``FILE: key: problem``:

- the key is the error's location in the file, without pydantic's own parts (the names
  of its validators and unions, the tags of the typed sections: ``base.is_tag``), with a
  ``KeyedError``'s key appended when a validator names a sub-key;
- a key a table does not declare is "unknown key", a required one that is missing is
  "missing required key"; otherwise the validator's own text.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from chamber.common import inputs
from chamber.common.errors import ConfigError
from chamber.config.base import is_tag
from chamber.config.loop import LoopConfig
from chamber.config.numbers import KeyedError

#: Deeper than any config needs (a MIMO model nests four levels): refused before tomllib
#: or pydantic recurse into it.
MAX_NESTING = 16


def read_text(path: str | Path) -> str:
    """The UTF-8 text of the input file ``path``; a ConfigError naming it when it is not a
    regular file (chamber.common.inputs), cannot be read or is not UTF-8."""
    p = Path(path)
    why = inputs.problem(p)
    if why is not None:
        raise ConfigError(str(p), "", why)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "", "not UTF-8 text") from None


def _too_deep(text: str) -> bool:
    depth = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            if depth > MAX_NESTING:
                return True
        elif ch in "]}":
            depth = max(0, depth - 1)
    return False


def read_toml(text: str, source: str) -> dict[str, Any]:
    """The TOML document in ``text``; one ConfigError line for anything that is not one."""
    # Editors on Windows save UTF-8 with a byte-order mark; TOML allows none, so drop it.
    text = text.removeprefix("\ufeff")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(
            source, "", f"not valid TOML here: nested deeper than {MAX_NESTING} levels"
        ) from None


def _key(loc: tuple[int | str, ...]) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, str) and p.startswith("@"):
            # A KeyedError's own key, already dotted from the section it belongs to.
            key = p[1:]
            parts.append(key if not parts or key.startswith("[") else "." + key)
            continue
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif p.startswith(("function-", "tagged-union", "union[")) or "[" in p or is_tag(p):
            continue
        else:
            parts.append(("." if parts else "") + p)
    return "".join(parts) or "(top level)"


def parse(text: str, source: str) -> LoopConfig:
    # Counted on the raw text (brackets inside strings count too): a cheap bound that no
    # real config comes near, and it keeps every recursive reader far from its limit.
    if _too_deep(text):
        raise ConfigError(source, "", f"arrays or tables nested deeper than {MAX_NESTING} levels")
    raw = read_toml(text, source)
    try:
        cfg = LoopConfig.model_validate(raw, context={"source": source})
        cfg._source = source
        return cfg
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = str(err["msg"]).removeprefix("Value error, ")
        loc = tuple(err["loc"])
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, KeyedError):
            loc = (*loc, "@" + cause.key)
            msg = str(cause)
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "missing required key"
        raise ConfigError(source, _key(loc), msg) from None


def load(path: str | Path) -> LoopConfig:
    return parse(read_text(path), str(Path(path)))


__all__ = ["MAX_NESTING", "load", "parse", "read_text", "read_toml"]
