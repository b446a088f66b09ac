"""``cosim run``: one trial from a scenario file (or the built-in default), its summary and recording."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

from cosim.common.atomic import check_writable, write_text
from cosim.common.errors import UserError
from cosim.config.scenario import check_sandbox, load_scenario
from cosim.engine import Runner, format_result
from cosim.study.trial import make_observers, run_trial
from cosim.world.cache import scenario_network


def kernel_counts() -> tuple[int, int]:
    """(compiled, loaded): how many of the numba kernels of cosim's imported modules this process compiled so
    far (numba's cache misses) and how many it loaded from numba's on-disk cache (hits)."""
    if "numba" not in sys.modules:
        return 0, 0
    from numba.core.registry import CPUDispatcher

    compiled = loaded = 0
    seen: set[int] = set()
    for name, module in list(sys.modules.items()):
        if module is None or not (name == "cosim" or name.startswith("cosim.")):
            continue
        for v in list(vars(module).values()):
            if isinstance(v, CPUDispatcher) and id(v) not in seen:
                seen.add(id(v))
                compiled += sum(v.stats.cache_misses.values())
                loaded += sum(v.stats.cache_hits.values())
    return compiled, loaded


class CompileNotice:
    """One line on stderr as soon as numba compiles one of cosim's kernels (the first run after an install,
    or after their source changed: about 40 s), and none when they all load from numba's cache; it watches
    numba's cache misses (beyond those at its start) every ``period_s`` until :meth:`cancel`."""

    def __init__(self, message: str, period_s: float = 0.25):
        self.message = message
        self._done = threading.Event()
        self._before = kernel_counts()[0]
        threading.Thread(target=self._watch, args=(period_s,), name="cosim-compile-notice", daemon=True).start()

    def _watch(self, period_s: float) -> None:
        while not self._done.wait(period_s):
            if kernel_counts()[0] > self._before:
                print(self.message, file=sys.stderr, flush=True)
                return

    def cancel(self) -> None:
        self._done.set()


RUN_COMPILE_NOTICE = ("cosim: compiling kernels, first run only, about a minute (cosim warmup does it ahead; "
                      "later runs load them from numba's cache)")


def main_run(args) -> int:
    for key, v in (("--seed", args.seed), ("--agent-seed", args.agent_seed)):
        if v is not None and v < 0:
            raise UserError(f"must be a non-negative integer, got {v}", key=key)
    sc = load_scenario(args.scenario, args.overrides)
    if getattr(args, "sandbox", False):
        check_sandbox(sc)
    own = make_observers(getattr(args, "observer", None) or (), base_dir=sc.base_dir)  # a bad one: exit 2 now
    if args.summary:
        check_writable(args.summary, key="--summary")
    if args.rrd:
        check_writable(args.rrd, key="--rrd")
    figure = getattr(args, "figure", None)
    if figure:
        if Path(figure).suffix.lower() not in (".png", ".svg", ".pdf"):
            raise UserError("the figure must end in .png, .svg or .pdf", file=figure, key="--figure")
        check_writable(figure, key="--figure")
    trace_file = getattr(args, "trace", None)
    if trace_file:
        if Path(trace_file).suffix.lower() != ".npz":
            raise UserError("the trace must end in .npz (a NumPy archive; see cosim plot --help)", file=trace_file,
                            key="--trace")
        check_writable(trace_file, key="--trace")
    if args.spawn and getattr(args, "serve_web", False):
        raise UserError("--spawn opens the native viewer, --serve-web the web viewer: choose one", key="--serve-web")
    if args.spawn:
        from cosim.viz.recorder import check_display

        check_display()  # before SUMO starts: one line, at once
    net_file = scenario_network(sc)
    with Runner() as runner:
        runner.network(net_file)  # loaded here: a broken net file is one line on stderr, before any other
        if not args.quiet:
            print(f"cosim run: {sc.name} on {net_file.name}, {sc.agents.count} UAVs, planner {sc.planner.kind}, "
                  f"seed {args.seed}", file=sys.stderr)
        # SIGINT ends the trial as "interrupted" (cooperatively inside the loop, see cosim.engine.simulation);
        # installed explicitly: a shell starts a background job with SIGINT ignored
        signal.signal(signal.SIGINT, signal.default_int_handler)
        web = None
        try:
            if getattr(args, "serve_web", False):
                from cosim.viz.viewer import serve_web, stop_on_sigterm

                stop_on_sigterm()
                web = serve_web(None, web_port=args.port, grpc_port=args.grpc_port, debug=args.debug)
                print(f"cosim run: the web viewer is at {web.url} (Ctrl-C stops it)", file=sys.stderr, flush=True)
            return _trial(args, sc, runner, net_file, figure, trace_file, web, own)
        finally:  # whatever ends the command (Ctrl-C at any stage, an error), the server ends with it
            if web is not None:
                web.stop()


def _trial(args, sc, runner: Runner, net_file: Path, figure: str | None, trace_file: str | None, web,
           own=()) -> int:
    """Run the trial, write its outputs and, with a web viewer, serve it until Ctrl-C; the exit code. ``own``: the
    user's observers (``--observer``), after cosim's."""
    rrd = args.rrd
    observers = []
    if web is not None:
        from cosim.viz import RecorderObserver

        observers.append(RecorderObserver(rrd, connect=web.grpc_url))
        rrd = None
    notice = None if args.quiet else CompileNotice(RUN_COMPILE_NOTICE)
    trace = None
    if figure or trace_file:
        from cosim.report.trajectory import TrajectoryTrace

        trace = TrajectoryTrace()
        observers.append(trace)
    observers += list(own)
    try:
        summary = run_trial(sc, args.seed, args.agent_seed, rrd=rrd, spawn=args.spawn, progress=not args.quiet,
                            trial_timeout_s=args.trial_timeout, observers=observers, runner=runner)
    finally:
        if notice is not None:
            notice.cancel()
    interrupted = summary["status"] == "interrupted"
    stop = []  # after the trial, a Ctrl-C (or SIGTERM) stops the server: it no longer interrupts anything
    if web is not None and not interrupted:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.append(signum))
    written = []  # (path, what), said after the result
    if args.rrd and summary["status"] != "failed" and Path(args.rrd).is_file():  # a failed trial writes none
        written.append((args.rrd, "recording"))
    if args.summary:
        written.append((write_text(args.summary, json.dumps(summary, indent=2, allow_nan=False) + "\n",
                                   key="--summary"), "summary"))
    if trace_file and trace is not None and trace.summary is not None:
        written.append((trace.save(trace_file), "trace"))
    if figure and trace is not None and trace.summary is not None:
        from cosim.report.trajectory import plot_trajectories

        written.append((plot_trajectories(runner.network(net_file), trace, figure,
                                          legend=getattr(args, "legend", "below")), "figure"))
    print(format_result(summary, compiled_kernels=kernel_counts()[0]))
    if written:
        print("cosim run: wrote " + ", ".join(f"{p} ({what})" for p, what in written), file=sys.stderr)
    code = 0 if summary["status"] in ("captured", "censored") else 1
    if web is not None and not interrupted:  # a Ctrl-C during the trial stopped it all
        print(f"cosim run: the trial ended; still serving it at {web.url} (Ctrl-C stops the server)",
              file=sys.stderr, flush=True)
        while not stop and web.running():
            time.sleep(0.2)
    return code
