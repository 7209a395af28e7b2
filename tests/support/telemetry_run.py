"""A run of the loop `chamber run` composes, recorded as its telemetry sinks receive it.

``record`` runs ``chamber.service.run.compose`` on a VirtualClock and keeps every tick and
event in the order the loop produced them (an event raised during a tick comes before that
tick). ``Run.items()`` is what the telemetry bus is handed; ``Run.stream()`` is what the
service publishes: the config, then the telemetry and event payloads, with wall times
counted from ``wall0`` one second a tick so that they are known exactly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from chamber.compose import app
from chamber.config import LoopConfig
from chamber.runtime.clock import VirtualClock
from chamber.runtime.loop import Loop, Tick
from chamber.service import run as service
from chamber.telemetry import records
from chamber.telemetry.bus import Item

WALL0 = 1_750_000_000.0  # the wall clock of tick 0 in the published payloads (epoch seconds)


def chamber_meta(cfg: LoopConfig, source: str = "<test>") -> records.Meta:
    """The Meta the service gives its sinks for ``cfg``."""
    built = app.build(cfg, source)
    parts = app.build_service(cfg, built, source)
    return records.Meta(
        cfg.service.id,
        cfg.time_unit,
        cfg.sample_time,
        tuple(parts.channel_names),
        tuple(parts.actuator_names),
        tuple(c.unit for c in cfg.channels) or ("",) * built.model.n_outputs,
    )


@dataclasses.dataclass
class Run:
    cfg: LoopConfig
    meta: records.Meta
    ticks: list[Tick]
    events: list[tuple[str, dict[str, Any]]]
    order: list[tuple[str, int]]  # ("tick", i) and ("event", j) as the loop produced them
    replies: list[Any]  # what the actions returned, in order
    wall0: float = WALL0
    config_body: Mapping[str, Any] = dataclasses.field(default_factory=dict)

    def item(self, what: str, i: int) -> Item:
        if what == "tick":
            return Item("tick", self.ticks[i])
        kind, data = self.events[i]
        return Item("event", data={"kind": kind, "data": data})

    def items(self) -> Iterator[Item]:
        """Every tick and event as the bus receives it, in the loop's order."""
        for what, i in self.order:
            yield self.item(what, i)

    @property
    def telemetry(self) -> list[dict[str, Any]]:
        return [
            records.telemetry(t, self.meta, wall_time=self.wall0 + i)
            for i, t in enumerate(self.ticks)
        ]

    @property
    def config(self) -> dict[str, Any]:
        return records.config(self.meta, self.config_body)

    def event_payloads(self) -> list[dict[str, Any]]:
        return [records.event(self.meta, kind, data) for kind, data in self.events]

    def stream(self) -> list[dict[str, Any]]:
        """What the service publishes: the config, then ticks and events in their order."""
        tel, ev = self.telemetry, self.event_payloads()
        return [self.config] + [tel[i] if what == "tick" else ev[i] for what, i in self.order]


def record(
    cfg: LoopConfig,
    duration: float,
    actions: Mapping[int, Callable[[Loop], Any]] | None = None,
    *,
    on_item: Callable[[Item], None] | None = None,
    config_body: Mapping[str, Any] | None = None,
) -> Run:
    """``cfg`` composed and run for ``duration`` (the file's unit) on virtual time;
    ``actions[k](loop)`` runs after tick k, ``on_item`` gets each item as it happens."""
    run = Run(cfg, chamber_meta(cfg), [], [], [], [], config_body=dict(config_body or {}))
    holder: list[Loop] = []

    def on_tick(tick: Tick) -> None:
        run.order.append(("tick", len(run.ticks)))
        run.ticks.append(tick)
        if on_item is not None:
            on_item(run.item(*run.order[-1]))
        if actions and tick.k in actions:
            run.replies.append(actions[tick.k](holder[0]))

    def on_event(kind: str, data: Mapping[str, Any]) -> None:
        run.order.append(("event", len(run.events)))
        run.events.append((kind, dict(data)))
        if on_item is not None:
            on_item(run.item(*run.order[-1]))

    comp = service.compose(cfg, "<test>", clock=VirtualClock(), on_tick=on_tick, on_event=on_event)
    holder.append(comp.loop)
    comp.loop.run(duration)
    return run


__all__ = ["WALL0", "Run", "chamber_meta", "record"]
