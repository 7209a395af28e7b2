"""The unmatched disturbance, x(k+1) = Ad x + Bd u(k-d) + Bw w(k), in `chamber simulate`
and in the emulated driver (docs/contract.md §2.3, §2.6, §3), on a discrete state-space
plant whose run is computed by hand; the matched disturbance (input_disturbance) beside
it. A loop without bw is unchanged (the rest of the suite holds it to its numbers)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from support.array_only import array_only
from support.cli_run import write_config
from support.service_loop import composed_loop

from chamber import api
from chamber.cli import main as cli
from chamber.compose import app, scenarios, simulation
from chamber.config import parse
from drivers.emulated import EmulatedDriver

PLANT = """domain = "z"
a = [[0.5, 1.0], [0.0, 0.25]]
b = [[0.0], [1.0]]
c = [[1.0, 0.0]]
delay_steps = 1
"""

# The PID (kp = -1, no integral action) asks for u = -(100 - y) < 0, clipped to 0: the
# plant moves by its disturbances alone.
LOOP = f"""time_unit = "s"
sample_time = 1.0
[model]
{PLANT}[plant]
{PLANT}bw = [[1.0], [0.5]]
y0 = 10.0
[controller]
type = "pid"
kp = -1.0
u_min = 0.0
u_max = 1.0
[scenario]
duration = 5.0
setpoint = [[0.0, 100.0]]
input_disturbance = [[3.0, 2.0]]
unmatched_disturbance = [[1.0, 1.0]]
"""

# By hand: x_(k+1) = Ad x_k + Bd (u + q)_(k-1) + Bw w_k, y_k = 10 + x1_k, with w = 1 from
# t = 1 and q = 2 from t = 3 (it reaches the state one sample later, through the delay):
#   x1 = 0, x2 = (1, 0.5), x3 = (2, 0.625), x4 = (2.625, 0.65625), x5 = (2.96875, ...).
EXPECTED = [10.0, 10.0, 11.0, 12.0, 12.625, 12.96875]


def test_simulate_adds_w_by_bw() -> None:
    res = api.simulate(api.loads(LOOP))
    np.testing.assert_allclose(res.y[:, 0], EXPECTED, rtol=0, atol=1e-12)
    assert np.all(res.u == 0.0)


def test_the_array_path_and_any_chunking_give_the_same_run() -> None:
    cfg = parse(LOOP, "f.toml")
    fast = api.simulate(cfg).y
    built = array_only(app.build(cfg, "f.toml"))
    scenario = scenarios.build_scenario(cfg, built, "f.toml")
    for chunk in (1, 2, 4, simulation.CHUNK):
        res = simulation.run(built, scenario, chunk=chunk)
        assert np.array_equal(res.y, fast), chunk


def test_simulate_json_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = write_config(tmp_path, LOOP)
    assert cli.main(["simulate", str(cfg), "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["ticks"] == 6 and metrics["stable"] is True
    assert metrics["y_peak"] == pytest.approx(EXPECTED[-1], abs=1e-12)


def test_the_emulated_driver_gives_the_same_numbers() -> None:
    cfg = parse(LOOP, "f.toml")
    loop, ticks, _ = composed_loop(cfg)
    loop.run(5.0)
    assert [t.k for t in ticks] == list(range(6))
    y = [float(t.y[0]) for t in ticks]
    np.testing.assert_allclose(y, EXPECTED, rtol=0, atol=1e-12)
    assert np.array_equal(np.array(y), api.simulate(cfg).y[:, 0])


def test_the_emulated_driver_holds_w_over_a_skipped_sample() -> None:
    # Written at t = 0, read at t = 5: five samples, each with the w in force at its start.
    comp = api.build_service(api.loads(LOOP))
    driver = comp.driver
    assert isinstance(driver, EmulatedDriver)
    driver.open()
    driver.write(np.zeros(1), 0.0)
    assert float(driver.read(5.0).y[0]) == pytest.approx(EXPECTED[-1], abs=1e-12)


def test_a_continuous_plant_samples_bw_with_the_hold() -> None:
    # The first state integrates w: x1 grows by w·Ts over each period, y = x1.
    text = """time_unit = "s"
sample_time = 0.5
[model]
a = [[0.0]]
b = [[1.0]]
c = [[1.0]]
delay = 1.0
bw = [[2.0]]
[controller]
type = "pid"
kp = -1.0
u_min = 0.0
u_max = 1.0
[scenario]
duration = 2.0
setpoint = [[0.0, 100.0]]
unmatched_disturbance = [[0.5, 1.0], [1.5, 0.0]]
"""
    res = api.simulate(api.loads(text))
    np.testing.assert_allclose(res.y[:, 0], [0.0, 0.0, 1.0, 2.0, 2.0], rtol=0, atol=1e-12)


def test_the_stability_bound_counts_the_unmatched_disturbance() -> None:
    # docs/contract.md §4.2: stable needs max |r - y| <= 10 (1 + max |r| + max |q|), and w
    # counts with q. An error of 50 after w = 10 is a disturbance answered, not divergence.
    t = np.arange(3.0)
    r, y = np.zeros((3, 1)), np.array([[0.0], [50.0], [0.0]])
    u, q = np.zeros((3, 1)), np.zeros((3, 1))
    without = simulation.Metrics(1.0, None)
    without.add(t, r, y, u, q)
    assert without.result()["stable"] is False
    with_w = simulation.Metrics(1.0, None)
    with_w.add(t, r, y, u, q, np.array([[0.0], [10.0], [10.0]]))
    assert with_w.result()["stable"] is True
