"""``cosim view --web`` in a real browser: Debian's Chromium, headless with SwiftShader, driven by Playwright
through its executable path (no browser download). The page must show the recording — pixels of the target's
colour — and, as a control, the viewer served without a recording must show none. Servers are stopped by
their PID. ``.ci/run`` installs Chromium and sets COSIM_REQUIRE_BROWSER=1, so there a missing browser fails."""

from __future__ import annotations

import io
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from cosim.viz.recorder import _TARGET_RGB
from cosim.viz.viewer import free_port

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _need_browser():
    missing = []
    if CHROMIUM is None:
        missing.append("chromium")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("playwright")
    if missing:
        if os.environ.get("COSIM_REQUIRE_BROWSER"):
            pytest.fail(f"COSIM_REQUIRE_BROWSER is set but {', '.join(missing)} is missing")
        pytest.skip(f"{', '.join(missing)} not installed (.ci/run installs them)")


def target_pixels(png: bytes) -> int:
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255.0
    d = np.abs(img - np.asarray(_TARGET_RGB, dtype=float)).max(axis=-1)
    return int((d <= 12).sum())


def start_view(*args):
    """``cosim view --web`` on free ports; returns (process, url) once it printed the URL."""
    port, grpc = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "view", *args, "--web", "--port", str(port),
                             "--grpc-port", str(grpc)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    line = proc.stdout.readline()
    if "http://127.0.0.1:" not in line:
        proc.kill()
        raise AssertionError(f"no URL from cosim view: {line!r} {proc.stderr.read()!r}")
    return proc, line.split(" at ", 1)[1].strip(), (port, grpc)


def stop(proc, ports):
    os.kill(proc.pid, signal.SIGINT)  # cosim view stops its server (by process group) and exits
    assert proc.wait(timeout=20) == 0
    import socket

    for p in ports:  # nothing listens any more
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", p), timeout=0.5).close()


def test_web_viewer_shows_the_recording_in_chromium(tmp_path):
    _need_browser()
    from playwright.sync_api import sync_playwright

    import cosim

    rrd = tmp_path / "trial.rrd"
    s = cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=20"]), 1, rrd=str(rrd))
    assert rrd.stat().st_size > 10_000 and s["status"] in ("captured", "censored")
    view, url, ports = start_view(str(rrd))
    empty, empty_url, empty_ports = start_view()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                                        args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            control = browser.new_page(viewport={"width": 1280, "height": 800})  # the viewer without a recording
            control.goto(empty_url)
            page.goto(url)
            t0, seen, shot = time.monotonic(), 0, b""
            while time.monotonic() - t0 < 60.0 and seen < 30:
                page.wait_for_timeout(1000)
                shot = page.screenshot()
                seen = target_pixels(shot)
            (tmp_path / "viewer.png").write_bytes(shot)
            waited = time.monotonic() - t0
            assert seen >= 30, f"no target-coloured pixels after {waited:.0f} s (screenshot {tmp_path / 'viewer.png'})"
            control.wait_for_timeout(2000)  # it has had as long as the recording's page, and more
            shot = control.screenshot()
            assert "rerun" in control.title().lower()  # the viewer did load
            assert target_pixels(shot) == 0
            browser.close()
    finally:
        for proc, prts in ((view, ports), (empty, empty_ports)):
            if proc.poll() is None:
                stop(proc, prts)


def test_view_errors_are_one_line_naming_the_input(tmp_path):
    for args, needle in ((["view", str(tmp_path / "missing.rrd"), "--web"], "no such recording"),
                         (["view", str(tmp_path), "--web"], "no such recording"),
                         (["view"], "give a recording")):
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", *args], capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and needle in proc.stderr and proc.stderr.count("\n") == 1, proc.stderr
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):  # the native viewer needs one
        env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
        rec = tmp_path / "x.rrd"
        rec.write_bytes(b"RRF2")
        proc = subprocess.run([sys.executable, "-m", "cosim.cli", "view", str(rec)], capture_output=True, text=True,
                              timeout=60, env=env)
        assert proc.returncode == 2 and "needs a display" in proc.stderr and "--web" in proc.stderr, proc.stderr
    bad = tmp_path / "notes.txt"
    bad.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "cosim.cli", "view", str(bad), "--web"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and ".rrd" in proc.stderr


def test_run_serve_web_streams_a_live_run_and_stops_its_server(tmp_path):
    """cosim run --serve-web: the page is served on 127.0.0.1 while the trial runs and after it ends (the
    gRPC server holds the stream); SIGINT stops it, and both ports close."""
    import socket
    import urllib.request

    port, grpc = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "--serve-web", "--port", str(port),
                             "--grpc-port", str(grpc), "--set", "sim.max_time_s=30", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        lines = []
        while not any("still serving" in ln for ln in lines):
            ln = proc.stderr.readline()
            assert ln, f"cosim run --serve-web ended early: {''.join(lines)}"
            lines.append(ln)
        assert f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy" in lines[0]
        page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
        assert "<html" in page.lower()
        with socket.create_connection(("127.0.0.1", grpc), timeout=2):
            pass
    finally:
        os.kill(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and ("acquired the target" in out or "Not captured" in out)
    for p in (port, grpc):
        with pytest.raises(OSError):
            socket.create_connection(("127.0.0.1", p), timeout=0.5).close()
