"""The two serial drivers as the tests build them: on a ScriptedPort (byte by byte, on the
port's own virtual time) or over a pty to an emulated device, with short timeouts."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

from drivers.serial_framed import FramedBoardDriver
from drivers.serial_port import ScriptedPort, scripted_transport
from drivers.serial_tclab import TclabDriver

SerialDriver = TypeVar("SerialDriver", FramedBoardDriver, TclabDriver)


def scripted(cls: type[SerialDriver], port: ScriptedPort, **kw: Any) -> SerialDriver:
    """``cls`` on the scripted port at 115200 baud: 0.1 s replies, a 0.3 s handshake."""
    opts: dict[str, Any] = {"reply_timeout_s": 0.1, "handshake_timeout_s": 0.3, **kw}
    return cls(port.name, transport=scripted_transport(port, 115200, timeout_s=0.1), **opts)


def opened(
    cls: type[SerialDriver],
    handshake: Callable[[ScriptedPort], ScriptedPort],
    port: ScriptedPort,
    **kw: Any,
) -> SerialDriver:
    """``scripted``, opened after ``handshake`` scripted the exchange it expects."""
    driver = scripted(cls, handshake(port), **kw)
    driver.open()
    return driver


def over_pty(cls: type[SerialDriver], port: str, **kw: Any) -> SerialDriver:
    """``cls`` on an emulated device's pty: 0.5 s replies, a 1 s handshake."""
    opts: dict[str, Any] = {"reply_timeout_s": 0.5, "handshake_timeout_s": 1.0, **kw}
    return cls(port, **opts)
