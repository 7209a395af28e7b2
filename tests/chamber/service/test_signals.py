"""The service's one signal handler (chamber.service.signals)."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from chamber.service.signals import STOP_SIGNALS, Signals


def test_the_first_signal_stops_and_is_named_a_second_interrupts() -> None:
    stop = threading.Event()
    signals = Signals(stop)
    signals.handle(signal.SIGTERM, None)
    assert stop.is_set() and signals.name == "SIGTERM"
    with pytest.raises(KeyboardInterrupt):
        signals.handle(signal.SIGINT, None)
    assert signals.name == "SIGTERM"


def test_installed_for_the_block_only() -> None:
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    stop = threading.Event()
    signals = Signals(stop)
    with signals.installed():
        assert all(signal.getsignal(s) == signals.handle for s in STOP_SIGNALS)
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0)
    assert {s: signal.getsignal(s) for s in STOP_SIGNALS} == before
    assert signals.name == "SIGTERM"


def test_outside_the_main_thread_nothing_is_installed() -> None:
    before = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    seen: list[object] = []

    def body() -> None:
        with Signals(threading.Event()).installed():
            seen.extend(signal.getsignal(s) for s in STOP_SIGNALS)

    worker = threading.Thread(target=body)
    worker.start()
    worker.join(5.0)
    assert seen == list(before.values())
