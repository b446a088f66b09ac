"""The viewer's layout of a recording (a Rerun blueprint): the 3D view over the search area and the event log on
the left; the city map (geo-referenced nets) and the time series on the right, with the track series (custody and
each UAV's estimate error) in a track-mode trial."""

from __future__ import annotations

import math

import numpy as np
import rerun.blueprint as rrb


def map_zoom(size_m: float, lat_deg: float) -> float:
    """Web-map zoom level that shows about ``size_m`` metres across a ~800 px view."""
    size_m = max(size_m, 1.0)
    metres_per_tile_z0 = 40_075_016.686 * math.cos(math.radians(lat_deg))
    return float(min(19.0, max(1.0, math.log2(metres_per_tile_z0 * (800 / 256) / (1.3 * size_m)))))


def blueprint(net, n_uavs: int, *, canyon: bool = False, geo: bool = False, track: bool = False) -> rrb.Blueprint:
    """The layout of a recording of a trial on ``net`` with ``n_uavs`` UAVs: with ``canyon`` the visible-road
    series, with ``geo`` the city map, with ``track`` the custody and estimate-error series."""
    x0, y0, x1, y1 = net.bbox
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    size = max(math.hypot(x1 - x0, y1 - y0), 10.0)
    # the 3D view opens on the search area (the whole net without one), from the south, close enough that
    # it fills the view (at 0.9 / 0.8 of the net's diagonal it filled about a third)
    a0, b0, a1, b1 = getattr(net, "area_bbox", net.bbox)
    ax, ay = (a0 + a1) / 2, (b0 + b1) / 2
    asize = max(math.hypot(a1 - a0, b1 - b0), 10.0)
    view3d = rrb.Spatial3DView(
        origin="world", name="World 3D",
        eye_controls=rrb.EyeControls3D(position=[ax, ay - 0.7 * asize, 0.6 * asize],
                                       look_target=[ax, ay, 0.0], eye_up=[0.0, 0.0, 1.0]))
    # no legends: they covered the curves, and the viewer (0.46) ignores a legend's corner; the series
    # have the UAVs' colours (as labelled in the 3D view) and their names show on hover. The scalar axes open
    # on each series' whole range (entropy 0..ln E nats, a mass 0..1, Δ 0..U(U-1), custody 0..1, an error 0..the
    # net's diagonal): auto-ranged axes change their labels' width as the data come in, and the viewer cut them
    # (at 1400 x 900: "296" for 4.296)
    U, E = int(n_uavs), net.n_edges

    def plot(origin: str, name: str, top: float | None, bottom: float = 0.0) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(visible=False),
                                  axis_y=None if top is None else rrb.ScalarAxis(range=(bottom, top)))

    series = rrb.Vertical(
        plot("scalars/entropy", "Entropy of edge pmf (per UAV, nats)", math.ceil(10 * math.log(max(E, 2))) / 10),
        plot("scalars/true_edge_mass", "Mass on the target's edge (per UAV)", 1.0),
        plot("scalars/disagreement", "Team disagreement Δ(k)", float(max(1, U * (U - 1)))),
        *([plot("scalars/visible_road", "Visible road under each footprint (m)", None)] if canyon else []),
        *([plot("scalars/custody", "Custody: the car in some footprint (0/1)", 1.1, -0.1),  # (0 off the axis)
           plot("scalars/estimate_error", "Belief estimate to the car (per UAV, m)", float(math.ceil(size / 10) * 10))]
          if track else []),
    )
    left = rrb.Vertical(view3d, rrb.TextLogView(origin="events", name="Events"), row_shares=[3, 1])
    if geo:
        lon, lat = net.xy_to_lonlat(np.float64(cx), np.float64(cy))
        mapview = rrb.MapView(origin="map", name="City map", zoom=map_zoom(size, float(lat)),
                              background=rrb.MapProvider.OpenStreetMap)
        right = rrb.Vertical(mapview, series, row_shares=[1, 1])
    else:
        right = series
    return rrb.Blueprint(rrb.Horizontal(left, right, column_shares=[3, 2]), collapse_panels=True)
