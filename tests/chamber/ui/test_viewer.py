"""Where a recording goes: a web viewer served on loopback only, a port in use, a local
viewer that cannot start."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from support.net import taken_port
from support.telemetry_run import Run

from chamber.cli import main as cli
from chamber.ui.dashboard import Dashboard
from chamber.ui.viewer import DashboardError, Output, Viewer, free_port


def test_serve_binds_the_loopback_interface_only(run: Run) -> None:
    web, grpc = free_port(), free_port()
    with Viewer(Output("serve", web_port=web, grpc_port=grpc)) as viewer:
        assert viewer.url is not None
        assert viewer.url.startswith(f"http://127.0.0.1:{web}/?url=")
        # rerun names its gRPC endpoint /proxy before 0.47 and /relay since; both are accepted
        assert re.search(rf"127\.0\.0\.1%3A{grpc}%2F(proxy|relay)\b", viewer.url)
        Dashboard(viewer.rec, run.config).feed(run.telemetry[0])
        listening = _listeners()
        if listening is None:
            pytest.skip("cannot list listening sockets (no /proc/net/tcp)")
        assert listening[web] == "127.0.0.1" and listening[grpc] == "127.0.0.1"
    assert web not in (_listeners() or {})


def _listeners() -> dict[int, str] | None:
    """Listening TCP ports and their addresses, from /proc/net/tcp (IPv4)."""
    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:
        return None
    out = {}
    for line in lines:
        fields = line.split()
        local, state = fields[1], fields[3]
        if state != "0A":  # LISTEN
            continue
        addr, port = local.split(":")
        ip = ".".join(str(int(addr[i : i + 2], 16)) for i in (6, 4, 2, 0))
        out[int(port, 16)] = ip
    return out


def test_a_serve_port_in_use_is_refused() -> None:
    with taken_port() as port, pytest.raises(DashboardError, match="in use"):
        Viewer(Output("serve", web_port=port, grpc_port=free_port()))


def test_a_viewer_that_cannot_start_is_reported(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # The local viewer needs a display; one that exits at once stands in for its absence
    # (a display named in the environment, or the command would not even try).
    monkeypatch.setenv("RERUN_CLI_PATH", "/bin/false")
    monkeypatch.setenv("DISPLAY", ":99")
    argv = ["dashboard", "--chamber", "X", "--grpc-port", str(free_port()), "--duration", "1"]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("chamber: the rerun viewer exited with status 1")
    assert "use --serve for a web viewer or --save FILE.rrd" in err
