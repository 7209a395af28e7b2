"""`chamber design --json` and `chamber simulate --json --csv` against docs/contract.md §3-4."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from numpy.polynomial import polynomial as P
from support import CHAMBER, examples
from support.array_only import array_only
from support.cli_run import write_config
from support.fault_rig import Hold

from chamber.cli import main as cli
from chamber.compose import app, scenarios
from chamber.compose import simulation as simulate
from chamber.config import parse
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant

# The thermal chamber of §3.5: designed on (3.42)-(3.44), driven on the temperature channel
# of (5.38); heater duty 0..1, minutes.
CHAMBER_TOML = (
    examples.chamber_342()
    + "u_min = 0.0\nu_max = 1.0\n"
    + examples.p22_model(table="plant")
    + "[scenario]\nduration = 60.0\nsetpoint = [[0.0, 0.0], [1.0, 12.0], [10.1, 5.3]]\n"
    + "input_disturbance = [[30.0, -0.15], [40.0, 0.0]]\n"
    + "noise = { start = 45.0, variance = 0.0004, seed = 7 }\n"
)

SDTC_KEYS = {"type", "delay_steps", "model", "f1", "f2", "kr", "v", "s"}
METRIC_KEYS = {"ise", "iae", "u_tv", "u_var_noise", "y_peak", "stable", "ticks"}


def _main_json(capsys: pytest.CaptureFixture[str], *args: str) -> Any:
    assert cli.main(list(args)) == 0
    cap = capsys.readouterr()
    assert cap.err == ""
    assert cap.out.endswith("\n") and cap.out.count("\n") == 1  # one JSON object, one line
    return json.loads(cap.out)


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with path.open(newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    return rows[0], np.array([[float(x) for x in row] for row in rows[1:]])


# ----------------------------------------------------------------------------- design


def _is_poly(p: object) -> bool:
    return isinstance(p, list) and len(p) >= 1 and all(isinstance(x, float) for x in p)


@pytest.mark.parametrize("plant_delay", [2.0, 1.9])
def test_design_json_keys_and_conventions(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], plant_delay: float
) -> None:
    text = CHAMBER_TOML.replace("delay = 2.0", f"delay = {plant_delay}")
    if plant_delay != 2.0:  # a fractional model delay adds a numerator coefficient
        text = text.replace("closed_loop_poles = [0.9]", "closed_loop_poles = [0.9, 0.7]")
    out = _main_json(capsys, "design", str(write_config(tmp_path, text)), "--json")
    assert set(out) == SDTC_KEYS
    assert out["type"] == "sdtc"
    assert isinstance(out["delay_steps"], int) and not isinstance(out["delay_steps"], bool)
    assert isinstance(out["kr"], float)
    for key in ("model", "v", "s"):
        assert set(out[key]) == {"num", "den"}
        assert _is_poly(out[key]["num"]) and _is_poly(out[key]["den"])
        assert out[key]["den"][0] == 1.0  # ascending in z^-1 from z^0, monic
    assert _is_poly(out["f1"]) and _is_poly(out["f2"])
    assert out["f1"][0] == 0.0  # F1 = f1_1 z^-1 + ...
    assert out["model"]["num"][0] == 0.0  # Gn is strictly causal
    assert out["s"]["num"][0] == 0.0  # so is S
    if plant_delay == 2.0:
        # (3.43)-(3.44): Gn = 0.12 z^-1/(1 - z^-1), d = 10, F1 = 0, F2 = Kr = 0.8333.
        assert out["delay_steps"] == 10
        np.testing.assert_allclose(out["model"]["num"], [0.0, 0.12], atol=1e-15)
        np.testing.assert_allclose(out["model"]["den"], [1.0, -1.0], atol=1e-15)
        assert out["f1"] == [0.0]
        assert out["kr"] == pytest.approx(0.8333, abs=5e-5)
        np.testing.assert_allclose(out["v"]["num"], [0.20417, -0.2], atol=5e-6)
        np.testing.assert_allclose(out["v"]["den"], [1.0, -1.85, 0.855], atol=1e-15)
    else:
        assert out["delay_steps"] == 9 and len(out["model"]["num"]) == 3
    # The JSON alone implements Fig. 23: S = F1 + Gn (F2 - V z^-d), cross-multiplied.
    n, dd = np.array(out["model"]["num"]), np.array(out["model"]["den"])
    vn, vd = np.array(out["v"]["num"]), np.array(out["v"]["den"])
    sn, sd = np.array(out["s"]["num"]), np.array(out["s"]["den"])
    f1, f2, d = np.array(out["f1"]), np.array(out["f2"]), out["delay_steps"]
    inner = P.polysub(P.polymul(f2, vd), np.concatenate([np.zeros(d), vn]))
    rhs = P.polymul(sd, P.polyadd(P.polymul(f1, P.polymul(dd, vd)), P.polymul(n, inner)))
    lhs = P.polymul(sn, P.polymul(dd, vd))
    size = max(lhs.size, rhs.size)
    diff = np.pad(lhs, (0, size - lhs.size)) - np.pad(rhs, (0, size - rhs.size))
    assert np.max(np.abs(diff)) <= 1e-12 * np.max(np.abs(rhs))


def test_design_text_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["design", str(write_config(tmp_path, CHAMBER_TOML))]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert {line.split(":", 1)[0] for line in lines} == SDTC_KEYS


# --------------------------------------------------------------------------- simulate


def _metrics_from_csv(
    header: list[str], data: np.ndarray, ts: float, noise_start: float
) -> dict[str, Any]:
    """docs/contract.md §4's metrics recomputed from the CSV alone (SISO)."""
    col = {name: data[:, i] for i, name in enumerate(header)}
    e = col["r"] - col["y"]
    window = col["t"] >= noise_start - 1e-9
    return {
        "ise": float(np.sum(e**2) * ts),
        "iae": float(np.sum(np.abs(e)) * ts),
        "u_tv": float(np.sum(np.abs(np.diff(col["u"])))),
        "u_var_noise": float(np.var(col["u"][window])),
        "y_peak": float(np.max(col["y"])),
        "ticks": int(data.shape[0]),
    }


def test_simulate_json_and_csv_agree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = write_config(tmp_path, CHAMBER_TOML)
    out_csv = tmp_path / "run.csv"
    out = _main_json(capsys, "simulate", str(cfg), "--json", "--csv", str(out_csv))
    assert set(out) == METRIC_KEYS
    header, data = _read_csv(out_csv)
    assert header == ["t", "r", "y", "ym", "u"]
    ts = 0.2
    assert out["ticks"] == round(60.0 / ts) + 1 == data.shape[0] == 301
    ref = _metrics_from_csv(header, data, ts, 45.0)
    for key in ("ise", "iae", "u_tv", "u_var_noise", "y_peak"):
        assert out[key] == pytest.approx(ref[key], rel=1e-12, abs=1e-15), key
    assert out["ticks"] == ref["ticks"]
    t, r, y, ym, u = data.T
    e_max = float(np.max(np.abs(r - y)))
    assert out["stable"] is (bool(np.isfinite(data).all()) and e_max <= 10 * (1 + 12.0 + 0.15))
    assert out["stable"] is True

    # §3 semantics, from the CSV: t_k = k Ts; r_k the last set-point with time <= t_k (the
    # change at 10.1 min first applies at 10.2); u saturated; noise only from its start.
    np.testing.assert_allclose(t, np.arange(t.size) * ts, rtol=0, atol=1e-12)
    r_ref = np.where(t < 1.0 - 1e-9, 0.0, np.where(t < 10.1, 12.0, 5.3))
    np.testing.assert_array_equal(r, r_ref)
    assert r[np.flatnonzero(np.isclose(t, 10.0))[0]] == 12.0
    assert r[np.flatnonzero(np.isclose(t, 10.2))[0]] == 5.3
    assert np.all((u >= 0.0) & (u <= 1.0)) and np.any(u == 1.0) and np.any(u == 0.0)
    before = t < 45.0 - 1e-9
    assert np.all(ym[before] == y[before])
    assert np.all(ym[~before] != y[~before])
    # The plant receives u_k + q_k, q_k the disturbance in force at t_k; y_k depends on
    # inputs up to u_(k-1) only, and the plant starts at rest.
    q = np.where((t >= 30.0 - 1e-9) & (t < 40.0 - 1e-9), -0.15, 0.0)
    plant = DelayedLinearPlant(
        lti.DiscreteModel(((lti.sample_tf([23.66], [36.71, 1.0], ts, 1.86),),), ts)
    )
    y_ref = np.empty(t.size)
    for k in range(t.size):
        y_ref[k] = plant.output()[0]
        plant.advance([u[k] + q[k]])
    np.testing.assert_allclose(y, y_ref, rtol=0, atol=1e-12 * np.max(np.abs(y_ref)))


@pytest.mark.parametrize(
    ("unit", "ts", "duration", "ticks"),
    [("s", 0.2, 150.0, 751), ("s", 0.3, 1.0, 4), ("s", 0.25, 10.0, 41), ("min", 0.2, 60.0, 301)],
)
def test_ticks(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    unit: str,
    ts: float,
    duration: float,
    ticks: int,
) -> None:
    text = (
        f'time_unit = "{unit}"\nsample_time = {ts}\n[model]\nnum = [1.0]\nden = [2.0, 1.0]\n'
        'delay = 0.55\n[controller]\ntype = "sdtc"\nclosed_loop_poles = [0.5, 0.5]\n'
        f"filter_poles = [0.5]\n[scenario]\nduration = {duration}\nsetpoint = [[0.0, 1.0]]\n"
    )
    out_csv = tmp_path / "o.csv"
    out = _main_json(
        capsys, "simulate", str(write_config(tmp_path, text)), "--json", "--csv", str(out_csv)
    )
    assert out["ticks"] == round(duration / ts) + 1 == ticks
    assert _read_csv(out_csv)[1].shape[0] == ticks
    assert out["u_var_noise"] is None  # no noise table


def test_noise_is_seeded(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    def run(seed: int, name: str) -> tuple[dict[str, Any], str, np.ndarray]:
        cfg = write_config(
            tmp_path, CHAMBER_TOML.replace("seed = 7", f"seed = {seed}"), f"{name}.toml"
        )
        out_csv = tmp_path / f"{name}.csv"
        out = _main_json(capsys, "simulate", str(cfg), "--json", "--csv", str(out_csv))
        return out, out_csv.read_text(encoding="utf-8"), _read_csv(out_csv)[1]

    a_out, a_text, a = run(7, "a")
    b_out, b_text, _ = run(7, "b")
    c_out, _, c = run(8, "c")
    assert a_out == b_out and a_text == b_text  # same seed: the same bytes
    assert a_out != c_out
    before = a[:, 0] < 45.0 - 1e-9
    np.testing.assert_array_equal(a[before], c[before])  # identical until the noise starts
    assert np.all(a[~before, 3] != c[~before, 3])  # ym differs from then on


def test_fast_siso_path_equals_array_path() -> None:
    cfg = parse(CHAMBER_TOML, "chamber.toml")
    built = app.build(cfg, "chamber.toml")
    scenario = scenarios.build_scenario(cfg, built, "chamber.toml")
    fast = simulate.run(built, scenario)
    again = simulate.run(built, scenario)  # a scenario replays: fresh seeded noise each run

    slow_built = array_only(built)
    slow = simulate.run(slow_built, scenario)
    for name in ("t", "r", "y", "ym", "u", "q"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(again, name))
        np.testing.assert_array_equal(getattr(fast, name), getattr(slow, name))


# ------------------------------------------------------------------------------- MIMO


def test_mimo_csv_header_and_rows(tmp_path: Path) -> None:
    # (5.38), minutes, Ts = 0.2 min: outputs humidity, temperature; inputs humidifier, heater;
    # a fixed input is enough to drive the MIMO loop through simulate.run.
    model = examples.sampled_538(0.2)
    built = app.Built(
        Hold([0.5, 1.2], 0.2),
        {},
        model,
        model,
        np.zeros(2),
        np.ones(2),
        np.array([40.0, 20.7]),
    )
    sp = scenarios.schedule([(0.0, [45.0, 30.0])], 2, built.y0, "x", "scenario.setpoint")
    q = scenarios.schedule([(5.0, [0.0, -0.2])], 2, np.zeros(2), "x", "scenario.input_disturbance")
    res = simulate.run(built, scenarios.Scenario(10.0, sp, q, None))
    assert res.y.shape == (51, 2) and res.u.shape == (51, 2)
    np.testing.assert_array_equal(res.u, np.tile([0.5, 1.0], (51, 1)))  # saturated at u_max
    assert simulate.csv_header(res) == [
        "t", "r_1", "r_2", "y_1", "y_2", "ym_1", "ym_2", "u_1", "u_2"
    ]  # fmt: skip
    out_csv = tmp_path / "mimo.csv"
    simulate.write_csv(res, out_csv)
    header, data = _read_csv(out_csv)
    assert header == simulate.csv_header(res)
    np.testing.assert_array_equal(data, np.column_stack([res.t, res.r, res.y, res.ym, res.u]))
    m = res.metrics()
    assert METRIC_KEYS <= set(m) and "ise_per_output" in m
    e = res.r - res.y
    np.testing.assert_allclose(m["ise_per_output"], np.sum(e**2, axis=0) * 0.2, rtol=1e-12)
    assert m["ise"] == pytest.approx(sum(m["ise_per_output"]), rel=1e-12)
    # Open loop, the plant at rest at y0: the outputs move by the held inputs through (5.38)
    # (the first samples only by the hold and the delays).
    np.testing.assert_array_equal(res.y[0], [40.0, 20.7])


def test_csv_header_shapes() -> None:
    def synthetic(p: int, m: int) -> simulate.SimResult:
        k = 3
        t = np.arange(k) * 0.5
        z = np.zeros((k, p))
        return simulate.SimResult(0.5, t, z, z + 1, z + 2, np.ones((k, m)), np.zeros((k, m)), None)

    assert simulate.csv_header(synthetic(1, 1)) == ["t", "r", "y", "ym", "u"]
    # A two-input, one-output loop: y_1, u_1, u_2 (docs/contract.md §4).
    assert simulate.csv_header(synthetic(1, 2)) == ["t", "r_1", "y_1", "ym_1", "u_1", "u_2"]
    assert simulate.csv_header(synthetic(2, 1)) == [
        "t", "r_1", "r_2", "y_1", "y_2", "ym_1", "ym_2", "u_1"
    ]  # fmt: skip
    assert simulate.csv_header(synthetic(3, 2))[1:4] == ["r_1", "r_2", "r_3"]


def test_write_csv_round_trips_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    k, p, m = 20, 1, 2
    res = simulate.SimResult(
        0.1,
        np.arange(k) * 0.1,
        rng.normal(size=(k, p)),
        rng.normal(size=(k, p)) * 1e-300,
        rng.normal(size=(k, p)) * 1e300,
        rng.normal(size=(k, m)),
        np.zeros((k, m)),
        None,
    )
    out_csv = tmp_path / "x.csv"
    simulate.write_csv(res, out_csv)
    header, data = _read_csv(out_csv)
    assert header == ["t", "r_1", "y_1", "ym_1", "u_1", "u_2"]
    np.testing.assert_array_equal(data, np.column_stack([res.t, res.r, res.y, res.ym, res.u]))
    assert sorted(x.name for x in tmp_path.iterdir()) == ["x.csv"]  # no temporary left over


# ----------------------------------------------------------------- the real console script


def test_console_script_design_and_simulate(tmp_path: Path) -> None:
    cfg = write_config(tmp_path, CHAMBER_TOML)
    p = subprocess.run(
        [CHAMBER, "design", str(cfg), "--json"], capture_output=True, text=True, timeout=60
    )
    assert p.returncode == 0 and p.stderr == ""
    assert set(json.loads(p.stdout)) == SDTC_KEYS
    out_csv = tmp_path / "run.csv"
    p = subprocess.run(
        [CHAMBER, "simulate", str(cfg), "--json", "--csv", str(out_csv)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0 and p.stderr == ""
    out = json.loads(p.stdout)
    header, data = _read_csv(out_csv)
    ref = _metrics_from_csv(header, data, 0.2, 45.0)
    assert out["ise"] == pytest.approx(ref["ise"], rel=1e-12)
    assert out["ticks"] == ref["ticks"] == 301
