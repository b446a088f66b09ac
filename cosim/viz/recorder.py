"""Rerun recorder: an optional observer that draws a trial in 3D, on a map and as time series.

This is the only module of cosim that imports ``rerun`` (0.41). It reads the state it is handed and
never changes it; it draws no random numbers (the recording id, when not given, is a ``uuid4`` from
the operating system, which touches no generator of the trial), so switching it on or off cannot change
a single draw of a trial.

Entities (all times on the ``sim_time`` duration timeline, seconds)::

    world                       ViewCoordinates RIGHT_HAND_Z_UP                  static
    world/map/roads             LineStrips3D, one strip per edge, z = 0          static
    world/target                Boxes3D (centre + heading)                       log_tick
    world/uav/{i}               Boxes3D (the UAV's position)                     log_tick
    world/uav/{i}/footprint     LineStrips3D, the closed ground rectangle        log_tick
    world/uav/{i}/path          LineStrips3D, the planned path at altitude       log_paths
    world/uav/{i}/particles     Points3D, a strided subsample coloured by weight, log_particles
                                or (filter.motion = destinations) by the sector of
                                its destination's bearing (heading_colors)
    world/uav/{i}/pmf           LineStrips3D, one strip per edge: geometry static,
                                colours (edge pmf) per call                      log_pmf
    world/comms                 LineStrips3D, one segment per linked UAV pair    log_tick
    world/target_route          LineStrips3D, the target's route to its destination,
                                and world/target_destination Points3D (trips) log_target_route
    map/roads                   GeoLineStrings                                   static (geo nets)
    map/target                  GeoPoints                                        log_tick (geo nets)
    map/uavs                    GeoPoints, one per UAV                           log_tick (geo nets)
    map/footprints              GeoLineStrings, one per UAV                      log_tick (geo nets)

(geo nets: an imported city, whose projection places it on Earth; not a built-in grid, whose anchor
only gives it lon/lat.)
    scalars/entropy             Scalars, one series per UAV                      log_scalars
    scalars/true_edge_mass      Scalars, one series per UAV                      log_scalars
    scalars/disagreement        Scalars, Δ(k) of Prop. 3                         log_scalars
    world/uav/{i}/estimate      Points3D, the UAV's belief estimate of the car   log_track (track)
    scalars/custody             Scalars, 1 while the car is in some footprint    log_track (track)
    scalars/estimate_error      Scalars, each estimate's distance to the car, m  log_track (track)
    events                      TextLog                                          log_event

Size: styles (colours, radii, labels, the pmf strips' geometry) are logged once as static data, so a
call sends only what changes: positions, or for a pmf one RGBA colour per edge (quantized to a small
palette, which the file's compression squeezes well). Everything is float32 / uint8.

Speed: a ``rr.log`` call costs ~0.1 ms of Python and serialisation, more than a simulated tick, so the
per-tick data (poses, footprints, links, particles, pmfs, scalars) is buffered per entity and sent
with ``send_columns``, one chunk per entity every ``flush_s`` of wall time (0.25 s: a live viewer
lags by that much) and at :meth:`Recorder.close`. The rows and their ``sim_time`` stamps are those
``rr.log`` would have sent. Paths and events (rare) are logged at once.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from pathlib import Path
from types import TracebackType
from typing import Iterable, Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cosim.common.atomic import commit, discard, reserve_temp
from cosim.common.errors import UserError
from cosim.viz.colors import (ROAD_RGB, TARGET_RGB, heading_colors, margin_colors, pmf_colors,  # noqa: F401 - re-exported
                              subsample_indices, uav_color, weight_colors)
from cosim.viz.layout import blueprint
from cosim.world.cache import on_world_map

TIMELINE = "sim_time"
_FLUSH_TIMEOUT_S = 120.0
VIEWER_PORT = 9876  # rerun's default gRPC port
_log = logging.getLogger(__name__)

SPAWN_HINT = ("use --serve-web (Rerun's web viewer on 127.0.0.1, for a browser here or over ssh), or record "
              "with --rrd FILE and open it later with `cosim view FILE --web`")


def check_display(key: str = "--spawn", hint: str = SPAWN_HINT) -> None:
    """A live viewer needs a display: on Linux without ``DISPLAY`` or ``WAYLAND_DISPLAY`` say so in one
    line at once (the viewer itself would print its windowing errors and die after many seconds)."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise UserError(f"a live viewer needs a display, and neither DISPLAY nor WAYLAND_DISPLAY is set; {hint}",
                        key=key)


def _spawn_viewer(rec, *, connect: bool) -> None:
    """Start the Rerun viewer that ships with rerun-sdk (found beside this Python, else on PATH)."""
    import socket

    check_display()
    exe = Path(sys.executable).parent / "rerun"
    hint = SPAWN_HINT
    try:
        rr.spawn(port=VIEWER_PORT, connect=connect, recording=rec,
                 executable_path=str(exe) if exe.exists() else None)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"cannot start the Rerun viewer ({first}); {hint}", key="--spawn") from None
    try:  # spawn() only warns when the viewer dies at once (e.g. no display): check it listens
        socket.create_connection(("127.0.0.1", VIEWER_PORT), timeout=2.0).close()
    except OSError:
        raise UserError(f"the Rerun viewer did not start (no display?); {hint}", key="--spawn") from None


#: fields whose elements are Python objects: rows are joined as lists (the others are arrays, whose
#: rows are concatenated: strips as ``(n, points, dims)`` arrays, which rerun converts in one go)
_LIST_FIELDS = frozenset({"rotation_axis_angles"})


class _ColumnBuffer:
    """Rows of time-varying components, per entity, waiting to be sent with ``send_columns``."""

    def __init__(self) -> None:
        self.rows: dict[str, tuple[type, list[float], list[int], dict[str, list]]] = {}

    def add(self, entity: str, archetype: type, t: float, n: int, **fields) -> None:
        """One row at time ``t`` with ``n`` elements; each field holds the row's ``n`` elements."""
        entry = self.rows.get(entity)
        if entry is None:
            entry = self.rows[entity] = (archetype, [], [], {k: [] for k in fields})
        _, times, lengths, cols = entry
        times.append(t)
        lengths.append(n)
        for k, x in fields.items():
            if k in _LIST_FIELDS:
                cols[k].extend(x)
            else:
                cols[k].append(x)

    def send(self, rec) -> None:
        for entity, (archetype, times, lengths, cols) in self.rows.items():
            data = {k: (x if k in _LIST_FIELDS else np.concatenate(x)) for k, x in cols.items()}
            rec.send_columns(entity, indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(times))],
                             columns=archetype.columns(**data).partition(lengths))
        self.rows.clear()


class Recorder:
    """One Rerun recording of one trial (file, viewer, or both).

    Parameters
    ----------
    net
        The :class:`~cosim.world.network.RoadNetwork` of the trial.
    n_uavs
        Number of UAVs (entities ``world/uav/0 .. n_uavs-1``).
    rrd_path
        Where the ``.rrd`` file ends up. Data go to a temporary ``.part`` file beside it (parent
        folders are created) that :meth:`close` renames onto ``rrd_path``; an exception inside a
        ``with Recorder(...)`` block deletes it, so a failed trial never leaves a file that looks whole.
    spawn
        Open a Rerun viewer and stream to it (as well as to the file, if ``rrd_path`` is given).
    app_id, recording_id
        Rerun application and recording ids (``recording_id`` defaults to a fresh uuid4).
    geo
        Draw the map view and the ``map/*`` entities (lat/lon): by default for a network with a real
        geo-reference (:func:`cosim.world.cache.on_world_map`: an imported city, not a built-in grid).
    particle_subsample
        At most this many particles per UAV per :meth:`log_particles` call (evenly strided).
    uav_altitude_m
        Height at which planned paths are drawn.
    track
        A track-mode trial: the belief estimates and the custody and error series (:meth:`log_track`).

    Raises
    ------
    ValueError
        With neither ``rrd_path`` nor ``spawn`` (the caller should not build a Recorder then), or
        ``n_uavs < 1`` or ``particle_subsample < 1``.
    """

    def __init__(self, net, *, n_uavs: int, rrd_path: str | os.PathLike | None = None, spawn: bool = False,
                 connect: str | None = None, canyon: bool = False, track: bool = False, app_id: str = "cosim",
                 recording_id: str | None = None, geo: bool | None = None,
                 particle_subsample: int = 500, uav_altitude_m: float = 20.0, flush_s: float = 0.25) -> None:
        if rrd_path is None and not spawn and not connect:
            raise ValueError("Recorder needs rrd_path, spawn=True or connect (without any, do not build one)")
        if int(n_uavs) < 1:
            raise ValueError(f"n_uavs must be >= 1, got {n_uavs}")
        if int(particle_subsample) < 1:
            raise ValueError(f"particle_subsample must be >= 1, got {particle_subsample}")
        self.net = net
        self.n_uavs = int(n_uavs)
        self.particle_subsample = int(particle_subsample)
        self.uav_altitude_m = float(uav_altitude_m)
        self.geo = on_world_map(net) if geo is None else bool(geo and getattr(net, "has_geo", False))
        self.rrd_path: Path | None = Path(rrd_path) if rrd_path is not None else None
        self.spawn = bool(spawn or connect)  # a live viewer (spawned, or a server at ``connect``)
        self.canyon = bool(canyon)  # camera occlusion: a series of the visible road under each footprint
        self.track = bool(track)  # a track-mode trial: estimates, custody and error (log_track)
        self._tmp: Path | None = None
        self._closed = False
        self._map_logged = False
        self._buf = _ColumnBuffer()
        self.flush_s = float(flush_s)
        self._last_send = time.perf_counter()

        # per-edge strips (float32), shared by the roads and every UAV's pmf
        xy = np.asarray(net.shape_xy, dtype=np.float32)
        self._xyz = np.concatenate([xy, np.zeros((len(xy), 1), np.float32)], axis=1)
        self._split = np.asarray(net.shape_ptr[1:-1], dtype=np.int64)

        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        if not self.rec.is_enabled():
            # RERUN=off in the environment: every call would be dropped and the file left empty
            raise RuntimeError("Rerun logging is disabled (environment variable RERUN=off); "
                               "unset it to record")
        layout = self.blueprint()
        try:
            if self.rrd_path is not None:
                self._tmp = reserve_temp(self.rrd_path)
            if connect:  # a running server (cosim run --serve-web), and the file if asked for
                sinks = [rr.GrpcSink(connect)] + ([rr.FileSink(str(self._tmp))] if self._tmp is not None else [])
                self.rec.set_sinks(*sinks)
            elif spawn and self._tmp is not None:
                # viewer and file: spawn without connecting, then tee the stream into both sinks
                _spawn_viewer(self.rec, connect=False)
                self.rec.set_sinks(rr.GrpcSink(), rr.FileSink(str(self._tmp)))
            elif spawn:
                _spawn_viewer(self.rec, connect=True)
            else:
                self.rec.save(str(self._tmp))
            # default *and* active: a viewer that already knows app_id would otherwise keep its old layout
            self.rec.send_blueprint(layout, make_active=True, make_default=True)
            self._log_styles()
        except BaseException:
            self.abort()
            raise

    # ------------------------------------------------------------ lifecycle
    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Flush, finalize the file (footer) and rename it onto ``rrd_path``. Idempotent."""
        if self._closed:
            return
        try:
            self._send()
            self.rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
        except RuntimeError as exc:
            if not self.spawn:
                self.abort()  # the file did not get all its data: it must not look whole
                raise
            # with a viewer, a failed flush is the gRPC side (viewer closed or never reachable);
            # the file sink is independent and is still finalized below
            _log.warning("cosim.viz: could not flush to the Rerun viewer (%s); the file is kept", exc)
        self._closed = True
        self.rec.disconnect()  # drops the sinks: the file sink writes its footer and closes
        if self._tmp is not None and self.rrd_path is not None:
            commit(self._tmp, self.rrd_path)
            self._tmp = None

    def abort(self) -> None:
        """Stop recording and delete the temporary file; nothing appears at ``rrd_path``. Idempotent."""
        self._closed = True
        self._buf.rows.clear()
        with contextlib.suppress(Exception):
            self.rec.disconnect()
        discard(self._tmp)
        self._tmp = None

    @property
    def closed(self) -> bool:
        return self._closed

    # --------------------------------------------------------------- helpers
    def _time(self, t: float) -> None:
        if self._closed:
            raise RuntimeError("Recorder is closed")
        self.rec.set_time(TIMELINE, duration=float(t))

    def _row(self, entity: str, archetype: type, t: float, n: int, **fields) -> None:
        """Buffer one row (see the module docstring); sends the buffers every ``flush_s`` of wall time."""
        if self._closed:
            raise RuntimeError("Recorder is closed")
        self._buf.add(entity, archetype, float(t), n, **fields)
        if time.perf_counter() - self._last_send >= self.flush_s:
            self._send()

    def _send(self) -> None:
        self._buf.send(self.rec)
        self._last_send = time.perf_counter()

    def _strips(self, z: float = 0.0) -> list[np.ndarray]:
        xyz = self._xyz
        if z:
            xyz = xyz.copy()
            xyz[:, 2] = z
        return np.split(xyz, self._split)

    def _lat_lon(self, xy: np.ndarray) -> np.ndarray:
        """``(..., 2)`` network metres -> ``(..., 2)`` (lat, lon) degrees, float64 (geo needs it)."""
        xy = np.asarray(xy, dtype=np.float64)
        lon, lat = self.net.xy_to_lonlat(xy[..., 0], xy[..., 1])
        return np.stack([np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)], axis=-1)

    def blueprint(self) -> rrb.Blueprint:
        """The viewer's layout of this recording (:func:`cosim.viz.layout.blueprint`)."""
        return blueprint(self.net, self.n_uavs, canyon=self.canyon, geo=self.geo, track=self.track)

    def _log_styles(self) -> None:
        """Static styles, so that timed calls only carry what changes."""
        rec = self.rec
        U = self.n_uavs
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        # the target has no label (it is the one red box): its label sat under the label of the UAV above it
        rec.log("world/target", rr.Boxes3D(half_sizes=[[2.3, 1.0, 0.8]], colors=[TARGET_RGB],
                                           fill_mode=rr.components.FillMode.Solid), static=True)
        rec.log("world/comms", rr.LineStrips3D.from_fields(colors=[(0, 200, 255)],
                                                           radii=rr.Radius.ui_points(1.5)), static=True)
        for i in range(U):
            c = uav_color(i)
            base = f"world/uav/{i}"
            rec.log(base, rr.Boxes3D(half_sizes=[[1.5, 1.5, 0.4]], colors=[c], labels=[f"uav {i}"],
                                     fill_mode=rr.components.FillMode.Solid), static=True)
            rec.log(f"{base}/footprint", rr.LineStrips3D.from_fields(colors=[c], radii=rr.Radius.ui_points(2.0)),
                    static=True)
            rec.log(f"{base}/path", rr.LineStrips3D.from_fields(colors=[c], radii=rr.Radius.ui_points(1.5)),
                    static=True)
            rec.log(f"{base}/particles", rr.Points3D.from_fields(radii=rr.Radius.ui_points(2.0)), static=True)
        names = [f"uav {i}" for i in range(U)]
        colors = [uav_color(i) for i in range(U)]
        rec.log("scalars/entropy", rr.SeriesLines(names=names, colors=colors), static=True)
        rec.log("scalars/true_edge_mass", rr.SeriesLines(names=names, colors=colors), static=True)
        rec.log("scalars/disagreement", rr.SeriesLines(names=["Δ(k)"], colors=[(0, 0, 0)]), static=True)
        if self.canyon:
            rec.log("scalars/visible_road", rr.SeriesLines(names=names, colors=colors), static=True)
        if self.track:
            rec.log("scalars/custody", rr.SeriesLines(names=["custody"], colors=[TARGET_RGB]), static=True)
            rec.log("scalars/estimate_error", rr.SeriesLines(names=names, colors=colors), static=True)
            for i in range(U):  # a small disc in the UAV's colour on the road, where its belief puts the car
                rec.log(f"world/uav/{i}/estimate", rr.Points3D.from_fields(colors=[colors[i]],
                                                                           radii=rr.Radius.ui_points(6.0)), static=True)
        if self.geo:
            # the map view draws no text: class ids name the points (the viewer shows them on hover and in the
            # selection panel), and the target is drawn larger than any UAV
            rec.log("map", rr.AnnotationContext([rr.ClassDescription(info=rr.AnnotationInfo(id=0, label="target",
                                                                                           color=TARGET_RGB))]
                                                + [rr.ClassDescription(info=rr.AnnotationInfo(id=i + 1, label=f"uav {i}",
                                                                                            color=colors[i]))
                                                   for i in range(U)]), static=True)
            rec.log("map/target", rr.GeoPoints.from_fields(colors=[TARGET_RGB], radii=rr.Radius.ui_points(9.0),
                                                           class_ids=[0]), static=True)
            rec.log("map/uavs", rr.GeoPoints.from_fields(colors=colors, radii=rr.Radius.ui_points(6.0),
                                                         class_ids=list(range(1, U + 1))), static=True)
            rec.log("map/footprints", rr.GeoLineStrings.from_fields(colors=colors, radii=rr.Radius.ui_points(2.0)),
                    static=True)

    # ------------------------------------------------------------------ data
    def log_map(self) -> None:
        """Static map: roads as 3D line strips at z = 0 (and GeoLineStrings on a geo-referenced net).

        Also the per-UAV pmf strips' geometry (colours come with each :meth:`log_pmf`).
        """
        if self._closed:
            raise RuntimeError("Recorder is closed")
        rec = self.rec
        rec.log("world/map/roads", rr.LineStrips3D(self._strips(), colors=[ROAD_RGB],
                                                    radii=rr.Radius.ui_points(1.0)), static=True)
        for i in range(self.n_uavs):
            # each UAV's belief a little higher than the previous one's, above the roads
            rec.log(f"world/uav/{i}/pmf", rr.LineStrips3D(self._strips(0.2 * (i + 1)),
                                                          radii=rr.Radius.ui_points(3.0)), static=True)
        if self.geo:
            ll = self._lat_lon(self.net.shape_xy)
            rec.log("map/roads", rr.GeoLineStrings(lat_lon=np.split(ll, self._split), colors=[ROAD_RGB],
                                                   radii=rr.Radius.ui_points(1.5)), static=True)
        self._map_logged = True

    def log_buildings(self, buildings) -> None:
        """Static buildings (a :class:`cosim.world.buildings.Buildings`): extruded footprints as one 3D mesh
        (``world/buildings``; roofs triangulated with shapely's constrained Delaunay, walls as quads) and
        outlines on the map (``map/buildings``)."""
        import shapely

        if self._closed:
            raise RuntimeError("Recorder is closed")
        verts, tris, base = [], [], 0
        outlines = []
        for b in range(buildings.n):
            rings = buildings.rings(b)
            hgt = float(buildings.height[b])
            poly = shapely.Polygon(rings[0], holes=rings[1:])
            for ring in rings:  # walls
                n = len(ring)
                bottom = np.column_stack([ring, np.zeros(n)])
                top = np.column_stack([ring, np.full(n, hgt)])
                verts += [bottom, top]
                k = np.arange(n)
                k1 = (k + 1) % n
                tris.append(np.column_stack([base + k, base + k1, base + n + k1]))
                tris.append(np.column_stack([base + k, base + n + k1, base + n + k]))
                base += 2 * n
            roof = shapely.constrained_delaunay_triangles(poly)
            for tri in shapely.get_parts(roof):
                xy = np.asarray(tri.exterior.coords)[:3]
                verts.append(np.column_stack([xy, np.full(3, hgt)]))
                tris.append(np.array([[base, base + 1, base + 2]]))
                base += 3
            outlines.append(np.vstack([rings[0], rings[0][:1]]))
        if not verts:
            return
        rec = self.rec
        rec.log("world/buildings", rr.Mesh3D(vertex_positions=np.vstack(verts).astype(np.float32),
                                             triangle_indices=np.vstack(tris).astype(np.uint32),
                                             albedo_factor=[(170, 170, 180, 255)]), static=True)
        if self.geo:
            rec.log("map/buildings", rr.GeoLineStrings(lat_lon=[self._lat_lon(o) for o in outlines],
                                                       colors=[(120, 120, 130)], radii=rr.Radius.ui_points(0.8)),
                    static=True)

    def log_tick(self, t: float, *, target_xy, target_heading: float, uav_xyz, footprints,
                 links: Iterable[Sequence[int]], link_margin_db: Sequence[float] | None = None) -> None:
        """Poses at time ``t``.

        Parameters
        ----------
        target_xy
            ``(2,)`` target position, metres.
        target_heading
            Target heading, radians counter-clockwise from +x (east).
        uav_xyz
            ``(U, 3)`` UAV positions, metres.
        footprints
            ``(U, 4, 2)`` ground corners of each camera footprint, in order around the rectangle.
        links
            ``(i, j)`` pairs of UAVs within communication range.
        link_margin_db
            With the obstacle radio: each link's received power above the threshold, dB; the links are then
            coloured by it, red at 0 dB through yellow to green at 30 dB and more.
        """
        U = self.n_uavs
        txy = np.asarray(target_xy, dtype=np.float32).reshape(2)
        uav = np.asarray(uav_xyz, dtype=np.float32).reshape(U, 3)
        fp = np.asarray(footprints, dtype=np.float32).reshape(U, 4, 2)
        self._row("world/target", rr.Boxes3D, t, 1, centers=np.array([[txy[0], txy[1], 0.8]], np.float32),
                  rotation_axis_angles=[rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(target_heading))])
        loops = np.concatenate([fp, fp[:, :1]], axis=1)  # (U, 5, 2), closed
        loops3 = np.concatenate([loops, np.full((U, 5, 1), 0.15, np.float32)], axis=2)
        for i in range(U):
            self._row(f"world/uav/{i}", rr.Boxes3D, t, 1, centers=uav[i:i + 1])
            self._row(f"world/uav/{i}/footprint", rr.LineStrips3D, t, 1, strips=loops3[i:i + 1])
        pairs = np.asarray([tuple(p) for p in links], dtype=np.intp).reshape(-1, 2)
        if link_margin_db is None:
            self._row("world/comms", rr.LineStrips3D, t, len(pairs), strips=uav[pairs])
        else:
            self._row("world/comms", rr.LineStrips3D, t, len(pairs), strips=uav[pairs],
                      colors=margin_colors(np.asarray(link_margin_db, dtype=float).reshape(len(pairs))))
        if self.geo:
            self._row("map/target", rr.GeoPoints, t, 1, positions=self._lat_lon(txy)[None, :])
            self._row("map/uavs", rr.GeoPoints, t, U, positions=self._lat_lon(uav[:, :2]))
            self._row("map/footprints", rr.GeoLineStrings, t, U, line_strings=self._lat_lon(loops))

    def log_paths(self, t: float, uav: int, path_edges) -> None:
        """Planned path of UAV ``uav`` (edge indices, in order) as one strip at the flight altitude."""
        self._time(t)
        pts = self._route_points(path_edges)
        if pts is None:
            self.rec.log(f"world/uav/{uav}/path", rr.LineStrips3D.from_fields(strips=[]))
            return
        pts[:, 2] = self.uav_altitude_m
        self.rec.log(f"world/uav/{uav}/path", rr.LineStrips3D.from_fields(strips=[pts]))

    def _route_points(self, edges) -> np.ndarray | None:
        """The shape points (a new (P, 3) float32 array, z = 0) of ``edges`` in order, or None for no edge."""
        edges = np.asarray(edges, dtype=np.int64).reshape(-1)
        if edges.size == 0:
            return None
        ptr = np.asarray(self.net.shape_ptr)
        return self._xyz[np.concatenate([np.arange(ptr[e], ptr[e + 1]) for e in edges])]

    def log_target_route(self, t: float, route_edges, destination: int) -> None:
        """The target's route (edge indices, in order, to ``destination``) as one strip just above the roads, and
        the destination edge's midpoint as a point (``target.behaviour = "trips"``); both toggle in the viewer."""
        self._time(t)
        pts = self._route_points(route_edges)
        if pts is not None:
            pts[:, 2] = 0.3  # just above the roads
        self.rec.log("world/target_route", rr.LineStrips3D.from_fields(strips=[] if pts is None else [pts],
                                                                       colors=[TARGET_RGB],
                                                                       radii=rr.Radius.ui_points(2.5)))
        if destination >= 0:
            pts = self._route_points([destination])
            mid = pts[len(pts) // 2].copy()
            mid[2] = 0.5
            self.rec.log("world/target_destination", rr.Points3D([mid], colors=[TARGET_RGB],
                                                                  radii=rr.Radius.ui_points(10.0),
                                                                  labels=["destination"]))

    def log_particles(self, t: float, uav: int, xy, w, dest_xy=None) -> None:
        """A deterministic subsample of UAV ``uav``'s particles, coloured by weight, or with ``dest_xy`` by where
        each one is going.

        ``xy`` is ``(N, 2)`` metres, ``w`` ``(N,)`` weights; ``dest_xy`` ``(N, 2)``: each particle's destination
        (the middle of its destination edge, ``filter.motion = "destinations"``), drawn as the colour of the
        bearing's sector from the particle (:func:`heading_colors`). At most ``particle_subsample`` points,
        evenly strided over the particle index (no random numbers).
        """
        xy = np.asarray(xy)
        w = np.asarray(w)
        idx = subsample_indices(len(xy), self.particle_subsample)
        pts = np.empty((len(idx), 3), dtype=np.float32)
        pts[:, :2] = xy[idx]
        pts[:, 2] = 0.5
        if dest_xy is None:
            colors = weight_colors(w[idx])
        else:
            d = np.asarray(dest_xy)[idx] - xy[idx]
            colors = heading_colors(np.arctan2(d[:, 1], d[:, 0]))
        self._row(f"world/uav/{uav}/particles", rr.Points3D, t, len(idx), positions=pts, colors=colors)

    def log_pmf(self, t: float, uav: int, pmf) -> None:
        """UAV ``uav``'s edge pmf ``(E,)`` as the colours of its road strips (one batch).

        The strips themselves are static (logged by :meth:`log_map`, which this calls if needed).
        """
        if not self._map_logged:
            self.log_map()
        p = np.asarray(pmf).reshape(-1)
        if p.size != self.net.n_edges:
            raise ValueError(f"pmf has {p.size} entries, the network {self.net.n_edges} edges")
        self._row(f"world/uav/{uav}/pmf", rr.LineStrips3D, t, p.size, colors=pmf_colors(p))

    def log_scalars(self, t: float, *, entropy, true_edge_mass, disagreement: float) -> None:
        """Per-UAV entropy of the edge pmf and mass on the target's true edge (``(U,)`` each), and the
        team disagreement Δ(k) of Prop. 3."""
        U = self.n_uavs
        self._row("scalars/entropy", rr.Scalars, t, U, scalars=np.asarray(entropy, dtype=np.float64).reshape(U))
        self._row("scalars/true_edge_mass", rr.Scalars, t, U,
                  scalars=np.asarray(true_edge_mass, dtype=np.float64).reshape(U))
        self._row("scalars/disagreement", rr.Scalars, t, 1, scalars=np.array([float(disagreement)]))

    def log_track(self, t: float, estimates_xy, custody: bool, error_m) -> None:
        """A frame of a track-mode trial after the acquisition: each UAV's belief estimate of the car ``(U, 2)``
        metres (NaN: none), whether the car was in custody, and each estimate's distance to the car ``(U,)``, m."""
        U = self.n_uavs
        xy = np.asarray(estimates_xy, dtype=np.float32).reshape(U, 2)
        for i in range(U):
            ok = bool(np.isfinite(xy[i]).all())
            pts = np.array([[xy[i, 0], xy[i, 1], 1.0]], np.float32) if ok else np.zeros((0, 3), np.float32)
            self._row(f"world/uav/{i}/estimate", rr.Points3D, t, len(pts), positions=pts)
        self._row("scalars/custody", rr.Scalars, t, 1, scalars=np.array([1.0 if custody else 0.0]))
        self._row("scalars/estimate_error", rr.Scalars, t, U, scalars=np.asarray(error_m, dtype=np.float64).reshape(U))

    def log_visible_road(self, t: float, metres) -> None:
        """Per-UAV visible road length under the footprint at the last frame (camera occlusion), m."""
        self._row("scalars/visible_road", rr.Scalars, t, self.n_uavs,
                  scalars=np.asarray(metres, dtype=np.float64).reshape(self.n_uavs))

    _LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")

    def log_event(self, t: float, text: str, level: str = "INFO") -> None:
        """A line in the event log (detections, fusions). ``level``: TRACE, DEBUG, INFO, WARN, ERROR,
        CRITICAL (``WARNING`` is accepted as WARN)."""
        self._time(t)
        lv = str(level).upper()
        lv = "WARN" if lv == "WARNING" else lv
        if lv not in self._LEVELS:
            raise ValueError(f"unknown log level {level!r}; use one of {', '.join(self._LEVELS)}")
        self.rec.log("events", rr.TextLog(str(text), level=lv))
