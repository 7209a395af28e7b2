"""Fixtures shared by the benchmarks: the thesis's thermal chamber and its SDTC."""

from __future__ import annotations

from importlib import resources

from chamber.compose import app, scenarios
from chamber.compose.app import Built
from chamber.compose.scenarios import Scenario
from chamber.config import parse
from controllers import sdtc
from controllers.sdtc import Sdtc
from sim_plant.plant import DelayedLinearPlant

__all__ = ["Sdtc", "chamber_scenario", "chamber_sdtc", "plant_of"]


def chamber_sdtc(d: int) -> Sdtc:
    """The chamber's SDTC of (3.43)-(3.44) for a model 0.12 z^-1/(1 - z^-1) z^-d."""
    design = sdtc.design(
        [0.0, 0.12],
        [1.0, -1.0],
        d,
        closed_loop_poles=[0.9],
        filter_den=sdtc.filter_denominator([0.9, 0.95]),
    )
    return Sdtc(design, 0.2, 0.0, 1.0)


def chamber_scenario(ticks: int) -> tuple[Built, Scenario]:
    """The embedded demo chamber with its scenario stretched to `ticks` samples."""
    text = resources.files("chamber").joinpath("defaults/demo.toml").read_text("utf-8")
    text = text.replace("duration = 60.0", f"duration = {ticks * 0.2:.1f}")
    cfg = parse(text, "demo.toml")
    built = app.build(cfg, "demo.toml")
    return built, scenarios.build_scenario(cfg, built, "demo.toml")


def plant_of(built: Built) -> DelayedLinearPlant:
    return scenarios.make_plant(built)
