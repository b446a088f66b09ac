"""A trial's trajectories as a static figure for papers: the map, the target's track, the UAVs' tracks,
footprints at detections, false positives, the acquisition point and optionally the final belief
(``cosim run --figure trial.png``, ``cosim plot TRACE --out trial.png``, ``cosim report DB --trajectories K``).

The trace file (``cosim run --trace trial.npz``) is a compressed NumPy archive, one row per camera frame:

    t (F,)                 frame times, s (row 0: the start)
    target_xy (F, 2)       the target, network metres
    uav_xy (F, U, 2)       the UAVs (footprint centres)
    hits (D, 7)            detections: frame row, UAV, x, y, yaw (rad), half along, half across (m)
    hit_true (D,)          the target was in that footprint (else a false positive)
    final_pmf (E,)         the team's mean edge pmf at the end (empty without filters)
    summary_json ()        the trial's summary (JSON text); net_path (): the network file it ran on
    buildings_path ()      the buildings file the trial used (camera occlusion or the obstacle radio), or ""

The figure draws the roads (grey, or by the final belief on a grey scale), the buildings when the trial used
them, and the tracks in colour: the target's as a wide translucent band under the UAVs', the UAVs' as thin
lines with a white outline on top of it, each drawn 1.8 points beside the next (along both axes, so on a street of
any direction), so that a UAV flying after the target, or two UAVs on one street, stay visible side by side instead of one
line hiding the other. The belief's colour range is the 2-98 % quantiles of the edges that hold mass (log scale;
lower and higher values take the end colours), not a fixed 1e-6 floor that left most colours unused.
Everything drawn is named in the legend, which goes below the map by default (``legend="below"``: the map keeps
the figure's width, for a single-column paper), or to its right, inside it, or nowhere (:data:`LEGENDS`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cosim.engine.observers import Observer

#: UAV colours (tab10 without its red, as in the recordings); the target is red
_UAV_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]
_TARGET = "#e61e1e"
#: where a trajectory figure's legend goes: below the map (the default), to its right, inside it (its emptiest
#: corner), or nowhere
LEGENDS = ("below", "right", "inside", "none")
#: how far apart the UAVs' tracks are drawn, points (the target's band lies under them all)
TRACK_SPACING_PT = 1.8


class TrajectoryTrace(Observer):
    """Records, at every camera frame, where the target and the UAVs were and what the cameras said."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.target: list[tuple[float, float]] = []
        self.uavs: list[np.ndarray] = []
        self.hits: list[tuple[int, int, float, float, float, float, float]] = []  # row, uav, x, y, yaw, along, across
        self.hit_true: list[bool] = []
        self.final_pmf = np.zeros(0)
        self.net_path: str = ""
        self.buildings_path: str = ""
        self.summary: dict[str, Any] | None = None

    @property
    def true_hits(self) -> list[tuple[int, float, float]]:
        """(uav, x, y) of the detections with the target inside the footprint."""
        return [(h[1], h[2], h[3]) for h, ok in zip(self.hits, self.hit_true) if ok]

    @property
    def false_hits(self) -> list[tuple[int, float, float]]:
        """(uav, x, y): footprint centres of the false positives."""
        return [(h[1], h[2], h[3]) for h, ok in zip(self.hits, self.hit_true) if not ok]

    def on_start(self, sim) -> None:
        st = sim.state
        self.net_path = str(sim.net.path)
        b = sim.state.buildings  # loaded only for camera occlusion or the obstacle radio
        self.buildings_path = str(b.path) if b is not None and b.path is not None else ""
        self.t.append(st.t)
        self.target.append((st.target.x, st.target.y))
        self.uavs.append(st.uav_xyz[:, :2].copy())

    def on_camera(self, sim, frame) -> None:
        st = sim.state
        row = len(self.t)
        self.t.append(float(frame.t))
        self.target.append((st.target.x, st.target.y))
        self.uavs.append(np.asarray(frame.xy).copy())
        for i in np.flatnonzero(frame.z == 1):
            x, y = frame.xy[i]
            self.hits.append((row, int(i), float(x), float(y), float(frame.yaw[i]), float(frame.half_along[i]),
                              float(frame.half_across[i])))
            self.hit_true.append(bool(st.in_footprint[i]))

    def on_end(self, sim, summary) -> None:
        pmf = sim.state.pmf
        self.final_pmf = np.zeros(0) if pmf is None else np.asarray(pmf, dtype=np.float64).mean(axis=0)
        self.summary = summary

    # ------------------------------------------------------------------ the trace file
    def save(self, path: str | Path, *, key: str = "--trace") -> Path:
        """Write the trace (see the module docstring) atomically; returns the path."""
        import json

        from cosim.common.atomic import temp_path

        path = Path(path)
        U = self.uavs[0].shape[0] if self.uavs else 0
        with temp_path(path, key=key) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(
                    f, t=np.asarray(self.t, dtype=np.float64), target_xy=np.asarray(self.target, dtype=np.float64),
                    uav_xy=np.stack(self.uavs) if self.uavs else np.zeros((0, U, 2)),
                    hits=np.asarray(self.hits, dtype=np.float64).reshape(-1, 7),
                    hit_true=np.asarray(self.hit_true, dtype=bool), final_pmf=np.asarray(self.final_pmf),
                    summary_json=np.asarray(json.dumps(self.summary or {}, allow_nan=False)),
                    net_path=np.asarray(self.net_path), buildings_path=np.asarray(self.buildings_path))
        return path

    @classmethod
    def load(cls, path: str | Path) -> "TrajectoryTrace":
        """Read a trace written by :meth:`save` (``cosim run --trace``)."""
        import json

        from cosim.common.errors import UserError

        p = Path(path)
        if not p.is_file():
            raise UserError("no such trace file", file=str(p), key="TRACE")
        try:
            with np.load(p, allow_pickle=False) as z:
                tr = cls()
                tr.t = z["t"].tolist()
                tr.target = [tuple(r) for r in z["target_xy"].tolist()]
                tr.uavs = list(z["uav_xy"])
                tr.hits = [(int(r[0]), int(r[1]), *map(float, r[2:])) for r in z["hits"]]
                tr.hit_true = z["hit_true"].tolist()
                tr.final_pmf = z["final_pmf"]
                tr.summary = json.loads(str(z["summary_json"]))
                tr.net_path = str(z["net_path"])
                tr.buildings_path = str(z["buildings_path"]) if "buildings_path" in z.files else ""
        except (OSError, ValueError, KeyError) as exc:
            raise UserError(f"not a cosim trace (cosim run --trace FILE.npz): {exc}", file=str(p), key="TRACE") from None
        return tr


def plot_trajectories(net, trace: TrajectoryTrace, out: str | Path, *, title: str | None = None,
                      belief: bool = False, key: str = "--figure", legend: str = "below") -> Path:
    """Draw ``trace`` on ``net`` into ``out`` (.png, .svg or .pdf), atomically; returns the path. ``belief``
    colours the roads by the team's final mean edge pmf (when the trace has one); ``legend``: one of
    :data:`LEGENDS`."""
    from cosim.common.atomic import temp_path
    from cosim.common.errors import UserError

    out = Path(out)
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in ("png", "svg", "pdf"):
        raise UserError("the figure must end in .png, .svg or .pdf", file=str(out), key=key)
    if legend not in LEGENDS:
        raise UserError(f"must be one of {', '.join(LEGENDS)}, got {legend!r}", key="--legend")
    fig = trajectory_figure(net, trace, title=title, belief=belief, legend=legend)
    with temp_path(out, key=key) as tmp:
        fig.savefig(tmp, format=suffix, dpi=150, bbox_inches="tight")
    return out


def belief_range(pmf: np.ndarray) -> tuple[float, float]:
    """The colour range of a belief map: the 2 and 98 % quantiles of the edges with mass (log scale)."""
    pos = np.asarray(pmf, dtype=float)
    pos = pos[pos > 0]
    lo, hi = (float(v) for v in np.quantile(pos, [0.02, 0.98]))
    return lo, hi if hi > lo else lo * 10.0


def trajectory_figure(net, trace: TrajectoryTrace, *, title: str | None = None, belief: bool = False,
                      legend: str = "below"):
    """The trajectory figure of :func:`plot_trajectories`, as a matplotlib Figure (``legend``: :data:`LEGENDS`)."""
    from matplotlib import patheffects
    from matplotlib.transforms import offset_copy
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.colors import LinearSegmentedColormap, LogNorm
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    from cosim.report.figures import new_figure

    x0, y0, x1, y1 = net.bbox
    w, h = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    fig = new_figure((min(12.0, 6.0 * w / h + 1.5) if w > h else 7.5, 7.5 * min(1.0, h / w) + 0.5))
    ax = fig.subplots()
    handles: list = []
    if trace.buildings_path and Path(trace.buildings_path).is_file():
        from cosim.world.buildings import load_buildings

        b = load_buildings(trace.buildings_path)
        ax.add_collection(PolyCollection([b.rings(i)[0] for i in range(b.n)], facecolors="#e6e0d4",
                                         edgecolors="#cbbfae", linewidths=0.3, zorder=0))
        handles.append(Patch(facecolor="#e6e0d4", edgecolor="#cbbfae", label="buildings"))
    pts, ptr = net.shape_xy, net.shape_ptr
    segs = [pts[ptr[e]:ptr[e + 1]] for e in range(net.n_edges)]
    pmf = np.asarray(trace.final_pmf)
    if belief and pmf.shape == (net.n_edges,) and pmf.sum() > 0:
        lo, hi = belief_range(pmf)
        greys = LinearSegmentedColormap.from_list("roads", ["#e0e0e0", "#202020"])  # colour is for the tracks
        lc = LineCollection(segs, array=np.clip(pmf, lo, hi), cmap=greys, norm=LogNorm(vmin=lo, vmax=hi),
                            linewidths=2.5, zorder=1)
        ax.add_collection(lc)
        cb = fig.colorbar(lc, ax=ax, orientation="horizontal", fraction=0.04, pad=0.1, shrink=0.6, extend="both")
        cb.set_label("final belief: the team's mean edge pmf (log scale, 2-98 % quantiles of the edges with mass)",
                     fontsize=8)
        cb.ax.tick_params(labelsize=8)
    else:
        ax.add_collection(LineCollection(segs, colors="#b8b8b8", linewidths=1.2, zorder=1))
    if net.search_bbox is not None:
        a, b_, c, d = net.search_bbox
        ax.add_patch(Rectangle((a, b_), c - a, d - b_, fill=False, ls=":", lw=1.0, ec="#606060", zorder=1,
                               label="search area"))
    outline = lambda lw: [patheffects.withStroke(linewidth=lw + 1.0, foreground="white")]  # noqa: E731
    tgt = np.asarray(trace.target)
    # the target: a wide translucent band under the UAVs' tracks (a UAV that follows it stays visible on it)
    ax.plot(tgt[:, 0], tgt[:, 1], color=_TARGET, lw=5.0, alpha=0.45, zorder=2, label="target",
            solid_capstyle="round", solid_joinstyle="round")
    ax.plot(*tgt[0], marker="s", color=_TARGET, mec="white", ms=7, zorder=4, ls="")
    uav = np.stack(trace.uavs)  # (frames, U, 2)
    U = uav.shape[1]
    for i in range(U):
        col = _UAV_COLOURS[i % len(_UAV_COLOURS)]
        d = (i - (U - 1) / 2) * TRACK_SPACING_PT  # side by side on streets of any direction: along both axes
        shifted = offset_copy(ax.transData, fig=fig, x=d, y=-d, units="points")
        ax.plot(uav[:, i, 0], uav[:, i, 1], color=col, lw=1.2, zorder=3, label=f"UAV {i}",
                path_effects=outline(1.2), transform=shifted)
        ax.plot(*uav[0, i], marker="o", color=col, mec="white", ms=6, zorder=4, ls="")
    handles += [Line2D([], [], marker="s", color=_TARGET, ls="", ms=7, label="target's start"),
                Line2D([], [], marker="o", color="0.4", ls="", ms=6, label="UAVs' starts")]
    corners = []
    for hit, ok in zip(trace.hits, trace.hit_true):  # the footprints at detections
        _, i, x, y, yaw, ha, hc = hit
        c, s_ = np.cos(yaw), np.sin(yaw)
        rect = np.array([[ha, hc], [-ha, hc], [-ha, -hc], [ha, -hc], [ha, hc]])
        poly = np.c_[x + rect[:, 0] * c - rect[:, 1] * s_, y + rect[:, 0] * s_ + rect[:, 1] * c]
        corners.append(poly)
        ax.plot(poly[:, 0], poly[:, 1], color=_UAV_COLOURS[int(i) % len(_UAV_COLOURS)], lw=0.8,
                ls="-" if ok else "--", zorder=4)
    if trace.hits:
        handles.append(Line2D([], [], color="0.3", lw=0.8, label="footprint at a detection (dashed: false positive)"))
    if trace.false_hits:
        fp = np.array([(x, y) for _, x, y in trace.false_hits])
        ax.scatter(fp[:, 0], fp[:, 1], marker="x", s=18, c="#303030", lw=0.8, zorder=5,
                   label="false positive (at the UAV)")
    if trace.true_hits:
        tp = np.array([(x, y) for _, x, y in trace.true_hits])
        ax.scatter(tp[:, 0], tp[:, 1], marker="*", s=60, c="#ffd000", edgecolors="black", lw=0.6, zorder=6,
                   label="detection (at the UAV)")
    s = trace.summary or {}
    if s.get("status") == "captured":
        ax.scatter(*tgt[-1], marker="*", s=320, c=_TARGET, edgecolors="black", lw=1.0, zorder=7,
                   label=f"acquisition by UAV {s['captured_by']} at {s['acquisition_time_s']:.1f} s (at the target)")
    # the view holds the map and everything drawn on it (footprints reach past the roads)
    xy = np.concatenate([np.array([[x0, y0], [x1, y1]]), tgt, uav.reshape(-1, 2), *corners])
    (ex0, ey0), (ex1, ey1) = xy.min(axis=0), xy.max(axis=0)
    pad = 0.03 * max(ex1 - ex0, ey1 - ey0, 1.0)
    ax.set_aspect("equal")
    ax.set_xlim(ex0 - pad, ex1 + pad)
    ax.set_ylim(ey0 - pad, ey1 + pad)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{s.get('name', 'trial')}, seed {s.get('seed')}: {s.get('status')} at "
                          f"{s.get('sim_time_s', 0.0):.1f} s", fontsize=10)
    drawn, labels = ax.get_legend_handles_labels()
    _place_legend(fig, ax, drawn + handles, legend)
    return fig


def _place_legend(fig, ax, handles: list, where: str) -> None:
    """The legend of a trajectory figure (see :data:`LEGENDS`): below the map in as many columns as its width
    holds, to its right, inside it where it covers least, or none."""
    if where == "none" or not handles:
        return
    title = "tracks: one point per camera frame"
    common = {"fontsize": 8, "title": title, "title_fontsize": 8, "handlelength": 1.8, "handletextpad": 0.5,
              "borderaxespad": 0.2}
    if where == "right":
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, alignment="left",
                  **common)
    elif where == "inside":
        ax.legend(handles=handles, loc="best", frameon=True, framealpha=0.85, alignment="left", **common)
    else:  # below everything else (the x label, a belief colour bar), in as many columns as fit the map's width
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        box = ax.get_window_extent(renderer)
        low = min(a.get_tightbbox(renderer).y0 for a in fig.axes)  # display units
        anchor = ((box.x0 + box.x1) / 2 / fig.bbox.width, (low - 4) / fig.bbox.height)
        for ncol in range(min(4, len(handles)), 0, -1):
            leg = ax.legend(handles=handles, loc="upper center", bbox_to_anchor=anchor,
                            bbox_transform=fig.transFigure, frameon=False, ncol=ncol, columnspacing=1.0, **common)
            if ncol == 1 or leg.get_window_extent(renderer).width <= box.width:
                break


def slowest_trajectories(db: str | Path, out_dir: str | Path, k: int, *, legend: str = "below") -> list[Path]:
    """Re-run the ``k`` slowest trials of each configuration (censored ones first, then the longest
    acquisitions; failed and timed-out trials are skipped) from their stored seeds and scenario, and draw
    each one's trajectories into ``out_dir/CONFIG_trialN.png``. Progress on stderr."""
    import json
    import sys

    from cosim.config.scenario import build_scenario
    from cosim.engine import Runner
    from cosim.study.store import ResultsStore
    from cosim.world.network import load_network

    with ResultsStore(db, create=False) as store:
        configs = [(c["name"], c["scenario_json"]) for c in store.configs()]
        sweep_file = store.meta().get("sweep_file")
        by_config: dict[str, list[tuple]] = {}
        for batch in store.iter_rows(["config", "trial", "world_seed", "agent_seed", "status", "acquisition_time_s"]):
            for c, *r in batch:
                if r[3] in ("captured", "censored"):
                    by_config.setdefault(c, []).append(tuple(r))
    jobs = []
    for name, sc_json in configs:
        rows = sorted(by_config.get(name, []), key=lambda r: (r[3] != "censored", -(r[4] or 0.0), r[0]))
        jobs += [(name, sc_json, r) for r in rows[:k]]
    base_dir = str(Path(sweep_file).parent) if sweep_file else None
    figs = []
    with Runner() as runner:
        for n, (name, sc_json, (trial, ws, ags, status, acq)) in enumerate(jobs, 1):
            sc = build_scenario(json.loads(sc_json), base_dir=base_dir)
            print(f"report: trajectories {n}/{len(jobs)}: {name} trial {trial} ({status}"
                  f"{'' if acq is None else f' at {acq:.1f} s'})", file=sys.stderr, flush=True)
            tr = TrajectoryTrace()
            s = runner.run(sc, int(ws), int(ags), observers=[tr])
            if s["status"] != status or s["acquisition_time_s"] != acq:
                print(f"report: warning: {name} trial {trial} re-ran as {s['status']} at {s['sim_time_s']:.1f} s, "
                      f"not as stored (the code changed since the sweep?)", file=sys.stderr)
            figs.append(plot_trajectories(load_network(tr.net_path), tr, Path(out_dir) / f"{name}_trial{trial}.png",
                                          title=f"{name}, trial {trial}: {s['status']} at {s['sim_time_s']:.1f} s",
                                          key="--trajectories", legend=legend))
    return figs
