"""The loop `chamber run` composes, on virtual time, for the operation and telemetry tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from chamber.config import LoopConfig, load
from chamber.runtime.clock import Clock, VirtualClock
from chamber.runtime.loop import Loop, Tick
from chamber.runtime.state import StartDecision
from chamber.service import run as service
from support import DEPLOY


def deploy_config(name: str = "emulated.toml", noise: bool = False) -> LoopConfig:
    cfg = load(DEPLOY / name)
    if not noise and cfg.scenario is not None:
        cfg = cfg.model_copy(update={"scenario": cfg.scenario.model_copy(update={"noise": None})})
    return cfg


def composed_loop(
    cfg: LoopConfig,
    actions: dict[int, Callable[[Loop], Any]] | None = None,
    *,
    clock: Clock | None = None,
    decision: StartDecision | None = None,
) -> tuple[Loop, list[Tick], list[Any]]:
    """The loop `chamber run` composes, with `actions[k](loop)` run after tick k."""
    ticks: list[Tick] = []
    replies: list[Any] = []
    holder: list[Loop] = []

    def on_tick(tick: Tick) -> None:
        ticks.append(tick)
        if actions and tick.k in actions:
            replies.append(actions[tick.k](holder[0]))

    comp = service.compose(
        cfg, "<test>", clock=clock or VirtualClock(), decision=decision, on_tick=on_tick
    )
    holder.append(comp.loop)
    return comp.loop, ticks, replies
