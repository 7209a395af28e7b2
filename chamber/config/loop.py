"""The whole file: ``LoopConfig`` (docs/contract.md §2.2) and the rules that join its tables.

Each table checks its own keys (chamber/config/model.py, controllers.py, drivers.py,
sections.py); what needs two of them is checked here, at load, so that every command
refuses such a file alike: the per-channel lists and counts against the model's outputs
and inputs, the names of channels and actuators, a scenario's length against
``[limits] ticks``, every set-point a file can ask for against its channel's ``valid``
range and ``high_limit`` (the scenario's and every program segment's; a program is read
in full here, with ``chamber.runtime.program.from_spec``), the calibration of every
channel a driver reads as an analog input, that a state-space controller type
(``fsa-dtc``, ``artstein``) has a one-input one-output state-space ``[model]``, and that a
scenario's unmatched disturbance has the plant's ``bw`` to enter by.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

from pydantic import Field, PrivateAttr, model_validator

from chamber.common.units import SECONDS_PER_UNIT
from chamber.config.base import Strict
from chamber.config.controllers import STATE_SPACE_TYPES, ControllerSection
from chamber.config.drivers import (
    ActuatorSection,
    ChannelSection,
    DriverSection,
    EmulatedSection,
    calibration_problem,
)
from chamber.config.model import ModelSection
from chamber.config.numbers import KeyedError, Num, per_output
from chamber.config.sections import (
    LimitsSection,
    ProgramSection,
    SafetySection,
    ScenarioSection,
    ServiceSection,
    TelemetrySection,
)
from chamber.runtime import program
from chamber.runtime.safety import setpoint_problem


class LoopConfig(Strict):
    time_unit: Literal["s", "min"]
    # Bounded below so that a model sampled at Ts keeps its digits (1e-300 would leave a
    # numerator that underflows to zero) and above by a day of minutes.
    sample_time: Num = Field(ge=1e-6, le=1e6)
    model: ModelSection
    plant: ModelSection | None = None
    controller: ControllerSection
    controllers: dict[str, ControllerSection] = Field(default_factory=dict)
    scenario: ScenarioSection | None = None
    service: ServiceSection = Field(default_factory=ServiceSection)
    driver: DriverSection = Field(default_factory=EmulatedSection)
    channels: list[ChannelSection] = Field(default_factory=list)
    actuators: list[ActuatorSection] = Field(default_factory=list)
    safety: SafetySection = Field(default_factory=SafetySection)
    programs: dict[str, ProgramSection] = Field(default_factory=dict)
    telemetry: TelemetrySection = Field(default_factory=TelemetrySection)
    # Where the file came from, named in errors found after load (set by ``parse``).
    _source: str = PrivateAttr(default="<config>")
    limits: LimitsSection = Field(default_factory=LimitsSection)

    @model_validator(mode="after")
    def _names(self) -> LoopConfig:
        if "main" in self.controllers:
            raise ValueError("controllers: 'main' is the name of [controller]; choose another")
        for kind, items in (("channels", self.channels), ("actuators", self.actuators)):
            names = [c.name for c in items]
            if len(set(names)) != len(names):
                raise ValueError(f"{kind}: names must be unique")
        self._check_counts()
        self._check_setpoints()
        return self

    @model_validator(mode="after")
    def _state_space(self) -> LoopConfig:
        sections = {"controller": self.controller}
        sections.update({f"controllers.{n}": c for n, c in self.controllers.items()})
        for key, section in sections.items():
            if section.type not in STATE_SPACE_TYPES:
                continue
            if not self.model.is_state_space:
                raise KeyedError(
                    key,
                    f"{section.type} needs a state-space [model] (a, b, c and delay, or "
                    "domain = 'z' with delay_steps), not a transfer function",
                )
            p, m = self.model.shape()
            if (p, m) != (1, 1):
                raise KeyedError(
                    key,
                    f"{section.type} controls one input and one output; the model is {p} x {m}",
                )
        sc = self.scenario
        if sc is None or not sc.unmatched_disturbance:
            return self
        if self.true_plant.bw is None:
            where = "[plant]" if self.plant is not None else "[model] (there is no [plant])"
            raise KeyedError(
                "scenario.unmatched_disturbance",
                f"needs bw = [[...]] in {where}: the n x 1 input by which w enters the state",
            )
        for k, (_, v) in enumerate(sc.unmatched_disturbance):
            if isinstance(v, list) and len(v) != 1:
                raise KeyedError(
                    f"scenario.unmatched_disturbance[{k}]",
                    f"needs one value (bw has one column), got {len(v)}",
                )
        return self

    @model_validator(mode="after")
    def _scenario_ticks(self) -> LoopConfig:
        # limits.ticks, checked here so that every command refuses such a file alike (the
        # scenario drives `simulate` and an emulated `run`); simulate's memory is checked
        # where the scenario is built (chamber.compose.scenarios.build_scenario).
        sc, limit = self.scenario, self.limits.ticks
        if sc is None:
            return self
        ratio = sc.duration / self.sample_time
        if not (math.isfinite(ratio) and round(ratio) + 1 <= limit):
            ticks = f"{round(ratio) + 1} ticks" if ratio < 1e15 else f"about {ratio:.3g} ticks"
            raise KeyedError(
                "scenario.duration",
                f"{sc.duration:g} / sample_time {self.sample_time:g} is {ticks}; a scenario "
                f"lasts at most {limit} (limits.ticks)",
            )
        return self

    @model_validator(mode="after")
    def _calibrations(self) -> LoopConfig:
        problem = calibration_problem(self.driver, self.channels)
        if problem is not None:
            raise problem
        return self

    def _check_counts(self) -> None:
        """Every per-channel list against the model's outputs (p) and inputs (m)."""
        p, m = self.model.shape()
        if self.plant is not None and self.plant.shape() != (p, m):
            pp, pm = self.plant.shape()
            raise KeyedError("plant", f"is {pp} x {pm} but the model is {p} x {m}")
        for key, items, n, what in (
            ("channels", self.channels, p, "output"),
            ("actuators", self.actuators, m, "input"),
        ):
            if items and len(items) != n:
                raise KeyedError(key, f"the model has {n} {what}(s), {len(items)} given")
        rate = self.service.setpoint_rate
        if isinstance(rate, list) and len(rate) not in (1, p):
            raise KeyedError("service.setpoint_rate", per_output(p, len(rate)))
        for k, hc in enumerate(self.safety.heater_check):
            if hc.input > m:
                raise KeyedError(f"safety.heater_check[{k}].input", f"the model has {m} input(s)")
            if hc.channel > p:
                raise KeyedError(
                    f"safety.heater_check[{k}].channel", f"the model has {p} output(s)"
                )

    def _check_setpoints(self) -> None:
        """Every set-point the file can ask for, held to the channels' rule
        (chamber.runtime.safety.setpoint_problem): the scenario's and every program's targets."""
        p, _ = self.model.shape()

        def check(values: Sequence[float | None], key: str) -> None:
            for i, v in enumerate(values):
                if v is None or not self.channels:
                    continue
                c = self.channels[i] if i < len(self.channels) else None
                if c is None:
                    continue
                lo, hi = (None, None) if c.valid is None else c.valid
                why = setpoint_problem(float(v), i, c.high_limit, lo, hi)
                if why is not None:
                    raise KeyedError(key, why)

        if self.scenario is not None:
            for k, (_, v) in enumerate(self.scenario.setpoint):
                if isinstance(v, list) and len(v) != p:
                    raise KeyedError(
                        f"scenario.setpoint[{k}]",
                        f"needs {p} values (one per output), got {len(v)}",
                    )
                check(v if isinstance(v, list) else [v] * p, f"scenario.setpoint[{k}]")
        for name, section in self.programs.items():
            try:
                prog = program.from_spec(section.segments, p, repeat=section.repeat)
            except program.ProgramSpecError as exc:
                raise KeyedError(f"programs.{name}.{exc.where}", exc.problem) from None
            for i, seg in enumerate(prog.segments):
                target = program.target_of(seg)
                if target is not None:
                    check(list(target), f"programs.{name}.segments[{i}].to")

    @property
    def source(self) -> str:
        return self._source

    @property
    def true_plant(self) -> ModelSection:
        return self.plant if self.plant is not None else self.model

    @property
    def seconds_per_unit(self) -> float:
        return SECONDS_PER_UNIT[self.time_unit]


__all__ = ["LoopConfig"]
