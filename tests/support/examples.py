"""The thesis's examples as config text, one copy each (the reference values that go with
them stay in the tests that check them).

- ``example3``: example 3 of chapter 3, (3.35)-(3.38): e^(-4s)/(s(s + 1)), seconds,
  Ts = 0.2 s, the SDTC of (3.37), and Table 1's run (a unit set-point step at 0 s, an
  input disturbance of -0.1 at 65 s, noise of variance 0.001 from 120 s, 150 s).
- ``chamber_342``: the chamber of §3.5 designed on (3.42)-(3.44), minutes: 0.6 e^(-2s)/s
  and its SDTC.
- ``p22_model`` and ``mimo_538_model``: the chamber identified in (5.38), minutes: its
  temperature channel P22 alone, and the 2x2 of humidity and temperature by humidifier
  and heater.

Each returns TOML text; a test appends the tables it needs ([plant], [limits] ...) or
edits one key with ``support.cli_run.edit_once``. (5.38) is also here as numbers
(``TABLE_538``) and sampled (``sampled_538``), for the tests that take a model directly.
"""

from __future__ import annotations

from collections.abc import Sequence

from sim_plant import lti

SECONDS = 'time_unit = "s"\nsample_time = {ts}\n'
MINUTES = 'time_unit = "min"\nsample_time = 0.2\n'


def _list(values: Sequence[float]) -> str:
    return "[" + ", ".join(repr(float(v)) for v in values) + "]"


def example3(
    *,
    delay: float = 4.0,
    ts: float = 0.2,
    plant_delay: float | None = None,
    filter_poles: Sequence[float] = (0.87, 0.965),
    u_limits: tuple[float, float] | None = None,
    duration: float = 150.0,
    disturbance: tuple[float, float] = (65.0, -0.1),
    noise: bool = True,
) -> str:
    """Example 3 with Table 1's run: the model's dead time ``delay`` (s), a [plant] with
    another dead time when ``plant_delay`` is given, the SDTC's robustness filter, its
    operating limits, and the scenario's length, input step and noise (on or off)."""
    text = SECONDS.format(ts=ts)
    text += f"[model]\nnum = [1.0]\nden = [1.0, 1.0, 0.0]\ndelay = {delay!r}\n"
    if plant_delay is not None:
        text += f"[plant]\nnum = [1.0]\nden = [1.0, 1.0, 0.0]\ndelay = {plant_delay!r}\n"
    text += (
        '[controller]\ntype = "sdtc"\nclosed_loop_poles = [0.9, 0.5, 0.3]\n'
        f"filter_poles = {_list(filter_poles)}\n"
    )
    if u_limits is not None:
        text += f"u_min = {u_limits[0]!r}\nu_max = {u_limits[1]!r}\n"
    text += f"[scenario]\nduration = {duration!r}\nsetpoint = [[0.0, 1.0]]\n"
    text += f"input_disturbance = [{_list(disturbance)}]\n"
    if noise:
        text += "noise = { start = 120.0, variance = 0.001, seed = 1 }\n"
    return text


def chamber_342(delay: float = 2.0) -> str:
    """(3.42)-(3.44): the integrating model 0.6 e^(-delay s)/s and its SDTC, minutes."""
    return (
        MINUTES
        + f"[model]\nnum = [0.6]\nden = [1.0, 0.0]\ndelay = {delay!r}\n"
        + '[controller]\ntype = "sdtc"\nclosed_loop_poles = [0.9]\nfilter_poles = [0.9, 0.95]\n'
    )


def p22_model(delay: float = 1.86, table: str = "model") -> str:
    """(5.38)'s P22, the temperature by the heater: 23.66 e^(-delay s)/(36.71 s + 1)."""
    return f"[{table}]\nnum = [23.66]\nden = [36.71, 1.0]\ndelay = {delay!r}\n"


# (5.38), minutes: (num, den, delay) of each element, by output (humidity, temperature) and
# input (humidifier, heater).
TABLE_538 = (
    (([10.6], [2.738, 1.0], 0.22), ([-7.099], [6.482, 1.0], 0.13)),
    (([-1.123], [2.829, 1.0], 0.0), ([23.66], [36.71, 1.0], 1.86)),
)


def sampled_538(ts: float = 0.2) -> lti.DiscreteModel:
    """(5.38) sampled exactly (zero-order hold, fractional delays) every ``ts`` minutes."""
    rows = tuple(tuple(lti.sample_tf(n, d, ts, h) for n, d, h in row) for row in TABLE_538)
    return lti.DiscreteModel(rows, ts)


def _nested(part: int) -> str:
    """TABLE_538's nums (0) or dens (1) as one TOML array, by output and input."""
    rows = ("[" + ", ".join(_list(e[part]) for e in row) + "]" for row in TABLE_538)
    return "[" + ", ".join(rows) + "]"


def mimo_538_model(
    delays: Sequence[Sequence[float]] = tuple(tuple(e[2] for e in row) for row in TABLE_538),
    table: str = "model",
) -> str:
    """(5.38), 2x2: humidity and temperature by humidifier and heater, minutes."""
    rows = ", ".join(_list(row) for row in delays)
    return f"[{table}]\nnum = {_nested(0)}\nden = {_nested(1)}\ndelay = [{rows}]\n"
