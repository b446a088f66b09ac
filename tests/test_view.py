"""``cosim view --web`` and ``cosim run --serve-web``: the served viewer in a real browser (Debian's Chromium,
headless with SwiftShader, driven by Playwright through its executable path: no browser download), its idle
CPU, and SIGINT at every stage of a live run's start-up and shut-down. The page must show the recording —
pixels of the target's colour — and, as a control, the viewer with no data must show none. Servers are
stopped through their command (SIGINT); ``.ci/run`` installs Chromium and sets COSIM_REQUIRE_BROWSER=1, so
there a missing browser fails."""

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

from cosim.viz.colors import TARGET_RGB as _TARGET_RGB
from cosim.viz.viewer import free_port

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


@pytest.fixture
def chromium() -> str:
    """Debian's Chromium, and Playwright to drive it; without them the browser test is skipped with a reason
    that says how to get them (pytest's -ra, in pyproject.toml, prints it in the closing summary), or fails
    where COSIM_REQUIRE_BROWSER is set (.ci/run)."""
    missing = []
    if CHROMIUM is None:
        missing.append("Debian's chromium (apt-get install chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("playwright (pip install -e '.[dev]')")
    if missing:
        what = f"the browser test of cosim view --web needs {' and '.join(missing)}"
        if os.environ.get("COSIM_REQUIRE_BROWSER"):
            pytest.fail(f"COSIM_REQUIRE_BROWSER is set but {what}")
        pytest.skip(f"{what}; .ci/run installs it and makes its absence a failure (COSIM_REQUIRE_BROWSER=1)")
    return CHROMIUM


def target_pixels(png: bytes) -> int:
    import matplotlib.image as mpimg

    img = mpimg.imread(io.BytesIO(png), format="png")[..., :3] * 255.0
    d = np.abs(img - np.asarray(_TARGET_RGB, dtype=float)).max(axis=-1)
    return int((d <= 12).sum())


def start_view(*args, env=None):
    """``cosim view --web`` on free ports; returns (process, url, ports) once it printed the URL."""
    port, grpc = free_port(), free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "view", *args, "--web", "--port", str(port),
                             "--grpc-port", str(grpc)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, env=env)
    line = proc.stdout.readline()
    if "http://127.0.0.1:" not in line:
        proc.kill()
        raise AssertionError(f"no URL from cosim view: {line!r} {proc.stderr.read()!r}")
    return proc, line.split(" at ", 1)[1].strip(), (port, grpc)


def stop(proc, ports):
    os.kill(proc.pid, signal.SIGINT)  # cosim view stops its server and exits
    assert proc.wait(timeout=20) == 0
    for p in ports:  # nothing listens any more
        assert not _listening(p), p


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    import cosim

    rrd = tmp_path_factory.mktemp("view") / "trial.rrd"
    s = cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=20"]), 1, rrd=str(rrd))
    assert rrd.stat().st_size > 10_000 and s["status"] in ("captured", "censored")
    return rrd


def test_served_viewer_idles_without_a_browser_and_leaves_nothing(recording, tmp_path):
    """``cosim view FILE --web``, and ``cosim view --web`` without a file (an empty viewer for a live run), with no
    browser connected: each command and its server use at most 10 % of a core over 10 s (the Rerun CLI given
    the file itself spun at 99 %); the page has Rerun's analytics off (no notice over the map); after Ctrl-C
    nothing they started runs and their temporary folder is empty."""
    import urllib.request

    from procs import cpu_seconds, descendants, wait_gone

    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, TMPDIR=str(tmp))
    views = [start_view(str(recording), env=env), start_view(env=env)]
    started = {}
    try:
        for view, url, ports in views:
            page = urllib.request.urlopen(url, timeout=10).read().decode()
            assert '<meta name="rerun-analytics" content="off"' in page
            assert _listening(ports[1])
            started[view.pid] = descendants(view.pid)
            assert len(started[view.pid]) == 1  # its server
        procs = {pid: [pid, *kids] for pid, kids in started.items()}
        t0, c0 = time.monotonic(), {pid: cpu_seconds(ps) for pid, ps in procs.items()}
        time.sleep(5.0)  # (CPU time counts in 10 ms ticks: 5 s resolve 0.2 % of a core)
        shares = [(cpu_seconds(ps) - c0[pid]) / (time.monotonic() - t0) for pid, ps in procs.items()]
        assert max(shares) <= 0.10, f"{[f'{100 * x:.1f} %' for x in shares]} of a core while idle"
    finally:
        for view, _, ports in views:
            stop(view, ports)
    assert not wait_gone({p: st for kids in started.values() for p, st in kids.items()})
    assert list(tmp.iterdir()) == []


def test_web_viewer_shows_the_recording_in_chromium(chromium, recording, tmp_path):
    """The page shows the recording (pixels of the target's colour); as a control, the same viewer with no data
    source (its welcome screen) shows none."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    view, url, ports = start_view(str(recording))
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium, headless=True,
                                        args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"])
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.goto(url)
            t0, seen, shot = time.monotonic(), 0, b""
            # swiftshader renders WebGL on the CPU: with the other test worker busy a frame (and so a screenshot)
            # can take tens of seconds, which is a slow machine, not a missing recording
            while time.monotonic() - t0 < 150.0 and seen < 30:
                page.wait_for_timeout(1000)
                try:
                    shot = page.screenshot(timeout=90_000)
                except PlaywrightTimeout:
                    continue
                seen = target_pixels(shot)
            (tmp_path / "viewer.png").write_bytes(shot)
            waited = time.monotonic() - t0
            assert seen >= 30, f"no target-coloured pixels after {waited:.0f} s (screenshot {tmp_path / 'viewer.png'})"
            page.goto(f"http://127.0.0.1:{ports[0]}/")  # the control: no ?url=, no data
            page.wait_for_timeout(2000)
            shot = page.screenshot(timeout=90_000)
            assert "rerun" in page.title().lower()  # the viewer did load
            assert target_pixels(shot) == 0
            browser.close()
    finally:
        if view.poll() is None:
            stop(view, ports)


def test_view_errors_are_one_line_naming_the_input(recording, tmp_path, capfd, monkeypatch):
    """Every bad input of cosim view is exit 2 and one line on the terminal naming the file (or the option) and
    what is wrong, native or --web, and nothing is served: a missing file, a folder, no file, a file not named
    .rrd, a file that is not a recording, an empty one, a truncated one (a real recording cut in half: no
    footer, its last message short), one with a file header only; and a whole recording without a display.
    Rerun's own log lines (its reader warns on a file without a footer) never reach the terminal (``capfd``:
    file descriptor 2 itself)."""
    from cosim.cli.main import main

    bad = tmp_path / "notes.txt"
    bad.write_text("x")
    data = recording.read_bytes()
    files = {"garbage.rrd": b"this is not a recording\n", "empty.rrd": b"", "half.rrd": data[:len(data) // 2],
             "header.rrd": data[:12]}
    for name, body in files.items():
        (tmp_path / name).write_bytes(body)
    monkeypatch.delenv("DISPLAY", raising=False)  # the native viewer needs one
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}  # cosim view sets its own
    port, grpc = free_port(), free_port()
    web = ["--web", "--port", str(port), "--grpc-port", str(grpc)]
    cases = [(["view", str(tmp_path / "missing.rrd"), *web], "missing.rrd: no such recording"),
             (["view", str(tmp_path), *web], "no such recording (a folder)"),
             (["view"], "give a recording"),
             (["view", str(bad), *web], "notes.txt: expected a Rerun recording (.rrd)"),
             (["view", str(recording)], f"{recording}: a live viewer needs a display")]
    for web_or_not in ([], web):
        cases += [(["view", str(tmp_path / "garbage.rrd"), *web_or_not], "garbage.rrd: not a Rerun recording"),
                  (["view", str(tmp_path / "empty.rrd"), *web_or_not], "empty.rrd: an empty file (0 bytes)"),
                  (["view", str(tmp_path / "half.rrd"), *web_or_not], "half.rrd: truncated"),
                  (["view", str(tmp_path / "header.rrd"), *web_or_not], "header.rrd: holds no recording")]
    try:
        for args, needle in cases:
            assert main(args) == 2, args
            out, err = capfd.readouterr()
            assert needle in err and err.startswith("cosim: error: ") and err.count("\n") == 1 and not out, \
                (args, err)
            assert not _listening(port) and not _listening(grpc)
        assert main(["view", str(recording)]) == 2
        assert "cosim view " in capfd.readouterr().err  # the native viewer's error points to the web viewer
        monkeypatch.setenv("RERUN_CLI_PATH", str(tmp_path / "no-rerun"))
        assert main(["view", *web]) == 2
        err = capfd.readouterr().err
        assert "cannot start the Rerun CLI" in err and "RERUN_CLI_PATH" in err and err.count("\n") == 1, err
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    # what keeps Rerun's log lines off the terminal: its reader logs a WARN on file descriptor 2 for a truncated
    # file (cosim's check never lets one reach it), once per process and message: two cuts, two messages; hidden,
    # nothing arrives there; with --debug it does
    from rerun.chunk import RrdReader

    from cosim.viz.viewer import rerun_logs_hidden

    for debug, cut in ((False, 2), (True, 3)):
        (tmp_path / f"cut{cut}.rrd").write_bytes(data[:len(data) // cut])
        with rerun_logs_hidden(debug):
            RrdReader(str(tmp_path / f"cut{cut}.rrd")).recordings()
        err = capfd.readouterr().err
        assert ("truncated" in err) == debug, err


SERVE_WEB_STAGES = {  # stage -> (what triggers the SIGINT, exit codes the command may end with)
    "start-up": ("0.3 s after the start (the interpreter starting, cosim importing)", {130, -signal.SIGINT}),
    "server starting": ("the server process appears", {130}),
    "server up": ("the URL line", {1, 130}),  # 1: the trial had begun, and ends as interrupted
    "trial": ("1 s after the URL line", {1, 130}),
    "still serving": ("the still-serving line", {0}),
    # the second SIGINT may come once everything is stopped, while the interpreter exits: it then ends the
    # process by its default action
    "stopping": ("the still-serving line, and again 50 ms later", {0, -signal.SIGINT}),
}


def _free_ports(n: int) -> list[int]:
    """``n`` distinct free ports on 127.0.0.1 (held open together while they are picked)."""
    import socket

    socks = [socket.socket() for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _listening(port: int) -> bool:
    import socket

    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        return True
    except OSError:
        return False


def _serve_web_case(stage: str, ports: tuple[int, int], watch, out: dict) -> None:
    """Run ``cosim run --serve-web`` on ``ports``, send SIGINT at ``stage``, and record in ``out`` its exit code,
    output, what was served before the SIGINT, the processes it left running and the ports still listening."""
    import urllib.request

    from procs import descendants, wait_gone

    max_t = 900 if stage == "trial" else 5  # the trial ends at once, except where SIGINT must come during it
    proc = subprocess.Popen([sys.executable, "-m", "cosim.cli", "run", "--serve-web", "--port", str(ports[0]),
                             "--grpc-port", str(ports[1]), "--quiet", "--set", f"sim.max_time_s={max_t}",
                             "--set", "camera.enabled=false"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    watch.add(proc.pid)
    lines, stdout = [], ""
    try:
        if stage == "start-up":
            time.sleep(0.3)
        elif stage == "server starting":
            while not (found := descendants(proc.pid)) and proc.poll() is None:
                time.sleep(0.002)
            watch.add(proc.pid, found)
        else:
            marker = "still serving" if stage in ("still serving", "stopping") else "the web viewer is at"
            while not any(marker in ln for ln in lines) and (ln := proc.stderr.readline()):
                lines.append(ln)
            if stage == "trial":
                time.sleep(1.0)
        if stage == "still serving":  # the page and the data are served on 127.0.0.1 after the trial ended
            page = urllib.request.urlopen(f"http://127.0.0.1:{ports[0]}/", timeout=10).read().decode()
            out["served"] = "<html" in page.lower() and _listening(ports[1])
        os.kill(proc.pid, signal.SIGINT)
        if stage == "stopping":
            time.sleep(0.05)
            os.kill(proc.pid, signal.SIGINT)
        stdout, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        err = "(still running 60 s after the SIGINT)"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        seen = watch.of(proc.pid)
    out.update(ports=ports, code=proc.returncode, stdout=stdout, stderr="".join(lines) + err, children=len(seen),
               left=wait_gone(seen), listening=[p for p in ports if _listening(p)])


def test_serve_web_stopped_by_sigint_at_any_stage_leaves_nothing_running():
    """``cosim run --serve-web`` serves the page and the data on 127.0.0.1 while the trial runs and after it
    ends; SIGINT at each stage of its start-up, its trial and its shut-down, with a second process keeping a
    core busy, ends the command, no process it started outlives it and both ports close."""
    import threading

    from procs import Watch, busy_core

    results = {stage: {} for stage in SERVE_WEB_STAGES}
    ports = _free_ports(2 * len(SERVE_WEB_STAGES))
    watch = Watch()
    try:
        with busy_core(90.0):
            threads = [threading.Thread(target=_serve_web_case,
                                        args=(s, tuple(ports[2 * i:2 * i + 2]), watch, results[s]))
                       for i, s in enumerate(SERVE_WEB_STAGES)]
            for t in threads:
                t.start()
            for t in threads:
                t.join()
    finally:
        watch.stop()

    def allowed(stage: str, r: dict) -> set:
        # on a loaded machine the 0.3 s sleep, or the 2 ms poll for the server process, may end after the server
        # is up: judged then as the stage it hit (the URL line was printed before the SIGINT came)
        if stage in ("start-up", "server starting") and "the web viewer is at" in r["stderr"]:
            return SERVE_WEB_STAGES["server up"][1]
        return SERVE_WEB_STAGES[stage][1]

    bad = {f"{stage} ({SERVE_WEB_STAGES[stage][0]})": r for stage, r in results.items()
           if r["code"] not in allowed(stage, r) or r["left"] or r["listening"]}
    assert not bad, bad
    assert results["server starting"]["children"] >= 1  # the SIGINT did come with the server there
    done = results["still serving"]
    assert done["served"] and "Not captured" in done["stdout"], done
    web, grpc = done["ports"]
    assert f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy" in done["stderr"]
