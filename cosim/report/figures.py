"""The report's figures (matplotlib, Agg): Fig. 7-style box plots, Kaplan-Meier curves and the Fig. 8-style
test matrix. Censored trials count as ``max_time_s`` in the boxes (the figures say so).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cosim.report.estimators import kaplan_meier
from cosim.report.loading import ConfigData

#: the boxes of the random searchers (cosim.report.loading.RANDOM_SEARCH)
RANDOM_COLOURS = {"random": "gold", "random_goal": "khaki"}

def _comm_label(c: ConfigData) -> str:
    if c.comm is None:
        return "?"
    return f"{100 * c.comm:g} %" if c.comm_unit == "frac" else f"{c.comm:g} m"


def _kind(c: ConfigData) -> str:
    return c.planner or "mi"


def team_panels(data: list[ConfigData]) -> list[tuple[str, list[ConfigData]]]:
    """The figures' panels: ``(title, configurations)`` per team size, or one panel when a size is unknown."""
    if all(c.agents is not None for c in data):
        sizes = sorted({c.agents for c in data})
        return [(f"{a} agents", [c for c in data if c.agents == a]) for a in sizes]
    return [("all configurations", data)]


def new_figure(figsize: tuple[float, float]):
    """A matplotlib Figure on the Agg canvas, outside pyplot (nothing to close, no global figure list)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, out: Path, stem: str) -> list[Path]:
    """Write ``fig`` as ``out/stem.png`` and ``.svg``, atomically."""
    from cosim.common.atomic import temp_path

    paths = []
    for ext in ("png", "svg"):
        p = out / f"{stem}.{ext}"
        with temp_path(p) as tmp:
            fig.savefig(tmp, format=ext, dpi=120, bbox_inches="tight", pad_inches=0.1)  # captions never clipped
        paths.append(p)
    return paths


def plot_boxes(data: list[ConfigData], out: Path) -> list[Path]:
    """Fig. 7-style box plots into ``out/fig7_boxes.png`` and ``.svg``."""
    return save_figure(boxes_figure(data), out, "fig7_boxes")


def boxes_figure(data: list[ConfigData]):
    """Fig. 7-style box plots: a panel per team size, x = planning horizon (R = random), colour = comm.

    The grouped layout needs (team size, planner, horizon, comm range) to name each configuration; when
    they do not (e.g. configurations that differ in their fusion rule or buildings), each box is labelled
    with its configuration's name instead.
    """
    from matplotlib.patches import Patch

    groups = team_panels(data)
    keys = [(c.agents, _kind(c), None if c.random else c.horizon, None if c.random else c.comm) for c in data]
    structured = (all(c.agents is not None and (c.random or c.horizon is not None) for c in data)
                  and len(set(keys)) == len(keys))
    comms = sorted({c.comm for c in data if not c.random and c.comm is not None})
    palette = ["tab:blue", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray", "tab:olive"]
    colour = {v: palette[i % len(palette)] for i, v in enumerate(comms)}
    names_in = 0.0 if structured else max(len(c.name) for c in data) * 10 * 0.6 / 72  # upright names below
    fig = new_figure((max(5.0, 4.2 * len(groups)), 4.4 + names_in))
    axes = fig.subplots(1, len(groups), sharey=True, squeeze=False)
    T = max((c.max_time_s for c in data if math.isfinite(c.max_time_s)), default=math.nan)
    dashed = False
    for ax, (title, cs) in zip(axes[0], groups):
        pos, boxes, cols, ticks, labels = [], [], [], [], []
        x = 0.0
        if structured:
            # a cluster per informed planner kind and horizon: the paper's planner ("mi") first, labelled by P only
            kinds = sorted({(_kind(c) != "mi", _kind(c), c.horizon) for c in cs if not c.random})
            clusters = [(str(h) if k == "mi" else f"{k} {h}",
                         [c for c in cs if not c.random and _kind(c) == k and c.horizon == h]) for _, k, h in kinds]
            rand = [c for c in cs if c.random]
            if rand:
                clusters.append(("R", rand))
            for label, members in clusters:
                members = sorted(members, key=lambda c: (c.comm is None, c.comm or 0))
                w = 0.8 / max(1, len(members))
                for i, c in enumerate(members):
                    pos.append(x + (i - (len(members) - 1) / 2) * w)
                    boxes.append(c)
                    cols.append(RANDOM_COLOURS.get(c.planner) or colour.get(c.comm, "tab:gray"))
                ticks.append(x)
                labels.append(label)
                x += 1.0
            width = 0.8 / max(1, max((len(m) for _, m in clusters), default=1)) * 0.9
        else:
            for c in cs:
                pos.append(x)
                boxes.append(c)
                cols.append(RANDOM_COLOURS.get(c.planner, "tab:blue"))
                ticks.append(x)
                labels.append(c.name)
                x += 1.0
            width = 0.6
        keep = [i for i, c in enumerate(boxes) if c.times.size]
        # capture rates above the boxes, upright while they fit beside each other (8 pt "100%" ~ 0.3 in)
        ax_w_in = fig.get_figwidth() / len(groups) * 0.8
        upright = ax_w_in / max(1, x) * min(1.0, width * 1.2) >= 0.34
        if keep:
            bp = ax.boxplot([boxes[i].times for i in keep], positions=[pos[i] for i in keep], widths=width,
                            whis=(0, 100), patch_artist=True, manage_ticks=False,
                            medianprops={"color": "black"})
            for patch, i in zip(bp["boxes"], keep):
                patch.set_facecolor(cols[i])
                patch.set_alpha(0.8)
            for i in keep:
                c = boxes[i]
                ax.annotate(f"{100 * c.captured.mean():.0f}%", (pos[i], 1.0), xycoords=("data", "axes fraction"),
                            xytext=(0, 2), textcoords="offset points", ha="center", va="bottom", fontsize=8,
                            rotation=0 if upright else 90)
        ax.set_xlim(-0.6, x - 0.4)
        if math.isfinite(T) and any((~c.captured).any() for c in cs):  # the limit, where censored trials sit
            ax.axhline(T, color="0.4", lw=0.8, ls="--")
            dashed = True
        ax.set_xticks(ticks)
        ax.set_xticklabels(labels, rotation=0 if structured else 90)
        ax.set_title(title, pad=16 if upright else 30)
        ax.set_xlabel("planning horizon P (edges); R = random search" if structured else "configuration")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("time to acquisition (s)")
    handles = [Patch(facecolor=colour[v], label=f"comm {_comm_label(next(c for c in data if c.comm == v))}")
               for v in comms] if structured else []
    kinds = {c.planner for c in data if c.random}
    handles += [Patch(facecolor=RANDOM_COLOURS[k], label=label) for k, label in
                (("random", "random search"), ("random_goal", "random goals")) if k in kinds]
    n_censored = sum(int((~c.captured).sum()) for c in data)
    note = ("boxes: 0.25/0.5/0.75 quantiles, whiskers: range; % above a box: capture rate; "
            + (f"censored trials counted at max_time_s = {T:g} s (dashed line; {n_censored} censored)" if dashed
               else "no trial censored"))
    _finish(fig, axes[0][-1], handles, note)
    return fig


def _finish(fig, last_ax, handles: list, caption: str) -> None:
    """Lay out a figure: the legend ``handles`` above the panels, flush with the last panel's right edge (in
    as many rows as the width needs), the caption below, wrapped to the figure's width, all at 8 pt."""
    import textwrap

    w_in, h_in = fig.get_figwidth(), fig.get_figheight()
    lines = textwrap.wrap(caption, width=max(40, int(w_in * 72 / (8 * 0.52)))) if caption else []
    bottom = (len(lines) * 8 * 1.3 + 4) / 72 / h_in
    per_row = max(1, int(w_in / 1.45))  # a legend entry ("comm 100 %") is ~1.3 in at 8 pt
    rows = -(-len(handles) // per_row) if handles else 0
    top = 1.0 - (rows * 8 * 1.6 + (4 if rows else 0)) / 72 / h_in
    if lines:
        fig.text(0.01, 0.005, "\n".join(lines), fontsize=8, ha="left", va="bottom")
    fig.tight_layout(rect=(0, bottom, 1, top))
    if handles:
        right = last_ax.get_position().x1
        fig.legend(handles=handles, loc="upper right", fontsize=8, frameon=False, bbox_to_anchor=(right, 1.0),
                   ncol=min(len(handles), per_row), borderaxespad=0.2)


def plot_km(data: list[ConfigData], out: Path) -> list[Path]:
    """Kaplan-Meier curves into ``out/km.png`` and ``.svg``."""
    return save_figure(km_figure(data), out, "km")


def km_figure(data: list[ConfigData]):
    """Kaplan-Meier curves of P(not yet acquired at t), a panel per team size."""
    import matplotlib

    groups = team_panels(data)
    fig = new_figure((max(5.0, 4.2 * len(groups)), 4.4))
    axes = fig.subplots(1, len(groups), sharey=True, squeeze=False)
    for ax, (title, cs) in zip(axes[0], groups):
        cmap = matplotlib.colormaps["viridis"].resampled(max(2, len(cs)))
        for i, c in enumerate(cs):
            t, s = kaplan_meier(c.km_times, c.km_events)
            end = max(float(c.km_times.max()) if c.km_times.size else 0.0, float(t[-1]))
            # random search: black dashed and a little heavier (a pale viridis yellow vanished on white)
            ls, colour, lw = ("--", "black", 1.4) if c.random else ("-", cmap(i), 1.0)
            ax.step(np.append(t, end), np.append(s, s[-1]), where="post", lw=lw, ls=ls, color=colour,
                    label=c.name)
        ax.set_title(title)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        # curves fall from 1 towards 0: the upper right is where they are not, once they have started
        ax.legend(fontsize=8, ncol=2 if len(cs) > 6 else 1, frameon=True, framealpha=0.85, loc="upper right",
                  handlelength=1.6, columnspacing=0.8, labelspacing=0.25)
    axes[0][0].set_ylabel("P(target not yet acquired)")
    _finish(fig, axes[0][-1], [], "Kaplan-Meier estimate; trials not captured by max_time_s (or timed out) are "
            "right-censored" + ("; dashed = random search" if any(c.random for c in data) else ""))
    return fig


def plot_matrix(names: list[str], reject: np.ndarray, out: Path, stem: str, title: str) -> list[Path]:
    """A Fig. 8-style matrix into ``out/stem.png`` and ``.svg``."""
    return save_figure(matrix_figure(names, reject, title), out, stem)


def matrix_figure(names: list[str], reject: np.ndarray, title: str):
    """Fig. 8-style matrix: open circle where H1 (row slower than column) is accepted, a dot elsewhere.
    The axes are titled and a legend under the matrix says what the symbols mean; ``title`` names the test."""
    from matplotlib.lines import Line2D

    n = len(names)
    size = max(4.6, 0.26 * n + 2.4)
    fig = new_figure((size, size + 0.5))
    ax = fig.subplots()
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    off = ii != jj
    yes = off & reject
    no = off & ~reject
    ax.scatter(jj[yes], ii[yes], s=40, facecolors="none", edgecolors="black", linewidths=0.9, marker="o")
    ax.scatter(jj[no], ii[no], s=3, color="black", marker="o")
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(n - 0.5, -0.5)
    ax.set_xticks(range(n))
    ax.set_yticks(range(n))
    ax.set_xticklabels(names, rotation=90, fontsize=8)
    ax.set_yticklabels(names, fontsize=8)
    ax.xaxis.tick_top()
    ax.xaxis.set_label_position("top")
    ax.set_xlabel("column j: the configuration compared with", fontsize=9)
    ax.set_ylabel("row i: the configuration tested as slower (H1: t_i > t_j)", fontsize=9)
    ax.set_aspect("equal")
    handles = [Line2D([], [], ls="", marker="o", ms=7, mfc="none", mec="black", label="H1 accepted: row i slower "
                      "than column j"),
               Line2D([], [], ls="", marker="o", ms=2, color="black", label="not rejected")]
    fig.tight_layout(rect=(0, 0.09 * 5 / size, 1, 1))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.01), fontsize=8, frameon=False,
              title=title, title_fontsize=8, alignment="left", ncol=1, borderaxespad=0.0)
    return fig
