"""Composition: config objects -> sampled models, controllers, plants, scenarios.

``build()`` is the only place that maps a controller ``type`` string to a class; the
leaves (controllers, sim_plant) receive plain arrays and numbers, never config objects.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from chamber.config import (
    ConfigError,
    ControllerSection,
    DecentralizedSection,
    GpcDtcSection,
    GpcMrSection,
    GpcSection,
    LimitsSection,
    LoopConfig,
    ModelSection,
    PidSection,
    PredictiveSection,
    SdtcSection,
)
from chamber.runtime.safety import HeaterCheck, SafetyLimits
from controllers import analysis, carima, gpc, gpc_dtc, gpc_mr, pid, sdtc
from controllers.base import Controller
from controllers.decentralized import Decentralized
from controllers.predictive import ConstrainedPredictive
from controllers.qp import Limits
from sim_plant import lti
from sim_plant.plant import DelayedLinearPlant, MeasurementNoise

Array = np.ndarray

#: [limits] when a caller has no config: the defaults of the table.
DEFAULT_LIMITS = LimitsSection()


def check_delays(section: ModelSection, ts: float, limit: int, source: str, key: str) -> None:
    """Refuse a dead time of ``limit`` samples or more (``limits.delay_samples``).

    Done on the section's numbers, before anything is sampled: the sampled model, every
    design and the plant's input history are at least as long as the dead time in
    samples, delay / Ts (delay_steps for a discrete model), and a typo there (1e300, or a
    sample time in the wrong unit) would otherwise surface as an allocation failure.
    """
    if section.is_state_space:
        cells: list[tuple[str, float]] = [("delay", float(section.delay or 0.0))]
    else:
        try:
            _, _, delay = section.matrix()
        except ValueError as exc:
            raise ConfigError(source, key, str(exc)) from None
        name = "delay_steps" if section.domain == "z" else "delay"
        scalar = not isinstance(
            section.delay_steps if section.domain == "z" else section.delay, list
        )
        cells = [
            (name if scalar else f"{name}[{i}][{j}]", x)
            for i, row in enumerate(delay)
            for j, x in enumerate(row)
        ]
    discrete = not section.is_state_space and section.domain == "z"
    for name, value in cells:
        samples = value if discrete else value / ts
        if samples >= limit:
            how = "" if discrete else f" ({value:g} / sample_time {ts:g})"
            raise ConfigError(
                source,
                f"{key}.{name}",
                f"a dead time of {samples:.6g} samples{how}; dead times must be shorter "
                f"than {limit} samples (limits.delay_samples)",
            )


def sample_model(
    section: ModelSection,
    ts: float,
    source: str,
    key: str,
    *,
    delay_limit: int = DEFAULT_LIMITS.delay_samples,
) -> lti.DiscreteModel:
    """The section's model sampled at ts (exact ZOH, fractional delays included).

    Its dead times are checked against ``delay_limit`` samples first (``check_delays``).
    """
    check_delays(section, ts, delay_limit, source, key)
    try:
        if section.is_state_space:
            assert section.a is not None and section.b is not None and section.c is not None
            return lti.sample_ss(section.a, section.b, section.c, ts, float(section.delay or 0.0))
        num, den, delay = section.matrix()
        rows = []
        for i, row in enumerate(num):
            out = []
            for j, nij in enumerate(row):
                where = f"[{i}][{j}]" if len(num) * len(row) > 1 else ""
                try:
                    if section.domain == "z":
                        out.append(_discrete_element(nij, den[i][j], int(delay[i][j])))
                    else:
                        out.append(lti.sample_tf(nij, den[i][j], ts, delay[i][j]))
                except ValueError as exc:
                    raise ValueError(f"element {where}: {exc}" if where else str(exc)) from None
            rows.append(tuple(out))
        return lti.DiscreteModel(tuple(rows), ts)
    except ValueError as exc:
        raise ConfigError(source, key, str(exc)) from None


def _discrete_element(num: Sequence[float], den: Sequence[float], delay: int) -> lti.DiscreteTF:
    n = np.asarray(num, dtype=float)
    if n.size and n[0] != 0.0:
        # b0 + b1 z^-1 ... with a delay of d samples is z^-1 (b0 z + ...)·z^-(d-1): the
        # hold's one-sample delay is taken from the dead time.
        if delay < 1:
            raise ValueError(
                "num has a z^0 term and delay_steps is 0: the output would "
                "react to the input in the same sample"
            )
        return lti.DiscreteTF(np.concatenate([[0.0], n]), np.asarray(den, dtype=float), delay - 1)
    return lti.DiscreteTF(n, np.asarray(den, dtype=float), delay)


def _limits(
    value: float | list[float] | None, n: int, default: float, key: str, source: str
) -> Array:
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value if isinstance(value, list) else [value] * n, dtype=float)
    if arr.size != n:
        raise ConfigError(source, key, f"needs {n} values (one per input), got {arr.size}")
    return arr


@dataclass(frozen=True)
class Built:
    """A loop ready to run: the controller, its design and the plant it drives."""

    controller: Controller
    design: dict[str, Any]
    model: lti.DiscreteModel
    plant_model: lti.DiscreteModel
    u_min: Array
    u_max: Array
    y0: Array


def build_controller(
    section: ControllerSection,
    model: lti.DiscreteModel,
    ts: float,
    source: str,
    *,
    limits: LimitsSection = DEFAULT_LIMITS,
    key: str = "controller",
    delay_key: str = "model.delay",
) -> tuple[Controller, dict[str, Any], Array, Array]:
    """The section's controller on ``model``, its design (``design --json``) and limits.

    The design's memory is estimated first and refused over ``limits.memory_mb``
    (``check_design_size``); ``key`` is where the section sits in the file
    (``controller``, ``controllers.NAME``) and ``delay_key`` the model's delay key, for
    the message.
    """
    m = model.n_inputs
    u_min = _limits(section.u_min, m, -math.inf, f"{key}.u_min", source)
    u_max = _limits(section.u_max, m, math.inf, f"{key}.u_max", source)
    if np.any(u_min >= u_max):
        raise ConfigError(source, f"{key}.u_min", "must be below u_max for every input")
    check_design_size(section, model, limits.memory_mb, source, key, delay_key)
    factory = _FACTORIES[section.type]
    try:
        # A model with absurd coefficients overflows inside a design; the result is
        # checked below, so the floating-point warnings would only repeat it.
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            ctrl, info = factory(section, model, ts, u_min, u_max)
    except ValueError as exc:
        raise ConfigError(source, key, str(exc)) from None
    if not _all_finite(info):
        raise ConfigError(
            source,
            key,
            "the design is not finite (it overflowed): check the model's coefficients "
            "and the tuning",
        )
    return ctrl, info, u_min, u_max


def _all_finite(x: Any) -> bool:
    """Every number in a design's description (nested dicts and lists) is finite; limits
    that are absent are None, never an infinity, in ``design --json``."""
    if isinstance(x, dict):
        return all(_all_finite(v) for v in x.values())
    if isinstance(x, list | tuple):
        return all(_all_finite(v) for v in x)
    if isinstance(x, np.ndarray):
        return bool(np.all(np.isfinite(x))) if x.dtype.kind in "fc" else True
    if isinstance(x, float | np.floating):
        return math.isfinite(float(x))
    return True


def _require_siso(model: lti.DiscreteModel, kind: str, instead: str) -> None:
    if not model.is_siso:
        raise ValueError(
            f"{kind} controls one input and one output; the model is "
            f"{model.n_outputs} x {model.n_inputs} (use {instead})"
        )


def _make_sdtc(
    s: ControllerSection, model: lti.DiscreteModel, ts: float, u_min: Array, u_max: Array
) -> tuple[Controller, dict[str, Any]]:
    assert isinstance(s, SdtcSection)
    _require_siso(model, "sdtc", "gpc-dtc")
    g = model.element()
    if s.filter_poles is not None:
        vden = sdtc.filter_denominator(poles=s.filter_poles)
    else:
        fc = s.filter_complex
        assert fc is not None
        vden = sdtc.filter_denominator(beta=fc.beta, sigma=fc.sigma, omega=fc.omega)
    d = sdtc.design(
        g.num,
        g.den,
        g.delay,
        closed_loop_poles=s.closed_loop_poles,
        f1=s.f1,
        f2=s.f2,
        filter_den=vden,
        keep_poles=s.keep(),
    )
    return sdtc.Sdtc(d, ts, float(u_min[0]), float(u_max[0])), d.as_dict()


def _make_pid(
    s: ControllerSection, model: lti.DiscreteModel, ts: float, u_min: Array, u_max: Array
) -> tuple[Controller, dict[str, Any]]:
    _require_siso(model, "pid", "decentralized")
    assert isinstance(s, PidSection) and s.kp is not None
    c = pid.Pid(
        s.kp,
        s.ti,
        s.td,
        ts=ts,
        n=10.0 if s.derivative_filter is None else s.derivative_filter,
        beta=1.0 if s.setpoint_weight is None else s.setpoint_weight,
        u_min=float(u_min[0]),
        u_max=float(u_max[0]),
    )
    return c, c.as_dict()


def _make_decentralized(
    s: ControllerSection, model: lti.DiscreteModel, ts: float, u_min: Array, u_max: Array
) -> tuple[Controller, dict[str, Any]]:
    assert isinstance(s, DecentralizedSection)
    p, m = model.n_outputs, model.n_inputs
    loops = s.loops or []
    if p != m:
        raise ValueError(f"decentralized control needs a square model; it is {p} x {m}")
    if len(loops) != p:
        raise ValueError(f"needs one loop per output: the model has {p}, {len(loops)} given")
    pairing = [j - 1 for j in s.pairing] if s.pairing is not None else list(range(p))
    ctrls: list[Controller] = []
    infos: list[dict[str, Any]] = []
    for i, (loop, j) in enumerate(zip(loops, pairing, strict=True)):
        # Loop i is designed on its paired element alone; the rest is coupling.
        element = lti.DiscreteModel(((model.element(i, j),),), ts)
        try:
            ctrl, info = _FACTORIES[loop.type](
                loop, element, ts, u_min[j : j + 1], u_max[j : j + 1]
            )
        except ValueError as exc:
            raise ValueError(f"loops[{i}] (y{i + 1} by u{j + 1}): {exc}") from None
        ctrls.append(ctrl)
        infos.append(info)
    info_all = {"type": "decentralized", "pairing": [j + 1 for j in pairing], "loops": infos}
    return Decentralized(ctrls, pairing), info_all


def _make_gpc(
    s: ControllerSection, model: lti.DiscreteModel, ts: float, u_min: Array, u_max: Array
) -> tuple[Controller, dict[str, Any]]:
    _require_siso(model, "gpc", "gpc-dtc")
    assert isinstance(s, GpcSection)
    assert isinstance(s.horizon, int) and not isinstance(s.lambda_, list)
    g = model.element()
    nu = 1 if s.control_horizon is None else s.control_horizon
    lam = 0.0 if s.lambda_ is None else s.lambda_
    limits = _qp_limits(s, model, u_min, u_max)
    if limits is not None:
        qd = gpc_mr.design_gpc((g.num, g.den, g.delay), s.horizon, nu, lam=lam)
        info = dict(qd.as_dict(), type="gpc", constrained=True, constraints=_described(limits))
        return ConstrainedPredictive(gpc_mr.qp_form(qd), ts, limits), info
    d = gpc.design(g.num, g.den, g.delay, horizon=s.horizon, control_horizon=nu, lam=lam)
    return gpc.Gpc(d, ts, float(u_min[0]), float(u_max[0])), dict(d.as_dict(), constrained=False)


def _make_gpc_dtc(
    s: ControllerSection, model: lti.DiscreteModel, ts: float, u_min: Array, u_max: Array
) -> tuple[Controller, dict[str, Any]]:
    assert isinstance(s, GpcDtcSection) and isinstance(s.horizon, list) and s.beta is not None
    rows = model.elements
    d = gpc_dtc.design(
        [[e.num for e in row] for row in rows],
        [[e.den for e in row] for row in rows],
        model.delays(),
        horizon=s.horizon,
        control_horizon=1 if s.control_horizon is None else s.control_horizon,
        lam=0.0 if s.lambda_ is None else s.lambda_,
        beta=s.beta,
        keep_pole_radius=1.0 if s.keep_pole_radius is None else s.keep_pole_radius,
        keep_poles=None if s.keep_poles is None else s.keep(),
    )
    limits = _qp_limits(s, model, u_min, u_max)
    if limits is None:
        return gpc_dtc.GpcDtc(d, ts, u_min, u_max), dict(analysis.design_dict(d), constrained=False)
    info = dict(analysis.design_dict(d), constrained=True, constraints=_described(limits))
    return ConstrainedPredictive(gpc_dtc.qp_form(d), ts, limits), info


def _qp_limits(
    s: PredictiveSection, model: lti.DiscreteModel, u_min: Array, u_max: Array
) -> Limits | None:
    """The constrained form's limits, or None when no limit is given (docs/contract.md §2:
    any of u_min, u_max, du_max, y_min, y_max turns the QP on)."""
    if all(v is None for v in (s.u_min, s.u_max, s.du_max, s.y_min, s.y_max)):
        return None
    n = model.n_outputs
    for key in ("y_min", "y_max"):
        v = getattr(s, key)
        if isinstance(v, list) and len(v) not in (1, n):
            raise ValueError(f"{key} needs 1 or {n} values (one per output), got {len(v)}")
    return Limits.of(
        model.n_inputs,
        u_min=u_min,
        u_max=u_max,
        du_max=s.du_max,
        y_min=s.y_min,
        y_max=s.y_max,
        n=n,
    )


def _described(limits: Limits) -> dict[str, list[float | None]]:
    """The limits for ``design --json``: one entry per channel, null where none."""

    def finite(a: Array) -> list[float | None]:
        return [float(x) if math.isfinite(x) else None for x in np.atleast_1d(a)]

    return {
        "u_min": finite(limits.u_min),
        "u_max": finite(limits.u_max),
        "du_max": finite(limits.du_max),
        "y_min": finite(limits.y_min),
        "y_max": finite(limits.y_max),
    }


def _make_gpc_mr(
    s: ControllerSection, model: lti.DiscreteModel, ts: float, u_min: Array, u_max: Array
) -> tuple[Controller, dict[str, Any]]:
    p, m = model.n_outputs, model.n_inputs
    if (p, m) != (1, 2):
        raise ValueError(
            "gpc-mr controls one output with two inputs (u1 the cheap one, u2 the "
            f"expensive one); the model is {p} x {m}"
        )
    assert isinstance(s, GpcMrSection) and s.r2 is not None
    assert isinstance(s.horizon, int) and s.control_horizon is not None
    row = [(e.num, e.den, e.delay) for e in model.elements[0]]
    d = gpc_mr.design(
        row,
        s.horizon,
        s.control_horizon,
        q=1.0 if s.q is None else s.q,
        r1=0.0 if s.r1 is None else s.r1,
        r2=s.r2,
        u2_ref=0.0 if s.u2_ref is None else s.u2_ref,
    )
    info = d.as_dict()
    limits = _qp_limits(s, model, u_min, u_max)
    if limits is None:
        # docs/contract.md §2: no limits, the saturation-aware unconstrained law (6.25).
        return gpc_mr.GpcMr(d, ts, u_min, u_max), dict(info, constrained=False)
    info.update(constrained=True, constraints=_described(limits))
    return ConstrainedPredictive(gpc_mr.qp_form(d), ts, limits), info


# ------------------------------------------------------------------ design sizes

_MIB = 1 << 20

#: The longest prediction horizon, in samples. Every predictive design steps through its
#: whole window (the E_j recursion, the powers H A^j, the Markov parameters: one
#: interpreter step each), so a horizon of 10^6 that fits in memory (the QP forms are
#: linear in it) would still take minutes; 10^5 samples is over two days at 2 s, far
#: longer than any plant here settles.
MAX_HORIZON = 10_000

#: Estimates the memory of a design from the section and the sampled model: (bytes, the
#: key within the section that drives it, or None when the model's dead time does).
SizeOf = Callable[[ControllerSection, lti.DiscreteModel], tuple[int, str | None]]


def format_bytes(nbytes: float) -> str:
    """2.98 GiB, 100 MiB, ...: three significant digits in the largest unit that fits."""
    for name, unit in (("TiB", 1 << 40), ("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if nbytes >= unit:
            return f"{nbytes / unit:.3g} {name}"
    return f"{int(nbytes)} bytes"


def design_bytes(section: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    """An upper estimate of the memory building ``section``'s controller on ``model``
    takes at its peak (bytes; the leaves' ``design_bytes``), and what drives it: a key
    of the section (``horizon``, ``loops[1].horizon``) or None for the model's delay.

    Computed from sizes alone (orders, delays, horizons), never by designing. A section
    whose sizes cannot be read is left to its factory, which refuses it with its own
    message: its estimate is 0.
    """
    try:
        return _SIZES[section.type](section, model)
    except (ValueError, TypeError, IndexError, KeyError, AssertionError):
        return 0, None


def check_horizons(section: ControllerSection, source: str, key: str) -> None:
    """Refuse a prediction horizon over ``MAX_HORIZON`` samples (loops included)."""
    horizon = section.horizon if isinstance(section, PredictiveSection) else None
    values = horizon if isinstance(horizon, list) else [horizon]
    for h in values:
        if isinstance(h, int) and h > MAX_HORIZON:
            raise ConfigError(
                source,
                f"{key}.horizon",
                f"{h} samples; a prediction horizon is at most {MAX_HORIZON} samples",
            )
    loops = section.loops if isinstance(section, DecentralizedSection) else None
    for i, loop in enumerate(loops or []):
        check_horizons(loop, source, f"{key}.loops[{i}]")


def check_design_size(
    section: ControllerSection,
    model: lti.DiscreteModel,
    limit_mb: int,
    source: str,
    key: str,
    delay_key: str,
) -> None:
    """Refuse a design whose estimated memory exceeds ``limit_mb`` MiB (limits.memory_mb),
    naming the key that drives it, before any of its matrices is allocated; and a
    horizon over ``MAX_HORIZON`` whatever the memory."""
    check_horizons(section, source, key)
    need, knob = design_bytes(section, model)
    limit = limit_mb * _MIB
    if need > limit:
        raise ConfigError(
            source,
            f"{key}.{knob}" if knob is not None else delay_key,
            f"the design needs about {format_bytes(need)} (limit {format_bytes(limit)}, "
            "limits.memory_mb)",
        )


def _driver(need: int, without_delay: int) -> tuple[int, str | None]:
    # A predictive design grows with its horizon and with the model's dead time (through
    # the states or the prediction window): name the horizon unless the delay dominates.
    return need, ("horizon" if 2 * without_delay >= need else None)


def _constrained(s: PredictiveSection) -> bool:
    """The QP form: any limit given (docs/contract.md §2, as in ``_qp_limits``)."""
    return any(v is not None for v in (s.u_min, s.u_max, s.du_max, s.y_min, s.y_max))


def _has_output_limits(s: PredictiveSection) -> bool:
    return s.y_min is not None or s.y_max is not None


def _size_sdtc(s: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    g = model.element()
    return sdtc.design_bytes(max(g.den.size, g.num.size) - 1, g.delay), None


def _size_pid(s: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    return 0, None


def _size_gpc(s: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    g = model.element()
    assert isinstance(s, GpcSection) and isinstance(s.horizon, int)
    big_n, nu = s.horizon, s.control_horizon or 1
    qp, out_rows = _constrained(s), s.horizon if _has_output_limits(s) else 0

    def size(d: int) -> int:
        if qp:  # the QP form is designed by gpc_mr.design_gpc, window d+1 .. d+N
            n = gpc_mr.state_size([(g.num, g.den, d)])
            return gpc_mr.design_bytes(n, 1, big_n, d + big_n, nu, qp=True, output_rows=out_rows)
        return gpc.design_bytes(max(g.den.size, g.num.size) - 1, d, big_n, nu)

    return _driver(size(g.delay), size(0))


def _size_gpc_dtc(s: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    assert isinstance(s, GpcDtcSection) and isinstance(s.horizon, list)
    rows = model.elements
    num = [[e.num for e in row] for row in rows]
    den = [[e.den for e in row] for row in rows]
    nu = s.control_horizon or 1

    def size(delays: Array) -> int:
        states, out_delays = carima.block_sizes(num, den, delays)
        assert isinstance(s.horizon, list)
        big_n = max(p + d for p, d in zip(s.horizon, out_delays, strict=True))
        # Output limits hold at the prediction steps some input reaches: after each
        # output's shortest delay.
        out_rows = 0
        if _has_output_limits(s):
            out_rows = sum(max(big_n - int(min(row)), 0) for row in delays)
        return gpc_dtc.design_bytes(
            states, model.n_inputs, big_n, nu, qp=_constrained(s), output_rows=out_rows
        )

    delays = model.delays()
    return _driver(size(delays), size(np.zeros_like(delays)))


def _size_gpc_mr(s: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    assert isinstance(s, GpcMrSection)
    assert isinstance(s.horizon, int) and s.control_horizon is not None
    row = model.elements[0]
    big_n, nu = s.horizon, s.control_horizon

    def size(delays: list[int]) -> int:
        els = [(e.num, e.den, d) for e, d in zip(row, delays, strict=True)]
        out_rows = max(big_n - min(delays), 0) if _has_output_limits(s) else 0
        n = gpc_mr.state_size(els)
        return gpc_mr.design_bytes(
            n, len(els), big_n, big_n, nu, qp=_constrained(s), output_rows=out_rows
        )

    return _driver(size([e.delay for e in row]), size([0] * len(row)))


def _size_decentralized(s: ControllerSection, model: lti.DiscreteModel) -> tuple[int, str | None]:
    # The loops' designs are all kept: their sizes add up; the largest names the key.
    assert isinstance(s, DecentralizedSection)
    loops = s.loops or []
    pairing = [j - 1 for j in s.pairing] if s.pairing is not None else list(range(len(loops)))
    total, top, top_key = 0, -1, None
    for i, (loop, j) in enumerate(zip(loops, pairing, strict=True)):
        element = lti.DiscreteModel(((model.element(i, j),),), model.ts)
        need, knob = design_bytes(loop, element)
        total += need
        if need > top:
            top, top_key = need, None if knob is None else f"loops[{i}].{knob}"
    return total, top_key


_SIZES: dict[str, SizeOf] = {
    "sdtc": _size_sdtc,
    "pid": _size_pid,
    "decentralized": _size_decentralized,
    "gpc": _size_gpc,
    "gpc-dtc": _size_gpc_dtc,
    "gpc-mr": _size_gpc_mr,
}


_FACTORIES: dict[
    str,
    Callable[
        [ControllerSection, lti.DiscreteModel, float, Array, Array],
        tuple[Controller, dict[str, Any]],
    ],
] = {
    "sdtc": _make_sdtc,
    "pid": _make_pid,
    "decentralized": _make_decentralized,
    "gpc": _make_gpc,
    "gpc-dtc": _make_gpc_dtc,
    "gpc-mr": _make_gpc_mr,
}


def model_delay_key(cfg: LoopConfig) -> str:
    """The [model] key holding its dead time: delay, or delay_steps for a discrete model."""
    section = cfg.model
    discrete = not section.is_state_space and section.domain == "z"
    return "model.delay_steps" if discrete else "model.delay"


def build(cfg: LoopConfig, source: str) -> Built:
    ts = cfg.sample_time
    limit = cfg.limits.delay_samples
    model = sample_model(cfg.model, ts, source, "model", delay_limit=limit)
    plant_model = (
        model
        if cfg.plant is None
        else sample_model(cfg.plant, ts, source, "plant", delay_limit=limit)
    )
    if (plant_model.n_outputs, plant_model.n_inputs) != (model.n_outputs, model.n_inputs):
        raise ConfigError(
            source,
            "plant",
            f"is {plant_model.n_outputs} x {plant_model.n_inputs} but the model is "
            f"{model.n_outputs} x {model.n_inputs}",
        )
    ctrl, info, u_min, u_max = build_controller(
        cfg.controller, model, ts, source, limits=cfg.limits, delay_key=model_delay_key(cfg)
    )
    y0_raw = cfg.true_plant.y0
    y0 = _limits(y0_raw, model.n_outputs, 0.0, "plant.y0", source)
    return Built(ctrl, info, model, plant_model, u_min, u_max, y0)


@dataclass(frozen=True)
class Schedule:
    """A piecewise-constant signal: the last value whose time is <= t (else `before`)."""

    times: Array
    values: Array  # rows per change, one column per channel
    before: Array

    def at(self, t: float) -> Array:
        # The same rule as at_many, for one instant (the real-time loop asks every tick).
        i = bisect.bisect_right(self.times.tolist(), t + 1e-9 * max(1.0, abs(t))) - 1
        return self.before if i < 0 else self.values[i]

    def at_many(self, t: Array) -> Array:
        """Values at the instants t: one row per instant."""
        t = np.asarray(t, dtype=float)
        # Sample instants are k·Ts in floating point; a change at 65.0 applies at the
        # sample computed as 64.99999999999999.
        idx = np.searchsorted(self.times, t + 1e-9 * np.maximum(1.0, np.abs(t)), side="right") - 1
        table = np.vstack([self.before.reshape(1, -1), self.values.reshape(-1, self.before.size)])
        return table[idx + 1]


def schedule(
    points: Sequence[tuple[float, float | list[float]]],
    n: int,
    before: Array,
    source: str,
    key: str,
) -> Schedule:
    times = np.array([float(t) for t, _ in points], dtype=float)
    vals = np.zeros((len(points), n))
    for k, (_, v) in enumerate(points):
        arr = np.asarray(v if isinstance(v, list) else [v], dtype=float)
        if arr.size == 1 and n > 1 and not isinstance(v, list):
            arr = np.full(n, float(arr[0]))
        if arr.size != n:
            raise ConfigError(source, f"{key}[{k}]", f"needs {n} values, got {arr.size}")
        vals[k] = arr
    before_arr = np.array(before, dtype=float)
    # at() hands out rows of these tables: read-only, so no caller can alter the schedule.
    for a in (times, vals, before_arr):
        a.setflags(write=False)
    return Schedule(times, vals, before_arr)


@dataclass(frozen=True)
class NoiseSpec:
    n: int
    variance: float
    start: float
    seed: int


@dataclass(frozen=True)
class Scenario:
    duration: float
    setpoint: Schedule
    disturbance: Schedule
    noise_spec: NoiseSpec | None

    def make_noise(self) -> MeasurementNoise | None:
        """A fresh seeded noise source: every run of a scenario sees the same noise."""
        ns = self.noise_spec
        if ns is None:
            return None
        return MeasurementNoise(ns.n, ns.variance, ns.start, np.random.default_rng(ns.seed))


def build_scenario(cfg: LoopConfig, built: Built, source: str) -> Scenario:
    sc = cfg.scenario
    if sc is None:
        raise ConfigError(source, "scenario", "missing: this command needs a [scenario] table")
    p, m = built.model.n_outputs, built.model.n_inputs
    sp = schedule(sc.setpoint, p, built.y0, source, "scenario.setpoint")
    q = schedule(sc.input_disturbance, m, np.zeros(m), source, "scenario.input_disturbance")
    noise = None
    if sc.noise is not None:
        noise = NoiseSpec(p, sc.noise.variance, sc.noise.start, sc.noise.seed)
    scenario = Scenario(sc.duration, sp, q, noise)
    # Its simulation must fit limits (ticks, memory_mb), whichever command builds it, so
    # that check-config and run refuse what simulate would. (chamber.compose.simulation builds on
    # this module, hence the import here.)
    from chamber.compose import simulation as simulate

    simulate.check(built, scenario, cfg.limits, source, csv=True)
    return scenario


def make_plant(built: Built) -> DelayedLinearPlant:
    return DelayedLinearPlant(built.plant_model, built.y0)


# --------------------------------------------------------------------------- the service


@dataclass(frozen=True)
class ServiceParts:
    """What `chamber run` composes beyond the loop of `simulate`."""

    controllers: dict[str, Controller]
    safety: SafetyLimits
    physical_min: Array  # the actuators' physical range ([[actuators]] range)
    physical_max: Array
    u_safe: Array
    channel_names: list[str]
    actuator_names: list[str]


def build_service(cfg: LoopConfig, built: Built, source: str) -> ServiceParts:
    p, m = built.model.n_outputs, built.model.n_inputs
    if cfg.channels and len(cfg.channels) != p:
        raise ConfigError(
            source, "channels", f"the model has {p} output(s), {len(cfg.channels)} given"
        )
    if cfg.actuators and len(cfg.actuators) != m:
        raise ConfigError(
            source, "actuators", f"the model has {m} input(s), {len(cfg.actuators)} given"
        )
    if cfg.actuators:
        pmin = np.array([a.range[0] for a in cfg.actuators], dtype=float)
        pmax = np.array([a.range[1] for a in cfg.actuators], dtype=float)
        u_safe = np.array([a.safe for a in cfg.actuators], dtype=float)
        for j, a in enumerate(cfg.actuators):
            # Operating limits must lie inside what the hardware can do: never clipped
            # silently, refused at load.
            if built.u_min[j] < a.range[0] or built.u_max[j] > a.range[1]:
                raise ConfigError(
                    source,
                    "controller.u_min" if built.u_min[j] < a.range[0] else "controller.u_max",
                    f"the limits of input {j + 1} ({a.name}) must lie inside its physical "
                    f"range [{a.range[0]:g}, {a.range[1]:g}]",
                )
    else:
        # No [[actuators]]: the emulated plant's range is the operating one (maybe unbounded).
        pmin, pmax = built.u_min.copy(), built.u_max.copy()
        u_safe = np.clip(np.zeros(m), pmin, pmax)
    u_safe = np.clip(u_safe, built.u_min, built.u_max)
    controllers: dict[str, Controller] = {"main": built.controller}
    for name, section in cfg.controllers.items():
        ctrl, _, lo, hi = build_controller(
            section,
            built.model,
            cfg.sample_time,
            source,
            limits=cfg.limits,
            key=f"controllers.{name}",
            delay_key=model_delay_key(cfg),
        )
        if not (np.array_equal(lo, built.u_min) and np.array_equal(hi, built.u_max)):
            raise ConfigError(
                source,
                f"controllers.{name}.u_min",
                "every controller must use the operating limits of [controller]",
            )
        controllers[name] = ctrl
    checks = []
    for k, hc in enumerate(cfg.safety.heater_check):
        if hc.input > m or hc.channel > p:
            raise ConfigError(source, f"safety.heater_check[{k}]", "input or channel out of range")
        checks.append(
            HeaterCheck(hc.input - 1, hc.channel - 1, hc.min_duty, hc.window, hc.min_rise)
        )
    limits = SafetyLimits(
        high_limit=[c.high_limit for c in cfg.channels] if cfg.channels else (),
        hysteresis=cfg.safety.hysteresis,
        valid_min=[None if c.valid is None else c.valid[0] for c in cfg.channels],
        valid_max=[None if c.valid is None else c.valid[1] for c in cfg.channels],
        stuck_ticks=cfg.safety.stuck_ticks,
        stale_after=cfg.safety.stale_after,
        heater_checks=tuple(checks),
    )
    return ServiceParts(
        controllers,
        limits,
        pmin,
        pmax,
        u_safe,
        [c.name for c in cfg.channels] or [f"y{i + 1}" for i in range(p)],
        [a.name for a in cfg.actuators] or [f"u{j + 1}" for j in range(m)],
    )
