"""cosim.report.trajectory: a trial's trace and its figure (buildings, legends, belief range, layout)."""

from __future__ import annotations

import numpy as np
import pytest

import cosim
from cosim.report.trajectory import TrajectoryTrace, belief_range, plot_trajectories, trajectory_figure
from cosim.world.buildings import write_box_buildings


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for t in fig.axes[0].get_legend().get_texts()]


def test_a_trial_with_occlusion_draws_its_buildings_and_says_where_the_stars_sit(tmp_path, lab_net, figure_layout):
    x0, y0, x1, y1 = lab_net.bbox
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    boxes = [(cx + dx, cy + dy, cx + dx + 12.0, cy + dy + 12.0, 15.0) for dx in (-80.0, 40.0) for dy in (-80.0, 40.0)]
    bfile = write_box_buildings(tmp_path / "lab.buildings.npz", boxes)
    sc = cosim.load_scenario(None, ["sim.max_time_s=40", f'network.buildings="{bfile}"', "camera.occlusion=true"])
    trace = TrajectoryTrace()
    s = cosim.run_trial(sc, 7, observers=[trace])
    assert s["status"] == "captured" and trace.buildings_path == str(bfile)
    back = TrajectoryTrace.load(trace.save(tmp_path / "t.npz"))
    assert back.buildings_path == str(bfile)
    fig = trajectory_figure(lab_net, back, belief=True)
    ax = fig.axes[0]
    polys = [c for c in ax.collections if type(c).__name__ == "PolyCollection"]
    assert len(polys) == 1 and len(polys[0].get_paths()) == len(boxes)
    texts = _legend_texts(fig)
    assert "buildings" in texts and "detection (at the UAV)" in texts
    assert any(t.startswith(f"acquisition by UAV {s['captured_by']}") and t.endswith("(at the target)") for t in texts)
    roads = [c for c in ax.collections if c.get_array() is not None and type(c).__name__ == "LineCollection"][0]
    lo, hi = belief_range(back.final_pmf)
    pos = back.final_pmf[back.final_pmf > 0]
    assert (roads.norm.vmin, roads.norm.vmax) == (lo, hi) and lo == np.quantile(pos, 0.02) and hi > lo > 1e-6
    assert figure_layout(fig, min_fill=(0.55, 0.55)) == []
    # without occlusion or the obstacle radio the trial loads no buildings, and the figure draws none
    plain = TrajectoryTrace()
    cosim.run_trial(cosim.load_scenario(None, ["sim.max_time_s=5", f'network.buildings="{bfile}"']), 7,
                    observers=[plain])
    assert plain.buildings_path == ""
    assert "buildings" not in _legend_texts(trajectory_figure(lab_net, plain))


def test_footprints_at_the_map_edge_are_not_clipped_and_the_figure_has_no_caption_band(tmp_path, lab_net,
                                                                                       figure_layout):
    """A detection at the network's corner: its footprint reaches past the roads; the view holds it."""
    x0, y0, x1, y1 = lab_net.bbox
    tr = TrajectoryTrace()
    tr.t = [0.0, 0.25]
    tr.target = [(x1, y1), (x1, y1)]
    tr.uavs = [np.array([[x0, y0], [x1, y1]]), np.array([[x0, y0], [x1, y1]])]
    tr.hits = [(1, 1, x1, y1, 0.3, 25.0, 18.0), (1, 0, x0, y0, 0.0, 25.0, 18.0)]
    tr.hit_true = [True, False]
    tr.summary = {"status": "captured", "captured_by": 1, "acquisition_time_s": 0.25, "sim_time_s": 0.25}
    fig = trajectory_figure(lab_net, tr)
    assert figure_layout(fig, min_fill=(0.55, 0.55)) == []
    assert not [t for t in fig.texts if t.get_text()]  # what a caption said is in the legend
    out = plot_trajectories(lab_net, tr, tmp_path / "corner.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _shared_street_trace(net):
    """Two UAVs flying right after the target along the same four edges: the worst case for the tracks'
    visibility."""
    chain = [0]
    while len(chain) < 4:
        chain.append(int(net.successors(chain[-1])[0]))
    pts = [net.positions_exact(np.array([e]), np.array([s]))[0] for e in chain
           for s in np.linspace(0.0, net.length[e], 20)]
    tr = TrajectoryTrace()
    tr.t = list(np.arange(len(pts)) * 0.25)
    tr.target = [tuple(p) for p in pts]
    tr.uavs = [np.array([p, p]) for p in pts]
    tr.summary = {"status": "censored", "sim_time_s": tr.t[-1], "name": "shared", "seed": 1}
    return tr


def test_the_legend_goes_below_by_default_or_right_inside_or_nowhere(lab_net, figure_layout):
    """Below (the default) the map keeps the figure's width, as a single-column paper needs: the legend lies under
    the axes and no wider than them; right of the map, inside it, or none on request; a bad placement is the
    user's error naming --legend."""
    from cosim.common.errors import UserError

    tr = _shared_street_trace(lab_net)
    tr.final_pmf = np.full(lab_net.n_edges, 1.0 / lab_net.n_edges)
    tr.final_pmf[:5] *= 20.0  # a belief to colour the roads by: its colour bar lies under the map too
    for where, belief in (("below", False), ("below", True), ("right", False), ("inside", False), ("none", False)):
        fig = trajectory_figure(lab_net, tr, legend=where, belief=belief)
        fig.canvas.draw()
        r = fig.canvas.get_renderer()
        ax, leg = fig.axes[0], fig.axes[0].get_legend()
        if where == "none":
            assert leg is None
            continue
        a, b = ax.get_window_extent(r), leg.get_window_extent(r)
        assert len(fig.axes) == (2 if belief else 1)
        for other in fig.axes[1:]:  # the colour bar, with its label: the legend overlaps nothing
            c = other.get_tightbbox(r)
            assert b.y1 < c.y0 or b.y0 > c.y1 or b.x1 < c.x0 or b.x0 > c.x1, (b, c)
        if where == "below":
            assert b.y1 < ax.xaxis.get_tightbbox(r).y0 and b.width <= a.width + 1, (a, b)  # under the x label
            tight = fig.get_tightbbox(r)
            assert a.width / (tight.width * fig.dpi) > 0.85  # the map spans the figure's width
            assert figure_layout(fig, min_fill=(0.85, 0.55)) == []
        elif where == "right":
            assert b.x0 >= a.x1
        else:
            assert a.x0 <= b.x0 and b.x1 <= a.x1 and a.y0 <= b.y0 and b.y1 <= a.y1
    with pytest.raises(UserError, match="--legend"):
        from pathlib import Path

        plot_trajectories(lab_net, tr, Path("x.png"), legend="left")


def test_uav_tracks_stay_visible_on_the_target_s_street_and_on_each_other(lab_net):
    """Both UAVs fly exactly where the target drove: in the drawn figure each UAV's colour still covers a stretch
    of pixels (the target is a translucent band under them, the UAVs' tracks lie side by side), and the target's
    band shows too."""
    from cosim.report.trajectory import _TARGET, _UAV_COLOURS

    fig = trajectory_figure(lab_net, _shared_street_trace(lab_net), legend="none")
    fig.set_dpi(100)
    fig.canvas.draw()
    img = np.asarray(fig.canvas.buffer_rgba())[..., :3].astype(int)

    def pixels(hex_colour: str, tol: int = 40) -> int:
        rgb = np.array([int(hex_colour[k:k + 2], 16) for k in (1, 3, 5)])
        return int((np.abs(img - rgb).max(axis=-1) <= tol).sum())

    for col in _UAV_COLOURS[:2]:  # (a UAV's start marker alone covers about 50 pixels)
        assert pixels(col) > 200, col
    red = (img[..., 0] > 200) & (img[..., 1] < 190) & (img[..., 2] < 190)
    assert red.sum() > 300
