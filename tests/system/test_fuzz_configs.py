"""Mutated deploy/ configs: `check-config`, `design --json` and `simulate --json --csv OUT`
either succeed or refuse the file cleanly (docs/contract.md §4, README "Every command exits 0 on
success; on bad input it prints one line naming the file, the key and the problem, exits
2, and writes nothing").

Each example takes one `deploy/*.toml`, applies 1-3 mutations at any depth (a value of
another type, NaN, ±inf, huge, negative or zero numbers, empty, ragged and deeply nested
lists, a deleted key, a value copied onto a sibling, two values swapped, an unknown key),
writes it back as TOML and runs the three commands in-process, each in a fresh temporary
directory that is also the working directory. The property:

- the exit status is 0 or 2 (never an uncaught exception, never 1);
- on 2: exactly one non-empty line on stderr, naming the file, no traceback, nothing on
  stdout, no CSV and no stray (temporary) file;
- on 0: `simulate --json` prints the metrics (ise, iae, u_tv, u_var_noise, y_peak, stable,
  ticks) and wrote the CSV; `design --json` prints one JSON object;
- the peak of traced memory (tracemalloc, numpy's buffers included) stays under the
  file's `[limits] memory_mb` (1024 MiB by default);
- `check-config` agrees with the others: a file `design` refuses is refused by every
  command with the same line, and a file `check-config` accepts `design` accepts too (and
  `simulate`, when the file has a scenario).

`run` is not fuzzed: it needs the real-time loop.

The default run (`make test`) tries a fixed, derandomized set per deploy file; the soak
(`make test-soak`, marker `slow`) tries many more with random seeds and ends with a
summary of every failure class it met, each with the shortest config that shows it.
"""

from __future__ import annotations

import contextlib
import copy
import datetime as dt
import functools
import io
import json
import math
import os
import re
import resource
import signal
import sys
import tempfile
import tomllib
import traceback
import tracemalloc
import warnings
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st
from support import ROOT

from chamber import config as chamber_config
from chamber.cli import main as cli

DEPLOY_FILES = sorted((ROOT / "deploy").glob("*.toml"))
DOCS: dict[str, dict[str, Any]] = {
    p.name: tomllib.loads(p.read_text(encoding="utf-8")) for p in DEPLOY_FILES
}
SIM_KEYS = {"ise", "iae", "u_tv", "u_var_noise", "y_peak", "stable", "ticks"}
MIB = 1024 * 1024
DEFAULT_MEMORY_MB = 1024
#: The `[limits]` table (memory_mb, delay_samples, ticks) is accepted once the config has
#: a LimitsSection; until then the run is kept short by capping the scenario instead.
HAS_LIMITS = hasattr(chamber_config, "LimitsSection")
FUZZ_TICKS = 20_000
#: Without [limits]: the scenario is capped at this many samples (see ``make_cheap``).
CAP_SAMPLES = 2000
#: A command that takes longer than this is reported (a hang, or a run far from cheap).
TIMEOUT_S = 30.0

# ------------------------------------------------------------------- TOML serialiser
#
# tomllib only reads. A small writer: scalars and inline values first, then [tables] and
# [[arrays of tables]] by header; anything inside an array that is not an array of tables
# is written inline. Floats keep every digit (repr); NaN and infinities are TOML's
# nan / inf / -inf.

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_string(s: str) -> str:
    out = ['"']
    for ch in s:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    out.append('"')
    return "".join(out)


def _toml_key(k: str) -> str:
    return k if _BARE_KEY.match(k) else _toml_string(k)


def _toml_float(x: float) -> str:
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    r = repr(x)
    return r if any(c in r for c in ".en") else r + ".0"


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        if not -(2**63) <= v < 2**63:
            raise ValueError(f"integer {v} does not fit TOML's 64 bits")
        return str(v)
    if isinstance(v, float):
        return _toml_float(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, dt.datetime | dt.date | dt.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = ", ".join(f"{_toml_key(k)} = {toml_value(x)}" for k, x in v.items())
        return "{" + items + "}" if items else "{}"
    raise TypeError(f"no TOML for {type(v).__name__}")


def _array_of_tables(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def _table(d: dict[str, Any], prefix: tuple[str, ...], lines: list[str]) -> None:
    for k, v in d.items():
        if not isinstance(v, dict) and not _array_of_tables(v):
            lines.append(f"{_toml_key(k)} = {toml_value(v)}")
    for k, v in d.items():
        path = ".".join(_toml_key(p) for p in (*prefix, k))
        if isinstance(v, dict):
            lines += ["", f"[{path}]"]
            _table(v, (*prefix, k), lines)
        elif _array_of_tables(v):
            for item in v:
                lines += ["", f"[[{path}]]"]
                _table(item, (*prefix, k), lines)


def toml_dumps(doc: dict[str, Any]) -> str:
    lines: list[str] = []
    _table(doc, (), lines)
    return "\n".join(lines).lstrip("\n") + "\n"


def same_doc(a: Any, b: Any) -> bool:
    """Equality with NaN equal to NaN (and int/float kept apart, as TOML keeps them)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_doc(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(same_doc(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


# ------------------------------------------------------------------------ mutations

Path_ = tuple[str | int, ...]


def paths(node: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every key and list item at any depth, parents before children."""
    out: list[Path_] = []
    items: Any = node.items() if isinstance(node, dict) else enumerate(node)
    if isinstance(node, dict | list):
        for k, v in items:
            p = (*prefix, k)
            out.append(p)
            if isinstance(v, dict | list):
                out += paths(v, p)
    return out


def get(doc: Any, path: Path_) -> Any:
    for k in path:
        doc = doc[k]
    return doc


def dotted(path: Path_) -> str:
    s = ""
    for k in path:
        s += f"[{k}]" if isinstance(k, int) else (f".{k}" if s else str(k))
    return s or "(top level)"


NUMBERS: list[Any] = [
    0,
    0.0,
    -1,
    -1.0,
    math.nan,
    math.inf,
    -math.inf,
    1e300,
    -1e300,
    2**62,
    -(2**62),
    2**63 - 1,
    -0.5,
    1e-300,
    5e-324,
    1_000_000,
]
RAGGED: list[Any] = [
    [[1.0], [1.0, 2.0]],
    [1.0, "x"],
    [[1.0], 2.0],
    [1, [2, [3]]],
    [[], [1.0]],
    [[[1.0], [2.0]], [[3.0]]],
    [1.0, {"a": 1}],
    [True, 1.0],
]
KNOWN_KEYS = sorted(
    {str(p[-1]) for doc in DOCS.values() for p in paths(doc) if isinstance(p[-1], str)}
    | {"limits", "memory_mb", "delay_samples", "ticks", "domain", "delay_steps", "a", "b", "c"}
    | {"f1", "f2", "filter_complex", "kp", "ti", "td", "lambda", "beta", "loops", "pairing"}
)

scalars = st.one_of(
    st.sampled_from(NUMBERS),
    st.text(max_size=8),
    st.booleans(),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.dates(),
)
small_values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4),
        st.dictionaries(st.sampled_from(KNOWN_KEYS) | st.text(max_size=6), inner, max_size=3),
    ),
    max_leaves=6,
)


def nested(depth: int, leaf: Any = 1.0) -> Any:
    v = leaf
    for _ in range(depth):
        v = [v]
    return v


def ragged_from(original: Any) -> st.SearchStrategy[Any]:
    """The original list with one item made longer, shorter or of another type."""
    if not isinstance(original, list) or not original:
        return st.sampled_from(RAGGED)

    def edit(args: tuple[int, int]) -> Any:
        i, how = args
        out = copy.deepcopy(original)
        item = out[i % len(out)]
        if how == 0 and isinstance(item, list):
            item.append(copy.deepcopy(item[-1]) if item else 1.0)
        elif how == 1 and isinstance(item, list):
            item.pop()
        elif how == 2:
            out[i % len(out)] = [item, item]
        else:
            out[i % len(out)] = "x" if isinstance(item, list) else [item]
        return out

    return st.tuples(st.integers(0, len(original) - 1), st.integers(0, 3)).map(edit)


def replacement(original: Any) -> st.SearchStrategy[Any]:
    options: list[st.SearchStrategy[Any]] = [
        st.sampled_from(NUMBERS),
        st.just([]),
        st.sampled_from(["", "x", "nan", "1.0", "s", "sdtc"]),
        st.booleans(),
        st.just({}),
        ragged_from(original),
        st.integers(2, 40).map(nested),
        small_values,
    ]
    if isinstance(original, int | float) and not isinstance(original, bool):
        # A number for a number half the time: such files get past validation, into the
        # designs and the simulation.
        x: float = original

        def scale(f: float) -> float:
            return x * f

        scaled = st.sampled_from([-1, 1e6, -1e6, 1e-6, 1e300, 0.5, 2, 1.0001]).map(scale)
        options[1:1] = [scaled, st.sampled_from(NUMBERS), scaled, st.sampled_from(NUMBERS)]
        options += [scaled, st.sampled_from(NUMBERS)]
    if isinstance(original, list) and original:
        items: list[Any] = original

        def one_replaced(a: tuple[int, Any]) -> list[Any]:
            return [a[1] if j == a[0] else v for j, v in enumerate(items)]

        # The same list with one item replaced (e.g. f2 = [nan], a NaN in a MIMO num).
        options.insert(
            1, st.tuples(st.integers(0, len(items) - 1), st.sampled_from(NUMBERS)).map(one_replaced)
        )
    return st.one_of(options)


KINDS = ("replace", "replace", "replace", "delete", "duplicate", "swap", "unknown")


@dataclass
class Case:
    name: str
    doc: dict[str, Any]
    mutations: tuple[str, ...]
    text: str = ""

    def __repr__(self) -> str:
        return f"Case({self.name}: {'; '.join(self.mutations)})"


@st.composite
def mutated(draw: st.DrawFn, name: str) -> Case:
    doc = copy.deepcopy(DOCS[name])
    log: list[str] = []
    for _ in range(draw(st.integers(1, 3))):
        kind = draw(st.sampled_from(KINDS))
        every = paths(doc)
        if not every:
            kind = "unknown"
        if kind == "replace":
            p = draw(st.sampled_from(every))
            # A copy: sampled and just() values are shared objects, later edits in place.
            value = copy.deepcopy(draw(replacement(get(doc, p))))
            get(doc, p[:-1])[p[-1]] = value
            log.append(f"{dotted(p)} = {toml_value(value)[:80]}")
        elif kind == "delete":
            p = draw(st.sampled_from(every))
            del get(doc, p[:-1])[p[-1]]
            log.append(f"delete {dotted(p)}")
        elif kind == "duplicate":
            pairs = [
                (p, k)
                for p in every
                if isinstance(p[-1], str)
                for k in get(doc, p[:-1])
                if k != p[-1]
            ]
            if not pairs:
                continue
            p, other = draw(st.sampled_from(pairs))
            parent = get(doc, p[:-1])
            parent[other] = copy.deepcopy(parent[p[-1]])
            log.append(f"{dotted((*p[:-1], other))} = copy of {dotted(p)}")
        elif kind == "swap":
            p = draw(st.sampled_from(every))
            others = [q for q in every if q[: len(p)] != p and p[: len(q)] != q]
            if not others:
                continue
            q = draw(st.sampled_from(others))
            a, b = get(doc, p), get(doc, q)
            get(doc, p[:-1])[p[-1]], get(doc, q[:-1])[q[-1]] = b, a
            log.append(f"swap {dotted(p)} <-> {dotted(q)}")
        else:
            tables = [()] + [p for p in every if isinstance(get(doc, p), dict)]
            p = draw(st.sampled_from(tables))
            table = get(doc, p)
            fresh = [k for k in KNOWN_KEYS if k not in table]
            key = draw(
                (st.sampled_from(fresh) if fresh else st.nothing())
                | st.from_regex(r"[a-z_]{1,10}", fullmatch=True).filter(
                    functools.partial(_absent, frozenset(table))
                )
            )
            value = copy.deepcopy(draw(small_values))
            table[key] = value
            log.append(f"add {dotted((*p, key))} = {toml_value(value)[:80]}")
    return Case(name, doc, tuple(log))


def _absent(taken: frozenset[str], key: str) -> bool:
    return key not in taken


def _positive_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x) and x > 0


def make_cheap(doc: dict[str, Any]) -> None:
    """Keep a fuzzed run short, clipping nothing the mutations chose to test."""
    if HAS_LIMITS:
        limits = doc.get("limits")
        if not isinstance(limits, dict):
            limits = doc["limits"] = {}
        limits["ticks"] = FUZZ_TICKS
        return
    # No [limits] table yet: cap the scenario at CAP_SAMPLES samples instead, when both
    # the duration and the sample time are finite positive numbers (otherwise the file is
    # left as it is, for the config to refuse).
    sc: Any = doc.get("scenario")
    ts: Any = doc.get("sample_time")
    if isinstance(sc, dict) and _positive_number(sc.get("duration")) and _positive_number(ts):
        cap = CAP_SAMPLES * float(ts)
        if math.isfinite(cap) and sc["duration"] > cap:
            sc["duration"] = cap


def memory_limit_mb(doc: dict[str, Any]) -> float:
    limits = doc.get("limits") if HAS_LIMITS else None
    mb: Any = limits.get("memory_mb") if isinstance(limits, dict) else None
    return float(mb) if _positive_number(mb) and mb <= 1_000_000 else DEFAULT_MEMORY_MB


def fuzz_cases(name: str) -> st.SearchStrategy[Case]:
    def finish(case: Case) -> Case:
        make_cheap(case.doc)
        case.text = toml_dumps(case.doc)
        assert same_doc(tomllib.loads(case.text), case.doc), case.text
        return case

    return mutated(name).map(finish)


# --------------------------------------------------------------------- running one


class CommandTimeout(BaseException):
    """Raised in the command by SIGALRM (a BaseException: no `except Exception` eats it)."""


@dataclass
class Outcome:
    argv: list[str]
    rc: int | None  # None: an exception escaped cli.main
    out: str
    err: str
    peak: int  # bytes, tracemalloc's peak over the command
    exc: BaseException | None = None
    tb: str = ""


def _vm_size() -> int:
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


@contextlib.contextmanager
def _guards(limit_bytes: int, timeout_s: float) -> Iterator[None]:
    """An address-space ceiling well above the limit (a runaway allocation fails here
    instead of taking a shared machine's memory) and a SIGALRM timeout."""
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    ceiling = _vm_size() + 2 * limit_bytes + 512 * MIB
    if hard != resource.RLIM_INFINITY:
        ceiling = min(ceiling, hard)

    def alarm(signum: int, frame: Any) -> None:
        raise CommandTimeout(f"still running after {timeout_s:g} s")

    old = signal.signal(signal.SIGALRM, alarm)
    resource.setrlimit(resource.RLIMIT_AS, (ceiling, hard))
    signal.setitimer(signal.ITIMER_REAL, timeout_s)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: Any = None,
    line: str | None = None,
) -> None:
    # As the interpreter does outside pytest: a warning is printed on (redirected) stderr.
    sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


#: chamber.cli.crash writes the traceback of an internal error here (CHAMBER_CRASH_DIR).
CRASH_ENV = "CHAMBER_CRASH_DIR"


def run_cli(
    argv: list[str], cwd: Path, crash_dir: Path, limit_bytes: int, timeout_s: float
) -> Outcome:
    """``cli.main(argv)`` with cwd as the working directory, its output captured, its
    crash reports (if any) sent to crash_dir and read back as the traceback."""
    out, err = io.StringIO(), io.StringIO()
    rc: int | None = None
    exc: BaseException | None = None
    tb = ""
    here = os.getcwd()
    saved_env = os.environ.get(CRASH_ENV)
    os.environ[CRASH_ENV] = str(crash_dir)
    os.chdir(cwd)
    try:
        with (
            warnings.catch_warnings(),
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            # The interpreter's default filters, printing to stderr as the console script does.
            warnings.resetwarnings()
            warnings.simplefilter("default")
            for cat in (DeprecationWarning, PendingDeprecationWarning, ImportWarning):
                warnings.simplefilter("ignore", cat)
            warnings.simplefilter("ignore", ResourceWarning)
            warnings.showwarning = _show_warning
            tracemalloc.start()
            try:
                with _guards(limit_bytes, timeout_s):
                    rc = cli.main(argv)
            except (Exception, CommandTimeout) as e:
                exc = e
                tb = "".join(traceback.format_exception(e))
            finally:
                peak = tracemalloc.get_traced_memory()[1]
                tracemalloc.stop()
    finally:
        os.chdir(here)
        if saved_env is None:
            os.environ.pop(CRASH_ENV, None)
        else:
            os.environ[CRASH_ENV] = saved_env
    if crash_dir.is_dir():
        for report in sorted(crash_dir.iterdir()):
            text = report.read_text(encoding="utf-8", errors="replace")
            if not tb:
                tb = text[text.find("Traceback") :] if "Traceback" in text else text
            report.unlink()
    return Outcome(argv, rc, out.getvalue(), err.getvalue(), peak, exc, tb)


# --------------------------------------------------------------------- judging one


@dataclass
class Failure:
    kind: str
    command: str
    detail: str
    site: str = ""  # where an exception was raised: groups failures into classes
    exc: BaseException | None = None

    @property
    def klass(self) -> str:
        """The failure's class: its kind and, for an exception, where it was raised."""
        return f"{self.kind} {self.site}".rstrip()


_FAILURE_TYPES: dict[str, type[AssertionError]] = {}


def failure_type(klass: str) -> type[AssertionError]:
    # One exception type per failure class, so that Hypothesis keeps the classes apart as
    # distinct bugs (it tells bugs apart by exception type and origin) and shrinks each.
    name = "Fuzz_" + re.sub(r"\W", "_", klass)
    return _FAILURE_TYPES.setdefault(klass, type(name, (AssertionError,), {}))


PACKAGES = ("chamber", "controllers", "sim_plant", "drivers")


def _ours(filename: str) -> bool:
    """A file of the project's own packages (not a test, not the venv's)."""
    return filename.removeprefix(str(ROOT) + "/").split("/", 1)[0] in PACKAGES


def _site(e: BaseException) -> str:
    frames = traceback.extract_tb(e.__traceback__)
    ours = [f for f in frames if _ours(f.filename)]
    if not (ours or frames):
        return type(e).__name__
    f = (ours or frames)[-1]
    name = f.filename.removeprefix(str(ROOT) + "/")
    return f"{type(e).__name__} at {name}:{f.lineno}"


_CONTROL = re.compile("[\x00-\x1f\x7f-\x9f\u2028\u2029]")
_FRAME = re.compile(r'^\s*File "([^"]+)", line (\d+)', re.M)


def _site_of_text(tb: str) -> str:
    """``Type at file:line`` of a formatted traceback: the project's innermost frame."""
    frames = _FRAME.findall(tb)
    ours = [(f, n) for f, n in frames if _ours(f)]
    last = (ours or frames or [("?", "?")])[-1]
    lines = [ln for ln in tb.strip().splitlines() if ln and not ln[0].isspace()]
    exc_type = lines[-1].split(":", 1)[0] if lines else "?"
    name = last[0].removeprefix(str(ROOT) + "/")
    return f"{exc_type} at {name}:{last[1]}"


def _first_lines(s: str, n: int = 6) -> str:
    lines = s.strip().splitlines()
    return "\n".join(lines[:n] + (["..."] if len(lines) > n else []))


def judge(
    command: str, o: Outcome, cfg: Path, csv: Path, limit_bytes: int, workdir: Path
) -> list[Failure]:
    fails: list[Failure] = []

    def fail(kind: str, detail: str, site: str = "", exc: BaseException | None = None) -> None:
        fails.append(Failure(kind, command, detail, site, exc))

    if o.exc is not None:
        kind = "timeout" if isinstance(o.exc, CommandTimeout) else "traceback"
        if isinstance(o.exc, MemoryError):
            kind = "memory-error"
        tail = o.tb.strip().splitlines()
        fail(kind, "\n".join(tail[-12:]), _site(o.exc), o.exc)
    elif o.rc == 1:
        # The CLI's last resort: one line naming a crash report (its traceback is o.tb).
        # A clean refusal is exit 2: an internal error still fails the property.
        kind = "internal-error" if "internal error" in o.err else "rc-1"
        if "MemoryError" in o.err or "RecursionError" in o.err:
            kind += "-" + ("memory" if "MemoryError" in o.err else "recursion")
        tail = o.tb.strip().splitlines()
        fail(kind, _first_lines(o.err) + "\n" + "\n".join(tail[-12:]), _site_of_text(o.tb))
    elif o.rc not in (0, 2):
        fail("rc", f"exit {o.rc}: {_first_lines(o.err)}")
    if o.rc == 2:
        lines = o.err.removesuffix("\n").split("\n")
        if len(lines) != 1 or not lines[0].strip():
            fail("stderr-lines", f"{len(lines)} lines on stderr:\n{_first_lines(o.err)}")
        elif _CONTROL.search(lines[0]):
            # Echoed raw from the file: a terminal or a line-based log reader (splitlines
            # breaks at \x1c-\x1e, \x85, \u2028) sees more than one line, or garbage.
            fail("stderr-control-chars", repr(lines[0])[:300])
        if "Traceback" in o.err:
            fail("stderr-traceback", _first_lines(o.err))
        if str(cfg) not in o.err:
            fail("stderr-no-path", _first_lines(o.err))
        if o.out:
            fail("stdout-on-failure", _first_lines(o.out))
    if o.rc != 0 and csv.exists():
        fail("csv-on-failure", f"{csv.name} exists after exit {o.rc}")
    if o.rc == 0 and command == "simulate":
        try:
            metrics = json.loads(o.out)
            missing = SIM_KEYS - set(metrics) if isinstance(metrics, dict) else SIM_KEYS
            if missing:
                fail("json-keys", f"missing {sorted(missing)} in {o.out[:200]}")
        except ValueError:
            fail("json", f"not JSON: {o.out[:200]!r}")
        if not csv.is_file():
            fail("csv-missing", f"exit 0 but no {csv.name}")
    if o.rc == 0 and command == "design":
        try:
            if not isinstance(json.loads(o.out), dict):
                fail("json", f"not a JSON object: {o.out[:200]!r}")
        except ValueError:
            fail("json", f"not JSON: {o.out[:200]!r}")
    allowed = {cfg.name} | ({csv.name} if command == "simulate" and o.rc == 0 else set())
    left = sorted(str(p.relative_to(workdir)) for p in workdir.rglob("*") if p.name not in allowed)
    if left:
        fail("stray-files", f"left in the directory: {left[:5]}")
    if o.peak > limit_bytes:
        fail("memory", f"peak {o.peak / MIB:.0f} MiB > {limit_bytes / MIB:.0f} MiB")
    return fails


COMMANDS: tuple[tuple[str, Callable[[str, str], list[str]]], ...] = (
    ("check-config", lambda cfg, csv: ["check-config", cfg]),
    ("design", lambda cfg, csv: ["design", cfg, "--json"]),
    ("simulate", lambda cfg, csv: ["simulate", cfg, "--json", "--csv", csv]),
)


@dataclass
class Checked:
    outcomes: dict[str, Outcome] = field(default_factory=dict)
    failures: list[Failure] = field(default_factory=list)


def check_text(
    text: str, limit_mb: float = DEFAULT_MEMORY_MB, timeout_s: float = TIMEOUT_S
) -> Checked:
    """Run the three commands on ``text`` and judge them, in a fresh temporary directory."""
    limit = int(limit_mb * MIB)
    res = Checked()
    with (
        tempfile.TemporaryDirectory(prefix="fuzzcfg-") as d,
        tempfile.TemporaryDirectory(prefix="fuzzcrash-") as crash_dir,
    ):
        workdir = Path(d).resolve()
        cfg, csv = workdir / "config.toml", workdir / "out.csv"
        cfg.write_text(text, encoding="utf-8")
        for command, argv in COMMANDS:
            o = run_cli(argv(str(cfg), str(csv)), workdir, Path(crash_dir), limit, timeout_s)
            res.outcomes[command] = o
            res.failures += judge(command, o, cfg, csv, limit, workdir)
            csv.unlink(missing_ok=True)
            if isinstance(o.exc, CommandTimeout):
                # Every command designs the controller first: the others would hang too.
                return res
        res.failures += _agreement(res.outcomes, tomllib_has_scenario(text))
    return res


def tomllib_has_scenario(text: str) -> bool:
    try:
        return "scenario" in tomllib.loads(text.removeprefix("\ufeff"))
    except (tomllib.TOMLDecodeError, RecursionError):
        return False


def _agreement(o: dict[str, Outcome], has_scenario: bool) -> list[Failure]:
    cc, de, si = o["check-config"], o["design"], o["simulate"]
    fails: list[Failure] = []
    if de.rc == 2:
        for name, other in (("check-config", cc), ("simulate", si)):
            if other.rc != 2 or other.err != de.err:
                fails.append(
                    Failure(
                        "disagree",
                        name,
                        f"design refused: {de.err.strip()!r}; {name} exit {other.rc}: "
                        f"{other.err.strip()[:300]!r}",
                    )
                )
    if cc.rc == 0 and de.rc != 0:
        fails.append(Failure("disagree", "design", f"check-config ok, design: {de.err.strip()!r}"))
    if cc.rc == 0 and has_scenario and si.rc != 0:
        fails.append(
            Failure("disagree", "simulate", f"check-config ok, simulate: {si.err.strip()!r}")
        )
    return fails


def report(case_text: str, failures: list[Failure], mutations: tuple[str, ...] = ()) -> str:
    parts = [f"{len(failures)} failure(s):"]
    for f in failures:
        parts.append(f"--- {f.klass} [{f.command}]\n{f.detail}")
    if mutations:
        parts.append("--- mutations: " + "; ".join(mutations))
    parts.append("--- config:\n" + case_text)
    return "\n".join(parts)


def raise_first(case_text: str, failures: list[Failure], mutations: tuple[str, ...]) -> None:
    if not failures:
        return
    f = failures[0]
    err = failure_type(f.klass)(report(case_text, failures, mutations))
    if f.exc is not None:
        raise err from f.exc
    raise err


# ------------------------------------------------------------------------ the tests

#: Inputs tried, per (profile, deploy file): the tests record it and the soak prints it.
TRIED: Counter[tuple[str, str]] = Counter()

DEFAULT_EXAMPLES = 12
SOAK_EXAMPLES = 2000
_SUPPRESS = [
    HealthCheck.too_slow,
    HealthCheck.data_too_large,
    HealthCheck.filter_too_much,
    HealthCheck.large_base_example,
]


@pytest.mark.parametrize("name", list(DOCS))
def test_mutated_deploy_configs(name: str, record_property: Callable[[str, Any], None]) -> None:
    @settings(
        max_examples=DEFAULT_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=_SUPPRESS,
        print_blob=False,
    )
    @given(case=fuzz_cases(name))
    def inner(case: Case) -> None:
        TRIED["default", name] += 1
        note(case.text)
        res = check_text(case.text, memory_limit_mb(case.doc))
        raise_first(case.text, res.failures, case.mutations)

    inner()
    record_property("inputs_tried", TRIED["default", name])


@pytest.mark.slow
@pytest.mark.parametrize("name", list(DOCS))
def test_mutated_deploy_configs_soak(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    """Many more inputs, random seeds; every failure class is collected, not just the
    first, and summarised with the shortest config that shows it."""
    examples = int(os.environ.get("FUZZ_CONFIG_EXAMPLES", SOAK_EXAMPLES))
    classes: dict[str, tuple[int, str, Failure]] = {}

    @settings(
        max_examples=examples,
        deadline=None,
        database=None,
        suppress_health_check=_SUPPRESS,
    )
    @given(case=fuzz_cases(name))
    def inner(case: Case) -> None:
        TRIED["soak", name] += 1
        res = check_text(case.text, memory_limit_mb(case.doc))
        for f in res.failures:
            seen = classes.get(f.klass)
            count = seen[0] + 1 if seen else 1
            text = report(case.text, [f], case.mutations)
            if seen is None or len(case.text) < len(seen[1]):
                classes[f.klass] = (count, text, f)
            else:
                classes[f.klass] = (count, seen[1], seen[2])

    inner()
    summary = [f"{name}: {TRIED['soak', name]} inputs tried, {len(classes)} failure class(es)"]
    for klass, (count, text, _) in sorted(classes.items()):
        summary.append(f"=== {klass} ({count} input(s)); shortest:\n{text}")
    with capsys.disabled():
        print("\n" + "\n".join(summary))
    assert not classes, "\n".join(summary)


# ----------------------------------------------------------- the serialiser itself

toml_keys = st.text(max_size=6)
toml_docs = st.recursive(
    st.dictionaries(toml_keys, scalars, max_size=4),
    lambda inner: st.dictionaries(
        toml_keys,
        st.one_of(scalars, inner, st.lists(inner, max_size=3), st.lists(scalars, max_size=3)),
        max_size=4,
    ),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(doc=toml_docs)
def test_toml_writer_round_trips(doc: dict[str, Any]) -> None:
    assert same_doc(tomllib.loads(toml_dumps(doc)), doc)


def test_toml_writer_writes_nan_and_inf() -> None:
    text = toml_dumps({"a": [math.nan, math.inf, -math.inf], "t": {"x": 1e300, "y": 2**62}})
    assert "a = [nan, inf, -inf]" in text and "x = 1e+300" in text
    assert same_doc(tomllib.loads(text)["a"], [math.nan, math.inf, -math.inf])


def test_every_deploy_file_round_trips() -> None:
    assert len(DOCS) >= 7, sorted(DOCS)
    for name, doc in DOCS.items():
        assert same_doc(tomllib.loads(toml_dumps(doc)), doc), name


# ------------------------------------------------------------- the regression list
#
# Specific inputs each refused with exit 2 and one line by all three commands (the
# scenario is not capped here: a file that asks for too much must be refused, not run).


def _set(path: str, value: Any) -> Callable[[dict[str, Any]], None]:
    keys: list[str | int] = [int(k) if k.isdigit() else k for k in path.split(".")]

    def edit(doc: dict[str, Any]) -> None:
        node: Any = doc
        for k in keys[:-1]:
            node = node[k]
        node[keys[-1]] = value

    return edit


def _edits(*edits: Callable[[dict[str, Any]], None]) -> Callable[[dict[str, Any]], None]:
    def edit(doc: dict[str, Any]) -> None:
        for e in edits:
            e(doc)

    return edit


def _delete(path: str) -> Callable[[dict[str, Any]], None]:
    keys = path.split(".")

    def edit(doc: dict[str, Any]) -> None:
        node: Any = doc
        for k in keys[:-1]:
            node = node[k]
        del node[keys[-1]]

    return edit


EMU = "emulated.toml"
SAFETY_NUMBERS = [
    ("channels.0.valid.0", "valid low"),
    ("channels.0.valid.1", "valid high"),
    ("safety.hysteresis", "hysteresis"),
    ("safety.stuck_ticks", "stuck_ticks"),
    ("safety.stale_after", "stale_after"),
    ("safety.heater_check.0.min_duty", "min_duty"),
    ("safety.heater_check.0.window", "window"),
    ("safety.heater_check.0.min_rise", "min_rise"),
    ("safety.max_bad_readings", "max_bad_readings"),
]
_ONE_DEEP = [[[10.6], [-7.099]], [[-1.123]]]
_TYPE_RAGGED = [[[10.6], -7.099], [[-1.123], [23.66]]]
REFUSED: list[tuple[str, str, Callable[[dict[str, Any]], None]]] = [
    ("high_limit nan", EMU, _set("channels.0.high_limit", math.nan)),
    *[
        (f"{label} {value}", EMU, _set(path, value))
        for path, label in SAFETY_NUMBERS
        for value in (math.nan, math.inf, -1)
        # [-1, 90] is a good range; its high end at -1 is not (every set-point above it).
        if (path, value) != ("channels.0.valid.0", -1)
    ],
    (
        "sdtc f2 nan",
        EMU,
        _edits(
            _delete("controller.closed_loop_poles"),
            _set("controller.f1", [0.0]),
            _set("controller.f2", [math.nan]),
        ),
    ),
    ("noise seed -1", EMU, _set("scenario.noise.seed", -1)),
    ("plant y0 nan", EMU, _set("plant.y0", math.nan)),
    ("ragged mimo num (rows)", "emulated-gpc-dtc.toml", _set("model.num", _ONE_DEEP)),
    ("ragged mimo num (types)", "emulated-gpc-dtc.toml", _set("model.num", _TYPE_RAGGED)),
    (
        "filter_complex sigma inf",
        EMU,
        _edits(
            _delete("controller.filter_poles"),
            _set("controller.filter_complex", {"beta": 0.5, "sigma": math.inf, "omega": 0.1}),
        ),
    ),
    ("filter_poles empty", EMU, _set("controller.filter_poles", [])),
    ("gpc-dtc horizon [0, 0]", "emulated-gpc-dtc.toml", _set("controller.horizon", [0, 0])),
    (
        "pid derivative_filter inf",
        EMU,
        _set(
            "controller",
            {
                "type": "pid",
                "kp": 0.6,
                "ti": 6.0,
                "td": 1.0,
                "derivative_filter": math.inf,
                "u_min": 0.0,
                "u_max": 1.0,
            },
        ),
    ),
    ("ramp above high limit", EMU, _set("programs.anneal.segments.0.to", 300.0)),
    (
        "gpc horizon 1000000",
        EMU,
        _set("controller", {"type": "gpc", "horizon": 1_000_000, "u_min": 0.0, "u_max": 1.0}),
    ),
    # 0.2 min per sample: a delay of 20 000 min is 100 000 samples.
    ("sdtc delay 100000 samples", EMU, _set("model.delay", 100_000 * 0.2)),
    (
        "delay_steps 1000000",
        EMU,
        _set(
            "model",
            {"domain": "z", "num": [0.0, 0.12], "den": [1.0, -1.0], "delay_steps": 1_000_000},
        ),
    ),
    ("scenario duration 1e9", EMU, _set("scenario.duration", 1e9)),
    ("delay 1e300", EMU, _set("model.delay", 1e300)),
    ("sample_time 1e-300", EMU, _set("sample_time", 1e-300)),
    (
        "decentralized one loop for 2x2",
        "emulated-mimo.toml",
        _edits(
            _set("controller.pairing", [1]),
            lambda doc: doc["controller"]["loops"].pop(),
        ),
    ),
    ("keep_poles not a pole", "tclab.toml", _set("controller.keep_poles", [1.2214])),
    # Found by the fuzzer: a list inside a SISO polynomial, a key holding a newline, a
    # numerical library's warning before the error line, a design that overflows.
    ("ragged siso den", "tclab.toml", _set("model.den", [1.0, []])),
    ("key with a newline", EMU, _set("service.a\nb", 1)),
    ("numerator underflow", EMU, _set("model.num", [1e-300])),
    ("gpc-mr overflow", "emulated-gpc-mr.toml", _set("model.num", [[[23.66], [1e300]]])),
]


def _refused_text(name: str, edit: Callable[[dict[str, Any]], None]) -> str:
    doc = copy.deepcopy(DOCS[name])
    edit(doc)
    return toml_dumps(doc)


def _assert_clean(res: Checked, text: str, rc: int) -> None:
    for command, o in res.outcomes.items():
        assert o.rc == rc, (
            f"{command}: exit {o.rc}, expected {rc}\n{report(text, res.failures)}\n{o.tb or o.err}"
        )
    if res.failures:
        raise failure_type(res.failures[0].klass)(report(text, res.failures))


#: A command that ought to refuse a file is not left to run for long.
REFUSE_TIMEOUT_S = 5.0


@pytest.mark.parametrize(
    ("name", "edit"), [(n, e) for _, n, e in REFUSED], ids=[i for i, _, _ in REFUSED]
)
def test_refused_inputs(name: str, edit: Callable[[dict[str, Any]], None]) -> None:
    text = _refused_text(name, edit)
    res = check_text(text, timeout_s=REFUSE_TIMEOUT_S)
    _assert_clean(res, text, 2)


def test_keep_poles_refusal_lists_the_models_poles() -> None:
    text = _refused_text("tclab.toml", _set("controller.keep_poles", [1.2214]))
    res = check_text(text, timeout_s=REFUSE_TIMEOUT_S)
    _assert_clean(res, text, 2)
    # 0.6 / (150 s + 1) sampled every 4 s: the pole exp(-4/150) = 0.97368.
    pole = math.exp(-4.0 / 150.0)
    err = res.outcomes["design"].err
    assert any(f"{pole:.{n}f}" in err for n in (3, 4, 5, 6)), err


def test_utf8_bom_is_accepted() -> None:
    text = "\ufeff" + (ROOT / "deploy" / EMU).read_text(encoding="utf-8")
    res = check_text(text)
    _assert_clean(res, text, 0)


DEEP = 3000


@pytest.mark.parametrize(
    "extra",
    [
        "x = " + "[" * DEEP + "]" * DEEP + "\n",
        "x = " + "{a = " * DEEP + "1" + "}" * DEEP + "\n",
        ".".join(["x"] * DEEP) + " = 1\n",
        "[" + ".".join(["x"] * DEEP) + "]\n",
    ],
    ids=["arrays", "inline-tables", "dotted-key", "table-header"],
)
def test_nested_3000_deep_is_refused(extra: str) -> None:
    text = (ROOT / "deploy" / EMU).read_text(encoding="utf-8") + extra
    res = check_text(text, timeout_s=REFUSE_TIMEOUT_S)
    _assert_clean(res, text, 2)
