"""Composition of a whole loop from a validated config: ``build`` (the sampled model and
plant, the controller, the limits) and ``build_service`` (what `chamber run` adds: the
alternate controllers, safety limits, physical ranges and safe values). The controller
types are in chamber/compose/control.py, the models in models.py, the scenario in
scenarios.py."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from chamber.compose.control import build_controller, per_input
from chamber.compose.models import model_delay_key, sample_model, sample_unmatched
from chamber.config import (
    ConfigError,
    LoopConfig,
)
from chamber.runtime.safety import HeaterCheck, SafetyLimits
from controllers.base import Controller
from sim_plant import lti

Array = np.ndarray


@dataclass(frozen=True)
class Built:
    """A loop ready to run: the controller, its design and the plant it drives."""

    controller: Controller
    design: dict[str, Any]
    model: lti.DiscreteModel
    plant_model: lti.DiscreteModel
    u_min: Array
    u_max: Array
    y0: Array
    # The path of the plant's unmatched disturbance to its outputs ([plant] bw), or None.
    plant_unmatched: lti.DiscreteModel | None = None


def build(cfg: LoopConfig, source: str) -> Built:
    ts = cfg.sample_time
    limit = cfg.limits.delay_samples
    model = sample_model(cfg.model, ts, source, "model", delay_limit=limit)
    plant_model = (
        model
        if cfg.plant is None
        else sample_model(cfg.plant, ts, source, "plant", delay_limit=limit)
    )
    if (plant_model.n_outputs, plant_model.n_inputs) != (model.n_outputs, model.n_inputs):
        raise ConfigError(
            source,
            "plant",
            f"is {plant_model.n_outputs} x {plant_model.n_inputs} but the model is "
            f"{model.n_outputs} x {model.n_inputs}",
        )
    ctrl, info, u_min, u_max = build_controller(
        cfg.controller, model, ts, source, limits=cfg.limits, delay_key=model_delay_key(cfg)
    )
    y0_raw = cfg.true_plant.y0
    y0 = per_input(y0_raw, model.n_outputs, 0.0, "plant.y0", source, "output")
    where = "plant" if cfg.plant is not None else "model"
    unmatched = sample_unmatched(cfg.true_plant, ts, source, where)
    return Built(ctrl, info, model, plant_model, u_min, u_max, y0, unmatched)


@dataclass(frozen=True)
class ServiceParts:
    """What `chamber run` composes beyond the loop of `simulate`."""

    controllers: dict[str, Controller]
    safety: SafetyLimits
    physical_min: Array  # the actuators' physical range ([[actuators]] range)
    physical_max: Array
    u_safe: Array
    channel_names: list[str]
    actuator_names: list[str]


def build_service(cfg: LoopConfig, built: Built, source: str) -> ServiceParts:
    p, m = built.model.n_outputs, built.model.n_inputs
    if cfg.channels and len(cfg.channels) != p:
        raise ConfigError(
            source, "channels", f"the model has {p} output(s), {len(cfg.channels)} given"
        )
    if cfg.actuators and len(cfg.actuators) != m:
        raise ConfigError(
            source, "actuators", f"the model has {m} input(s), {len(cfg.actuators)} given"
        )
    if cfg.actuators:
        pmin = np.array([a.range[0] for a in cfg.actuators], dtype=float)
        pmax = np.array([a.range[1] for a in cfg.actuators], dtype=float)
        u_safe = np.array([a.safe for a in cfg.actuators], dtype=float)
        for j, a in enumerate(cfg.actuators):
            # Operating limits must lie inside what the hardware can do: never clipped
            # silently, refused at load.
            if built.u_min[j] < a.range[0] or built.u_max[j] > a.range[1]:
                raise ConfigError(
                    source,
                    "controller.u_min" if built.u_min[j] < a.range[0] else "controller.u_max",
                    f"the limits of input {j + 1} ({a.name}) must lie inside its physical "
                    f"range [{a.range[0]:g}, {a.range[1]:g}]",
                )
    else:
        # No [[actuators]]: the emulated plant's range is the operating one (maybe unbounded).
        pmin, pmax = built.u_min.copy(), built.u_max.copy()
        u_safe = np.clip(np.zeros(m), pmin, pmax)
    u_safe = np.clip(u_safe, built.u_min, built.u_max)
    controllers: dict[str, Controller] = {"main": built.controller}
    for name, section in cfg.controllers.items():
        ctrl, _, lo, hi = build_controller(
            section,
            built.model,
            cfg.sample_time,
            source,
            limits=cfg.limits,
            key=f"controllers.{name}",
            delay_key=model_delay_key(cfg),
        )
        if not (np.array_equal(lo, built.u_min) and np.array_equal(hi, built.u_max)):
            raise ConfigError(
                source,
                f"controllers.{name}.u_min",
                "every controller must use the operating limits of [controller]",
            )
        controllers[name] = ctrl
    checks = []
    for k, hc in enumerate(cfg.safety.heater_check):
        if hc.input > m or hc.channel > p:
            raise ConfigError(source, f"safety.heater_check[{k}]", "input or channel out of range")
        checks.append(
            HeaterCheck(hc.input - 1, hc.channel - 1, hc.min_duty, hc.window, hc.min_rise)
        )
    limits = SafetyLimits(
        high_limit=[c.high_limit for c in cfg.channels] if cfg.channels else (),
        hysteresis=cfg.safety.hysteresis,
        valid_min=[None if c.valid is None else c.valid[0] for c in cfg.channels],
        valid_max=[None if c.valid is None else c.valid[1] for c in cfg.channels],
        stuck_ticks=cfg.safety.stuck_ticks,
        stale_after=cfg.safety.stale_after,
        heater_checks=tuple(checks),
    )
    return ServiceParts(
        controllers,
        limits,
        pmin,
        pmax,
        u_safe,
        [c.name for c in cfg.channels] or [f"y{i + 1}" for i in range(p)],
        [a.name for a in cfg.actuators] or [f"u{j + 1}" for j in range(m)],
    )
