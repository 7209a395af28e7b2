"""deploy/chamber.service: it verifies, its sandbox scores well, and the code runs inside it.

``systemd-analyze verify`` checks that every Exec*= binary exists, and /opt/chamber is
not installed on a development or CI machine. The test verifies a copy in a temp dir
whose only change is that path, rewritten to this venv's ``chamber`` script; every other
line is checked as written. (``--root=DIR`` is no way out: it also moves the unit search
path, so systemd's own units such as sysinit.target are no longer found.)

Without systemd-analyze the tests that need it skip and say why.
"""

from __future__ import annotations

import ctypes
import os
import platform
import re
import shutil
import subprocess
import sys
import textwrap
from importlib import resources
from pathlib import Path

import pytest
from support import CHAMBER, DEPLOY, ROOT

from chamber.cli.main import load_default

UNIT = DEPLOY / "chamber.service"
INSTALLED = "/opt/chamber/.venv/bin/chamber"
ANALYZE = shutil.which("systemd-analyze")
TIMEOUT_S = 60.0
MAX_EXPOSURE = 3.0

needs_analyze = pytest.mark.skipif(
    ANALYZE is None,
    reason="systemd-analyze is not installed (it comes with the systemd package: "
    "apt-get install systemd)",
)


def _analyze(*args: str) -> subprocess.CompletedProcess[str]:
    assert ANALYZE is not None
    env = {**os.environ, "SYSTEMD_COLORS": "0", "SYSTEMD_PAGER": "", "LC_ALL": "C.UTF-8"}
    return subprocess.run(
        [ANALYZE, *args], capture_output=True, text=True, timeout=TIMEOUT_S, env=env
    )


def _settings(text: str) -> dict[str, list[str]]:
    """'Section.Key' -> every value assigned, in order (keys may repeat in unit files)."""
    out: dict[str, list[str]] = {}
    section = ""
    for raw in text.splitlines():
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            section = line[1:-1]
            continue
        key, _, value = line.partition("=")
        out.setdefault(f"{section}.{key.strip()}", []).append(value.strip())
    return out


def _one(settings: dict[str, list[str]], key: str) -> str:
    values = settings.get(key)
    assert values is not None and len(values) == 1, f"{key}: {values}"
    return values[0]


# ---------------------------------------------------------------------- as written


def test_unit_runs_the_service_and_safe_off_from_the_install_layout() -> None:
    s = _settings(UNIT.read_text(encoding="utf-8"))
    assert _one(s, "Service.ExecStart") == f"{INSTALLED} run /etc/chamber/chamber.toml"
    assert _one(s, "Service.ExecStopPost") == f"{INSTALLED} safe-off /etc/chamber/chamber.toml"
    assert _one(s, "Service.Type") == "notify"
    assert _one(s, "Service.NotifyAccess") == "main"
    assert _one(s, "Service.Restart") == "on-failure"
    assert _one(s, "Service.User") == "chamber"
    assert _one(s, "Service.SupplementaryGroups").split() == ["dialout", "plugdev"]
    assert _one(s, "Service.StateDirectory") == "chamber"
    assert _one(s, "Service.LogsDirectory") == "chamber"
    assert _one(s, "Service.CapabilityBoundingSet") == ""
    assert _one(s, "Service.DevicePolicy") == "closed"
    assert set(s["Service.DeviceAllow"]) == {
        "char-ttyACM rw",
        "char-ttyUSB rw",
        "char-usb_device rw",
    }
    assert _one(s, "Service.MemoryDenyWriteExecute") == "yes"
    assert "Service.PrivateUsers" not in s  # see the unit's comment
    assert "Unit.StartLimitBurst" in s and "Service.RestartSec" in s
    assert "Unit.Wants" not in s or "network-online.target" not in s["Unit.Wants"]


def test_watchdog_outlasts_two_ticks_of_the_chamber() -> None:
    """WatchdogGate pets at most every WatchdogSec/2, after a tick: Ts_s < WatchdogSec/2."""
    s = _settings(UNIT.read_text(encoding="utf-8"))
    watchdog_s = float(_one(s, "Service.WatchdogSec"))
    cfg, _ = load_default()
    ts_s = cfg.sample_time * cfg.seconds_per_unit
    assert ts_s == pytest.approx(12.0)
    assert watchdog_s == 60.0
    assert watchdog_s / 2 + ts_s < watchdog_s


# ---------------------------------------------------------------------- systemd-analyze


def _verifiable_copy(tmp_path: Path, extra: str = "") -> Path:
    """The unit with its Exec*= binary pointed at one that exists here, nothing else."""
    stand_in = Path(CHAMBER)
    if not os.access(stand_in, os.X_OK):
        stand_in = Path(sys.executable)
    lines = UNIT.read_text(encoding="utf-8").splitlines(keepends=True)
    changed = 0
    for i, line in enumerate(lines):
        if line.startswith("Exec") and INSTALLED in line:
            lines[i] = line.replace(INSTALLED, str(stand_in))
            changed += 1
    assert changed == 2  # ExecStart= and ExecStopPost=
    copy = tmp_path / "chamber.service"  # verify wants the unit's own name
    copy.write_text("".join(lines) + extra, encoding="utf-8")
    return copy


@needs_analyze
def test_unit_verifies_cleanly(tmp_path: Path) -> None:
    proc = _analyze("verify", str(_verifiable_copy(tmp_path)))
    assert (proc.returncode, proc.stdout + proc.stderr) == (0, "")


@needs_analyze
def test_verify_would_catch_a_broken_unit(tmp_path: Path) -> None:
    """The clean result above means something: a bad value is reported."""
    copy = _verifiable_copy(tmp_path, "\n[Service]\nProtectSystem=strictly\n")
    proc = _analyze("verify", str(copy))
    assert "strictly" in proc.stdout + proc.stderr


@needs_analyze
def test_security_exposure_is_at_most_3() -> None:
    # systemd 252 spells it --offline=BOOL; --threshold is the exposure times ten.
    proc = _analyze(
        "security",
        "--no-pager",
        "--offline=true",
        f"--threshold={round(MAX_EXPOSURE * 10)}",
        str(UNIT),
    )
    match = re.search(
        r"Overall exposure level for chamber\.service:\s*([0-9]+(?:\.[0-9]+)?)", proc.stdout
    )
    assert match is not None, proc.stdout + proc.stderr
    exposure = float(match.group(1))
    assert exposure <= MAX_EXPOSURE, proc.stdout
    assert proc.returncode == 0, proc.stdout + proc.stderr


# ---------------------------------------------------------------------- inside the sandbox

# MemoryDenyWriteExecute=yes is a seccomp filter (systemd 252, seccomp-util.c): EPERM for
# mmap with PROT_WRITE|PROT_EXEC, mprotect/pkey_mprotect with PROT_EXEC, shmat with
# SHM_EXEC. The child below installs the same filter, proves that it bites, then runs the
# controller (numpy, scipy) and safe-off on the embedded demo config.
_SYSCALLS = {  # AUDIT_ARCH, mmap, mprotect, pkey_mprotect, shmat
    "x86_64": (0xC000003E, 9, 10, 329, 30),
    "aarch64": (0xC00000B7, 222, 226, 288, 196),
}

_CHILD = textwrap.dedent(
    """
    import ctypes, io, json, mmap, struct, sys
    from importlib import resources

    arch, nr_mmap, nr_mprotect, nr_pkey, nr_shmat = ARCH
    LD, JEQ, AND, RET = 0x20, 0x15, 0x54, 0x06  # BPF_LD|W|ABS, JMP|JEQ|K, ALU|AND|K, RET|K
    ALLOW, EPERM = 0x7FFF0000, 0x00050000 | 1
    ARG2 = 32  # offsetof(struct seccomp_data, args[2]), its low 32 bits

    def op(code, k, jt=0, jf=0):
        return struct.pack("=HBBI", code, jt, jf, k)

    def refuse_if(mask):
        return [op(LD, ARG2), op(AND, mask), op(JEQ, mask, 0, 1), op(RET, EPERM), op(RET, ALLOW)]

    prog = [
        op(LD, 4), op(JEQ, arch, 0, 5),  # another ABI: allow (jump to the RET below)
        op(LD, 0),
        op(JEQ, nr_mmap, 4), op(JEQ, nr_mprotect, 8), op(JEQ, nr_pkey, 7),
        op(JEQ, nr_shmat, 11),
        op(RET, ALLOW),
    ] + refuse_if(0x6) + refuse_if(0x4) + refuse_if(0o100000)

    class FProg(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.c_void_p)]

    code = ctypes.create_string_buffer(b"".join(prog))
    fprog = FProg(len(prog), ctypes.addressof(code))
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(38, 1, 0, 0, 0) or libc.prctl(22, 2, ctypes.byref(fprog), 0, 0):
        print("SKIP: cannot install a seccomp filter, errno", ctypes.get_errno())
        sys.exit(0)
    try:
        mmap.mmap(-1, 4096, prot=mmap.PROT_WRITE | mmap.PROT_EXEC)
        sys.exit("the filter let a writable, executable mapping through")
    except PermissionError:
        pass

    import numpy, scipy.linalg, scipy.signal, serial
    assert ctypes.CFUNCTYPE(ctypes.c_int)(lambda: 7)() == 7  # libffi closures
    from chamber.cli import main as cli
    from chamber.service import safe_off
    demo = str(resources.files("chamber").joinpath("defaults/demo.toml"))
    assert cli.main(["simulate", demo, "--json"]) == 0
    cfg, source = cli.load_default()
    out = io.StringIO()
    assert safe_off.safe_off(cfg, source, out=out) == 0, out.getvalue()
    print("OK")
    """
)


@pytest.mark.skipif(
    sys.platform != "linux" or platform.machine() not in _SYSCALLS,
    reason="the seccomp filter is written for Linux on x86_64 and aarch64",
)
def test_numpy_scipy_and_the_controller_run_with_memory_deny_write_execute() -> None:
    assert ctypes.sizeof(ctypes.c_void_p) == 8
    child = f"ARCH = {_SYSCALLS[platform.machine()]!r}\n{_CHILD}"
    demo = resources.files("chamber").joinpath("defaults/demo.toml")
    assert demo.is_file()
    proc = subprocess.run(
        [sys.executable, "-c", child],
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
        cwd=ROOT,
    )
    if proc.stdout.startswith("SKIP:"):
        pytest.skip(proc.stdout.strip())
    assert proc.returncode == 0, proc.stdout + proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[-1] == "OK"
    assert '"stable": true' in lines[0]
