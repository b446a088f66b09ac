"""A trial's trajectories as a static figure for papers: the map, the target's track, the UAVs' tracks,
detections and the acquisition point (``cosim run --figure trial.png``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from cosim.engine.observers import Observer

#: UAV colours (tab10 without its red, as in the recordings); the target is red
_UAV_COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf"]
_TARGET = "#e61e1e"


class TrajectoryTrace(Observer):
    """Records, at every camera frame, where the target and the UAVs were and what the cameras said."""

    def __init__(self) -> None:
        self.target: list[tuple[float, float]] = []
        self.uavs: list[np.ndarray] = []
        self.true_hits: list[tuple[int, float, float]] = []  # (uav, x, y) of detections with the target inside
        self.false_hits: list[tuple[int, float, float]] = []  # (uav, x, y): footprint centres of false positives
        self.summary: dict[str, Any] | None = None

    def on_start(self, sim) -> None:
        st = sim.state
        self.target.append((st.target.x, st.target.y))
        self.uavs.append(st.uav_xyz[:, :2].copy())

    def on_camera(self, sim, frame) -> None:
        st = sim.state
        self.target.append((st.target.x, st.target.y))
        self.uavs.append(np.asarray(frame.xy).copy())
        for i in np.flatnonzero(frame.z == 1):
            x, y = frame.xy[i]
            (self.true_hits if st.in_footprint[i] else self.false_hits).append((int(i), float(x), float(y)))

    def on_end(self, sim, summary) -> None:
        self.summary = summary


def plot_trajectories(net, trace: TrajectoryTrace, out: str | Path, *, title: str | None = None) -> Path:
    """Draw ``trace`` on ``net`` into ``out`` (.png, .svg or .pdf), atomically; returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cosim.common.atomic import temp_path

    out = Path(out)
    x0, y0, x1, y1 = net.bbox
    w, h = max(x1 - x0, 1.0), max(y1 - y0, 1.0)
    fig, ax = plt.subplots(figsize=(min(12.0, 6.0 * w / h + 1.5) if w > h else 7.5, 7.5 * min(1.0, h / w) + 0.5))
    pts, ptr = net.shape_xy, net.shape_ptr
    segs = [pts[ptr[e]:ptr[e + 1]] for e in range(net.n_edges)]
    from matplotlib.collections import LineCollection

    ax.add_collection(LineCollection(segs, colors="#b0b0b0", linewidths=1.0, zorder=1))
    if net.search_bbox is not None:
        a, b, c, d = net.search_bbox
        ax.add_patch(plt.Rectangle((a, b), c - a, d - b, fill=False, ls=":", lw=1.0, ec="#606060", zorder=1,
                                   label="search area"))
    tgt = np.asarray(trace.target)
    ax.plot(tgt[:, 0], tgt[:, 1], color=_TARGET, lw=2.0, zorder=3, label="target")
    ax.plot(*tgt[0], marker="s", color=_TARGET, ms=7, zorder=4)
    uav = np.stack(trace.uavs)  # (frames, U, 2)
    for i in range(uav.shape[1]):
        col = _UAV_COLOURS[i % len(_UAV_COLOURS)]
        ax.plot(uav[:, i, 0], uav[:, i, 1], color=col, lw=1.1, alpha=0.9, zorder=2, label=f"UAV {i}")
        ax.plot(*uav[0, i], marker="o", color=col, ms=6, zorder=4)
    if trace.false_hits:
        fp = np.array([(x, y) for _, x, y in trace.false_hits])
        ax.scatter(fp[:, 0], fp[:, 1], marker="x", s=18, c="#303030", lw=0.8, zorder=5, label="false positive")
    if trace.true_hits:
        tp = np.array([(x, y) for _, x, y in trace.true_hits])
        ax.scatter(tp[:, 0], tp[:, 1], marker="*", s=60, c="#ffd000", edgecolors="black", lw=0.6, zorder=6,
                   label="detection (true)")
    s = trace.summary or {}
    if s.get("status") == "captured":
        ax.scatter(*tgt[-1], marker="*", s=320, c=_TARGET, edgecolors="black", lw=1.0, zorder=7,
                   label=f"acquisition by UAV {s['captured_by']} at {s['acquisition_time_s']:.1f} s")
    ax.set_aspect("equal")
    ax.set_xlim(x0 - 0.03 * w, x1 + 0.03 * w)
    ax.set_ylim(y0 - 0.03 * h, y1 + 0.03 * h)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{s.get('name', 'trial')}, seed {s.get('seed')}: {s.get('status')} at "
                          f"{s.get('sim_time_s', 0.0):.1f} s", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    fig.text(0.01, 0.01, "squares / circles: start positions; tracks sampled at every camera frame", fontsize=7)
    suffix = out.suffix.lower().lstrip(".")
    if suffix not in ("png", "svg", "pdf"):
        from cosim.common.errors import UserError

        plt.close(fig)
        raise UserError("the figure must end in .png, .svg or .pdf", file=str(out), key="--figure")
    try:
        with temp_path(out, key="--figure") as tmp:
            fig.savefig(tmp, format=suffix, dpi=150, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out
