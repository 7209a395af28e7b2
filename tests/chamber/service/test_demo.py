"""`chamber demo`'s dashboard choice (chamber.service.demo)."""

from __future__ import annotations

import argparse
import io

import pytest
from support import DEPLOY

import chamber
from chamber.service import demo


@pytest.mark.parametrize(
    ("flag", "env", "kind"),
    [
        (None, {}, "web"),
        ("auto", {"DISPLAY": ":0"}, "viewer"),
        ("auto", {"WAYLAND_DISPLAY": "wayland-0"}, "viewer"),
        ("auto", {}, "web"),
        ("viewer", {}, "viewer"),
        ("off", {"DISPLAY": ":0"}, "off"),
    ],
)
def test_dashboard_kind(
    flag: str | None, env: dict[str, str], kind: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    for var in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    for var, value in env.items():
        monkeypatch.setenv(var, value)
    args = argparse.Namespace() if flag is None else argparse.Namespace(dashboard=flag)
    assert demo.dashboard_kind(args) == kind


def test_no_dashboard_when_off_or_without_zenoh() -> None:
    cfg = chamber.load(DEPLOY / "emulated.toml")
    off = argparse.Namespace(dashboard="off")
    assert demo.start_dashboard(cfg, off, "c1", io.StringIO()) is None
    quiet = cfg.model_copy(update={"telemetry": cfg.telemetry.model_copy(update={"zenoh": False})})
    web = argparse.Namespace(dashboard="web")
    assert demo.start_dashboard(quiet, web, "c1", io.StringIO()) is None
