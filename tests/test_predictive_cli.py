"""The predictive controllers from the command line: `design --json` and `simulate` on the
example configs (CONTRACT.md §2, §4), the constrained form chosen by the limits."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from chamber import cli

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"

GPC_LIMITED = """
time_unit = "min"
sample_time = 0.2
[model]
num = [23.66]
den = [36.71, 1.0]
delay = 1.86
[plant]
num = [23.66]
den = [36.71, 1.0]
delay = 1.86
y0 = 20.7
[controller]
type = "gpc"
horizon = 20
control_horizon = 5
lambda = 0.5
u_min = 0.0
u_max = 1.0
du_max = 0.05
y_max = 26.2
[scenario]
duration = 100.0
setpoint = [[0.0, 20.7], [1.0, 26.0]]
"""


def _simulate(path: Path, tmp: Path, capsys: pytest.CaptureFixture[str]) -> tuple[dict, list]:
    out = tmp / "run.csv"
    assert cli.main(["simulate", str(path), "--json", "--csv", str(out)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    with out.open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return metrics, rows


def test_gpc_dtc_design_prints_the_equivalent_dtc(capsys: pytest.CaptureFixture[str]) -> None:
    # (5.24)-(5.26): K_r, K_F, K_E, H_r(z) and V(z) of the chamber's GPC-DTC.
    assert cli.main(["design", str(DEPLOY / "emulated-gpc-dtc.toml"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["type"] == "gpc-dtc"
    for key in ("kr", "kf", "ke", "h_r", "v"):
        assert key in d
    assert np.asarray(d["kr"]).shape == (2, 2)


def test_gpc_dtc_tracks_both_outputs_of_the_chamber(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The experiment's tuning (§5.5.2) on (5.39): both set-points reached, inputs in 0..1.
    metrics, rows = _simulate(DEPLOY / "emulated-gpc-dtc.toml", tmp_path, capsys)
    assert metrics["stable"] and len(metrics["ise_per_output"]) == 2
    at_99 = next(r for r in rows if float(r["t"]) == pytest.approx(99.0))
    assert float(at_99["y_1"]) == pytest.approx(52.0, abs=0.01)
    assert float(at_99["y_2"]) == pytest.approx(25.0, abs=0.01)
    u = np.array([[float(r["u_1"]), float(r["u_2"])] for r in rows])
    assert np.all(u >= 0.0) and np.all(u <= 1.0)


def test_gpc_mr_returns_the_expensive_input_to_its_reference(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # (6.27) with N = 20, Nu = 10, R1 = 0.5, R2 = 0.1: the humidifier (u2) only helps the
    # cooling step at 80 min and is back at 0 once the heater alone holds the set-point.
    metrics, rows = _simulate(DEPLOY / "emulated-gpc-mr.toml", tmp_path, capsys)
    assert metrics["stable"]
    header = list(rows[0])
    assert header == ["t", "r_1", "y_1", "ym_1", "u_1", "u_2"]  # one output, two inputs
    by_t = {round(float(r["t"]), 1): r for r in rows}
    assert float(by_t[100.0]["u_2"]) > 0.1  # helping to cool
    assert abs(float(by_t[135.0]["u_2"])) < 1e-3
    assert float(by_t[135.0]["y_1"]) == pytest.approx(25.7, abs=1e-3)
    du = np.abs(np.diff([[float(r["u_1"]), float(r["u_2"])] for r in rows], axis=0))
    assert np.max(du) <= 0.05 + 1e-9  # du_max, the QP form


def test_limits_turn_on_the_constrained_gpc(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "gpc.toml"
    cfg.write_text(GPC_LIMITED, encoding="utf-8")
    metrics, rows = _simulate(cfg, tmp_path, capsys)
    u = np.array([float(r["u"]) for r in rows])
    y = np.array([float(r["y"]) for r in rows])
    assert metrics["stable"]
    assert np.all((u >= 0.0) & (u <= 1.0))
    assert np.max(np.abs(np.diff(u))) <= 0.05 + 1e-9
    assert np.max(y) <= 26.2 + 1e-6
    assert y[-1] == pytest.approx(26.0, abs=1e-3)
    assert cli.main(["design", str(cfg), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["constrained"] is True


def _gpc_dtc_config(tmp: Path, extra: str) -> Path:
    """deploy/emulated-gpc-dtc.toml with its [controller] section extended."""
    text = (DEPLOY / "emulated-gpc-dtc.toml").read_text(encoding="utf-8")
    head, sep, tail = text.partition("u_max = [1.0, 1.0]\n")
    assert sep, "the example config changed: update this test"
    cfg = tmp / "gpc-dtc.toml"
    cfg.write_text(head + sep + extra + tail, encoding="utf-8")
    return cfg


def test_the_constrained_gpc_dtc_keeps_rate_and_output_limits(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The chamber (5.39) with its duties rate-limited and humidity capped at its
    # set-point of 52 %RH, which the unconstrained law overshoots (52.09 %RH). The cap
    # holds until the unmeasured heat loss at 100 min: less heating dries the air less,
    # humidity rises before the observer has seen the loss, and the QP softens the cap
    # (52.07 %RH at 103 min), trading temperature for it.
    metrics, rows = _simulate(DEPLOY / "emulated-gpc-dtc.toml", tmp_path, capsys)
    assert metrics["y_peak_per_output"][0] > 52.05
    cfg = _gpc_dtc_config(tmp_path, "du_max = [0.1, 0.05]\ny_max = [52.0, 30.0]\n")
    metrics, rows = _simulate(cfg, tmp_path, capsys)
    assert metrics["stable"]
    u = np.array([[float(r["u_1"]), float(r["u_2"])] for r in rows])
    y = np.array([[float(r["y_1"]), float(r["y_2"])] for r in rows])
    assert np.all((u >= 0.0) & (u <= 1.0))
    du = np.max(np.abs(np.diff(u, axis=0)), axis=0)
    assert du[0] <= 0.1 + 1e-9 and du[1] <= 0.05 + 1e-9
    t = np.array([float(r["t"]) for r in rows])
    assert np.max(y[t < 100.0, 0]) <= 52.0 + 1e-6
    assert np.max(y[:, 0]) < 52.1
    at_99 = next(r for r in rows if float(r["t"]) == pytest.approx(99.0))
    assert float(at_99["y_1"]) == pytest.approx(52.0, abs=0.01)
    assert float(at_99["y_2"]) == pytest.approx(25.0, abs=0.01)
    assert cli.main(["design", str(cfg), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["type"] == "gpc-dtc" and d["constrained"] is True
    assert d["constraints"]["du_max"] == [0.1, 0.05]
    assert d["constraints"]["y_max"] == [52.0, 30.0]
    assert d["constraints"]["y_min"] == [None, None]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("y_max = [52.0, 30.0, 1.0]\n", "y_max needs 1 or 2 values (one per output)"),
        ("du_max = [0.1, 0.0]\n", "du_max must be positive"),
        ("y_min = [60.0, 20.0]\ny_max = [52.0, 30.0]\n", "y_min must be below y_max"),
    ],
)
def test_bad_limits_of_the_gpc_dtc_are_refused_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: str, message: str
) -> None:
    cfg = _gpc_dtc_config(tmp_path, extra)
    assert cli.main(["simulate", str(cfg), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert str(cfg) in err and "controller" in err and message in err, err
