"""Looking at recordings: Rerun's native viewer, or its web viewer served on 127.0.0.1 (``cosim view``).

``serve_web(path)`` starts the Rerun CLI binary that ships with rerun-sdk as a server bound to 127.0.0.1 only:
an HTTP server for the web viewer (``web_port``) and a gRPC server (``grpc_port``) that holds the data. The
server is started *empty*; a recording file is then sent to it over gRPC by this process (a client that loads
the file with Rerun's own importer), and a live run (``cosim run --serve-web``) sends to it the same way.

Choices, measured with rerun-sdk 0.46.1, the CLI's spin seen again with 0.47.0 (README, "Looking at a run on a
machine without a display"):

- The CLI given the file itself (``rerun FILE --serve-web``, or the file on its stdin) keeps one of its threads
  spinning at 90-100 % of a core for as long as it serves, with no browser connected; the same server started
  empty and sent the file over gRPC idles (0.0 % over 10 s). Rerun's in-process SDK servers
  (``rr.serve_grpc`` + ``rr.serve_web_viewer``) idle too (0.7 %), but bind every interface (0.0.0.0) with no
  option to narrow them: not what a viewer of your recordings should do on a shared machine.
- Rerun's web viewer shows an analytics notice on its first visit, over the top right of the page, where our
  layout puts the map; the page takes its analytics mode from the serving process's Rerun analytics config
  (``rerun analytics disable`` writes it). The server runs with ``XDG_CONFIG_HOME`` pointing at a config of
  our own with analytics off (in the cosim cache folder), so the served viewer collects nothing and shows no
  notice; your own ``~/.config/rerun`` is not touched.
- The server ends with this process however it ends: it runs in a session of its own (a Ctrl-C in the
  terminal reaches only cosim, which stops it: :meth:`WebViewer.stop`), and on Linux the kernel kills it when
  the process that started it dies, even by SIGKILL (``PR_SET_PDEATHSIG``). Its log lines go to an anonymous
  temporary file (nothing is left in the temporary folder, even after a crash) unless ``debug``.

- A recording is checked before anything is served or opened (:func:`check_recording`, a few milliseconds: its
  header, its footer, or without a footer the message lengths, and the recordings Rerun's ``RrdReader`` lists):
  a file that is not a recording, is empty or truncated is one line naming the file and what is wrong. Rerun's
  own log lines of this process (its importer, its reader) go to an anonymous temporary file unless ``debug``.

From another machine, forward both ports over ssh, then open the URL there::

    ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 user@server
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import IO, Iterator
from urllib.parse import quote

from cosim.common.atomic import write_text
from cosim.common.errors import UserError

HOST = "127.0.0.1"
WEB_PORT = 9090  #: Rerun's default web-viewer port
GRPC_PORT = 9876  #: Rerun's default gRPC port
START_TIMEOUT_S = 30.0
LOAD_TIMEOUT_S = 600.0  #: at most this long to send a recording file to the server
#: the gRPC server keeps this much data for viewers that connect late (Rerun's default), or 4x the file
SERVER_MEMORY_MIB = 1024


def rerun_binary() -> str:
    """The Rerun CLI binary of the installed rerun-sdk (the same version as the recorder's), or
    ``RERUN_CLI_PATH`` as rerun-sdk's own ``rerun`` script honours it."""
    if os.environ.get("RERUN_CLI_PATH"):
        return os.environ["RERUN_CLI_PATH"]
    import rerun_cli  # the package of the rerun-sdk wheel that holds the binary

    return str(Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun"))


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


@contextlib.contextmanager
def deferred_interrupts(reraise: bool = True) -> Iterator[None]:
    """Hold SIGINT and SIGTERM back while the block runs (in the main thread; elsewhere do nothing) and raise
    ``KeyboardInterrupt`` at its end if one came (unless not ``reraise``): for steps that must not be cut in
    two, such as starting a process and taking ownership of it, or stopping one."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: got.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
        if got and reraise:
            raise KeyboardInterrupt


def _die_with_parent():
    """A ``preexec_fn`` that has the kernel kill the child when this process dies (Linux), or None."""
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    prctl = ctypes.CDLL(None, use_errno=True).prctl
    parent = os.getpid()

    def setup() -> None:  # runs in the child between fork and exec: nothing but two system calls
        prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died before the line above: do not run on alone
            os._exit(1)

    return setup


def analytics_off_config() -> Path:
    """A folder for ``XDG_CONFIG_HOME`` whose ``rerun/analytics.json`` turns Rerun's analytics off (in the
    cosim cache folder; written once)."""
    from cosim.world.cache import cache_dir

    home = cache_dir() / "rerun-config"
    path = home / "rerun" / "analytics.json"
    config = {"analytics_enabled": False, "analytics_id": "cosim-served-viewer", "metadata": {},
              "config_file_path": str(path), "data_dir_path": str(home / "rerun-data")}
    try:
        if json.loads(path.read_text()) == config:
            return home
    except (OSError, ValueError):
        pass
    write_text(path, json.dumps(config) + "\n")
    return home


#: the first bytes of an .rrd file (Rerun's "RRF2" encoding, since Rerun 0.16) and the last of one with a footer
RRD_MAGIC = b"RRF2"
RRD_FOOTER_MAGIC = b"RRF2FOOT"


@contextlib.contextmanager
def rerun_logs_hidden(debug: bool = False) -> Iterator[None]:
    """Keep what Rerun's native code logs in this process (to file descriptor 2) and its Python warnings off the
    terminal while the block runs: into an anonymous temporary file (``debug``: shown as they come)."""
    if debug:
        yield
        return
    import warnings

    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with tempfile.TemporaryFile() as sink, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            os.dup2(sink.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)


def _truncation(path: Path, size: int) -> str | None:
    """For an .rrd file without a footer: where it is cut, if its last message runs past its end (the file is a
    stream header, then messages of a 16-byte header — kind, length: little-endian u64 — and a body; streams may
    follow each other), else None."""
    with open(path, "rb") as f:
        i = 12
        while i + 16 <= size:
            f.seek(i)
            head = f.read(16)
            if head[:4] == RRD_MAGIC:  # the header of a stream that follows
                i += 12
                continue
            n = int.from_bytes(head[8:16], "little")
            if i + 16 + n > size:
                return f"its last message (at byte {i}) needs {i + 16 + n - size} bytes more than the file holds"
            i += 16 + n
        if i != size:
            return f"it ends {size - i} bytes into a message header"
    return None


def check_recording(path: str | os.PathLike, *, key: str | None = None, debug: bool = False) -> Path:
    """``path`` if it is a Rerun recording the viewer can show, else a :class:`UserError` naming the file and what
    is wrong with it: missing, not a recording, empty, truncated (no footer and a last message cut short), or
    holding no recording (a header only, or only a blueprint). Reads the header, the footer (or, without one,
    the 16-byte message headers) and the list of recordings that Rerun's ``RrdReader`` gives (from the footer's
    manifest): milliseconds, whatever the file's size. Rerun's own messages go nowhere unless ``debug``."""
    p = Path(path)
    if not p.is_file():
        raise UserError("no such recording" + (" (a folder)" if p.is_dir() else ""), file=str(p), key=key)
    size = p.stat().st_size
    if size == 0:
        raise UserError("an empty file (0 bytes), not a recording", file=str(p), key=key)
    with open(p, "rb") as f:
        head = f.read(12)
        f.seek(max(0, size - 12))
        tail = f.read(12)
    if head[:4] != RRD_MAGIC:
        raise UserError(f"not a Rerun recording: an .rrd file starts with the bytes RRF2, this one with {head[:4]!r}",
                        file=str(p), key=key)
    if len(head) < 12:
        raise UserError(f"truncated: {size} bytes, not even a Rerun file header (12 bytes)", file=str(p), key=key)
    has_footer = tail[:8] == RRD_FOOTER_MAGIC
    if not has_footer:
        cut = _truncation(p, size)
        if cut is not None:
            raise UserError(f"truncated ({size} bytes, no footer): {cut} (an interrupted copy or write?)",
                            file=str(p), key=key)
    try:
        from rerun.chunk import RrdReader

        with rerun_logs_hidden(debug):
            recordings = RrdReader(str(p)).recordings()
    except Exception as exc:  # noqa: BLE001 - Rerun's reader says why it cannot read the file
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(f"not a readable Rerun recording: {first}", file=str(p), key=key) from None
    if not recordings:
        raise UserError(f"holds no recording ({size} bytes: a file header{' and a blueprint' if size > 12 else ''} "
                        "only)", file=str(p), key=key)
    return p


def _store_of(path: Path) -> tuple[str, str] | None:
    """(application id, recording id) of the first recording in an ``.rrd`` file, from its first messages, or
    None when the file does not look as expected (the file is then sent under a fresh recording id, and the
    viewer lists one empty recording beside it).

    The file is ``RRF2``, 8 bytes of version and options, then messages of a 16-byte header (kind, length:
    little-endian u64) and a protobuf body; kind 1 is ``SetStoreInfo``, whose field 2 (``StoreInfo``) holds
    field 2 (``StoreId``): field 1 its kind (1: a recording), 2 the recording id, 3 the application id (in
    its field 1)."""

    def fields(buf: bytes):
        i = 0
        while i < len(buf):
            key, i = varint(buf, i)
            wire = key & 7
            if wire == 0:
                value, i = varint(buf, i)
            elif wire == 2:
                n, i = varint(buf, i)
                value, i = buf[i:i + n], i + n
            elif wire in (1, 5):
                value, i = None, i + (8 if wire == 1 else 4)
            else:
                raise ValueError(wire)
            yield key >> 3, value

    def varint(buf: bytes, i: int) -> tuple[int, int]:
        shift = value = 0
        while True:
            b = buf[i]
            value |= (b & 0x7F) << shift
            i += 1
            if b < 0x80:
                return value, i
            shift += 7

    def field(buf, number):
        return next((v for k, v in fields(buf) if k == number), None)

    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
        if head[:4] != b"RRF2":
            return None
        i = 12
        while i + 16 <= len(head):
            kind, n = int.from_bytes(head[i:i + 8], "little"), int.from_bytes(head[i + 8:i + 16], "little")
            body = head[i + 16:i + 16 + n]
            i += 16 + n
            if kind != 1 or len(body) < n:
                continue
            store = field(field(body, 2), 2)
            if store is not None and field(store, 1) == 1:
                return field(field(store, 3), 1).decode(), field(store, 2).decode()
    except (OSError, ValueError, IndexError, TypeError, AttributeError, UnicodeDecodeError):
        pass
    return None


class WebViewer:
    """A running web-viewer server (see :func:`serve_web`)."""

    def __init__(self, proc: subprocess.Popen, web_port: int, grpc_port: int, log: IO[bytes] | None):
        self.proc = proc
        self.pid = proc.pid
        self.web_port = web_port
        self.grpc_port = grpc_port
        self._log = log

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

    def log_tail(self) -> str:
        """The server's last log line (empty with ``debug``, where its log goes to stderr)."""
        if self._log is None or self._log.closed:
            return ""
        self._log.seek(0)
        lines = [ln for ln in self._log.read().decode(errors="replace").splitlines() if ln.strip()]
        return lines[-1][-200:] if lines else ""

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the server and every process it started (its process group): SIGTERM, then SIGKILL. A Ctrl-C
        while it stops changes nothing: it is stopping already."""
        with deferred_interrupts(reraise=False):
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
            if self._log is not None:
                self._log.close()

    def load(self, path: str | os.PathLike) -> None:
        """Send the recording ``path`` to the server (Rerun's importer, over gRPC), under the file's own
        application and recording ids, and wait until it is sent."""
        import rerun as rr

        app, recording = _store_of(Path(path)) or ("cosim", None)
        rec = rr.RecordingStream(app, recording_id=recording, send_properties=False)
        rec.connect_grpc(self.grpc_url)
        try:
            rr.log_file_from_path(path, recording=rec)
            rec.flush(timeout_sec=LOAD_TIMEOUT_S)
        finally:
            rec.disconnect()

    def __enter__(self) -> "WebViewer":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def serve_web(path: str | os.PathLike | None = None, *, web_port: int = WEB_PORT, grpc_port: int = GRPC_PORT,
              debug: bool = False) -> WebViewer:
    """Serve Rerun's web viewer and the recording ``path`` (or an empty server for a live run) on 127.0.0.1.

    Call it from the main thread: on Linux the server dies with the thread that started it.

    Raises
    ------
    UserError
        For a ``path`` that is missing, not named .rrd or not a whole recording (:func:`check_recording`), a port
        in use, or a server that does not come up.
    """
    p = None
    if path is not None:
        p = Path(path)
        if p.is_file() and p.suffix != ".rrd":
            raise UserError("expected a Rerun recording (.rrd)", file=str(p))
        p = check_recording(p, debug=debug)
    for flag, port in (("--port", web_port), ("--grpc-port", grpc_port)):
        if not _port_free(port):
            raise UserError(f"port {port} on {HOST} is in use (another viewer?); pick another with {flag}", key=flag)
    memory_mib = max(SERVER_MEMORY_MIB, 4 * (p.stat().st_size >> 20)) if p is not None else SERVER_MEMORY_MIB
    args = [rerun_binary(), "--serve-web", "--bind", HOST, "--web-viewer-port", str(web_port), "--port",
            str(grpc_port), "--server-memory-limit", f"{memory_mib}MiB"]
    env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "info"), XDG_CONFIG_HOME=str(analytics_off_config()))
    log = None if debug else tempfile.TemporaryFile()  # anonymous: gone with the last descriptor, however we end
    viewer = None
    try:
        with deferred_interrupts():  # a Ctrl-C cannot come between the start of the server and its owner
            try:
                proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=log,
                                        stderr=subprocess.STDOUT if log is not None else None,
                                        start_new_session=True, env=env, preexec_fn=_die_with_parent())
            except OSError as exc:
                fix = "check RERUN_CLI_PATH" if os.environ.get("RERUN_CLI_PATH") else "reinstall rerun-sdk"
                raise UserError(f"cannot start the Rerun CLI {args[0]} ({exc.strerror or exc}); {fix}",
                                key="--web") from None
            viewer = WebViewer(proc, web_port, grpc_port, log)
        deadline = time.monotonic() + START_TIMEOUT_S
        while not (_listening(web_port) and _listening(grpc_port)):
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = viewer.log_tail()
                raise UserError(f"the Rerun web viewer did not start{': ' + tail if tail else ''}"
                                f"{'' if debug else ' (--debug shows its log)'}", key="--web")
            time.sleep(0.05)
        if p is not None:
            with rerun_logs_hidden(debug):  # Rerun's importer logs in this process
                viewer.load(p.resolve())
        return viewer
    except BaseException:
        if viewer is not None:
            viewer.stop()
        elif log is not None:
            log.close()
        raise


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

    p = check_recording(path, debug=debug)
    try:
        check_display(None, f"serve it to a browser instead: cosim view {p} --web (on 127.0.0.1; ssh -L the two "
                            f"ports to look from another machine)")
    except UserError as exc:
        raise UserError(exc.message, file=str(p)) from None
    out = None if debug else subprocess.DEVNULL
    with deferred_interrupts():
        proc = subprocess.Popen([rerun_binary(), str(p)], stdout=out, stderr=out, start_new_session=True,
                                preexec_fn=_die_with_parent())
    try:
        return proc.wait()
    except KeyboardInterrupt:
        with deferred_interrupts(reraise=False):
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait()
        return 130
