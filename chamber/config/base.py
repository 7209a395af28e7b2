"""What every section model shares, and the sections that come in types.

Every table is a ``Strict`` model: frozen, and a key it does not declare is refused
(docs/contract.md §2.1).

A table with a ``type`` key ([controller], [controllers.NAME], [[controller.loops]],
[driver]) is a pydantic discriminated union built by ``typed_union``: one model per type,
each declaring only its own keys (the keys several types take sit on a common base), so
that the model itself refuses a key of another type. Its message names the types the key
belongs to, read off the models' fields by ``foreign_key`` (there is no table of which key
belongs to which type to keep up to date), and it is raised before the section's own
checks: "r1 is a key of type 'gpc-mr', not of 'gpc'". A key of no type of the family is
an "unknown key", as in any table.

A table whose ``type`` is missing or not one of the family's is validated as the family's
fallback model instead, whose one field, ``type``, says what is wrong with it (and ignores
every other key: with the type unknown nothing else can be judged). A value that is not a
table at all is refused as "Input should be a valid dictionary or instance of NAME", NAME
the union's (the message a single model of that name gave before the types were split).

A key renamed in a release declares its old name as a second spelling
(``validation_alias=AliasChoices("timeout_s", "timeout")``): the old one is read for one
more release, with a ``RenamedKeyWarning`` naming the file and the key (``renamed_keys``,
called by the section's model with the file's name from the validation context), and a
table giving both is refused. An error about the key names it as the file spells it.

Each choice of the union is tagged ``tag(kind)``; pydantic puts the tag in the location of
every error inside the section, and ``chamber.config.load`` drops it again (``is_tag``), so
that the message names the keys of the file only.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Mapping
from typing import Annotated, Any, Literal, Union, get_args

from pydantic import (
    AliasChoices,
    BaseModel,
    ConfigDict,
    Discriminator,
    Tag,
    ValidationInfo,
    model_validator,
)
from pydantic.fields import FieldInfo

from chamber.config.numbers import KeyedError

#: How a union's tags start (the rest is the type). A key of a file starts so only when it
#: is quoted on purpose; such a key would be left out of a message's location.
TAG = "type="
#: The fallback model's tag.
UNKNOWN = TAG + "?"


def tag(kind: str) -> str:
    """The tag of type ``kind``'s choice in its union."""
    return TAG + kind


def is_tag(part: object) -> bool:
    """Whether a part of an error's location is a union's tag rather than a key."""
    return isinstance(part, str) and part.startswith(TAG)


class RenamedKeyWarning(FutureWarning):
    """A config file spells a key by the name it had before (read for one more release)."""


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


class Fallback(BaseModel):
    """The base of a family's fallback model: only its ``type`` is looked at."""

    model_config = ConfigDict(extra="ignore", frozen=True, strict=False)


def spellings(name: str, field: FieldInfo) -> list[str]:
    """How a file may spell a field: its key (``lambda``, not ``lambda_``), then the old
    names it is still read by (``validation_alias=AliasChoices(key, old, ...)``)."""
    alias = field.validation_alias
    if isinstance(alias, AliasChoices):
        return [c for c in alias.choices if isinstance(c, str)]
    return [field.alias or name]


@functools.cache
def keys_of(model: type[BaseModel]) -> frozenset[str]:
    """The keys a model declares, old names included."""
    return frozenset(k for name, f in model.model_fields.items() for k in spellings(name, f))


def renamed_keys(model: type[BaseModel], data: Any, where: str, info: ValidationInfo) -> None:
    """Warn about every old name ``data`` (the table ``where`` of a file, as it was read)
    uses for a key of ``model`` (a ``RenamedKeyWarning`` naming the file and the key);
    refuse a table that gives a key under both names."""
    if not isinstance(data, dict):
        return
    source = (info.context or {}).get("source", "<config>")
    for name, field in model.model_fields.items():
        key, *old_names = spellings(name, field)
        for old in old_names:
            if old not in data:
                continue
            if key in data:
                raise KeyedError(old, f"the old name of {key}, which is given too: keep {key}")
            warnings.warn(
                f"{source}: {where}.{old}: renamed {key}; the old name is read until the "
                "next release",
                RenamedKeyWarning,
                stacklevel=2,
            )


def kind_of(model: type[BaseModel]) -> str:
    """The type a typed section's model stands for: its ``type`` field's one literal."""
    (kind,) = get_args(model.model_fields["type"].annotation)
    return str(kind)


#: A family of typed sections: ``{type: model}``.
Family = Mapping[str, type["TypedSection"]]


class TypedSection(Strict):
    """A section of one type of a family (the controllers, the drivers).

    Each family has a base class that says which family it is (``family``); each type's
    model narrows ``type`` to its own literal.
    """

    type: str

    @classmethod
    def family(cls) -> Family:
        """The family's types, ``{type: model}``, in the order a message lists them."""
        raise NotImplementedError

    @model_validator(mode="before")
    @classmethod
    def _no_foreign_keys(cls, data: Any) -> Any:
        if isinstance(data, dict):
            for key in data:
                problem = foreign_key(cls, str(key))
                if problem is not None:
                    raise ValueError(problem)
        return data


def foreign_key(model: type[TypedSection], key: str) -> str | None:
    """Why ``key`` may not stand in a section of ``model``'s type: it is a key of other
    types of the family (named from their fields); None when it is the model's own key or
    no type's (an unknown key, refused as such)."""
    if key in keys_of(model):
        return None
    owners = [repr(kind) for kind, other in model.family().items() if key in keys_of(other)]
    if not owners:
        return None
    return f"{key} is a key of type {' or '.join(owners)}, not of {kind_of(model)!r}"


def family_of(members: Any) -> dict[str, type[TypedSection]]:
    """``{type: model}`` of a union of typed section models, in the union's order."""
    return {kind_of(model): model for model in get_args(members)}


def one_of(kinds: tuple[str, ...]) -> Any:
    """``Literal[kinds]``: a fallback's ``type`` whose message lists the family's types."""
    return Literal.__getitem__(kinds)


def typed_union(
    members: Any, fallback: type[BaseModel], name: str, *, default: str | None = None
) -> Any:
    """The discriminated union of ``members`` (a union of typed section models) on
    ``type``, with ``fallback`` for a table of no known type; ``default`` is the type of a
    table without one (None: the fallback reports it missing). ``name`` is what a value
    that is not a table is told it should be."""
    family = family_of(members)

    def choose(value: Any) -> str | None:
        if isinstance(value, TypedSection):
            return tag(value.type)
        if not isinstance(value, dict):
            return None  # not a table: the custom error below
        kind = value.get("type", default)
        return tag(kind) if isinstance(kind, str) and kind in family else UNKNOWN

    choices = [Annotated[model, Tag(tag(kind))] for kind, model in family.items()]
    choices.append(Annotated[fallback, Tag(UNKNOWN)])
    return Annotated[
        Union[tuple(choices)],  # noqa: UP007 - built at run time from the family
        Discriminator(
            choose,
            custom_error_type="section_type",
            custom_error_message=f"Input should be a valid dictionary or instance of {name}",
        ),
    ]


__all__ = [
    "TAG",
    "UNKNOWN",
    "Fallback",
    "Family",
    "RenamedKeyWarning",
    "Strict",
    "TypedSection",
    "family_of",
    "foreign_key",
    "is_tag",
    "keys_of",
    "kind_of",
    "one_of",
    "renamed_keys",
    "spellings",
    "tag",
    "typed_union",
]
