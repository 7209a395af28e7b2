"""Set-point programs (step, ramp, soak, hold) and a set-point rate limit.

Pure logic for one or several output channels (temperature °C, humidity %RH, ...): time
is passed in, in the config's time unit, and nothing here reads a clock, logs or does I/O.

Programs
--------
A ``Program`` is a list of segments run in order, ``repeat`` times (0: forever):

- ``Step(value)``: the set-point jumps to ``value``; takes no time.
- ``Ramp(target, rate=...)``: each channel moves from wherever its set-point is when the
  segment begins towards its target at ``rate`` (units per time unit, a positive magnitude;
  the direction comes from the target). Channels with different distances or rates arrive
  at different times and wait at their targets; the segment ends when the last arrives.
- ``Ramp(target, duration=...)``: every channel arrives at its target after ``duration``.
- ``Soak(duration, band=None)``: hold the set-point for ``duration``. With a band the soak
  is guaranteed: its timer runs only while every banded channel's measurement is within
  ±band of the set-point, so time spent outside the band is added to the program.
- ``Hold()``: hold the set-point until the operator skips or stops; never ends by itself.

A value is a number for a single-channel loop, or a list with one entry per channel, where
``None`` means "this channel keeps its set-point" (for a band: "this channel is not
checked"). A number is never broadcast to several channels: °C and %RH share no scale.

``ProgramRunner`` runs a program: ``start(t, y, r0)`` begins it from the set-point ``r0``
(the one in force at takeover, so programs compose), then ``update(t, y)`` each tick
returns the program's set-point at ``t``. The set-point at t is r(t) for

    step:   r = value
    ramp:   r_j(t) = target_j                      if e >= T_j
            r_j(t) = r0_j + v_j · e                otherwise, e = active time in the segment
            (rate:     v_j = sign(target_j − r0_j) · rate_j,  T_j = |target_j − r0_j| / rate_j)
            (duration: v_j = (target_j − r0_j) / duration,    T_j = duration)
    soak:   r = the set-point at the start of the soak

so a ramp's value is a function of the time elapsed, not of the number of calls, and a
skipped tick lands where an unskipped one would have. A segment that ends inside an interval
hands the rest of the interval to the next segment, so several segments may complete in
one update.

Soak band with coarse ticks: the measurement is known only at the update instants, so the
interval [t_prev, t] counts as in band exactly when the measurement y(t) is in band. A soak
that completes inside the interval ends at the interpolated instant (the interval was taken
to be in band throughout). A non-finite measurement is out of band. The band is checked
against the program's set-point, not the rate-limited one, so a soak that follows a
rate-limited step waits until the chamber has really arrived.

``pause()``, ``resume()`` and ``skip()`` take effect at the time of the last update (the
runner has no clock of its own): the interval up to the next update is paused or running.
While paused the set-point is frozen and no segment timer runs. ``skip()`` ends the
current segment there; the next begins from the set-point reached so far. ``stop()`` ends
the program; the set-point stays where it is.

Floating-point tick times (k·Ts) are compared with the same relative tolerance as the
scenario ``Schedule`` (1e-9 of the time), so a segment due to end at a tick ends at that
tick even when the tick's time is computed a rounding error short of it.

A forever program must contain a segment that can take time (a ramp, a hold or a soak of
positive duration). If its cycle nevertheless comes to take no time at all (e.g. a single
rate ramp once the set-point is at its target), two such cycles in a row prove that it
would repeat the same instantaneous steps for ever, and it ends.

Rate limit
----------
``RateLimiter(max_rate, initial)``: ``update(t, target)`` moves each channel towards its
target by at most ``max_rate_j · (t − t_prev)``, reaching it exactly when it is within
reach (give or take 1e-9 of the target, so accumulated rounding cannot cost a tick).
``None`` or ``inf`` means unlimited. The loop applies it to every set-point source (program
or operator), so a program's step still obeys the limit; ``reset(t, value)`` restarts it
from a given set-point for bumpless takeover.

Spec format
-----------
``from_spec`` builds a Program from plain tables with an explicit ``type`` key, as the
config's ``[controller] type`` does:

    {"type": "step", "to": V}
    {"type": "ramp", "to": V, "rate": R}        or  "duration": D   (exactly one)
    {"type": "soak", "duration": D}             optional "band": B
    {"type": "hold"}

TOML has no null, so in a list the string ``"-"`` stands for ``None``. A config file names
its programs under ``[programs]`` (each table: ``segments`` and ``repeat``, 1 = once, the
default, 0 = forever); the rate limit is ``[service] setpoint_rate``, one number per channel,
``inf`` for unlimited. It shapes every set-point source and is no ``[safety]`` limit:

    [service]
    setpoint_rate = 2.0                                    # °C/min
    [programs.anneal]
    repeat = 3
    segments = [
        { type = "ramp", to = 30.0, rate = 0.5 },          # 0.5 °C/min up to 30 °C
        { type = "soak", duration = 20.0, band = 0.3 },    # 20 min within ±0.3 °C
        { type = "ramp", to = 20.0, duration = 10.0 },     # down to 20 °C in 10 min
        { type = "soak", duration = 5.0 },                 # 5 min, unguarded
    ]

and for a temperature and humidity chamber (two channels):

    [service]
    setpoint_rate = [1.0, inf]                             # humidity unlimited
    [programs.damp_heat]
    segments = [
        { type = "ramp", to = [40.0, "-"], rate = [0.5, "-"] },  # humidity kept as it is
        { type = "step", to = ["-", 85.0] },
        { type = "soak", duration = 60.0, band = [0.5, 3.0] },
        { type = "hold" },
    ]

Bad input raises ``ProgramSpecError`` (a ValueError) naming the segment and the key, e.g.
``segments[2].rate: must be > 0``; its ``where`` and ``problem`` make the config's
``programs.anneal.segments[2].rate`` error.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, TypeAlias

import numpy as np
from numpy.typing import ArrayLike

Vec = np.ndarray

#: A number for a single-channel loop, or one entry per channel (None: not for this channel).
ChannelValue: TypeAlias = float | Sequence[float | None]

#: The token that stands for None in a spec list (TOML has no null).
NONE_TOKEN = "-"


class ProgramSpecError(ValueError):
    """A bad program: str() is 'segments[i].key: problem' (or 'key: problem')."""

    def __init__(self, index: int | None, key: str, problem: str) -> None:
        self.index = index
        self.key = key
        self.problem = problem
        super().__init__(f"{self.where}: {problem}" if self.where else problem)

    @property
    def where(self) -> str:
        seg = "" if self.index is None else f"segments[{self.index}]"
        if seg and self.key:
            return f"{seg}.{self.key}"
        return seg or self.key

    def at(self, index: int) -> ProgramSpecError:
        return ProgramSpecError(index, self.key, self.problem)


def _is_number(x: object) -> bool:
    # A bool is an int to Python but never a set-point: reject it as TOML validation does.
    return isinstance(x, int | float) and not isinstance(x, bool)


def _number(x: object, key: str) -> float:
    if not _is_number(x):
        raise ProgramSpecError(None, key, f"must be a number, got {x!r}")
    v = float(x)  # type: ignore[arg-type]
    if not math.isfinite(v):
        raise ProgramSpecError(None, key, "must be finite")
    return v


def _channel_value(x: object, key: str) -> float | tuple[float | None, ...]:
    """A number, or a tuple of numbers and None; finite throughout."""
    if _is_number(x):
        return _number(x, key)
    if isinstance(x, str) or not isinstance(x, Sequence):
        raise ProgramSpecError(None, key, f"must be a number or a list, got {x!r}")
    if len(x) == 0:
        raise ProgramSpecError(None, key, "must not be an empty list")
    return tuple(None if v is None else _number(v, f"{key}[{j}]") for j, v in enumerate(x))


def _entries(x: float | tuple[float | None, ...]) -> tuple[float | None, ...]:
    return x if isinstance(x, tuple) else (x,)


def _positive(x: float | tuple[float | None, ...], key: str) -> None:
    for j, v in enumerate(_entries(x)):
        if v is not None and not v > 0:
            where = key if not isinstance(x, tuple) else f"{key}[{j}]"
            raise ProgramSpecError(None, where, "must be > 0")


def _duration(x: object, key: str) -> float:
    v = _number(x, key)
    if v < 0:
        raise ProgramSpecError(None, key, "must be >= 0")
    return v


@dataclass(frozen=True)
class Step:
    """Jump to ``value``."""

    value: ChannelValue
    kind: ClassVar[str] = "step"

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", _channel_value(self.value, "value"))


@dataclass(frozen=True)
class Ramp:
    """Move to ``target`` at ``rate`` (units per time unit) or within ``duration``."""

    target: ChannelValue
    rate: ChannelValue | None = None
    duration: float | None = None
    kind: ClassVar[str] = "ramp"

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", _channel_value(self.target, "target"))
        if self.rate is not None and self.duration is not None:
            raise ProgramSpecError(None, "rate", "give either rate or duration, not both")
        if self.rate is None and self.duration is None:
            raise ProgramSpecError(None, "rate", "a ramp needs a rate or a duration")
        if self.rate is not None:
            rate = _channel_value(self.rate, "rate")
            _positive(rate, "rate")
            object.__setattr__(self, "rate", rate)
        else:
            object.__setattr__(self, "duration", _duration(self.duration, "duration"))


@dataclass(frozen=True)
class Soak:
    """Hold the set-point for ``duration``, counting only time within ±``band``."""

    duration: float
    band: ChannelValue | None = None
    kind: ClassVar[str] = "soak"

    def __post_init__(self) -> None:
        object.__setattr__(self, "duration", _duration(self.duration, "duration"))
        if self.band is not None:
            band = _channel_value(self.band, "band")
            _positive(band, "band")
            object.__setattr__(self, "band", band)


@dataclass(frozen=True)
class Hold:
    """Hold the set-point until skipped or stopped."""

    kind: ClassVar[str] = "hold"


Segment: TypeAlias = Step | Ramp | Soak | Hold

_SEGMENT_TYPES = (Step, Ramp, Soak, Hold)


def _vector(value: ChannelValue, n: int, key: str, index: int | None = None) -> Vec:
    """One entry per channel, NaN for None (values themselves are finite)."""
    if isinstance(value, int | float):
        if n != 1:
            raise ProgramSpecError(
                index, key, f"needs {n} values (one per channel), got a single number"
            )
        return np.array([float(value)])
    if len(value) != n:
        raise ProgramSpecError(
            index, key, f"needs {n} value(s) (one per channel), got {len(value)}"
        )
    return np.array([math.nan if v is None else float(v) for v in value])


def target_of(seg: Segment) -> tuple[float | None, ...] | None:
    """The set-point a segment moves to (None entries keep a channel), or None."""
    value = seg.value if isinstance(seg, Step) else seg.target if isinstance(seg, Ramp) else None
    if value is None:
        return None
    return tuple(value) if isinstance(value, Sequence) else (float(value),)


def _takes_time(seg: Segment) -> bool:
    if isinstance(seg, Hold):
        return True
    if isinstance(seg, Ramp):
        return seg.rate is not None or (seg.duration or 0.0) > 0
    if isinstance(seg, Soak):
        return seg.duration > 0
    return False


@dataclass(frozen=True)
class Program:
    """Segments run in order, ``repeat`` times (0: forever), for ``n_channels`` outputs.

    ``start_setpoint``, when given, is the set-point the program starts from (None entries
    keep the set-point in force at start); otherwise it starts from the set-point in force.
    It applies once, at start: each repetition continues from where the last one ended.
    """

    segments: Sequence[Segment]
    n_channels: int
    start_setpoint: ChannelValue | None = None
    repeat: int = 1

    def __post_init__(self) -> None:
        segs = tuple(self.segments)
        object.__setattr__(self, "segments", segs)
        n = self.n_channels
        if not isinstance(n, int) or isinstance(n, bool) or n < 1:
            raise ProgramSpecError(None, "n_channels", f"must be a whole number >= 1, got {n!r}")
        r = self.repeat
        if not isinstance(r, int) or isinstance(r, bool) or r < 0:
            raise ProgramSpecError(
                None, "repeat", f"must be a whole number >= 0 (0: forever), got {r!r}"
            )
        if not segs:
            raise ProgramSpecError(None, "segments", "a program needs at least one segment")
        for i, seg in enumerate(segs):
            if not isinstance(seg, _SEGMENT_TYPES):
                raise ProgramSpecError(i, "type", f"not a segment: {seg!r}")
            if isinstance(seg, Step):
                _vector(seg.value, n, "value", i)
            elif isinstance(seg, Ramp):
                target = _vector(seg.target, n, "target", i)
                if seg.rate is not None:
                    rate = _vector(seg.rate, n, "rate", i)
                    for j in range(n):
                        if not math.isnan(target[j]) and math.isnan(rate[j]):
                            raise ProgramSpecError(
                                i, f"rate[{j}]", f"channel {j} has a target but no rate"
                            )
            elif isinstance(seg, Soak) and seg.band is not None:
                _vector(seg.band, n, "band", i)
        if self.start_setpoint is not None:
            sp = _channel_value(self.start_setpoint, "start_setpoint")
            _vector(sp, n, "start_setpoint")
            object.__setattr__(self, "start_setpoint", sp)
        if r == 0 and not any(_takes_time(s) for s in segs):
            raise ProgramSpecError(
                None,
                "repeat",
                "a program repeated forever needs a segment that takes time "
                "(a ramp, a hold or a soak of positive duration)",
            )


@dataclass(frozen=True)
class ProgramState:
    """Where a running program is, for telemetry."""

    index: int  # segment index (0-based); len(segments) once finished
    kind: str  # "step", "ramp", "soak", "hold" or "end"
    cycle: int  # repetition, 0-based
    remaining: float  # time left in the segment; inf for a hold; soak time still needed
    soaked: float  # soak time accumulated (in band, for a banded soak); 0 outside soaks
    in_band: bool | None  # banded soak: the last measurement was in band; else None
    paused: bool
    finished: bool  # the program ended, by itself or by stop()
    stopped: bool  # ended by stop()


def _time(t: float) -> float:
    v = float(t)
    if not math.isfinite(v):
        raise ValueError(f"time must be finite, got {t!r}")
    return v


def _eps(t: float) -> float:
    # The tolerance Schedule uses: tick instants are k·Ts in floating point.
    return 1e-9 * max(1.0, abs(t))


class ProgramRunner:
    """Runs a Program against the time and measurements it is given."""

    def __init__(self, program: Program) -> None:
        self.program = program
        n = program.n_channels
        self._started = False
        self._t = 0.0
        self._r = np.zeros(n)
        self._index = 0
        self._cycle = 0
        self._cycle_t0 = 0.0
        self._seg_t0 = 0.0  # segment start, moved later by the time spent paused
        self._soaked = 0.0
        self._in_band: bool | None = None
        self._band: Vec | None = None
        self._ramp_start = np.zeros(n)
        self._ramp_target = np.zeros(n)
        self._ramp_v = np.zeros(n)
        self._ramp_t = np.zeros(n)  # per channel: time to arrive
        self._ramp_end = 0.0  # the segment's length: the last channel's arrival
        self._paused = False
        self._finished = False
        self._stopped = False

    # ------------------------------------------------------------------ operations

    @property
    def started(self) -> bool:
        return self._started

    @property
    def setpoint(self) -> Vec:
        """The program's set-point at the last update."""
        return self._r.copy()

    @property
    def finished(self) -> bool:
        """The program has ended (by itself or by stop()); False before start."""
        return self._started and self._finished

    def start(self, t: float, y: ArrayLike | None, current_setpoint: ArrayLike) -> None:
        """Begin the program at ``t`` from ``current_setpoint`` (``setpoint`` then holds r(t)).

        ``y`` only seeds the in-band flag: no soak time accrues in a zero-length interval.
        Starting again restarts the program from the beginning.
        """
        t = _time(t)
        n = self.program.n_channels
        r0 = self._vec(current_setpoint, "current_setpoint")
        if not np.all(np.isfinite(r0)):
            raise ValueError(f"current_setpoint must be finite, got {r0}")
        if self.program.start_setpoint is not None:
            sp = _vector(self.program.start_setpoint, n, "start_setpoint")
            r0 = np.where(np.isnan(sp), r0, sp)
        self._t = t
        self._r = r0
        self._started = True
        self._paused = self._finished = self._stopped = False
        self._cycle = 0
        self._enter(0, t)
        self._advance(t, t)
        if y is not None and self._band is not None and not self._finished:
            self._in_band = self._inside(self._vec(y, "y"), self._band)

    def update(self, t: float, y: ArrayLike | None = None) -> Vec:
        """The program's set-point at ``t``, advancing segments up to t.

        ``y`` (the latest measurement) is needed only while a soak with a band runs.
        """
        self._require_started()
        t = _time(t)
        if t < self._t:
            raise ValueError(f"time went backwards: {t!r} after {self._t!r}")
        y_vec = None if y is None else self._vec(y, "y")
        t_prev, self._t = self._t, t
        if self._finished:
            return self._r.copy()
        if self._paused:
            self._seg_t0 += t - t_prev
            return self._r.copy()
        self._advance(t_prev, t, y_vec)
        return self._r.copy()

    def pause(self) -> None:
        """Freeze the program from the last update's time on."""
        self._require_started()
        if not self._finished:
            self._paused = True

    def resume(self) -> None:
        """Let the program run again from the last update's time on."""
        self._require_started()
        if self._paused:
            self._paused = False
            self._advance(self._t, self._t)

    def skip(self) -> None:
        """End the current segment at the last update's time and begin the next."""
        self._require_started()
        if self._finished:
            return
        self._enter(self._index + 1, self._t)
        if not self._paused:
            self._advance(self._t, self._t)

    def stop(self) -> None:
        """End the program; the set-point stays where it is."""
        self._require_started()
        self._finish()
        self._stopped = True

    def state(self) -> ProgramState:
        self._require_started()
        if self._finished:
            n_seg = len(self.program.segments)
            return ProgramState(
                n_seg, "end", self._cycle, 0.0, 0.0, None, False, True, self._stopped
            )
        seg = self.program.segments[self._index]
        soaked = 0.0
        remaining = 0.0
        if isinstance(seg, Ramp):
            remaining = max(self._seg_t0 + self._ramp_end - self._t, 0.0)
        elif isinstance(seg, Soak):
            if self._band is None:
                soaked = min(max(self._t - self._seg_t0, 0.0), seg.duration)
            else:
                soaked = self._soaked
            remaining = max(seg.duration - soaked, 0.0)
        elif isinstance(seg, Hold):
            remaining = math.inf
        return ProgramState(
            self._index,
            seg.kind,
            self._cycle,
            remaining,
            soaked,
            self._in_band,
            self._paused,
            False,
            False,
        )

    def describe(self) -> dict[str, Any]:
        """``state()`` as a plain mapping, for telemetry."""
        return asdict(self.state())

    # ------------------------------------------------------------------ internals

    def _require_started(self) -> None:
        if not self._started:
            raise RuntimeError("the program has not been started")

    def _vec(self, x: ArrayLike, name: str) -> Vec:
        v = np.asarray(x, dtype=float).reshape(-1)
        n = self.program.n_channels
        if v.size != n:
            raise ValueError(f"{name} needs {n} value(s) (one per channel), got {v.size}")
        return v

    def _inside(self, y: Vec, band: Vec) -> bool:
        checked = ~np.isnan(band)
        # A NaN measurement compares False: out of band, so the soak waits.
        return bool(np.all(np.abs(y[checked] - self._r[checked]) <= band[checked]))

    def _finish(self) -> None:
        self._finished = True
        self._paused = False
        self._in_band = None

    def _enter(self, index: int, t0: float) -> None:
        """Begin segment ``index`` (wrapping to the next cycle) at ``t0``."""
        prog = self.program
        if index >= len(prog.segments):
            if prog.repeat and self._cycle + 1 >= prog.repeat:
                self._finish()
                return
            self._cycle += 1
            index = 0
        if index == 0:
            self._cycle_t0 = t0
        self._index = index
        self._seg_t0 = t0
        self._soaked = 0.0
        self._in_band = None
        self._band = None
        seg = prog.segments[index]
        n = prog.n_channels
        if isinstance(seg, Soak) and seg.band is not None:
            band = _vector(seg.band, n, "band", index)
            self._band = None if np.all(np.isnan(band)) else band
        elif isinstance(seg, Ramp):
            start = self._r.copy()
            target = _vector(seg.target, n, "target", index)
            target = np.where(np.isnan(target), start, target)
            delta = target - start
            if seg.rate is not None:
                rate = _vector(seg.rate, n, "rate", index)
                moving = delta != 0.0
                arrive = np.zeros(n)
                np.divide(np.abs(delta), rate, out=arrive, where=moving)
                v = np.where(moving, np.sign(delta) * rate, 0.0)
            else:
                duration = float(seg.duration or 0.0)
                arrive = np.full(n, duration)
                v = delta / duration if duration > 0 else np.zeros(n)
            self._ramp_start, self._ramp_target = start, target
            self._ramp_v, self._ramp_t = v, arrive
            self._ramp_end = float(np.max(arrive))

    def _advance(self, t_prev: float, t: float, y: Vec | None = None) -> None:
        """Run segments over the interval [t_prev, t]; y is the measurement at t."""
        segs = self.program.segments
        eps = _eps(t)
        zero_cycles = 0
        while not self._finished:
            seg = segs[self._index]
            t0 = self._seg_t0
            if isinstance(seg, Step):
                value = _vector(seg.value, self.program.n_channels, "value", self._index)
                self._r = np.where(np.isnan(value), self._r, value)
                end = t0
            elif isinstance(seg, Ramp):
                e = t - t0
                if e < self._ramp_end - eps:
                    # Arrived channels sit exactly on their target, not at r0 + v·T.
                    done = e >= self._ramp_t - eps
                    moving = self._ramp_start + self._ramp_v * e
                    self._r = np.where(done, self._ramp_target, moving)
                    return
                self._r = self._ramp_target.copy()
                end = t0 + self._ramp_end
            elif isinstance(seg, Soak):
                if self._band is None:
                    if t - t0 < seg.duration - eps:
                        return
                    end = t0 + seg.duration
                else:
                    need = seg.duration - self._soaked
                    if need > 0:
                        start = max(t_prev, t0)
                        span = t - start
                        if span <= 0:
                            return
                        if y is None:
                            raise ValueError(
                                f"segment {self._index} is a soak with a band: update needs "
                                "the measurement y"
                            )
                        self._in_band = self._inside(y, self._band)
                        if not self._in_band:
                            return
                        if span < need - eps:
                            self._soaked += span
                            return
                        end = start + need
                    else:
                        end = t0
                    self._soaked = seg.duration
            else:
                return  # Hold: only skip() or stop() ends it
            end = min(end, t)
            wraps = self._index + 1 == len(segs)
            if wraps and self.program.repeat == 0:
                zero_cycles = zero_cycles + 1 if end <= self._cycle_t0 else 0
                if zero_cycles >= 2:
                    # The cycle maps the set-point to a fixed point in no time: repeating it
                    # changes nothing, and would never return.
                    self._finish()
                    return
            self._enter(self._index + 1, end)


class RateLimiter:
    """Moves a set-point towards its target by at most max_rate·dt per update.

    ``max_rate``: units per time unit, one per channel (a number for one channel); ``None``
    or ``inf`` (the whole value or an entry) means unlimited. ``t``: the time of
    ``initial``; when not given, the first update sets it and moves nothing.
    """

    def __init__(
        self,
        max_rate: float | Sequence[float | None] | None,
        initial: ArrayLike,
        t: float | None = None,
    ) -> None:
        r = np.asarray(initial, dtype=float).reshape(-1)
        if r.size == 0 or not np.all(np.isfinite(r)):
            raise ValueError(f"initial must be finite, one value per channel, got {r}")
        self.max_rate = _rates(max_rate, r.size)
        self._r = r
        self._t = None if t is None else _time(t)
        self._limiting = np.zeros(r.size, dtype=bool)

    @property
    def value(self) -> Vec:
        return self._r.copy()

    @property
    def limiting(self) -> np.ndarray:
        """Per channel: the last update fell short of its target."""
        return self._limiting.copy()

    def update(self, t: float, target: ArrayLike) -> Vec:
        t = _time(t)
        goal = np.asarray(target, dtype=float).reshape(-1)
        if goal.size != self._r.size:
            raise ValueError(f"target needs {self._r.size} value(s), got {goal.size}")
        if not np.all(np.isfinite(goal)):
            raise ValueError(f"target must be finite, got {goal}")
        if self._t is None:
            self._t = t
        if t < self._t:
            raise ValueError(f"time went backwards: {t!r} after {self._t!r}")
        dt = t - self._t
        self._t = t
        limited = np.isfinite(self.max_rate)
        reach = np.full(goal.size, math.inf)
        np.multiply(self.max_rate, dt, out=reach, where=limited)
        delta = goal - self._r
        # A target a rounding error out of reach (the steps r + rate·dt accumulate it) is
        # taken as reached: it arrives on the tick it is due, not one tick later.
        free = np.abs(delta) <= reach + 1e-9 * np.maximum(1.0, np.abs(goal))
        # Within reach the output is the target itself, not r + delta rounded.
        step = np.sign(delta) * np.minimum(reach, np.abs(delta))
        self._r = np.where(free, goal, self._r + step)
        self._limiting = ~free
        return self._r.copy()

    def reset(self, t: float, value: ArrayLike) -> None:
        """Continue from ``value`` at ``t``: the next update starts there."""
        r = np.asarray(value, dtype=float).reshape(-1)
        if r.size != self._r.size or not np.all(np.isfinite(r)):
            raise ValueError(f"value needs {self._r.size} finite value(s), got {r}")
        self._t = _time(t)
        self._r = r
        self._limiting = np.zeros(r.size, dtype=bool)


def _rates(max_rate: float | Sequence[float | None] | None, n: int) -> Vec:
    if max_rate is None:
        return np.full(n, math.inf)
    if isinstance(max_rate, int | float) and not isinstance(max_rate, bool):
        if math.isinf(max_rate) and max_rate > 0:
            return np.full(n, math.inf)
        if n != 1:
            raise ValueError(f"max_rate needs {n} values (one per channel), got a single number")
        entries: Sequence[float | None] = [max_rate]
    elif isinstance(max_rate, Sequence) and not isinstance(max_rate, str):
        entries = max_rate
        if len(entries) != n:
            raise ValueError(f"max_rate needs {n} value(s) (one per channel), got {len(entries)}")
    else:
        raise ValueError(f"max_rate must be a number, a list or None, got {max_rate!r}")
    out = np.empty(n)
    for j, v in enumerate(entries):
        if v is None:
            out[j] = math.inf
        elif not _is_number(v) or not float(v) > 0:
            raise ValueError(f"max_rate[{j}] must be > 0 (None or inf: unlimited), got {v!r}")
        else:
            out[j] = float(v)
    return out


# ---------------------------------------------------------------------- spec


_KEYS: dict[str, frozenset[str]] = {
    "step": frozenset({"type", "to"}),
    "ramp": frozenset({"type", "to", "rate", "duration"}),
    "soak": frozenset({"type", "duration", "band"}),
    "hold": frozenset({"type"}),
}

# Segment fields named in errors by their spec keys.
_SPEC_KEY = {"value": "to", "target": "to"}


def _spec_error(exc: ProgramSpecError, index: int | None) -> ProgramSpecError:
    head, sep, tail = exc.key.partition("[")
    key = _SPEC_KEY.get(head, head) + sep + tail
    return ProgramSpecError(index if exc.index is None else exc.index, key, exc.problem)


def _spec_value(x: object) -> object:
    if isinstance(x, list | tuple):
        return [None if v == NONE_TOKEN else v for v in x]
    return x


def _segment(raw: object) -> Segment:
    if not isinstance(raw, Mapping):
        raise ProgramSpecError(None, "", f"must be a table, got {raw!r}")
    if "type" not in raw:
        raise ProgramSpecError(None, "type", "missing: one of step, ramp, soak, hold")
    kind = raw["type"]
    if not isinstance(kind, str) or kind not in _KEYS:
        raise ProgramSpecError(
            None, "type", f"unknown segment type {kind!r} (known: {', '.join(_KEYS)})"
        )
    for key in raw:
        if key not in _KEYS[kind]:
            raise ProgramSpecError(None, str(key), f"unknown key for a {kind} segment")
    if kind in ("step", "ramp") and "to" not in raw:
        raise ProgramSpecError(None, "to", f"missing: a {kind} needs a target")
    if kind == "soak" and "duration" not in raw:
        raise ProgramSpecError(None, "duration", "missing: a soak needs a duration")
    get = raw.get
    if kind == "step":
        return Step(_spec_value(raw["to"]))  # type: ignore[arg-type]
    if kind == "ramp":
        return Ramp(
            _spec_value(raw["to"]),  # type: ignore[arg-type]
            rate=_spec_value(get("rate")),  # type: ignore[arg-type]
            duration=get("duration"),
        )
    if kind == "soak":
        return Soak(raw["duration"], band=_spec_value(get("band")))  # type: ignore[arg-type]
    return Hold()


def from_spec(
    segments: Sequence[Mapping[str, Any]],
    n_channels: int,
    *,
    repeat: int = 1,
    start_setpoint: float | Sequence[float | str | None] | None = None,
) -> Program:
    """A Program from plain tables (the module docstring gives the format).

    Raises ProgramSpecError (a ValueError) naming the segment index and key.
    """
    if isinstance(segments, str | bytes) or not isinstance(segments, Sequence):
        raise ProgramSpecError(None, "segments", "must be a list of tables")
    built: list[Segment] = []
    for i, raw in enumerate(segments):
        try:
            built.append(_segment(raw))
        except ProgramSpecError as exc:
            raise _spec_error(exc, i) from None
    try:
        return Program(built, n_channels, _spec_value(start_setpoint), repeat)  # type: ignore[arg-type]
    except ProgramSpecError as exc:
        raise _spec_error(exc, exc.index) from None


__all__ = [
    "NONE_TOKEN",
    "ChannelValue",
    "Hold",
    "Program",
    "ProgramRunner",
    "ProgramSpecError",
    "ProgramState",
    "Ramp",
    "RateLimiter",
    "Segment",
    "Soak",
    "Step",
    "from_spec",
    "target_of",
]
