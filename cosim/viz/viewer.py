"""Looking at recordings: Rerun's native viewer, or its web viewer served on 127.0.0.1 (``cosim view``).

``serve_web(path)`` starts the Rerun CLI that ships with rerun-sdk (``python -m rerun --serve-web``) in a
process group of its own, bound to 127.0.0.1 only: an HTTP server for the web viewer (``web_port``) and
a gRPC server (``grpc_port``) that holds the recording, or, without a file, waits for a live run to
send to it (``cosim run --serve-web``). Its log lines go to a debug log file unless ``debug``; the
returned :class:`WebViewer` knows the URL to open and stops the server and everything it started
(the whole process group) on :meth:`WebViewer.stop`.

From another machine, forward both ports over ssh, then open the URL there::

    ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 user@server
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

from cosim.common.errors import UserError

HOST = "127.0.0.1"
WEB_PORT = 9090  #: Rerun's default web-viewer port
GRPC_PORT = 9876  #: Rerun's default gRPC port
START_TIMEOUT_S = 30.0


def rerun_cli() -> list[str]:
    """The Rerun CLI of the installed rerun-sdk (the same version as the recorder's)."""
    return [sys.executable, "-m", "rerun"]


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((HOST, port))
        except OSError:
            return False
    return True


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def _listening(port: int) -> bool:
    try:
        socket.create_connection((HOST, port), timeout=0.5).close()
        return True
    except OSError:
        return False


class WebViewer:
    """A running web-viewer server (see :func:`serve_web`)."""

    def __init__(self, proc: subprocess.Popen, web_port: int, grpc_port: int, log_path: Path | None):
        self.proc = proc
        self.pid = proc.pid
        self.web_port = web_port
        self.grpc_port = grpc_port
        self.log_path = log_path

    @property
    def grpc_url(self) -> str:
        """Where a recording stream sends to (``rr.GrpcSink(url)``) and where the viewer reads from."""
        return f"rerun+http://{HOST}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The page to open in a browser."""
        return f"http://{HOST}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def running(self) -> bool:
        return self.proc.poll() is None

    def wait(self) -> int:
        return self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the server and every process it started (its process group): SIGTERM, then SIGKILL."""
        if self.proc.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                try:
                    os.killpg(self.proc.pid, sig)
                except ProcessLookupError:
                    break
                try:
                    self.proc.wait(timeout=timeout_s)
                    break
                except subprocess.TimeoutExpired:
                    continue
        try:  # children that outlived the leader
            os.killpg(self.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass

    def __enter__(self) -> "WebViewer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def serve_web(path: str | os.PathLike | None = None, *, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT,
              debug: bool = False, key: str = "FILE") -> WebViewer:
    """Serve Rerun's web viewer and the recording ``path`` (or an empty server for a live run) on 127.0.0.1.

    Raises
    ------
    UserError
        For a missing or non-.rrd ``path``, a port in use, or a server that does not come up.
    """
    args = rerun_cli() + ["--serve-web", "--bind", HOST, "--web-viewer-port", str(web_port), "--port", str(grpc_port)]
    if path is not None:
        p = Path(path)
        if not p.is_file():
            raise UserError(f"no such recording: {p}", key=key)
        if p.suffix != ".rrd":
            raise UserError(f"expected a Rerun recording (.rrd), got {p}", key=key)
        args.insert(len(rerun_cli()), str(p.resolve()))
    for flag, port in (("--port", web_port), ("--grpc-port", grpc_port)):
        if not _port_free(port):
            raise UserError(f"port {port} on {HOST} is in use (another viewer?); pick another with {flag}", key=flag)
    log_path = None
    if debug:
        out = None
    else:
        fd, name = tempfile.mkstemp(prefix="cosim-view-", suffix=".log")
        out = os.fdopen(fd, "w")
        log_path = Path(name)
    env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "info"))
    proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT if out is not None else None,
                            stdin=subprocess.DEVNULL, start_new_session=True, env=env)
    if out is not None:
        out.close()
    viewer = WebViewer(proc, web_port, grpc_port, log_path)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not (_listening(web_port) and _listening(grpc_port)):
        if proc.poll() is not None or time.monotonic() > deadline:
            viewer.stop()
            tail = ""
            if log_path is not None and log_path.exists():
                lines = [ln for ln in log_path.read_text(errors="replace").splitlines() if ln.strip()]
                tail = f": {lines[-1][-200:]}" if lines else ""
            raise UserError(f"the Rerun web viewer did not start{tail} (log: {log_path or 'stderr'})", key="--web")
        time.sleep(0.1)
    return viewer


def stop_on_sigterm() -> None:
    """Make SIGTERM (and SIGINT, even where a shell started us with it ignored) end this process like Ctrl-C
    does, with a ``KeyboardInterrupt``, so that the ``finally`` that stops a server always runs."""
    def _raise(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _raise)
    signal.signal(signal.SIGINT, signal.default_int_handler)


def view_native(path: str | os.PathLike, *, debug: bool = False) -> int:
    """Open ``path`` in Rerun's native viewer (needs a display); returns its exit code."""
    from cosim.viz.recorder import check_display

    p = Path(path)
    if not p.is_file():
        raise UserError(f"no such recording: {p}", key="FILE")
    check_display("FILE", f"serve it to a browser instead: cosim view {p} --web (on 127.0.0.1; ssh -L the two "
                          f"ports to look from another machine)")
    out = None if debug else subprocess.DEVNULL
    proc = subprocess.Popen(rerun_cli() + [str(p)], stdout=out, stderr=out, start_new_session=True)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait()
        return 130
