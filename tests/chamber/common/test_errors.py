"""chamber.common.errors: a bad input is one ConfigError, ``FILE: key: problem``, and it
stays one line whatever the file put in the key or the value it quotes."""

from __future__ import annotations

import pytest

from chamber.common.errors import ConfigError, one_line


def test_the_message_names_the_file_the_key_and_the_problem() -> None:
    exc = ConfigError("lab.toml", "controller.horizon", "must be >= 1")
    assert str(exc) == "lab.toml: controller.horizon: must be >= 1"
    assert (exc.source, exc.key, exc.problem) == ("lab.toml", "controller.horizon", "must be >= 1")


def test_without_a_key_the_message_is_the_file_and_the_problem() -> None:
    assert str(ConfigError("lab.toml", "", "not UTF-8")) == "lab.toml: not UTF-8"


@pytest.mark.parametrize(
    ("text", "escaped"),
    [
        ("a\nb", "a\\nb"),
        ("tab\there", "tab\\there"),
        ("cr\rlf\n", "cr\\rlf\\n"),
        ("nul\x00", "nul\\x00"),
        ("bell\x07", "bell\\x07"),
        ("del\x7f", "del\\x7f"),
        ("line\u2028sep", "line\\u2028sep"),
    ],
)
def test_control_characters_are_escaped(text: str, escaped: str) -> None:
    assert one_line(text) == escaped


def test_printable_text_is_left_as_it_is() -> None:
    text = "T = 25 °C, 'quoted' \"both\" \\ back-slash, ünïcödé"
    assert one_line(text) is text


def test_a_key_holding_a_newline_stays_on_one_line() -> None:
    # A TOML key may be a quoted string holding a newline.
    exc = ConfigError("lab.toml", 'controllers."a\nb"', "unknown controller")
    assert str(exc) == 'lab.toml: controllers."a\\nb": unknown controller'
    assert exc.key == 'controllers."a\nb"'  # the attribute keeps what the file said
