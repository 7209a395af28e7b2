"""The serial devices failing mid-run, over a real pty to their emulators: the chamber
board or the TCLab unplugged, the board's replies turned to garbage, cut short or with bad
checksums. The loop latches the fault with the port in its message and the device's own
outputs (the board's duties, the kit's heaters) end off.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from support.fault_rig import Hold
from support.serial_rigs import SerialDriver, over_pty

from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Guards, Hooks, Loop, Plant, Tick
from chamber.runtime.modes import Controllers
from chamber.runtime.safety import Safety, SafetyLimits
from chamber.runtime.setpoints import SetpointSources
from drivers.reconnect import LinkState, ReconnectPolicy
from drivers.serial_emulators import EmulatedChamberBoard, EmulatedTclab
from drivers.serial_framed import FramedBoardDriver
from drivers.serial_tclab import TclabDriver


@pytest.fixture
def vclock() -> VirtualClock:
    return VirtualClock()


@pytest.fixture
def board(vclock: VirtualClock) -> Iterator[EmulatedChamberBoard]:
    with EmulatedChamberBoard(clock=vclock.now, watchdog_s=5.0) as dev:
        yield dev


@pytest.fixture
def kit(vclock: VirtualClock) -> Iterator[EmulatedTclab]:
    with EmulatedTclab(clock=vclock.now) as dev:
        yield dev


def _serial_loop(
    driver: FramedBoardDriver | TclabDriver,
    clock: VirtualClock,
    device: Callable[[], tuple[float, float]],
    callbacks: list[Callable[[Tick], None]],
) -> tuple[Loop, list[Tick], list[tuple[float, float]]]:
    """A 1 s tick in seconds (the serial drivers' reconnect policy is in loop time)."""
    ticks: list[Tick] = []
    seen: list[tuple[float, float]] = []

    def on_tick(tick: Tick) -> None:
        ticks.append(tick)
        seen.append(device())
        for cb in callbacks:
            cb(tick)

    loop = Loop(
        plant=Plant(driver=driver, ts=1.0, u_min=np.zeros(2), u_max=np.ones(2)),
        controllers=Controllers(Hold([0.6, 0.3], 1.0)),
        clock=clock,
        setpoints=SetpointSources(lambda t: np.array([30.0, 50.0])),
        guards=Guards(Safety(SafetyLimits(), 2), max_bad_readings=2),
        hooks=Hooks(on_tick=on_tick),
    )
    return loop, ticks, seen


K_GONE = 4  # the first tick after the device is unplugged


def _run_unplugged(
    cls: type[SerialDriver],
    device: EmulatedChamberBoard | EmulatedTclab,
    vclock: VirtualClock,
    held: Callable[[], tuple[float, float]],
    on: tuple[float, float],
) -> tuple[SerialDriver, list[tuple[float, float]]]:
    """12 s of the loop with ``device`` unplugged after tick K_GONE - 1; the driver, and
    the outputs as the device held them at each tick (``on`` until it was unplugged)."""
    reconnect = ReconnectPolicy(backoff_s=1.0, backoff_max_s=2.0, max_attempts=2)
    drv = over_pty(cls, device.port, reconnect=reconnect)
    callbacks: list[Callable[[Tick], None]] = []
    loop, ticks, seen = _serial_loop(drv, vclock, held, callbacks)
    callbacks.append(lambda t: device.unplug() if t.k == K_GONE - 1 else None)
    summary = loop.run(12.0)
    assert seen[:K_GONE] == [on] * K_GONE
    assert [t.mode for t in ticks[:K_GONE]] == ["run"] * K_GONE
    assert all(t.mode == "safe" for t in ticks[K_GONE + 2 :])
    assert all(float(t.u_applied.max()) == 0.0 for t in ticks[K_GONE:])
    # Two failed reads ride through, the third latches; the reconnects (at 1 s, then 2 s
    # later) fail on the missing port and the second one is the last: DriverFault.
    codes = [a.code for a in summary.alarms]
    assert codes == ["sensor_failed", "driver_fault"]
    fault = summary.alarms[1]
    assert device.port in fault.message and "2 reconnect attempts failed" in fault.message
    return drv, seen


@pytest.mark.realtime
def test_framed_board_unplugged_mid_run(board: EmulatedChamberBoard, vclock: VirtualClock) -> None:
    drv, _ = _run_unplugged(FramedBoardDriver, board, vclock, lambda: board.duties, (0.6, 0.3))
    # Nothing can reach an unplugged board: the driver tried, and recorded that it could
    # not; the board's own watchdog (5 s without a frame) is what turns it off.
    assert drv.safe_failures >= 1 and "board watchdog" in (drv.last_safe_error or "")
    assert drv.link.state is LinkState.CLOSED
    board.true_outputs()  # the board's clock has run on past its watchdog
    assert board.duties == (0.0, 0.0) and board.watchdog_trips == 1


@pytest.mark.realtime
def test_tclab_unplugged_mid_run(kit: EmulatedTclab, vclock: VirtualClock) -> None:
    drv, seen = _run_unplugged(TclabDriver, kit, vclock, lambda: kit.heater_pct, (60.0, 30.0))
    # The kit runs on USB power: unplugged, its heaters are off.
    assert seen[K_GONE:] == [(0.0, 0.0)] * (len(seen) - K_GONE)
    assert drv.safe_failures >= 1 and "port not open" in (drv.last_safe_error or "")
    assert kit.heater_pct == (0.0, 0.0)


@pytest.mark.realtime
@pytest.mark.parametrize("kind", ["garbage", "partial", "bad_checksum", "mixed"])
def test_framed_board_bad_replies_fault_with_the_board_off(
    board: EmulatedChamberBoard, vclock: VirtualClock, kind: str
) -> None:
    # From tick 3 on every reply is bad. Each exchange tries twice; two failed exchanges
    # in a row are a DriverFault, after the driver has sent OFF (which the board obeys,
    # whatever happens to its reply).
    drv = over_pty(
        FramedBoardDriver, board.port, reply_timeout_s=0.1, bad_frame_limit=2, fault_after=2
    )
    callbacks: list[Callable[[Tick], None]] = []
    loop, ticks, seen = _serial_loop(drv, vclock, lambda: board.duties, callbacks)
    k_bad = 3
    kinds = ["garbage", "partial", "bad_checksum"] if kind == "mixed" else [kind]

    def inject(tick: Tick) -> None:
        if tick.k == k_bad - 1:
            for _ in range(10):
                for each in kinds:
                    board.inject(each)

    callbacks.append(inject)
    started = time.monotonic()
    summary = loop.run(8.0)
    assert time.monotonic() - started < 5.0  # every bad reply is bounded by 0.1 s
    assert seen[:k_bad] == [(0.6, 0.3)] * k_bad
    # The first bad tick: the reading failed, the safe value went out (SD 0, 0).
    assert ticks[k_bad].mode == "run" and seen[k_bad] == (0.0, 0.0)
    # That write (SD 0, 0, its echo bad too) was the second failed exchange in a row:
    # the driver sent OFF and declared the fault, which the next tick's read reports.
    # The reads keep failing, so sensor_failed latches two ticks later as well.
    assert [a.code for a in summary.alarms] == ["driver_fault", "sensor_failed"]
    alarm = summary.alarms[0]
    assert alarm.t == ticks[k_bad + 1].t
    assert "2 failed exchanges in a row" in alarm.message and board.port in alarm.message
    counted = {"bad_checksum": "checksum"}
    assert set(drv.errors.counts) == {counted.get(k, k) for k in kinds}
    assert all(t.mode == "safe" for t in ticks[k_bad + 1 :])
    assert seen[k_bad:] == [(0.0, 0.0)] * (len(seen) - k_bad)
    assert board.received[-1].startswith(b"$OFF*") and board.duties == (0.0, 0.0)
