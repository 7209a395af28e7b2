"""The one driver factory: every [driver] type, the emulated chamber included, and the
real drivers from the config's [driver], [[channels]] and [[actuators]].

``DRIVERS`` is the one place a ``[driver] type`` becomes a builder (and names the key a
device error is reported under); ``chamber.service.run``, ``chamber.service.safe_off`` and
``chamber.service.startup`` all go through it. The drivers take plain dataclasses; this module
maps the validated config onto them and turns every problem into a ConfigError naming
the file and the key, at load time, so a service never starts half-configured.

Time: ``[driver] reconnect.backoff`` is in the file's ``time_unit``, like every time in
the file but the ``..._s`` keys; it is converted to seconds here, once, for every driver
(``reconnect_policy``), and each driver schedules its attempts on the ``now`` the loop
passes, with ``time_unit_s`` seconds per unit.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from chamber.compose import app
from chamber.config import ConfigError, LoopConfig
from drivers import calibration, usb6009
from drivers.base import Driver
from drivers.channel_map import ChannelMap
from drivers.emulated import EmulatedDriver
from drivers.reconnect import ReconnectPolicy
from drivers.serial_device import BACKOFF_CAP
from sim_plant.plant import Actuators

Builder = Callable[[LoopConfig, app.Built, app.ServiceParts, app.Scenario | None, str], Driver]


@dataclass(frozen=True)
class DriverType:
    """How one ``[driver] type`` is built, and the key that names its device."""

    build: Builder
    key: str  # what a device error is reported under (chamber.service.startup)


def make_driver(
    cfg: LoopConfig,
    built: app.Built,
    parts: app.ServiceParts,
    scenario: app.Scenario | None,
    source: str,
) -> Driver:
    """The file's [driver]: the emulated chamber, or a real device (not opened)."""
    kind = DRIVERS.get(cfg.driver.type)
    if kind is None:
        raise ConfigError(source, "driver.type", f"unknown driver {cfg.driver.type!r}")
    return kind.build(cfg, built, parts, scenario, source)


def device_key(cfg: LoopConfig) -> str:
    """The config key that names the file's device."""
    kind = DRIVERS.get(cfg.driver.type)
    return "driver" if kind is None else kind.key


def reconnect_policy(cfg: LoopConfig, backoff_cap: float = math.inf) -> ReconnectPolicy:
    """``[driver] reconnect`` in seconds; the wait stops growing at ``backoff_cap`` times
    the first one (never, by default)."""
    rc = cfg.driver.reconnect
    backoff_s = rc.backoff * cfg.seconds_per_unit
    return ReconnectPolicy(rc.attempts, backoff_s, backoff_max_s=backoff_s * backoff_cap)


def _emulated(
    cfg: LoopConfig,
    built: app.Built,
    parts: app.ServiceParts,
    scenario: app.Scenario | None,
    source: str,
) -> Driver:
    return EmulatedDriver(
        app.make_plant(built),
        Actuators(parts.physical_min, parts.physical_max),
        disturbance=None if scenario is None else scenario.disturbance.at,
        noise=None if scenario is None else scenario.make_noise(),
        u_safe=parts.u_safe,
    )


def _needs_io(cfg: LoopConfig, source: str) -> None:
    if not cfg.channels or not cfg.actuators:
        raise ConfigError(
            source,
            "channels" if not cfg.channels else "actuators",
            f"a {cfg.driver.type} driver needs them",
        )


def _serial(device: str) -> Builder:
    """The builder of a serial driver class (``module:Class``), imported when used."""

    def build(
        cfg: LoopConfig,
        built: app.Built,
        parts: app.ServiceParts,
        scenario: app.Scenario | None,
        source: str,
    ) -> Driver:
        import importlib

        module, name = device.split(":")
        _needs_io(cfg, source)
        return make_serial_driver(getattr(importlib.import_module(module), name), cfg, source)

    return build


def _cal(spec: Any, key: str, source: str) -> calibration.Calibration:
    if spec is None:
        raise ConfigError(source, key, "an analog input needs a calibration")
    try:
        return calibration.from_spec(spec.model_dump(exclude_none=True))
    except ValueError as exc:
        raise ConfigError(source, key, str(exc)) from None


def _usb6009(
    cfg: LoopConfig,
    built: app.Built,
    parts: app.ServiceParts,
    scenario: app.Scenario | None,
    source: str,
) -> Driver:
    _needs_io(cfg, source)
    inputs: list[usb6009.AnalogInput] = []
    for i, ch in enumerate(cfg.channels):
        key = f"channels[{i}]"
        if ch.ai is None:
            raise ConfigError(source, f"{key}.ai", "a usb6009 channel needs ai (ai0 .. ai7)")
        if ch.range is None:
            allowed = ", ".join(f"[-{r:g}, {r:g}]" for r in usb6009.RANGES_V[ch.terminal])
            raise ConfigError(
                source,
                f"{key}.range",
                f"set the input range explicitly ({ch.terminal}: {allowed} V); the "
                "driver's defaults are wrong for this device",
            )
        try:
            inputs.append(
                usb6009.AnalogInput(
                    ch.name,
                    ch.ai,
                    ch.terminal,
                    ch.range[0],
                    ch.range[1],
                    _cal(ch.calibration, f"{key}.calibration", source),
                    temp_from=ch.temp_from,
                )
            )
        except ValueError as exc:
            raise ConfigError(source, key, str(exc)) from None
    outputs: list[usb6009.Output] = []
    for j, act in enumerate(cfg.actuators):
        key = f"actuators[{j}]"
        if act.safe != 0.0 or act.range != (0.0, 1.0):
            raise ConfigError(
                source, key, "a usb6009 output is a duty in [0, 1] whose safe value is 0"
            )
        try:
            if act.ao is not None:
                outputs.append(usb6009.AnalogOutputDuty(act.name, act.ao))
            elif act.line is not None:
                period = cfg.sample_time if act.period is None else act.period
                outputs.append(
                    usb6009.DigitalTimeProportioned(
                        act.name,
                        act.line,
                        period * cfg.seconds_per_unit,
                        active_low=act.active_low,
                    )
                )
            else:
                raise ConfigError(source, key, "a usb6009 output needs ao or line")
        except ValueError as exc:
            raise ConfigError(source, key, str(exc)) from None
    assert cfg.driver.device is not None  # checked by DriverSection
    try:
        return usb6009.Usb6009Driver(
            inputs,
            outputs,
            device=cfg.driver.device,
            reconnect=reconnect_policy(cfg),
            samples_per_read=max(ch.samples for ch in cfg.channels),
            time_unit_s=cfg.seconds_per_unit,
        )
    except ValueError as exc:
        raise ConfigError(source, "driver", str(exc)) from None


# The one mapping from [driver] type to its builder.
DRIVERS: dict[str, DriverType] = {
    "emulated": DriverType(_emulated, "driver"),
    "usb6009": DriverType(_usb6009, "driver.device"),
    "tclab": DriverType(_serial("drivers.serial_tclab:TclabDriver"), "driver.port"),
    "framed": DriverType(_serial("drivers.serial_framed:FramedBoardDriver"), "driver.port"),
}


__all__ = ["DRIVERS", "DriverType", "device_key", "make_driver", "reconnect_policy"]


# Serial drivers: the TCLab kit and the chamber interface board. Both devices have two
# outputs and two inputs; ``index`` in [[channels]] and [[actuators]] picks which
# (1-based); without it the loop's channels are the device's first ones in order.

BAUD = 115200


def make_serial_driver(device_class: Callable[..., Driver], cfg: LoopConfig, source: str) -> Driver:
    """``device_class`` (TclabDriver, FramedBoardDriver) on the file's port, behind the
    file's channels; chamber.compose.drivers ``DRIVERS`` says which class a type is."""
    d = cfg.driver
    assert d.port is not None  # checked by DriverSection
    if d.reconnect.attempts < 1:
        raise ConfigError(source, "driver.reconnect.attempts", "a serial driver needs >= 1")
    device = device_class(
        d.port,
        baudrate=d.baud or BAUD,
        reply_timeout_s=d.timeout,
        reconnect=reconnect_policy(cfg, BACKOFF_CAP),
        time_unit_s=cfg.seconds_per_unit,
    )
    outputs = _indices([c.index for c in cfg.channels], 2, "channels", source)
    inputs = _indices([a.index for a in cfg.actuators], 2, "actuators", source)
    for j, a in enumerate(cfg.actuators):
        if a.range != (0.0, 1.0) or a.safe != 0.0:
            raise ConfigError(
                source, f"actuators[{j}]", f"a {d.type} output is a duty in [0, 1], safe at 0"
            )
    return ChannelMap(device, outputs=outputs, inputs=inputs, device_inputs=2)


def _indices(given: list[int | None], n: int, key: str, source: str) -> list[int]:
    if all(i is None for i in given):
        return list(range(len(given)))
    if any(i is None for i in given):
        raise ConfigError(source, key, "give index on every entry or on none")
    idx = [int(i) - 1 for i in given if i is not None]
    for k, i in enumerate(idx):
        if not 0 <= i < n:
            raise ConfigError(source, f"{key}[{k}].index", f"the device has 1..{n}")
    if len(set(idx)) != len(idx):
        raise ConfigError(source, key, "each device channel can be used once")
    return idx
