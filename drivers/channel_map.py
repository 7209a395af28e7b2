"""Select some of a device's channels: a Driver adapter.

A TCLab has two heaters and two thermometers, a chamber board a heater, a humidifier and
two sensors; a loop may use only some of them, in its own order. ``ChannelMap`` presents
the device's outputs ``outputs[i]`` as the loop's output i and its inputs ``inputs[j]`` as
the loop's input j; every device input the loop does not use is held at its safe value.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from drivers.base import Driver, Reading, Vec


class ChannelMap:
    def __init__(
        self,
        device: Driver,
        *,
        outputs: Sequence[int],
        inputs: Sequence[int],
        device_inputs: int,
        device_safe: Sequence[float] | None = None,
    ) -> None:
        if len(set(inputs)) != len(inputs) or len(set(outputs)) != len(outputs):
            raise ValueError("a device channel can be used once only")
        if any(not 0 <= j < device_inputs for j in inputs):
            raise ValueError(f"the device has inputs 1..{device_inputs}")
        self.device = device
        self.outputs = list(outputs)
        self.inputs = list(inputs)
        self._full = (
            np.zeros(device_inputs) if device_safe is None else np.array(device_safe, dtype=float)
        )

    def open(self) -> None:
        self.device.open()

    def probe(self) -> str:
        probe = getattr(self.device, "probe", None)
        if probe is None:
            raise TypeError(f"a {type(self.device).__name__} cannot be probed")
        return str(probe())

    def read(self, now: float) -> Reading:
        r = self.device.read(now)
        y = np.asarray(r.y, dtype=float).reshape(-1)
        if any(i >= y.size for i in self.outputs):
            raise ValueError(f"the device has outputs 1..{y.size}")
        return Reading(r.t, y[self.outputs], r.ok)

    def write(self, u: Vec, now: float) -> Vec:
        full = self._full.copy()
        full[self.inputs] = np.asarray(u, dtype=float).reshape(-1)
        applied = np.asarray(self.device.write(full, now), dtype=float).reshape(-1)
        return applied[self.inputs]

    def safe(self) -> None:
        self.device.safe()

    def close(self) -> None:
        self.device.close()
