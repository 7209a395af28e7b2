"""The state-space dead-time compensators from the command line: `design --json` and
`simulate --json` on the NICU (deploy/emulated-nicu.toml) and benchmark case 1
(deploy/emulated-fsa-case1.toml) of thesis chapter 4 (docs/contract.md §2.4, §4.1), and
what is refused once the model is sampled."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from support import DEPLOY
from support.cli_run import edit_once, one_error_line, run_main, write_config

from chamber.cli import main as cli

NICU = DEPLOY / "emulated-nicu.toml"
CASE1 = DEPLOY / "emulated-fsa-case1.toml"
KEYS = {"type", "delay_steps", "ad", "bd", "c", "k", "kr", "filter_on", "v", "s2_poles"}


def _design(path: Path, capsys: pytest.CaptureFixture[str]) -> dict:
    assert cli.main(["design", str(path), "--json"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    d = json.loads(out)
    assert isinstance(d, dict)
    return d


def _simulate(path: Path, tmp: Path, capsys: pytest.CaptureFixture[str]) -> tuple[dict, list]:
    out = tmp / "run.csv"
    assert cli.main(["simulate", str(path), "--json", "--csv", str(out)]) == 0
    metrics = json.loads(capsys.readouterr().out)
    with out.open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return metrics, rows


def test_nicu_design_prints_the_sampled_model_and_its_gains(
    capsys: pytest.CaptureFixture[str],
) -> None:
    d = _design(NICU, capsys)
    assert KEYS <= set(d) and d["type"] == "fsa-dtc" and d["filter_on"] == "output"
    # (4.44): d = 31 at Ts = 0.2 min, Ad as printed (the thesis cuts its digits off).
    assert d["delay_steps"] == 31
    np.testing.assert_allclose(d["ad"], [[0.97781, 0.19777], [-0.00023, 0.99997]], atol=1e-5)
    assert np.asarray(d["bd"]).shape == (2, 1) and d["c"] == [[1.0, 0.0]]
    np.testing.assert_allclose(np.ravel(d["k"]), [-2.87, 231.04])
    # Kr = [C (I + Bd K - Ad)^-1 Bd]^-1 on (4.43) sampled exactly (docs/thesis-notes.md §5).
    assert abs(float(np.ravel(d["kr"])[0]) - 27.46) < 0.01
    assert len(d["v"]["num"]) == 1  # one numerator: V filters the output error
    assert all(len(p) == 2 for p in d["s2_poles"])  # [re, im]


def test_nicu_reaches_28_degrees_and_rejects_the_open_portholes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    metrics, rows = _simulate(NICU, tmp_path, capsys)
    assert metrics["stable"] is True and metrics["ticks"] == 1001
    y = np.array([float(r["y"]) for r in rows])
    u = np.array([float(r["u"]) for r in rows])
    assert y[0] == pytest.approx(22.1) and np.all((u >= 0.0) & (u <= 100.0))
    t = np.array([float(r["t"]) for r in rows])
    assert abs(y[(t > 80.0) & (t < 85.0)] - 28.0).max() < 0.2  # settled before the portholes
    after = y[t > 85.0]
    assert after.min() < 27.5 and after.max() < 29.0  # they cool the air ...
    assert abs(y[-1] - 28.0) < 0.05  # ... and the loop brings it back, without offset


def test_case1_places_the_discrete_poles(capsys: pytest.CaptureFixture[str]) -> None:
    d = _design(CASE1, capsys)
    assert KEYS <= set(d) and d["delay_steps"] == 10  # 0.5 s at Ts = 0.05 s
    ad, bd, k = np.asarray(d["ad"]), np.asarray(d["bd"]), np.asarray(d["k"]).reshape(1, -1)
    poles = np.sort(np.linalg.eigvals(ad - bd @ k).real)
    np.testing.assert_allclose(poles, np.sort(np.exp([-6 * 0.05, -9 * 0.05])), atol=1e-9)


def test_case1_rejects_the_matched_and_the_unmatched_step(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The plant is unstable; both disturbances are constants the loop must cancel.
    metrics, rows = _simulate(CASE1, tmp_path, capsys)
    assert metrics["stable"] is True and metrics["ticks"] == 401
    t = np.array([float(r["t"]) for r in rows])
    y = np.array([float(r["y"]) for r in rows])
    assert abs(y[(t > 7.0) & (t < 8.0)] - 1.0).max() < 0.02
    assert abs(y[(t > 13.0) & (t < 14.0)] - 1.0).max() < 0.02
    assert abs(y[-1] - 1.0) < 0.02


def test_artstein_design_prints_the_same_layout(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = edit_once(
        CASE1.read_text(encoding="utf-8"),
        'type = "fsa-dtc"\nclosed_loop_poles = [0.7408182206817179, 0.6376281516217733]'
        "   # exp(-6 Ts), exp(-9 Ts)\n"
        "filter_poles = [0.9048374180359595, 0.9048374180359595]        # exp(-2 Ts), twice\n",
        'type = "artstein"\nclosed_loop_poles = [0.7408182206817179, 0.6376281516217733]\n',
    )
    d = _design(write_config(tmp_path, text), capsys)
    assert d["type"] == "artstein" and {"delay_steps", "ad", "bd", "c", "k", "kr"} <= set(d)


def test_a_discrete_model_is_designed_on_as_given(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # (4.44) as the thesis prints it, a discrete [model]; the plant stays (4.43).
    text = edit_once(
        NICU.read_text(encoding="utf-8"),
        "[model]\na = [[-0.11206, 1.0], [-0.00120, 0.0]]\nb = [[0.0], [0.00027]]\n"
        "c = [[1.0, 0.0]]\ndelay = 6.2                     # d = 31 samples, as (4.44)\n",
        '[model]\ndomain = "z"\na = [[0.97781, 0.19777], [-0.00023, 0.99997]]\n'
        "b = [[5.5e-6], [5.54e-5]]\nc = [[1.0, 0.0]]\ndelay_steps = 31\n",
    )
    d = _design(write_config(tmp_path, text), capsys)
    assert d["ad"] == [[0.97781, 0.19777], [-0.00023, 0.99997]]
    assert d["bd"] == [[5.5e-6], [5.54e-5]] and d["delay_steps"] == 31


REFUSED = [
    pytest.param(
        ("k = [-2.87, 231.04]", "k = [-2.87, 231.04, 1.0]"),
        "controller.k: has 3 entries; the sampled model has 2 states",
        id="k-count",
    ),
    pytest.param(
        ("delay = 6.2 ", "delay = 6.29 "),
        "controller.k: has 2 entries; the sampled model has 3 states (2 of the model and 1 "
        "for the fraction of a sample in its dead time: the input held from the period "
        "before)",
        id="fractional-delay",
    ),
    pytest.param(
        ("k = [-2.87, 231.04]", "closed_loop_poles = [0.9]"),
        "controller.closed_loop_poles: has 1 poles (a pair [re, im] counts two); the sampled "
        "model has 2 states",
        id="pole-count",
    ),
    pytest.param(
        ('filter_on = "output"', 'filter_on = "output"\nreject_frequency = 20.0'),
        "controller.reject_frequency: 20 rad per time unit is not below the Nyquist "
        "frequency pi / sample_time = 15.708",
        id="above-nyquist",
    ),
]


@pytest.mark.parametrize(("edit", "message"), REFUSED)
def test_refused_when_designed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], edit: tuple[str, str], message: str
) -> None:
    text = edit_once(NICU.read_text(encoding="utf-8"), *edit)
    cfg = write_config(tmp_path, text)
    for command in ("design", "check-config"):
        rc, out, err = run_main(capsys, command, str(cfg))
        assert rc == 2 and out == []
        assert one_error_line(err) == f"chamber: {cfg}: {message}"


def test_nicu_reaches_28_degrees_without_overshoot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # §4.7: the incubator is heated from ambient to 28 °C under its 0-100 % heater with
    # no overshoot (the heater saturates at the start; nothing winds up).
    _, rows = _simulate(NICU, tmp_path, capsys)
    t = np.array([float(r["t"]) for r in rows])
    y = np.array([float(r["y"]) for r in rows])
    u = np.array([float(r["u"]) for r in rows])
    assert u.max() == pytest.approx(100.0)  # the limit is reached
    assert y[t < 85.0].max() <= 28.0 + 0.01


def _noise_variance_of_u(tau: float, tmp: Path, capsys: pytest.CaptureFixture[str]) -> float:
    pole = float(np.exp(-0.05 / tau))
    text = CASE1.read_text(encoding="utf-8")
    text = edit_once(
        text,
        "filter_poles = [0.9048374180359595, 0.9048374180359595]",
        f"filter_poles = [{pole!r}, {pole!r}]",
    )
    text = edit_once(
        text,
        "unmatched_disturbance = [[14.0, 0.5]]",
        "unmatched_disturbance = [[14.0, 0.5]]\n"
        "noise = { start = 17.0, variance = 0.005, seed = 3 }",
    )
    path = write_config(tmp, text, f"tau-{tau}.toml")
    assert cli.main(["simulate", str(path), "--json"]) == 0
    return float(json.loads(capsys.readouterr().out)["u_var_noise"])


def test_slower_filter_poles_amplify_less_noise_into_the_control(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # §4.6, case 1 with white noise of variance 0.005 in the last three seconds: the
    # filter with tau = 0.5 amplifies the noise least into u (the thesis: variance 13.1),
    # tau = 0.1 most (79.2). The thesis filters the state error; this is the output form
    # on the discrete design, so only the order is checked, not the printed variances.
    slow = _noise_variance_of_u(0.5, tmp_path, capsys)
    fast = _noise_variance_of_u(0.1, tmp_path, capsys)
    assert 0.0 < slow < fast
