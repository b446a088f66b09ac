"""``cosim run``: one trial from a scenario file (or the built-in default), its summary and recording."""

from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

from cosim.common.atomic import prepare_parent, write_text
from cosim.common.errors import UserError
from cosim.config.scenario import check_sandbox, load_scenario
from cosim.engine import Observer, format_result
from cosim.study.trial import run_trial
from cosim.world.cache import scenario_network


class SlowStartNotice(Observer):
    """One line on stderr when setting a trial up takes longer than ``after_s``: the first run after an
    install compiles the numerical kernels (about 20 s; numba caches them for later runs)."""

    def __init__(self, after_s: float = 3.0):
        self._timer = threading.Timer(after_s, self._say)
        self._timer.daemon = True
        self._timer.start()

    @staticmethod
    def _say() -> None:
        print("cosim: compiling kernels, first run only, ~40 s (cosim warmup does it ahead; later runs load them "
              "from numba's cache)", file=sys.stderr, flush=True)

    def on_start(self, sim) -> None:
        self.cancel()

    def cancel(self) -> None:
        self._timer.cancel()


def main_run(args) -> int:
    for key, v in (("--seed", args.seed), ("--agent-seed", args.agent_seed)):
        if v is not None and v < 0:
            raise UserError(f"must be a non-negative integer, got {v}", key=key)
    sc = load_scenario(args.scenario, args.overrides)
    if getattr(args, "sandbox", False):
        check_sandbox(sc)
    if args.summary:
        prepare_parent(args.summary, key="--summary")
    if args.rrd:
        prepare_parent(args.rrd, key="--rrd")
    figure = getattr(args, "figure", None)
    if figure:
        if Path(figure).suffix.lower() not in (".png", ".svg", ".pdf"):
            raise UserError("the figure must end in .png, .svg or .pdf", file=figure, key="--figure")
        prepare_parent(figure, key="--figure")
    trace_file = getattr(args, "trace", None)
    if trace_file:
        if Path(trace_file).suffix.lower() != ".npz":
            raise UserError("the trace must end in .npz (a NumPy archive; see cosim plot --help)", file=trace_file,
                            key="--trace")
        prepare_parent(trace_file, key="--trace")
    if args.spawn and getattr(args, "serve_web", False):
        raise UserError("--spawn opens the native viewer, --serve-web the web viewer: choose one", key="--serve-web")
    if args.spawn:
        from cosim.viz.recorder import check_display

        check_display()  # before SUMO starts: one line, at once
    net_file = scenario_network(sc)
    if not args.quiet:
        print(f"cosim run: {sc.name} on {net_file.name}, {sc.agents.count} UAVs, planner {sc.planner.kind}, "
              f"seed {args.seed}", file=sys.stderr)
    # SIGINT ends the trial as "interrupted" (cooperatively inside the loop, see cosim.engine.simulation)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    web = None
    try:
        if getattr(args, "serve_web", False):
            from cosim.viz.viewer import serve_web, stop_on_sigterm

            stop_on_sigterm()
            web = serve_web(None, web_port=args.port, grpc_port=args.grpc_port, debug=args.debug)
            print(f"cosim run: the web viewer is at {web.url} (Ctrl-C stops it)", file=sys.stderr, flush=True)
        return _trial(args, sc, net_file, figure, trace_file, web)
    finally:  # whatever ends the command (Ctrl-C at any stage, an error), the server ends with it
        if web is not None:
            web.stop()


def _trial(args, sc, net_file: Path, figure: str | None, trace_file: str | None, web) -> int:
    """Run the trial, write its outputs and, with a web viewer, serve it until Ctrl-C; the exit code."""
    rrd = args.rrd
    observers = []
    if web is not None:
        from cosim.viz import RecorderObserver

        observers.append(RecorderObserver(rrd, connect=web.grpc_url))
        rrd = None
    notice = [] if args.quiet else [SlowStartNotice()]
    observers += notice
    trace = None
    if figure or trace_file:
        from cosim.report.trajectory import TrajectoryTrace

        trace = TrajectoryTrace()
        observers.append(trace)
    try:
        summary = run_trial(sc, args.seed, args.agent_seed, rrd=rrd, spawn=args.spawn,
                            progress=not args.quiet, trial_timeout_s=args.trial_timeout, observers=observers)
    finally:
        for o in notice:
            o.cancel()
    interrupted = summary["status"] == "interrupted"
    stop = []  # after the trial, a Ctrl-C (or SIGTERM) stops the server: it no longer interrupts anything
    if web is not None and not interrupted:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda signum, frame: stop.append(signum))
    if args.summary:
        write_text(args.summary, json.dumps(summary, indent=2, allow_nan=False) + "\n", key="--summary")
    if trace_file and trace is not None and trace.summary is not None:
        trace.save(trace_file)
    if figure and trace is not None and trace.summary is not None:
        from cosim.report.trajectory import plot_trajectories
        from cosim.world.network import load_network

        plot_trajectories(load_network(net_file), trace, figure)
    print(format_result(summary))
    code = 0 if summary["status"] in ("captured", "censored") else 1
    if web is not None and not interrupted:  # a Ctrl-C during the trial stopped it all
        print(f"cosim run: the trial ended; still serving it at {web.url} (Ctrl-C stops the server)",
              file=sys.stderr, flush=True)
        while not stop and web.running():
            time.sleep(0.2)
    return code
