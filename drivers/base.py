"""The Driver protocol: what the loop needs from any plant, real or emulated (docs/architecture.md).

A driver is told the time; it never reads a clock. ``read`` returns a timestamped
measurement in engineering units; ``write`` clamps a request to the physical actuator
range and returns what it actually applied, which the loop passes back to the controller
on the next tick. ``safe`` drives every actuator to its safe value from any state and may
be called any number of times; ``close`` leaves the actuators off.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

Vec = np.ndarray


@dataclass(frozen=True)
class Reading:
    """One sample: its time (plant time, the config's unit), the outputs, and validity."""

    t: float
    y: Vec
    ok: bool = True


@runtime_checkable
class Driver(Protocol):
    def open(self) -> None: ...

    def read(self, now: float) -> Reading: ...

    def write(self, u: Vec, now: float) -> Vec: ...

    def safe(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class Probe(Protocol):
    """A driver that can say what is connected without taking it over (an extension of
    Driver, for `chamber check-config --probe`).

    ``probe`` opens the device read only, identifies it, closes it again and returns one
    line saying what it found; it drives no actuator. It raises what ``open`` raises
    (``drivers.faults.HandshakeError``, ``DeviceMissing`` when nothing is there).
    """

    def probe(self) -> str: ...


class DriverClosedError(RuntimeError):
    """read or write on a driver that is not open."""


__all__ = ["Driver", "DriverClosedError", "Probe", "Reading", "Vec"]
