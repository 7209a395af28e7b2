"""An emulated plant behind the Driver interface: a sim_plant model plus its actuators.

Time: the driver is told ``now`` (plant time, in the model's unit) and never reads a clock.
The plant sits at sample j = floor(now / Ts); when a call names a later time the plant is
first advanced sample by sample to it, each sample holding the input last applied (ZOH)
plus the input disturbance in force at that sample's start. A ``write`` at t_k followed by
a ``read`` at t_(k+1) is therefore exactly one step of ``chamber simulate``:

    y_(k+1) = plant(u_k + q_k),   u_k = clamp(request_k)

and a skipped tick simply holds the input over two samples, as a real actuator would.
An unmatched disturbance (``unmatched``: w at a time, entering the plant's state by its
Bw) is held over each sample the same way: the sample from t_k receives w in force at
t_k, as in ``chamber simulate``.

Measurement noise, when given, is added to the true output at every ``read``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from drivers.base import DriverClosedError, Reading, Vec
from sim_plant.plant import Actuators, DelayedLinearPlant, MeasurementNoise

# A time k·Ts computed in floating point may land a hair below the sample it names.
_SAMPLE_TOL = 1e-6


class EmulatedDriver:
    """A DelayedLinearPlant with a physical input range, a disturbance and noise."""

    def __init__(
        self,
        plant: DelayedLinearPlant,
        actuators: Actuators,
        *,
        disturbance: Callable[[float], Vec] | None = None,
        noise: MeasurementNoise | None = None,
        u_safe: Vec | None = None,
        unmatched: Callable[[float], Vec] | None = None,
    ) -> None:
        if actuators.u_min.size != plant.n_inputs:
            raise ValueError(
                f"the plant has {plant.n_inputs} input(s), the actuator range "
                f"{actuators.u_min.size}"
            )
        self.plant = plant
        self.actuators = actuators
        if unmatched is not None and plant.n_unmatched == 0:
            raise ValueError("an unmatched disturbance needs a plant with its input (bw)")
        self.disturbance = disturbance
        self.unmatched = unmatched
        self.noise = noise
        # The safe value is "off": 0 where the range allows it, else the end nearest 0
        # (the lower end for a heater whose range starts above 0).
        default_safe = np.clip(np.zeros(plant.n_inputs), actuators.u_min, actuators.u_max)
        self.u_safe = actuators.clamp(default_safe if u_safe is None else np.asarray(u_safe))
        self._u = self.u_safe.copy()
        self._open = False
        self.safe_calls = 0

    # ------------------------------------------------------------------ Driver protocol

    def open(self) -> None:
        self._u = self.u_safe.copy()
        self._open = True

    def read(self, now: float) -> Reading:
        self._require_open("read")
        self._advance_to(now)
        t = self.plant_time
        y = self.plant.output()
        if self.noise is not None:
            y = y + self.noise.sample(t)
        return Reading(t, y, bool(np.all(np.isfinite(y))))

    def write(self, u: Vec, now: float) -> Vec:
        self._require_open("write")
        self._advance_to(now)
        applied = self.actuators.clamp(np.asarray(u, dtype=float))
        if applied.size != self.plant.n_inputs:
            raise ValueError(f"write needs {self.plant.n_inputs} value(s), got {applied.size}")
        self._u = applied
        return applied.copy()

    def safe(self) -> None:
        self._u = self.u_safe.copy()
        self.safe_calls += 1

    def close(self) -> None:
        self.safe()
        self._open = False

    def probe(self) -> str:
        """What the emulation is; nothing is opened or advanced."""
        p = self.plant
        y = ", ".join(f"{v:.4g}" for v in np.asarray(p.output(), dtype=float).reshape(-1))
        return (
            f"emulated plant: {p.n_outputs} output(s) x {p.n_inputs} input(s), "
            f"Ts = {p.ts:g}, output now {y}"
            + (", with measurement noise" if self.noise is not None else "")
        )

    # ------------------------------------------------------------------ emulator extras

    @property
    def outputs(self) -> Vec:
        """The input the actuators hold now (a copy)."""
        return self._u.copy()

    @property
    def plant_time(self) -> float:
        return self.plant.k * self.plant.ts

    def true_output(self) -> Vec:
        """The plant's output without measurement noise (for logs and tests only)."""
        return self.plant.output()

    # ------------------------------------------------------------------ internals

    def _require_open(self, what: str) -> None:
        if not self._open:
            raise DriverClosedError(f"{what} on an emulated driver that is not open")

    def _advance_to(self, now: float) -> None:
        ts = self.plant.ts
        target = math.floor(now / ts + _SAMPLE_TOL)
        plant = self.plant
        while plant.k < target:
            u = self._u
            if self.disturbance is not None:
                u = u + self.disturbance(plant.k * ts)
            if self.unmatched is None:
                plant.advance(u)
            else:
                plant.advance(u, self.unmatched(plant.k * ts))


__all__ = ["EmulatedDriver"]
