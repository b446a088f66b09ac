"""Command line: ``cosim run | import-osm | sweep | report | plot | view | warmup``.

A :class:`~cosim.errors.UserError` becomes one line on stderr and exit code 2 (``--debug`` shows the
traceback); anything else is a bug and shows its traceback.
"""

from __future__ import annotations

import argparse
import difflib
import re
import signal
import sys
import threading
from pathlib import Path

from cosim import __version__
from cosim.common.errors import UserError


LEGEND_HELP = ("where the trajectory figure's legend goes: below the map (default: the map keeps the figure's width, "
               "for a single-column paper), right of it, inside it, or none")


def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run one search trial",
                       description="Run one search trial. With no scenario, the built-in lab grid.")
    p.add_argument("scenario", nargs="?", help="scenario TOML file (default: built-in lab grid)")
    p.add_argument("--seed", type=int, default=1, help="world seed: target start and turns, SUMO (default 1)")
    p.add_argument("--agent-seed", type=int, default=None, help="cameras, filters, planners (default: --seed)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key, e.g. --set agents.count=4 (repeatable)")
    p.add_argument("--rrd", help="write a Rerun recording to this file")
    p.add_argument("--spawn", action="store_true", help="stream to a live Rerun viewer")
    p.add_argument("--serve-web", action="store_true",
                   help="stream to Rerun's web viewer served on 127.0.0.1 (prints the URL; Ctrl-C stops it)")
    p.add_argument("--port", type=int, default=9090, help="with --serve-web: the web viewer's HTTP port (9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="with --serve-web: the data (gRPC) port (9876)")
    p.add_argument("--summary", help="write the summary JSON to this file")
    p.add_argument("--figure", help="draw the trajectories (map, target, UAVs, detections) into this .png/.svg/.pdf")
    p.add_argument("--legend", choices=("below", "right", "inside", "none"), default="below", help=LEGEND_HELP)
    p.add_argument("--trace", help="write the trial's trace (positions per camera frame, detections, final belief) "
                                   "into this .npz, for cosim plot")
    p.add_argument("--trial-timeout", type=float, default=None, metavar="SECONDS",
                   help="stop the trial after this much wall-clock time")
    p.add_argument("--observer", action="append", default=[], metavar="MODULE:ATTR",
                   help="an Observer of your own watching the trial (imported as planner.kind = 'module:attr' is: the "
                        "scenario's folder, the current folder, sys.path; repeatable; docs/api.md)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.add_argument("--sandbox", action="store_true",
                   help="refuse scenario paths outside the scenario's folder and the cache folder")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args) -> int:
    from cosim.cli.run import main_run

    return main_run(args)


def _add_import(sub) -> None:
    p = sub.add_parser("import-osm", help="import an OpenStreetMap city into a SUMO network",
                       description="Import OSM data (a file, a bounding box from Overpass, or a recipe) "
                                   "into a clean SUMO network in the cache folder.")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--recipe", help="a network recipe TOML (networks/*.toml)")
    src.add_argument("--osm", help="an OSM XML file (.osm, .osm.xml, .osm.gz, .osm.bz2)")
    src.add_argument("--bbox", help="download this bounding box: south,west,north,east in degrees")
    p.add_argument("--crop", dest="crop_bbox", help="with --osm: crop to south,west,north,east")
    p.add_argument("--margin", type=float, default=None, metavar="METRES",
                   help="the crop (or --bbox) box is the search area; build the network over it plus this margin "
                        "so one-way streets cut at its border keep their loops (a recipe's margin_m)")
    p.add_argument("--name", help="network name (file NAME.net.xml in the cache)")
    p.add_argument("--out", help="output folder (default: the cache folder)")
    p.add_argument("--overpass-url", default=None, help="Overpass API endpoint for --bbox")
    p.add_argument("--timeout", type=float, default=120.0, help="download timeout, seconds")
    p.add_argument("--max-mb", type=float, default=64.0, help="download size cap, MB")
    p.add_argument("--lefthand", action="store_true", help="left-hand traffic")
    p.add_argument("--keep-tls", action="store_true",
                   help="keep OSM's traffic lights (netconvert --tls.guess-signals: signal nodes around a junction "
                        "become its light; default: discard them)")
    p.add_argument("--guess-tls", action="store_true",
                   help="let netconvert guess traffic lights from the road layout (--tls.guess: junctions whose "
                        "incoming lanes x speed limits sum to at least --tls-threshold and no road faster than "
                        "79 km/h), for extracts without signal tags")
    p.add_argument("--tls-threshold", type=float, default=None, metavar="MPS",
                   help="with --guess-tls: the least sum of lanes x speed limit (m/s) over a junction's incoming "
                        "roads (netconvert's default 69.44 m/s; 27.7 puts a light on every crossing of two "
                        "one-lane 50 km/h streets)")
    p.add_argument("--typemap", action="append", default=None, metavar="NAME",
                   help="an extra netconvert typemap (a file, or a name in SUMO's data/typemap, e.g. "
                        "osmNetconvertUrbanDe.typ.xml: 50 km/h on roads without maxspeed); repeatable, after the "
                        "default osmNetconvert.typ.xml (or the recipe's)")
    p.add_argument("--no-buildings", action="store_true",
                   help="skip the building footprints and heights (NAME.buildings.npz, for camera.occlusion and "
                        "comms.model = \"obstacle\")")
    p.set_defaults(func=_cmd_import)


def _cmd_import(args) -> int:
    from cosim.cli.import_osm import main_import

    return main_import(args)


def _add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="run a Monte Carlo study (resumable)",
                       usage="%(prog)s SWEEP.toml --db DB [options]\n"
                             "       %(prog)s SWEEP.toml --show CONFIG K [--db DB]\n"
                             "       %(prog)s --db DB --export FILE [SWEEP.toml]",
                       description="Run (or resume) a Monte Carlo study: every configuration of a sweep file "
                                   "times its trials, in worker processes or on a Dask cluster, into an SQLite "
                                   "results store; rows already stored are skipped. Also prints the cosim run "
                                   "command of one row (--show) or exports the store (--export). See "
                                   "docs/sweeps.md.")
    p.add_argument("sweep", nargs="?", metavar="SWEEP.toml",
                   help="the sweep file: needed to run and for --show (--export needs only --db)")
    p.add_argument("--db", help="the SQLite results store (created if missing; a run resumes into it)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario key in every configuration, e.g. --set network.name=dallas_downtown")
    p.add_argument("--scheduler", help="address of a Dask scheduler (tcp://host:8786)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: cores)")
    p.add_argument("--trial-timeout", type=float, default=None, metavar="SECONDS",
                   help="stop a trial after this much wall-clock time (stored with status timeout)")
    p.add_argument("--observer", action="append", default=[], metavar="MODULE:ATTR",
                   help="an Observer of your own, one per trial in the workers (the sweep file's folder, the current "
                        "folder, sys.path; repeatable); it cannot change the results, so the store does not record it")
    p.add_argument("--show", nargs=2, metavar=("CONFIG", "K"),
                   help="print the cosim run command of configuration CONFIG's trial K (needs the sweep file)")
    p.add_argument("--export", metavar="FILE", help="write the store to a .csv or .parquet file")
    p.add_argument("--force", action="store_true", help="use a DB made by another sweep file")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no closing summary line")
    p.set_defaults(func=_cmd_sweep)


def _cmd_sweep(args) -> int:
    from cosim.cli.sweep import main_sweep

    return main_sweep(args)


def _add_report(sub) -> None:
    p = sub.add_parser("report", help="figures and tables from a sweep's results store",
                       description="Statistics, figures and tables of a sweep's results store: with --out DIR the "
                                   "full report (report.md, box plots, Kaplan-Meier curves, the Fig. 8 matrix), "
                                   "with --compare A B one paired comparison printed. See docs/sweeps.md.")
    p.add_argument("db", help="SQLite results store")
    p.add_argument("--out", help="output folder (the full report)")
    p.add_argument("--compare", nargs=2, metavar=("A", "B"),
                   help="print the paired comparison of configuration A against B (no --out needed)")
    p.add_argument("--metric", default="time", metavar="METRIC",
                   help="the per-trial measure compared by --compare (and with --out --baseline by the track "
                        "measures' heat map): time (to acquisition, the default), or in track-mode trials custody "
                        "(track.custody), lost_time (track.lost_s), losses (track.losses), reacquire (the mean of "
                        "track.reacquire_s) or error (track.error_m.best.median)")
    p.add_argument("--test", choices=("auto", "signed-rank", "rank-sum"), default="auto",
                   help="the Fig. 8 matrix's test: signed-rank on the paired trials when they pair up (auto)")
    p.add_argument("--trajectories", type=int, default=0, metavar="K",
                   help="with --out: re-run the K slowest trials of each configuration from their stored seeds and "
                        "draw their trajectories into OUT/trajectories/")
    p.add_argument("--legend", choices=("below", "right", "inside", "none"), default="below",
                   help="with --trajectories: " + LEGEND_HELP)
    p.add_argument("--baseline", metavar="KEY=VALUE",
                   help="with --out: every configuration against the one of its group (equal in every other key "
                        "that varies) with KEY = VALUE, e.g. comms.fusion=none: paired HL shifts and Holm-corrected "
                        "signed-rank tests (baseline.csv, baseline_heatmap.png)")
    p.add_argument("--across", metavar="KEY", help="with --baseline: the heat map's columns, e.g. target.max_speed_mps")
    p.add_argument("--best-by", metavar="KEY[,KEY]",
                   help="with --baseline: per context (these keys' values) the best configuration without the "
                        "baseline value against the best with it (best.csv, best_vs_best.png)")
    p.add_argument("--exclude", action="append", default=[], metavar="KEY=VALUE",
                   help="with --best-by: leave configurations with KEY = VALUE out of the candidates (repeatable)")
    p.add_argument("--reference", action="append", default=[], metavar="KEY=VALUE",
                   help="with --best-by: the configuration matching every such pair is compared with both bests "
                        "(repeatable, e.g. the paper's team)")
    p.set_defaults(func=_cmd_report)


def _cmd_report(args) -> int:
    from cosim.cli.report import main_report

    return main_report(args)


def _add_warmup(sub) -> None:
    p = sub.add_parser("warmup", help="compile the numerical kernels now (the first run does it otherwise)",
                       description="Compile (numba) every kernel of the simulation loop, the eig planner and the "
                                   "line-of-sight tests on the built-in lab grid, so that the first cosim run starts "
                                   "at once. Kernels are cached beside the installed package; run this once after an "
                                   "install.")
    p.set_defaults(func=_cmd_warmup)


def _cmd_warmup(args) -> int:
    import time

    from cosim.cli.run import CompileNotice, kernel_counts

    t0 = time.perf_counter()
    notice = CompileNotice("cosim warmup: compiling kernels (first run after an install, about a minute) ...")
    try:
        from cosim.engine.build import compile_kernels
        from cosim.planning.eig import compile_kernels as compile_eig
        from cosim.world.buildings import compile_kernels as compile_buildings
        from cosim.world.cache import resolve_network
        from cosim.world.network import load_network

        net = load_network(resolve_network("lab_grid"))
        compile_kernels(net, belief_worker=True, parallel=True)
        compile_eig(net)
        compile_buildings(net)
    finally:
        notice.cancel()
    compiled, loaded = kernel_counts()
    how = (f"{compiled} compiled and cached for later runs, {loaded} loaded from numba's cache" if compiled
           else f"all {loaded} loaded from numba's cache")
    print(f"cosim warmup: kernels ready in {time.perf_counter() - t0:.1f} s ({how})")
    return 0


def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="draw a trial's trajectories from its trace (cosim run --trace)",
                       description="Draw a trial's trajectory figure (roads, target and UAV tracks, footprints at "
                                   "detections, false positives, the acquisition point) from a cosim run --trace file.")
    p.add_argument("trace", help="a trace file (.npz) from cosim run --trace")
    p.add_argument("--out", required=True, help="the figure: .png, .svg or .pdf")
    p.add_argument("--belief", action="store_true", help="colour the roads by the team's final belief")
    p.add_argument("--legend", choices=("below", "right", "inside", "none"), default="below", help=LEGEND_HELP)
    p.set_defaults(func=_cmd_plot)


def _cmd_plot(args) -> int:
    from cosim.report.trajectory import TrajectoryTrace, plot_trajectories
    from cosim.world.network import load_network

    trace = Path(args.trace)
    if trace.is_file():  # a trace is a NumPy .npz, which is a zip archive: anything else gets numpy's pickle advice
        with open(trace, "rb") as f:
            if f.read(4) != b"PK\x03\x04":
                raise UserError("not a cosim trace: a trace is the .npz file that cosim run --trace FILE.npz writes",
                                file=args.trace, key="TRACE")
    tr = TrajectoryTrace.load(args.trace)
    if Path(args.out).suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UserError("the figure must end in .png, .svg or .pdf", file=args.out, key="--out")
    if not Path(tr.net_path).is_file():
        raise UserError(f"the trace's network {tr.net_path} is not there any more (import it again)",
                        file=args.trace, key="TRACE")
    out = plot_trajectories(load_network(tr.net_path), tr, args.out, belief=args.belief, key="--out", legend=args.legend)
    print(f"cosim plot: {out}")
    return 0


def _add_view(sub) -> None:
    p = sub.add_parser("view", help="open a recording (.rrd) in Rerun's viewer, native or in a browser",
                       description="Open a recording in Rerun's native viewer (needs a display), or with --web "
                                   "serve Rerun's web viewer and the recording on 127.0.0.1 and print the URL. "
                                   "From another machine: ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 "
                                   "user@host, then open the URL there.")
    p.add_argument("file", nargs="?", help="a recording from cosim run --rrd (with --web it may be left out: "
                                           "an empty viewer that waits for cosim run --serve-web data)")
    p.add_argument("--web", action="store_true", help="serve the web viewer on 127.0.0.1 instead")
    p.add_argument("--port", type=int, default=9090, help="the web viewer's HTTP port (9090)")
    p.add_argument("--grpc-port", type=int, default=9876, help="the data (gRPC) port (9876)")
    p.set_defaults(func=_cmd_view)


def _cmd_view(args) -> int:
    from cosim.viz.viewer import serve_web, stop_on_sigterm, view_native

    stop_on_sigterm()
    if not args.web:
        if args.file is None:
            raise UserError("give a recording to open (or --web for an empty web viewer)", key="FILE")
        return view_native(args.file, debug=args.debug)
    viewer = serve_web(args.file, web_port=args.port, grpc_port=args.grpc_port, debug=args.debug)
    try:
        print(f"cosim view: serving {args.file or 'an empty viewer'} at {viewer.url}", flush=True)
        print(f"cosim view: server pid {viewer.pid}; Ctrl-C stops it; from another machine forward both ports: "
              f"ssh -L {args.port}:127.0.0.1:{args.port} -L {args.grpc_port}:127.0.0.1:{args.grpc_port} user@host",
              file=sys.stderr, flush=True)
        rc = viewer.wait()
        tail = viewer.log_tail()
    except KeyboardInterrupt:
        print("cosim view: stopped", file=sys.stderr)
        return 0
    finally:
        viewer.stop()
    print(f"cosim view: the Rerun server ended by itself (exit code {rc}){': ' + tail if tail else ''}",
          file=sys.stderr)
    return 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cosim", description="cosim: UAVs search a SUMO city for a moving car. "
                                     "One trial (run), real cities (import-osm), Monte Carlo studies (sweep, "
                                     "report), figures (plot), recordings (view), kernels compiled ahead (warmup).")
    parser.add_argument("--version", action="version", version=f"cosim {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks of user errors")
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_import(sub)
    _add_sweep(sub)
    _add_report(sub)
    _add_plot(sub)
    _add_view(sub)
    _add_warmup(sub)
    parser.commands = sub.choices  # each command's own parser, by name (for its error messages)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if threading.current_thread() is threading.main_thread():
        # A shell starts a background job (`cosim sweep ... &` in a script) with SIGINT ignored, and Python then
        # installs no handler of its own: kill -INT did nothing. cosim relies on Ctrl-C (an interrupted trial,
        # a sweep that stops its worker processes, a server stopped), so it installs the handler itself.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    parser = build_parser()
    # allow --debug after the sub-command too
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    args, extra = parser.parse_known_args(argv)
    if extra:  # said by the command's own parser (its usage), not the top level's
        sub = parser.commands[args.command]
        known = sorted(set(re.findall(r"(?<![\w-])--?[A-Za-z][\w-]*", sub.format_help())))
        near = difflib.get_close_matches(extra[0].split("=")[0], known, n=1) if extra[0].startswith("-") else []
        sub.error(f"unrecognized arguments: {' '.join(extra)}" + (f" (did you mean {near[0]}?)" if near else ""))
    args.debug = debug
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        if debug:
            raise
        print(f"cosim: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cosim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
