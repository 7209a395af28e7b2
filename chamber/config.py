"""Loop configuration: TOML -> validated, frozen objects (docs/contract.md §2).

Read once with tomllib, validated with pydantic; every error is a ConfigError whose text
names the file, the key and the problem on one line. Nothing downstream sees raw TOML.
"""

from __future__ import annotations

import itertools
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from chamber.common import ids, inputs
from chamber.common.errors import ConfigError
from chamber.common.units import SECONDS_PER_UNIT
from chamber.runtime import program
from chamber.runtime.safety import setpoint_problem


def _number(x: Any) -> Any:
    # Lax validation would read `true` as 1.0 and "0.2" as 0.2: a TOML number is required.
    # NaN is never a value: a NaN limit compares false with everything, so it would
    # silently disable whatever it limits.
    if isinstance(x, bool) or not isinstance(x, int | float):
        raise ValueError("must be a number")
    if isinstance(x, float) and math.isnan(x):
        raise ValueError("must be a number, not nan")
    return x


def _finite_number(x: Any) -> Any:
    x = _number(x)
    if not math.isfinite(x):
        raise ValueError(f"must be a finite number, not {x}")
    return x


def _numbers_only(x: Any, depth: int = 0) -> bool:
    """Finite numbers only, at any depth (bounded: TOML arrays nest a few levels here)."""
    if depth > 8:
        return False
    if isinstance(x, list):
        return all(_numbers_only(v, depth + 1) for v in x)
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


#: The config's number: finite, whatever the key (docs/config: every number is finite
#: unless its key says it may be infinite).
Num = Annotated[float, BeforeValidator(_finite_number)]
#: A number for the few keys documented to take ``inf`` (never NaN).
NumOrInf = Annotated[float, BeforeValidator(_number)]


def _whole(x: Any) -> Any:
    # Lax validation would read 1.0 and `true` as the index 1.
    if isinstance(x, bool) or not isinstance(x, int):
        raise ValueError("must be a whole number")
    return x


Index = Annotated[int, BeforeValidator(_whole)]
Poly = list[Num]


#: Model sizes the designs are built for (a chamber model has a handful of states; the
#: bounds keep root finding and the design matrices small and the error clear).
MAX_ORDER = 30
MAX_CHANNELS = 8


class KeyedError(ValueError):
    """A validator's error about one sub-key: ``parse`` appends ``key`` to the location."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        super().__init__(problem)


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


def _depth(x: Any) -> int:
    d = 0
    while isinstance(x, list):
        if not x:
            return d + 1
        x = x[0]
        d += 1
    return d


class ModelSection(_Strict):
    """[model] / [plant]: a continuous or discrete TF (SISO or matrix), or a state space."""

    domain: Literal["s", "z"] = "s"
    num: Any = None
    den: Any = None
    delay: Any = None
    delay_steps: Any = None
    a: list[list[Num]] | None = None
    b: list[list[Num]] | None = None
    c: list[list[Num]] | None = None
    # Extension: the output at rest (operating point), e.g. the chamber's 20.7 °C.
    y0: Num | list[Num] | None = None

    @model_validator(mode="after")
    def _shape(self) -> ModelSection:
        for name in ("num", "den", "delay", "delay_steps"):
            value = getattr(self, name)
            if value is not None and not _numbers_only(value):
                raise KeyedError(name, "must hold finite numbers only")
        ss = self.a is not None or self.b is not None or self.c is not None
        tf = self.num is not None or self.den is not None
        if ss and tf:
            raise ValueError("give either num/den or a/b/c, not both")
        if ss:
            if self.a is None or self.b is None or self.c is None:
                raise ValueError("a state-space model needs a, b and c")
            if self.domain != "s":
                raise ValueError("state-space models are continuous: domain must be 's'")
            n = len(self.a)
            if n == 0 or any(len(r) != n for r in self.a):
                raise KeyedError("a", "must be a square matrix")
            if n > MAX_ORDER:
                raise KeyedError("a", f"{n} states; at most {MAX_ORDER} are supported")
            if len(self.b) != n or len({len(r) for r in self.b}) != 1 or not self.b[0]:
                raise KeyedError("b", f"must have {n} rows of equal, non-zero length")
            if not self.c or any(len(r) != n for r in self.c):
                raise KeyedError("c", f"must have at least one row, each of {n} columns")
            if len(self.b[0]) > MAX_CHANNELS or len(self.c) > MAX_CHANNELS:
                raise KeyedError("b", f"at most {MAX_CHANNELS} inputs and outputs are supported")
            if self.delay_steps is not None:
                raise ValueError("delay_steps is for domain = 'z'; use delay")
            if self.delay is not None and not isinstance(self.delay, int | float):
                raise ValueError("a state-space model takes one input delay (a number)")
            return self
        if not tf:
            raise ValueError("a model needs num and den (or a, b and c)")
        if self.num is None or self.den is None:
            raise ValueError("a transfer function needs both num and den")
        dn, dd = _depth(self.num), _depth(self.den)
        if dn not in (1, 3) or dd not in (1, 3) or dn != dd:
            raise ValueError(
                "num and den must both be coefficient lists (SISO) or both "
                "outputs x inputs x coefficients (MIMO)"
            )
        if self.domain == "s" and self.delay_steps is not None:
            raise ValueError("delay_steps is for domain = 'z'; a continuous model uses delay")
        if self.domain == "z" and self.delay is not None:
            raise ValueError("domain = 'z' takes delay_steps (whole samples), not delay")
        if dn == 3:
            _check_matrix(self.num, "num")
            _check_matrix(self.den, "den")
        else:
            _check_poly(self.num, "num")
            _check_poly(self.den, "den")
        try:
            num, _, _ = self.matrix()
        except ValueError as exc:
            text = str(exc)
            key = "num"
            if "delay" in text:
                key = "delay_steps" if self.domain == "z" else "delay"
            raise KeyedError(key, text) from None
        y0 = self.y0
        if isinstance(y0, list) and len(y0) not in (1, len(num)):
            raise KeyedError("y0", _per_output(len(num), len(y0)))
        return self

    def shape(self) -> tuple[int, int]:
        """(outputs, inputs), read off the validated section without sampling it."""
        if self.is_state_space:
            assert self.b is not None and self.c is not None
            return len(self.c), len(self.b[0])
        if _depth(self.num) == 1:
            return 1, 1
        return len(self.num), len(self.num[0])

    @property
    def is_state_space(self) -> bool:
        return self.a is not None

    def matrix(self) -> tuple[list[list[list[float]]], list[list[list[float]]], list[list[float]]]:
        """(num, den, delay) as outputs x inputs, delays in time units or samples."""
        if _depth(self.num) == 1:
            num = [[list(map(float, self.num))]]
            den = [[list(map(float, self.den))]]
        else:
            num = [[list(map(float, c)) for c in row] for row in self.num]
            den = [[list(map(float, c)) for c in row] for row in self.den]
        p, m = len(num), len(num[0])
        if len(den) != p or any(len(r) != m for r in num) or any(len(r) != m for r in den):
            raise ValueError(f"num and den must both be {p} x {m}")
        raw = self.delay_steps if self.domain == "z" else self.delay
        delay: list[list[float]]
        if raw is None:
            delay = [[0.0] * m for _ in range(p)]
        elif isinstance(raw, int | float):
            delay = [[float(raw)] * m for _ in range(p)]
        else:
            if (
                _depth(raw) != 2
                or len(raw) != p
                or any(not isinstance(r, list) or len(r) != m for r in raw)
                or any(isinstance(x, list) for r in raw for x in r)
            ):
                raise ValueError(f"delay must be a number or a {p} x {m} matrix")
            delay = [[float(x) for x in row] for row in raw]
        for row in delay:
            for x in row:
                if not math.isfinite(x) or x < 0:
                    raise ValueError("delays must be finite and >= 0")
                if self.domain == "z" and x != int(x):
                    raise ValueError("delay_steps must be whole numbers of samples")
        return num, den, delay


def _per_output(p: int, got: int) -> str:
    if p == 1:
        return f"needs one value (the model has one output), got {got}"
    return f"needs 1 or {p} values (one per output), got {got}"


def _check_poly(c: Any, key: str, zero_ok: bool = False) -> None:
    if not isinstance(c, list) or not c or any(isinstance(x, list) for x in c):
        raise KeyedError(key, "must be a non-empty list of coefficients (numbers)")
    if len(c) > MAX_ORDER + 1:
        raise KeyedError(key, f"{len(c)} coefficients; at most {MAX_ORDER + 1} are supported")
    if not zero_ok and not any(x != 0 for x in c):
        raise KeyedError(key, "must not be all zeros")


def _check_matrix(x: Any, key: str) -> None:
    """outputs x inputs x coefficients, every row as long, every entry a coefficient list."""
    if not x or len(x) > MAX_CHANNELS:
        raise KeyedError(key, f"needs 1 to {MAX_CHANNELS} rows (one per output)")
    m = len(x[0]) if isinstance(x[0], list) else 0
    for i, row in enumerate(x):
        if not isinstance(row, list) or len(row) != m or not 1 <= m <= MAX_CHANNELS:
            raise KeyedError(
                f"{key}[{i}]", f"every row needs the same number (1 to {MAX_CHANNELS}) of inputs"
            )
        for j, c in enumerate(row):
            if not isinstance(c, list) or any(isinstance(v, list) for v in c):
                raise KeyedError(f"{key}[{i}][{j}]", "must be a list of coefficients")
            # An element of a MIMO numerator may be zero: that input does not reach the output.
            _check_poly(c, f"{key}[{i}][{j}]", zero_ok=key == "num")


class FilterComplex(_Strict):
    beta: Num
    sigma: Num = Field(gt=0)
    omega: Num = Field(ge=0, le=math.pi)  # rad per sample: the pair e^(-sigma ± j omega)

    @field_validator("beta")
    @classmethod
    def _b(cls, v: float) -> float:
        if not -1 < v < 1:
            raise ValueError("beta must lie in (-1, 1)")
        return v


Limit = Num | list[Num]


class ControllerSection(_Strict):
    type: str
    u_min: Limit | None = None
    u_max: Limit | None = None
    # SDTC (chapter 3)
    closed_loop_poles: list[Num] | None = None
    f1: list[Num] | None = None
    f2: list[Num] | None = None
    filter_poles: Annotated[list[Num], Field(min_length=1, max_length=MAX_ORDER)] | None = None
    filter_complex: FilterComplex | None = None
    keep_poles: list[Num | Annotated[list[Num], Field(min_length=2, max_length=2)]] | None = None
    # PID (controllers/pid.py); times in the file's time_unit
    kp: Num | None = None
    ti: NumOrInf | None = None  # integral time; omitted (or inf): no integral action
    td: Num | None = None  # derivative time; omitted: no derivative action
    derivative_filter: Num | None = None  # N: the derivative is filtered by td/N (default 10)
    setpoint_weight: Num | None = None  # beta: the set-point's weight in P (default 1)
    # Decentralized (controllers/decentralized.py): one SISO loop per output
    # Output i is controlled by input pairing[i] (1-based).
    pairing: list[Annotated[Index, Field(ge=1, le=MAX_CHANNELS)]] | None = None
    loops: list[ControllerSection] | None = None
    # Predictive (docs/contract.md §2): gpc (§2.2.2) and gpc-dtc (chapter 5)
    horizon: Index | list[Index] | None = None  # gpc: N (after the delay); gpc-dtc: [p_1..p_n]
    control_horizon: Index | None = None  # Nu (default 1)
    lambda_: Num | list[Num] | None = Field(default=None, alias="lambda")  # gpc-dtc: or per input
    beta: list[Num] | None = None  # gpc-dtc: one per output, the extra root of C_i (5.31)
    keep_pole_radius: Num | None = None  # gpc-dtc: stable model poles inside it stay in C_i
    # GPC-MR (controllers/gpc_mr.py, chapter 6): u1 the cheap input, u2 the expensive one
    q: Num | None = None  # gpc-mr: output weight (default 1)
    r1: Num | None = None  # gpc-mr: weight on Δu1 (default 0)
    r2: Num | None = None  # gpc-mr: weight on u2 - u2_ref (required, > 0)
    u2_ref: Num | None = None  # gpc-mr: u2's steady-state target (default 0)
    # The QP form (controllers/qp.py): any of these or of u_min/u_max turns it on
    du_max: Limit | None = None  # largest change of an input from one sample to the next
    y_min: Limit | None = None  # output limits over the prediction window (one per output)
    y_max: Limit | None = None

    @field_validator("type")
    @classmethod
    def _t(cls, v: str) -> str:
        if v not in CONTROLLER_TYPES:
            raise ValueError(
                f"unknown controller type {v!r} (known: {', '.join(CONTROLLER_TYPES)})"
            )
        return v

    @model_validator(mode="after")
    def _keys(self) -> ControllerSection:
        if self.type == "sdtc":
            if self.closed_loop_poles is None and self.f2 is None:
                raise ValueError("sdtc needs closed_loop_poles, or f1 and f2")
            if self.closed_loop_poles is not None and (self.f1 is not None or self.f2 is not None):
                raise ValueError("give closed_loop_poles or f1/f2, not both")
            if (self.filter_poles is None) == (self.filter_complex is None):
                raise ValueError("sdtc needs exactly one of filter_poles and filter_complex")
            if self.filter_poles is not None and any(not -1 < p < 1 for p in self.filter_poles):
                raise KeyedError("filter_poles", "every pole must lie in (-1, 1)")
            if self.closed_loop_poles is not None:
                if not self.closed_loop_poles:
                    raise KeyedError("closed_loop_poles", "needs at least one pole")
                if any(not -1 < p < 1 for p in self.closed_loop_poles):
                    raise KeyedError("closed_loop_poles", "every pole must lie in (-1, 1)")
        if self.type in ("gpc", "gpc-dtc"):
            _check_predictive(self)
        if self.type == "gpc-mr":
            _check_gpc_mr(self)
        # Keys more than one type takes.
        shared = {
            "horizon": ("gpc", "gpc-dtc", "gpc-mr"),
            "control_horizon": ("gpc", "gpc-dtc", "gpc-mr"),
            "lambda_": ("gpc", "gpc-dtc"),
            "beta": ("gpc-dtc",),
            "keep_pole_radius": ("gpc-dtc",),
            "keep_poles": ("sdtc", "gpc-dtc"),
            "du_max": ("gpc", "gpc-dtc", "gpc-mr"),
            "y_min": ("gpc", "gpc-dtc", "gpc-mr"),
            "y_max": ("gpc", "gpc-dtc", "gpc-mr"),
        }
        for key, kinds in shared.items():
            if self.type not in kinds and getattr(self, key) is not None:
                name = "lambda" if key == "lambda_" else key
                raise ValueError(
                    f"{name} is a key of type {' or '.join(repr(k) for k in kinds)}, "
                    f"not of {self.type!r}"
                )
        own = {
            # keep_poles is not listed: gpc-dtc takes it too (docs/contract.md §2).
            "sdtc": ("closed_loop_poles", "f1", "f2", "filter_poles", "filter_complex"),
            "pid": ("kp", "ti", "td", "derivative_filter", "setpoint_weight"),
            "decentralized": ("pairing", "loops"),
            "gpc-mr": ("q", "r1", "r2", "u2_ref"),
        }
        for kind, keys in own.items():
            for key in keys:
                if self.type != kind and getattr(self, key) is not None:
                    raise ValueError(f"{key} is a key of type {kind!r}, not of {self.type!r}")
        if self.type == "pid":
            if self.kp is None:
                raise ValueError("pid needs kp")
            if not math.isfinite(self.kp) or self.kp == 0.0:
                raise ValueError("kp must be a finite, non-zero number (negative: reverse acting)")
            if self.ti is not None and not self.ti > 0:
                raise ValueError("ti must be positive (omit it for no integral action)")
            if self.td is not None and not (math.isfinite(self.td) and self.td >= 0):
                raise ValueError("td must be a finite number >= 0")
            if self.derivative_filter is not None and not self.derivative_filter > 0:
                raise KeyedError("derivative_filter", "must be positive")
            if self.setpoint_weight is not None and not 0 <= self.setpoint_weight <= 1:
                raise KeyedError("setpoint_weight", "must lie in [0, 1]")
        if self.type == "decentralized":
            if not self.loops:
                raise ValueError("decentralized needs [[controller.loops]], one per output")
            for k, loop in enumerate(self.loops):
                if loop.type == "decentralized":
                    raise ValueError(f"loops[{k}]: a loop is a SISO controller, not decentralized")
                if loop.u_min is not None or loop.u_max is not None:
                    raise ValueError(
                        f"loops[{k}]: set u_min and u_max on [controller]; each loop takes "
                        "the limits of the input it drives"
                    )
            n = len(self.loops)
            if self.pairing is not None and len(self.pairing) != n:
                raise KeyedError(
                    "pairing",
                    f"has {len(self.pairing)} entries for {n} loop(s): one input per loop",
                )
            if self.pairing is not None and sorted(self.pairing) != list(range(1, n + 1)):
                raise KeyedError(
                    "pairing",
                    f"must be a permutation of 1..{n} (one input per loop, each "
                    "input driven by exactly one loop)",
                )
        return self

    def keep(self) -> list[complex]:
        out: list[complex] = []
        for k in self.keep_poles or []:
            if isinstance(k, list):
                out += [complex(k[0], k[1]), complex(k[0], -k[1])] if k[1] else [complex(k[0])]
            else:
                out.append(complex(k))
        return out


CONTROLLER_TYPES = ("sdtc", "pid", "decentralized", "gpc", "gpc-dtc", "gpc-mr")


def _check_gpc_mr(s: ControllerSection) -> None:
    """gpc-mr keys (docs/contract.md §2); the model's shape (1 x 2) is checked in build()."""
    if not isinstance(s.horizon, int) or s.horizon < 1:
        raise ValueError("gpc-mr needs horizon = N >= 1 (predictions 1..N)")
    if s.control_horizon is None or not 1 <= s.control_horizon <= s.horizon:
        raise ValueError("gpc-mr needs control_horizon = Nu with 1 <= Nu <= horizon")
    if s.r2 is None or not (math.isfinite(s.r2) and s.r2 > 0):
        raise ValueError("gpc-mr needs r2 > 0 (the weight that drives u2 to u2_ref)")
    if s.q is not None and not (math.isfinite(s.q) and s.q > 0):
        raise ValueError("q must be a positive number")
    if s.r1 is not None and not (math.isfinite(s.r1) and s.r1 >= 0):
        raise ValueError("r1 must be a finite number >= 0")
    _check_qp_limits(s, one_output=True)


def _values(v: float | list[float] | None) -> list[float]:
    return [] if v is None else v if isinstance(v, list) else [v]


def _check_qp_limits(s: ControllerSection, *, one_output: bool) -> None:
    """du_max, y_min and y_max (docs/contract.md §2); per-output counts of a MIMO model are
    checked against the model in build()."""
    if any(not (x > 0) for x in _values(s.du_max)):
        raise ValueError("du_max must be positive (a change per sample)")
    lo, hi = _values(s.y_min), _values(s.y_max)
    if one_output:
        for key, v in (("y_min", lo), ("y_max", hi)):
            if len(v) > 1:
                raise ValueError(
                    f"{key} needs one value per output ({s.type} has one), got {len(v)}"
                )
    if lo and hi:
        if len(lo) != len(hi) and 1 not in (len(lo), len(hi)):
            raise ValueError(
                f"y_min and y_max need as many values (or one), got {len(lo)} and {len(hi)}"
            )
        n = max(len(lo), len(hi))
        lo, hi = (lo * n if len(lo) == 1 else lo), (hi * n if len(hi) == 1 else hi)
        if any(not a < b for a, b in zip(lo, hi, strict=True)):
            raise ValueError("y_min must be below y_max for every output")


def _check_predictive(s: ControllerSection) -> None:
    """gpc and gpc-dtc keys (docs/contract.md §2); counts against the model are checked in
    build()."""
    if s.type == "gpc":
        if not isinstance(s.horizon, int):
            raise ValueError("gpc needs horizon = N (prediction steps after the delay)")
        if s.horizon < 1:
            raise ValueError("horizon must be >= 1")
        if isinstance(s.lambda_, list):
            raise ValueError("lambda must be one number for gpc")
        if s.beta is not None or s.keep_pole_radius is not None or s.keep_poles is not None:
            raise ValueError("beta, keep_pole_radius and keep_poles are keys of type 'gpc-dtc'")
    else:
        if not isinstance(s.horizon, list) or not s.horizon:
            raise ValueError("gpc-dtc needs horizon = [p_1, ..., p_n], one per output")
        if any(p < 0 for p in s.horizon):
            raise KeyedError("horizon", "every p_i must be >= 0")
        if not any(p >= 1 for p in s.horizon):
            # p_i = 0 weighs output i only up to its own delay (thesis example 3 has
            # p = (0, 15)); with every p_i = 0 no output is weighed after the delays and
            # the law has nothing to act on.
            raise KeyedError(
                "horizon", "at least one p_i must be >= 1 (the window after the delay)"
            )
        if s.beta is None:
            raise ValueError("gpc-dtc needs beta = [b_1, ..., b_n], one per output")
        if any(not -1 < b < 1 for b in s.beta):
            raise ValueError("beta must lie in (-1, 1)")
        if s.keep_pole_radius is not None and s.keep_poles is not None:
            raise ValueError("give keep_pole_radius or keep_poles, not both")
        if s.keep_pole_radius is not None and not 0 <= s.keep_pole_radius <= 1:
            raise ValueError("keep_pole_radius must lie in [0, 1]")
    if s.control_horizon is not None and s.control_horizon < 1:
        raise KeyedError("control_horizon", "must be >= 1")
    if (
        s.type == "gpc"
        and s.control_horizon is not None
        and isinstance(s.horizon, int)
        and s.control_horizon > s.horizon
    ):
        raise KeyedError("control_horizon", f"must be <= horizon ({s.horizon})")
    lams = s.lambda_ if isinstance(s.lambda_, list) else [s.lambda_ or 0.0]
    if any(not (math.isfinite(x) and x >= 0) for x in lams):
        raise ValueError("lambda must be finite and >= 0")
    _check_qp_limits(s, one_output=s.type == "gpc")


class NoiseSection(_Strict):
    start: Num = 0.0
    variance: Num = Field(ge=0)
    seed: Index = Field(default=0, ge=0, le=2**63 - 1)  # numpy's seeds are >= 0


Value = Num | list[Num]


class ScenarioSection(_Strict):
    duration: Num = Field(gt=0)
    setpoint: list[tuple[Num, Value]] = Field(default_factory=list)
    input_disturbance: list[tuple[Num, Value]] = Field(default_factory=list)
    noise: NoiseSection | None = None

    @field_validator("setpoint", "input_disturbance")
    @classmethod
    def _sorted(cls, v: list[tuple[float, Any]]) -> list[tuple[float, Any]]:
        times = [t for t, _ in v]
        if any(b < a for a, b in itertools.pairwise(times)):
            raise ValueError("times must be in increasing order")
        for _, x in v:
            if isinstance(x, list) and not 1 <= len(x) <= MAX_CHANNELS:
                raise ValueError(f"a list of values needs 1 to {MAX_CHANNELS} entries")
        return v


class PowerFailSection(_Strict):
    """What to do after an unclean stop (power cut, SIGKILL, crash)."""

    policy: Literal["safe", "resume"] = "safe"
    max_outage: Num = Field(default=0.0, ge=0)  # the file's time unit


class ServiceSection(_Strict):
    """Extension for `chamber run`: identity, logs, start-up and restart behaviour."""

    id: str = Field(default="chamber", pattern=f"^{ids.PATTERN}$", max_length=ids.MAX_LENGTH)
    log_dir: str | None = Field(default=None, min_length=1)
    state_file: str | None = Field(default=None, min_length=1)
    start_mode: Literal["run", "monitor", "manual"] = "run"
    power_fail: PowerFailSection = Field(default_factory=PowerFailSection)
    max_overruns: Index | None = Field(default=3, ge=1, le=1_000_000)  # skips in a row → SAFE
    # The largest set-point change per time unit, one for every output or one per output.
    # ``inf`` (the whole value or an entry) leaves that output unlimited.
    setpoint_rate: (
        Annotated[NumOrInf, Field(gt=0)]
        | Annotated[
            list[Annotated[NumOrInf, Field(gt=0)]], Field(min_length=1, max_length=MAX_CHANNELS)
        ]
        | None
    ) = None


class ReconnectSection(_Strict):
    attempts: Index = Field(default=5, ge=0, le=1000)
    backoff: Num = Field(default=0.05, gt=0, le=3600)  # the file's time unit


class DriverSection(_Strict):
    """[driver]: where the loop's measurements come from and its duties go."""

    type: Literal["emulated", "usb6009", "tclab", "framed"] = "emulated"
    device: str | None = None  # usb6009: the NI device name, e.g. "Dev1"
    port: str | None = None  # serial: the device path, e.g. "/dev/ttyACM0"
    baud: Index | None = Field(default=None, ge=1, le=4_000_000)
    timeout: Num = Field(default=1.0, gt=0, le=3600)  # seconds for one serial exchange
    reconnect: ReconnectSection = Field(default_factory=ReconnectSection)

    @model_validator(mode="after")
    def _needs(self) -> DriverSection:
        if self.type == "usb6009" and not self.device:
            raise ValueError('a usb6009 driver needs device (e.g. "Dev1")')
        if self.type in ("tclab", "framed") and not self.port:
            raise ValueError(f'a {self.type} driver needs port (e.g. "/dev/ttyACM0")')
        if self.type == "emulated" and (self.device or self.port):
            raise ValueError("the emulated driver takes no device or port")
        return self


class CalibrationSection(_Strict):
    type: Literal["linear", "polynomial", "lm35", "hih"]
    gain: Num | None = None
    offset: Num | None = None  # linear: units; lm35: °C
    coeffs: list[Num] | None = None
    supply_v: Num | None = None  # hih
    zero: Num | None = None  # hih: output at 0 %RH, fraction of the supply
    slope: Num | None = None  # hih: per %RH, fraction of the supply


class ChannelSection(_Strict):
    """One measured output, in the model's output order."""

    name: str
    unit: str = ""
    ai: str | None = Field(default=None, pattern=r"^ai[0-7]$")  # usb6009
    terminal: Literal["rse", "diff"] = "rse"
    range: tuple[Num, Num] | None = None  # volts at the input (usb6009)
    samples: Index = Field(default=1, ge=1, le=1000)
    calibration: CalibrationSection | None = None
    temp_from: str | None = None  # an HIH humidity input compensated by this channel (°C)
    index: Index | None = Field(default=None, ge=1, le=64)  # serial: the sensor's number
    valid: tuple[Num, Num] | None = None  # a plausible reading lies in here
    high_limit: Num | None = None  # latched over-limit trip

    @model_validator(mode="after")
    def _v(self) -> ChannelSection:
        if self.valid is not None and not self.valid[0] < self.valid[1]:
            raise KeyedError("valid", "must be [low, high] with low < high")
        if self.valid is not None and self.high_limit is not None:
            if not self.valid[0] < self.high_limit:
                raise KeyedError(
                    "high_limit",
                    f"{self.high_limit:g} is at or below the valid range's low end "
                    f"{self.valid[0]:g}: every plausible reading would trip it",
                )
        if self.range is not None and not self.range[0] < self.range[1]:
            raise ValueError("range must be [low, high] volts with low < high")
        return self


class ActuatorSection(_Strict):
    """One input, in the model's input order."""

    name: str
    ao: str | None = Field(default=None, pattern=r"^ao[01]$")  # usb6009: duty as 0-5 V
    line: str | None = Field(default=None, pattern=r"^(port0/line[0-7]|port1/line[0-3])$")
    period: Num | None = Field(default=None, gt=0)  # time-proportioning period
    active_low: bool = False  # usb6009 line: the actuator is on when the line is low
    index: Index | None = Field(default=None, ge=1, le=64)  # serial: the output's number
    range: tuple[Num, Num] = (0.0, 1.0)  # the physical duty range
    safe: Num = 0.0

    @model_validator(mode="after")
    def _v(self) -> ActuatorSection:
        if not self.range[0] < self.range[1]:
            raise ValueError("range must be [low, high] with low < high")
        if not self.range[0] <= self.safe <= self.range[1]:
            raise ValueError("safe must lie in range")
        if self.ao is not None and self.line is not None:
            raise ValueError("give ao or line, not both")
        return self


class HeaterCheckSection(_Strict):
    input: Index = Field(ge=1, le=MAX_CHANNELS)
    channel: Index = Field(ge=1, le=MAX_CHANNELS)
    min_duty: Num = Field(gt=0)
    window: Num = Field(gt=0)
    min_rise: Num = Field(gt=0)


class SafetySection(_Strict):
    hysteresis: Num = Field(default=1.0, ge=0)
    max_bad_readings: Index = Field(default=2, ge=0, le=10_000)  # failed reads before SAFE
    stuck_ticks: Index = Field(default=0, ge=0, le=1_000_000)  # 0: off
    stale_after: Num | None = Field(default=None, gt=0)
    heater_check: list[HeaterCheckSection] = Field(default_factory=list)


class ProgramSection(_Strict):
    segments: list[dict[str, Any]]
    repeat: Index = Field(default=1, ge=0, le=1_000_000)  # 0: forever


class AuthSection(_Strict):
    """Credentials this service presents to a zenoh router (user/password)."""

    user: str
    password_file: str  # a file holding the password, readable by the service only


class TelemetrySection(_Strict):
    """[telemetry]: zenoh publishing and MCAP logging (docs/contract.md §5)."""

    zenoh: bool = True
    listen: list[str] = Field(default_factory=lambda: ["tcp/127.0.0.1:7447"])
    connect: list[str] = Field(default_factory=list)  # e.g. a lab router
    mode: Literal["peer", "client"] = "peer"
    auth: AuthSection | None = None
    mcap: bool = True  # written when a log directory is given
    rotate_mb: Num = Field(default=64.0, gt=0, le=1_000_000)
    rotate_after: Num | None = Field(default=None, gt=0)  # the file's time unit
    queue: Index = Field(default=4096, ge=16, le=1_000_000)  # items the sinks may lag by


class LimitsSection(_Strict):
    """[limits]: how large a design or a simulation may grow before it is refused.

    Checked before anything is allocated (chamber.compose.app, chamber.compose.simulation),
    so that a typo in a delay, a horizon or a duration is a one-line error rather than a process the
    kernel kills. Raise them for a case that is meant to be large.
    """

    # MiB: the estimated memory of one controller design, or of a simulation.
    memory_mb: Index = Field(default=1024, ge=1, le=1 << 20)
    # Samples: every [model]/[plant] dead time (delay / sample_time, or delay_steps) must
    # be shorter than this.
    delay_samples: Index = Field(default=100_000, ge=1, le=100_000_000)
    # The longest [scenario], round(duration / sample_time) + 1 ticks.
    ticks: Index = Field(default=10_000_000, ge=1, le=10**12)


class LoopConfig(_Strict):
    time_unit: Literal["s", "min"]
    # Bounded below so that a model sampled at Ts keeps its digits (1e-300 would leave a
    # numerator that underflows to zero) and above by a day of minutes.
    sample_time: Num = Field(ge=1e-6, le=1e6)
    model: ModelSection
    plant: ModelSection | None = None
    controller: ControllerSection
    controllers: dict[str, ControllerSection] = Field(default_factory=dict)
    scenario: ScenarioSection | None = None
    service: ServiceSection = Field(default_factory=ServiceSection)
    driver: DriverSection = Field(default_factory=DriverSection)
    channels: list[ChannelSection] = Field(default_factory=list)
    actuators: list[ActuatorSection] = Field(default_factory=list)
    safety: SafetySection = Field(default_factory=SafetySection)
    programs: dict[str, ProgramSection] = Field(default_factory=dict)
    telemetry: TelemetrySection = Field(default_factory=TelemetrySection)
    # Where the file came from, named in errors found after load (set by ``parse``).
    _source: str = PrivateAttr(default="<config>")
    limits: LimitsSection = Field(default_factory=LimitsSection)

    @model_validator(mode="after")
    def _names(self) -> LoopConfig:
        if "main" in self.controllers:
            raise ValueError("controllers: 'main' is the name of [controller]; choose another")
        for kind, items in (("channels", self.channels), ("actuators", self.actuators)):
            names = [c.name for c in items]
            if len(set(names)) != len(names):
                raise ValueError(f"{kind}: names must be unique")
        self._check_counts()
        self._check_setpoints()
        return self

    @model_validator(mode="after")
    def _scenario_ticks(self) -> LoopConfig:
        # limits.ticks, checked here so that every command refuses such a file alike (the
        # scenario drives `simulate` and an emulated `run`); simulate's memory is checked
        # where the scenario is built (chamber.compose.app.build_scenario).
        sc, limit = self.scenario, self.limits.ticks
        if sc is None:
            return self
        ratio = sc.duration / self.sample_time
        if not (math.isfinite(ratio) and round(ratio) + 1 <= limit):
            ticks = f"{round(ratio) + 1} ticks" if ratio < 1e15 else f"about {ratio:.3g} ticks"
            raise KeyedError(
                "scenario.duration",
                f"{sc.duration:g} / sample_time {self.sample_time:g} is {ticks}; a scenario "
                f"lasts at most {limit} (limits.ticks)",
            )
        return self

    def _check_counts(self) -> None:
        """Every per-channel list against the model's outputs (p) and inputs (m)."""
        p, m = self.model.shape()
        if self.plant is not None and self.plant.shape() != (p, m):
            pp, pm = self.plant.shape()
            raise KeyedError("plant", f"is {pp} x {pm} but the model is {p} x {m}")
        for key, items, n, what in (
            ("channels", self.channels, p, "output"),
            ("actuators", self.actuators, m, "input"),
        ):
            if items and len(items) != n:
                raise KeyedError(key, f"the model has {n} {what}(s), {len(items)} given")
        rate = self.service.setpoint_rate
        if isinstance(rate, list) and len(rate) not in (1, p):
            raise KeyedError("service.setpoint_rate", _per_output(p, len(rate)))
        for k, hc in enumerate(self.safety.heater_check):
            if hc.input > m:
                raise KeyedError(f"safety.heater_check[{k}].input", f"the model has {m} input(s)")
            if hc.channel > p:
                raise KeyedError(
                    f"safety.heater_check[{k}].channel", f"the model has {p} output(s)"
                )

    def _check_setpoints(self) -> None:
        """Every set-point the file can ask for, held to the channels' rule
        (chamber.runtime.safety.setpoint_problem): the scenario's and every program's targets."""
        p, _ = self.model.shape()

        def check(values: Sequence[float | None], key: str) -> None:
            for i, v in enumerate(values):
                if v is None or not self.channels:
                    continue
                c = self.channels[i] if i < len(self.channels) else None
                if c is None:
                    continue
                lo, hi = (None, None) if c.valid is None else c.valid
                why = setpoint_problem(float(v), i, c.high_limit, lo, hi)
                if why is not None:
                    raise KeyedError(key, why)

        if self.scenario is not None:
            for k, (_, v) in enumerate(self.scenario.setpoint):
                if isinstance(v, list) and len(v) != p:
                    raise KeyedError(
                        f"scenario.setpoint[{k}]",
                        f"needs {p} values (one per output), got {len(v)}",
                    )
                check(v if isinstance(v, list) else [v] * p, f"scenario.setpoint[{k}]")
        for name, section in self.programs.items():
            try:
                prog = program.from_spec(section.segments, p, repeat=section.repeat)
            except program.ProgramSpecError as exc:
                raise KeyedError(f"programs.{name}.{exc.where}", exc.problem) from None
            for i, seg in enumerate(prog.segments):
                target = program.target_of(seg)
                if target is not None:
                    check(list(target), f"programs.{name}.segments[{i}].to")

    @property
    def source(self) -> str:
        return self._source

    @property
    def true_plant(self) -> ModelSection:
        return self.plant if self.plant is not None else self.model

    @property
    def seconds_per_unit(self) -> float:
        return SECONDS_PER_UNIT[self.time_unit]


def _key(loc: tuple[int | str, ...]) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, str) and p.startswith("@"):
            # A KeyedError's own key, already dotted from the section it belongs to.
            key = p[1:]
            parts.append(key if not parts or key.startswith("[") else "." + key)
            continue
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif p.startswith(("function-", "tagged-union", "union[")) or "[" in p:
            continue
        else:
            parts.append(("." if parts else "") + p)
    return "".join(parts) or "(top level)"


#: Deeper than any config needs (a MIMO model nests four levels): refused before tomllib
#: or pydantic recurse into it.
MAX_NESTING = 16


def _too_deep(text: str) -> bool:
    depth = 0
    for ch in text:
        if ch in "[{":
            depth += 1
            if depth > MAX_NESTING:
                return True
        elif ch in "]}":
            depth = max(0, depth - 1)
    return False


def read_toml(text: str, source: str) -> dict[str, Any]:
    """The TOML document in ``text``; one ConfigError line for anything that is not one."""
    # Editors on Windows save UTF-8 with a byte-order mark; TOML allows none, so drop it.
    text = text.removeprefix("\ufeff")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ConfigError(
            source, "", f"not valid TOML here: nested deeper than {MAX_NESTING} levels"
        ) from None


def parse(text: str, source: str) -> LoopConfig:
    # Counted on the raw text (brackets inside strings count too): a cheap bound that no
    # real config comes near, and it keeps every recursive reader far from its limit.
    if _too_deep(text):
        raise ConfigError(source, "", f"arrays or tables nested deeper than {MAX_NESTING} levels")
    raw = read_toml(text, source)
    try:
        cfg = LoopConfig.model_validate(raw)
        cfg._source = source
        return cfg
    except ValidationError as exc:
        err = exc.errors()[0]
        msg = str(err["msg"]).removeprefix("Value error, ")
        loc = tuple(err["loc"])
        cause = (err.get("ctx") or {}).get("error")
        if isinstance(cause, KeyedError):
            loc = (*loc, "@" + cause.key)
            msg = str(cause)
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "missing required key"
        raise ConfigError(source, _key(loc), msg) from None


def load(path: str | Path) -> LoopConfig:
    p = Path(path)
    # A FIFO would block the read until some writer appeared; a directory or a device
    # would fail with a message about something else.
    why = inputs.problem(p)
    if why is not None:
        raise ConfigError(str(p), "", why)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(str(p), "", f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(str(p), "", "not UTF-8 text") from None
    return parse(text, str(p))
