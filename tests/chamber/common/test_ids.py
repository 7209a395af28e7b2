"""chamber.common.ids: one rule for a chamber id, a segment of every zenoh key and the
start of every log file's name."""

from __future__ import annotations

import re

import pytest

from chamber.common import ids


@pytest.mark.parametrize("value", ["chamber1", "lab-2_A", "X", "0", "x" * ids.MAX_LENGTH])
def test_letters_digits_underscores_and_dashes_make_an_id(value: str) -> None:
    assert ids.problem(value) is None
    assert re.fullmatch(ids.PATTERN, value)


@pytest.mark.parametrize(
    "value",
    [
        "a b",  # a space
        "a/b",  # a second key segment
        "a*",  # zenoh wildcards
        "**",
        "a$*",
        "x\n",  # '$' would let a trailing newline through: the rule is a full match
        "é",  # letters of ASCII only: a file name every file system takes
        "..",
        "a.mcap",
    ],
)
def test_anything_else_is_refused_naming_the_value_and_the_rule(value: str) -> None:
    assert ids.problem(value) == f"{value!r}: {ids.RULE}"


def test_the_rule_says_what_an_id_may_hold() -> None:
    assert ids.RULE == "use letters, digits, '_' and '-' only"


def test_an_empty_id_is_refused() -> None:
    assert ids.problem("") == "'': an id must not be empty"


def test_a_long_id_is_refused_and_quoted_by_its_start_only() -> None:
    value = "a" * (ids.MAX_LENGTH + 1)
    assert ids.MAX_LENGTH == 64
    assert ids.problem(value) == f"{'a' * 16!r}...: at most 64 characters"


def test_every_problem_is_one_line() -> None:
    for value in ("x\n", "a\rb", "\x00", "tab\there"):
        problem = ids.problem(value)
        assert problem is not None and "\n" not in problem and "\r" not in problem
