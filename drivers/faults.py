"""Driver faults: the conditions after which a driver cannot go on and the loop goes SAFE.

``drivers.base`` defines the Driver protocol and ``DriverClosedError`` (a call on a driver
that is not open, a programming error). A ``DriverFault`` is different: the device itself
is gone, answers wrongly or keeps sending bad data, and retrying within the driver has
already been tried and bounded. The message names the device (a serial port path, a DAQ
device name) so an operator can act on it without a traceback.
"""

from __future__ import annotations


class DriverFault(RuntimeError):
    """The device cannot be used; the driver has done what it could to leave it safe."""

    def __init__(self, message: str, *, device: str | None = None) -> None:
        super().__init__(message)
        self.device = device
        self.reason = message


class HandshakeError(DriverFault):
    """Opening found no device, or a device that did not identify as the one expected."""


class DeviceMissing(HandshakeError):
    """Nothing usable is where the configuration points: no such port, a path that is not
    a serial port, no permission to open it, no NI-DAQmx installed, no such DAQ device.

    A configuration or installation problem: trying again changes nothing until someone
    acts, unlike a device that is there but fails (a ``HandshakeError``: no answer, the
    wrong device, a port held by another process). The message says what is missing and
    why, without the device's name in front (the caller names the config key).
    """


__all__ = ["DeviceMissing", "DriverFault", "HandshakeError"]
