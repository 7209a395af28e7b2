"""Serial drivers from the config: the TCLab kit and the chamber interface board.

Both devices have two outputs and two inputs. ``index`` in [[channels]] and
[[actuators]] picks which (1-based: T1/T2 and Q1/Q2 on a TCLab; temperature/humidity and
heater/humidifier on the board); without it the loop's channels are the device's first
ones in order. The file's ``timeout`` bounds one exchange (seconds); reconnect backoff is
in the file's time unit (chamber.hardware ``reconnect_policy``), and a serial link's wait
stops doubling at ``drivers.serial_device.BACKOFF_CAP`` times the first.
"""

from __future__ import annotations

from collections.abc import Callable

from chamber.config import ConfigError, LoopConfig
from chamber.hardware import reconnect_policy
from drivers.base import Driver
from drivers.channel_map import ChannelMap
from drivers.serial_device import BACKOFF_CAP

BAUD = 115200


def make_driver(device_class: Callable[..., Driver], cfg: LoopConfig, source: str) -> Driver:
    """``device_class`` (TclabDriver, FramedBoardDriver) on the file's port, behind the
    file's channels; chamber.hardware ``DRIVERS`` says which class a type is."""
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
