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


def save_figure(fig, out: Path, stem: str, *, tight: bool = True) -> list[Path]:
    """Write ``fig`` as ``out/stem.png`` and ``.svg``, atomically: cropped to what is drawn (``tight``: captions
    never clipped), or at the figure's own size (a figure laid out to hold everything, whose versions must have
    one size)."""
    from cosim.common.atomic import temp_path

    paths = []
    for ext in ("png", "svg"):
        p = out / f"{stem}.{ext}"
        with temp_path(p) as tmp:
            if tight:
                fig.savefig(tmp, format=ext, dpi=120, bbox_inches="tight", pad_inches=0.1)
            else:
                fig.savefig(tmp, format=ext, dpi=120)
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
    """A Fig. 8-style matrix into ``out/stem.png`` and ``.svg``, at the figure's own size: the matrices of one
    report (uncorrected, Holm) have one size whatever their test's name."""
    return save_figure(matrix_figure(names, reject, title), out, stem, tight=False)


def matrix_figure(names: list[str], reject: np.ndarray, title: str):
    """Fig. 8-style matrix: open circle where H1 (row slower than column) is accepted, a dot elsewhere.
    The axes are titled and a legend under the matrix says what the symbols mean; ``title`` names the test
    (wrapped to the figure's width). The figure's size depends on the number of configurations and their
    names' length only, and everything lies inside it (no crop when saved)."""
    import textwrap

    from matplotlib.lines import Line2D

    n = len(names)
    size = max(4.6, 0.26 * n + 2.4)
    label_in = 0.075 * max((len(nm) for nm in names), default=4)  # tick labels at 8 pt, rotated on top
    fig = new_figure((size + label_in, size + 1.1 + label_in))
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
    ax.set_xlabel("column $j$: the configuration compared with", fontsize=9)
    ax.set_ylabel("row $i$: the configuration tested as slower ($H_1$: $t_i > t_j$)", fontsize=9)
    ax.set_aspect("equal")
    handles = [Line2D([], [], ls="", marker="o", ms=7, mfc="none", mec="black",
                      label="$H_1$ accepted: row $i$ slower than column $j$"),
               Line2D([], [], ls="", marker="o", ms=2, color="black", label="not rejected")]
    w_in, h_in = fig.get_figwidth(), fig.get_figheight()
    title = "\n".join(textwrap.wrap(title, width=max(30, int((w_in - 0.3) * 72 / (8 * 0.55)))))
    lines = title.count("\n") + 3  # the test's name, then two entries
    bottom_in = lines * 8 * 1.45 / 72 + 0.12
    fig.tight_layout(rect=(0, bottom_in / h_in, 1, 1))
    fig.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.02, 0.01), fontsize=8, frameon=False,
               title=title, title_fontsize=8, alignment="left", ncol=1, borderaxespad=0.0)
    return fig


def _fmt_value(v) -> str:
    return f"{v:g}" if isinstance(v, float) else str(v)


def baseline_heatmap_figure(rows: list[dict], key: str, across: str | None, baseline: str, *, blue: str = "faster",
                            what: str = ""):
    """The shift of each configuration against its group's baseline, as % of the baseline's median: one row per
    (``key`` value, the group's other keys but ``across``), one column per value of ``across``; blue is
    ``blue`` (a negative shift: faster, for the acquisition time; ``what`` names another measure).
    ``**`` marks p < 0.05 after Holm's correction over the table, ``*`` p < 0.05 uncorrected."""
    cols = sorted({r.get(across) for r in rows}, key=lambda v: (str(type(v)), v)) if across else [None]
    def row_label(r):
        rest = [k for k in r["group"].split(", ") if across is None or not k.startswith(across.split(".")[-1] + "=")]
        return f"{key.split('.')[-1]}={_fmt_value(r[key])}" + (f" | {', '.join(rest)}" if rest and rest != ["all"] else "")
    labels = list(dict.fromkeys(row_label(r) for r in rows))
    grid = np.full((len(labels), len(cols)), np.nan)
    marks = [["" for _ in cols] for _ in labels]
    for r in rows:
        i, j = labels.index(row_label(r)), cols.index(r.get(across) if across else None)
        grid[i, j] = 100.0 * r["shift_of_b_median"]
        marks[i][j] = "**" if r.get("p_holm", 1.0) < 0.05 else ("*" if r["p_two_sided"] < 0.05 else "")
    lim = max(10.0, float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 10.0)
    label_in = 0.065 * max((len(s) for s in labels), default=10)  # the row labels' width, inches at 8 pt
    fig = new_figure((max(6.5, 1.3 * len(cols) + label_in + 2.5), max(3.0, 0.36 * len(labels) + 2.0)))
    ax = fig.subplots()
    im = ax.imshow(grid, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
    for i in range(len(labels)):
        for j in range(len(cols)):
            if np.isfinite(grid[i, j]):
                ax.text(j, i, f"{grid[i, j]:+.0f} %{marks[i][j]}", ha="center", va="center", fontsize=8,
                        color="white" if abs(grid[i, j]) > 0.6 * lim else "black")
    ax.set_xticks(range(len(cols)))
    ax.set_xticklabels([_fmt_value(c) for c in cols] if across else ["all"], fontsize=8)
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize=8)
    ax.set_xlabel(across or "", fontsize=9)
    cb = fig.colorbar(im, ax=ax, fraction=0.04, pad=0.02)
    cb.set_label(f"HL shift{' of ' + what if what else ''} against {baseline}, % of its median (blue: {blue})",
                 fontsize=8)
    cb.ax.tick_params(labelsize=8)
    ax.set_title(f"each configuration against its group's {baseline} (same trials)\n** Holm p < 0.05, "
                 "* uncorrected", fontsize=9)
    fig.tight_layout()
    return fig


def best_figure(rows: list[dict], baseline: str):
    """Per context: the best configuration "with" against the best "without" (``baseline``), and each against the
    reference when there is one: the HL shift in % of the compared-with median, with its 95 % interval."""
    series = [("with_vs_without", f"best with vs best {baseline}", "tab:blue"),
              ("with_vs_reference", "best with vs reference", "tab:green"),
              ("without_vs_reference", f"best {baseline} vs reference", "tab:orange")]
    series = [s for s in series if any(f"{s[0]}_hl_shift_s" in r for r in rows)]
    n = len(rows)
    fig = new_figure((max(5.0, 0.9 * n * len(series) + 2.5), 4.2))
    ax = fig.subplots()
    w = 0.8 / max(1, len(series))
    for k, (pre, name, colour) in enumerate(series):
        xs, ys, lo, hi = [], [], [], []
        for i, r in enumerate(rows):
            if f"{pre}_hl_shift_s" not in r:
                continue
            m = r[f"{pre}_median_b_s"]
            xs.append(i + (k - (len(series) - 1) / 2) * w)
            ys.append(100 * r[f"{pre}_hl_shift_s"] / m)
            lo.append(100 * (r[f"{pre}_hl_shift_s"] - r[f"{pre}_hl_lo_s"]) / m)
            hi.append(100 * (r[f"{pre}_hl_hi_s"] - r[f"{pre}_hl_shift_s"]) / m)
        ax.bar(xs, ys, width=w * 0.9, color=colour, label=name, yerr=[lo, hi], capsize=3, error_kw={"lw": 0.8})
    ax.axhline(0.0, color="black", lw=0.8)
    ax.set_xticks(range(n))
    ax.set_xticklabels([r["context"] for r in rows], fontsize=8, rotation=20, ha="right")
    ax.set_ylabel("HL shift, % of the compared-with median (< 0: faster)", fontsize=9)
    ax.tick_params(axis="y", labelsize=8)
    ax.legend(fontsize=8, frameon=False)
    ax.set_title("best team with against best team without, per context (95 % bootstrap intervals)", fontsize=9)
    fig.tight_layout()
    return fig


# ---------------------------------------------------------------------- track measures
def _line_colours(n: int) -> list:
    import matplotlib

    if n <= 10:
        return [matplotlib.colormaps["tab10"](i) for i in range(n)]
    cmap = matplotlib.colormaps["viridis"].resampled(n)
    return [cmap(i) for i in range(n)]


def custody_time_figure(curves: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]):
    """The share of trials in custody against the time since the acquisition, one line per configuration
    (``(name, seconds, share, running)`` of :func:`cosim.report.custody.custody_curve`), and below it the number
    of trials still running at each second (a trial acquired late ends sooner after its acquisition)."""
    fig = new_figure((7.0, 5.2))
    top, bottom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1.3]})
    colours = _line_colours(len(curves))
    for (name, tau, share, running), colour in zip(curves, colours):
        if tau.size == 0:
            top.plot([], [], color=colour, label=f"{name} (no acquisition)")
            continue
        n = int(running[0])
        top.step(tau, share, where="post", color=colour, lw=1.3, label=f"{name} ({n} trials)")
        bottom.step(tau, running, where="post", color=colour, lw=1.2)
    top.set_ylim(-0.02, 1.02)
    top.set_ylabel("share of trials in custody")
    top.grid(alpha=0.3)
    top.legend(fontsize=8, ncol=2 if len(curves) > 6 else 1, frameon=True, framealpha=0.85, loc="best")
    bottom.set_ylabel("trials running", fontsize=9)
    bottom.set_xlabel("time since the acquisition (s)")
    bottom.set_ylim(bottom=0)
    bottom.grid(alpha=0.3)
    bottom.yaxis.get_major_locator().set_params(integer=True)
    _finish(fig, bottom, [], "custody at the first camera frame of each second after the acquisition (custody_1hz: "
            "the car inside at least one footprint and seen), as a share of the trials still running at that "
            "second; trials without an acquisition are left out")
    return fig


def loss_lengths_figure(losses: list[tuple[str, np.ndarray, int]], loss_s: float | None):
    """The distribution of loss lengths, an empirical CDF per configuration over its trials' losses pooled
    (``(name, lengths, trials acquired)``); ``loss_s``, the shortest gap that counts as a loss, dotted."""
    fig = new_figure((7.0, 4.2))
    ax = fig.subplots()
    colours = _line_colours(len(losses))
    top = max([float(np.max(x)) for _, x, _ in losses if len(x)] + [loss_s or 0.0])
    right = top * 1.08 + 1.0
    for (name, x, trials), colour in zip(losses, colours):
        x = np.sort(np.asarray(x, dtype=float))
        tr = f"{trials} trial{'s' if trials != 1 else ''}"
        if x.size == 0:
            ax.plot([], [], color=colour, label=f"{name}: no loss in {tr}")
            continue
        y = np.arange(1, x.size + 1) / x.size
        ax.step(np.concatenate(([0.0], x, [right])), np.concatenate(([0.0], y, [1.0])), where="post", color=colour,
                lw=1.3, label=f"{name}: {x.size} loss{'es' if x.size != 1 else ''} in {tr}")
        ax.plot(x, y, ls="", marker="o", ms=3, color=colour)
    if loss_s is not None:
        ax.axvline(loss_s, color="0.4", lw=0.8, ls=":")
    ax.set_xlim(0.0, right)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel("loss length (s)")
    ax.set_ylabel("share of losses no longer than")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=True, framealpha=0.85, loc="upper left")  # where an ECDF is not yet
    _finish(fig, ax, [], "empirical CDF of the losses of every trial, pooled per configuration (dots: the losses); "
            "a loss is a custody gap longer than track.loss_s"
            + (f" (= {loss_s:g} s, dotted)" if loss_s is not None else "")
            + "; a gap still open at the end of a trial counts with the length it reached")
    return fig
