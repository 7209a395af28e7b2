"""The served web viewer really plots the run: headless Chromium opens ``--serve``'s URL
and a screenshot shows the series in their colours.

Marked ``browser`` (not in the default run; ``make test-browser``). Needs Chromium at
/usr/bin/chromium (Debian's ``chromium``), skips without it.

Chromium's one-shot ``--screenshot`` fires at the page's load event, while the viewer is
still compiling its WebAssembly ("Loading Application Bundle…"), and
``--virtual-time-budget`` does not wait for that either. So the browser runs with the same
flags, minus ``--screenshot``, plus ``--remote-debugging-pipe``: the test drives it over
the DevTools protocol on two pipes (JSON messages ending in NUL, no extra package) and
takes screenshots until the plot is drawn or a deadline passes. The viewer renders with
WebGL; headless with ``--disable-gpu`` that is SwiftShader, which Chromium now wants
asked for explicitly (``--enable-unsafe-swiftshader``: the page is our own, on loopback).
"""

from __future__ import annotations

import base64
import dataclasses
import fcntl
import io
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from support import DEPLOY
from support.telemetry_run import record

from chamber.config import load
from chamber.runtime.loop import Loop
from chamber.telemetry import records
from chamber.ui.dashboard import Dashboard
from chamber.ui.layout import DUTY_COLOURS, SIGNALS
from chamber.ui.viewer import Output, Viewer, free_port

pytestmark = pytest.mark.browser

CHROMIUM = Path("/usr/bin/chromium")
EMULATED = DEPLOY / "emulated.toml"
WIDTH, HEIGHT = 1400, 900
DEADLINE_S = 120.0  # software WebGL: the first frame with data takes ~10 s here
COLOUR = {role: rgb for role, _, rgb in SIGNALS}


def _payloads() -> list[dict[str, Any]]:
    """deploy/emulated.toml for 120 min on a VirtualClock, with a manual excursion."""
    actions: dict[int, Callable[[Loop], Any]] = {
        300: lambda lp: lp.command("mode", "manual 0.5"),
        400: lambda lp: lp.command("mode", "run"),
    }
    run = record(load(EMULATED), 120.0, actions)
    run = dataclasses.replace(run, wall0=time.time() - len(run.ticks))
    # Without the noise-free output, which would be drawn over the measured line whose
    # colour the screenshot is searched for.
    tel = [{**p, "y_true": None} for p in run.telemetry]
    alarm = records.event(
        run.meta, "alarm", {"code": "high_limit", "message": "28.9 >= limit 28.5", "t": 81.0}
    )
    return [run.config, *tel, alarm]


_TRAMPOLINE = (
    "import os, sys; os.dup2(int(sys.argv[1]), 3); os.dup2(int(sys.argv[2]), 4); "
    "os.execv(sys.argv[3], sys.argv[3:])"
)


def _high(fd: int) -> int:
    """The fd moved to 10 or above, clear of the 3 and 4 it is put on in the browser."""
    moved = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
    os.close(fd)
    return moved


class Chromium:
    """Headless Chromium driven over the DevTools protocol on pipes (fd 3 in, fd 4 out)."""

    def __init__(self, profile: Path) -> None:
        to_browser_r, self._to_browser = (_high(fd) for fd in os.pipe())
        self._from_browser, from_browser_w = (_high(fd) for fd in os.pipe())
        flags = [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--enable-unsafe-swiftshader",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={profile}",
            f"--window-size={WIDTH},{HEIGHT}",
            "--remote-debugging-pipe",
        ]
        # The protocol pipes must be the browser's fds 3 and 4: a small exec trampoline
        # puts them there (no preexec_fn: this process has threads).
        fds = [str(to_browser_r), str(from_browser_w)]
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _TRAMPOLINE, *fds, str(CHROMIUM), *flags, "about:blank"],
            pass_fds=(to_browser_r, from_browser_w),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        os.close(to_browser_r)
        os.close(from_browser_w)
        self._buf = b""
        self._id = 0
        self.session: str | None = None

    def call(self, method: str, params: dict[str, Any] | None = None, **kw: Any) -> Any:
        self._id += 1
        msg: dict[str, Any] = {"id": self._id, "method": method, "params": params or {}, **kw}
        os.write(self._to_browser, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self._buf:
                chunk = os.read(self._from_browser, 1 << 20)
                if not chunk:
                    raise RuntimeError(f"chromium closed the pipe (exit {self.proc.poll()})")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:  # anything else is an event: not asked for
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def open(self, url: str) -> None:
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self.session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})[
            "sessionId"
        ]
        self.call(
            "Emulation.setDeviceMetricsOverride",
            {"width": WIDTH, "height": HEIGHT, "deviceScaleFactor": 1, "mobile": False},
            sessionId=self.session,
        )
        self.call("Page.navigate", {"url": url}, sessionId=self.session)

    def screenshot(self) -> bytes:
        data = self.call("Page.captureScreenshot", {"format": "png"}, sessionId=self.session)
        return base64.b64decode(data["data"])

    def close(self) -> None:
        try:
            self.call("Browser.close")
        except (RuntimeError, OSError):
            pass
        try:
            self.proc.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for fd in (self._to_browser, self._from_browser):
            os.close(fd)


def _mask(img: np.ndarray, rgb: tuple[int, ...], tol: int = 24) -> np.ndarray:
    return np.all(np.abs(img.astype(int) - np.asarray(rgb)) <= tol, axis=-1)


def _plotted(png: bytes) -> dict[str, Any]:
    """Where each series' colour is in the screenshot: pixel counts and horizontal extent,
    in the upper band (the channel plot) and the band below it (the duties)."""
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    top, mid = img[: int(0.4 * HEIGHT)], img[int(0.4 * HEIGHT) : int(0.65 * HEIGHT)]
    out: dict[str, Any] = {}
    for name, band, rgb in (
        ("measured", top, COLOUR["measured"]),
        ("prediction", top, COLOUR["prediction"]),
        ("applied", mid, DUTY_COLOURS[0]),
    ):
        m = _mask(band, rgb)
        xs = np.nonzero(m.any(axis=0))[0]
        out[name] = (int(m.sum()), float(np.ptp(xs)) / WIDTH if xs.size else 0.0)
    # "Not blank": the plot band is not one flat background colour.
    out["colours"] = len(np.unique(top.reshape(-1, 3), axis=0))
    return out


def _drawn(stats: dict[str, Any]) -> bool:
    # A legend swatch is ~50 pixels; a series across the plot is thousands, and spans it.
    return all(stats[s][0] > 400 and stats[s][1] > 0.6 for s in ("measured", "prediction")) and (
        stats["applied"][0] > 200
    )


def test_the_served_web_viewer_plots_the_run(tmp_path: Path) -> None:
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is missing (Debian package `chromium`; make test-browser)")
    payloads = _payloads()
    web, grpc = free_port(), free_port()
    shot = tmp_path / "dashboard.png"
    with Viewer(Output("serve", web_port=web, grpc_port=grpc)) as viewer:
        assert viewer.url is not None and viewer.url.startswith(f"http://127.0.0.1:{web}/")
        dash = Dashboard(viewer.rec)
        for p in payloads:
            dash.feed(p)
        dash.flush()
        browser = Chromium(tmp_path / "profile")
        try:
            browser.open(viewer.url)
            deadline = time.monotonic() + DEADLINE_S
            stats: dict[str, Any] = {}
            while time.monotonic() < deadline:
                time.sleep(1.0)
                png = browser.screenshot()
                shot.write_bytes(png)
                stats = _plotted(png)
                if _drawn(stats):
                    break
        finally:
            browser.close()
    if keep := os.environ.get("DASHBOARD_SCREENSHOT"):  # e.g. a CI artifact
        shutil.copyfile(shot, keep)
    assert _drawn(stats), f"no plotted series after {DEADLINE_S:g} s: {stats}; see {shot}"
    assert stats["colours"] > 50, stats
