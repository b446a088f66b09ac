"""All UAVs' particle filters in one bank (:class:`ParticleBank`): the arrays ``[U, N]``, the prior, and the Python
face of the kernels (a camera frame, the camera update, resampling, histograms, eq. 28 and the Hellinger comms tick).

The kernels live by job: :mod:`~cosim.belief.structs` (the structs), :mod:`~cosim.belief.motion` (the motion model),
:mod:`~cosim.belief.update` (the camera update), :mod:`~cosim.belief.resample`, :mod:`~cosim.belief.relocate`
(eq. 28's relocation and scaling) and :mod:`~cosim.belief.frames` (the row loops). See :mod:`cosim.belief.particles`
for the model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from cosim.belief.bins import Bins
from cosim.belief.frames import (CHANNEL, FOLD, GIVEN, JOINT, frame, frame_par, fuse_rows, fuse_rows_par,
                                 parallel_rows, predict)
from cosim.belief.motion import NO_STREET, StreetSpeeds
from cosim.belief.relocate import relocate_row, scale_to_pmf
from cosim.belief.resample import sum_sq, systematic
from cosim.belief.structs import LOOK_FIELDS, FuseScratch, make_filter_arrays, make_fuse_scratch, make_look, row_cells
from cosim.belief.update import observe_items
from cosim.world.network import RoadNetwork

_EMPTY = np.zeros(0)


def _per_uav(x, U: int) -> np.ndarray:
    """A float64 ``(U,)`` array from a scalar or an array of U values."""
    a = np.asarray(x, dtype=np.float64)
    return a if a.shape == (U,) else np.full(U, float(a))



def _row_generators(rng, U: int) -> list[np.random.Generator]:
    """The rows' generators: ``rng`` itself if it is a sequence of U generators, else ``rng.spawn(U)``."""
    if isinstance(rng, np.random.Generator):
        return list(rng.spawn(U))
    gens = list(rng)
    if len(gens) != U or not all(isinstance(g, np.random.Generator) for g in gens):
        raise ValueError(f"rng: need one numpy Generator or a sequence of {U} (one per UAV), got {rng!r}")
    return gens



class ParticleBank:
    """All UAVs' particle filters.

    Parameters
    ----------
    net : road network.
    n_uavs, n_particles : U, N.
    max_speed_mps : the target's maximum speed (known to the filters).
    speed_noise_mps : σ of the speed random walk, m/s per sqrt(s).
    refresh_prob : per-particle, per-frame probability of re-appearing uniformly on the network.
    rng : the filters' random streams: a sequence of U generators (row i draws only from ``rng[i]``), or
        one generator, whose ``spawn(U)`` children are then the rows' streams. Because each row has its own
        stream, the rows can run in parallel threads and a result never depends on the thread count.
    bins : the cells of the pmfs (:class:`cosim.belief.bins.Bins`): None for whole edges. Every pmf the bank
        makes or takes (:meth:`frame`, :meth:`histogram`, :meth:`apply_pmfs`, :meth:`fuse_inboxes`) is over
        its ``bins.n`` cells; :meth:`edge_pmf` sums them per edge.
    """

    def __init__(self, net: RoadNetwork, n_uavs: int, n_particles: int, *, max_speed_mps: float,
                 speed_noise_mps: float = 1.0, refresh_prob: float = 0.0, resample_threshold: float = 0.5,
                 rng: np.random.Generator | Sequence[np.random.Generator], bins: Bins | None = None,
                 turn_cum: np.ndarray | None = None, next_hop=None, street: StreetSpeeds | None = None,
                 channels: bool = False, channel_floor: float = 1e-3):
        self.net = net
        #: the ``channel`` fusion rule's log factors are kept (:mod:`cosim.belief.channel`), with its floor ε
        self.channels = bool(channels)
        self.channel_floor = float(channel_floor)
        #: the street speeds (``filter.speed = "street"``, :func:`cosim.belief.motion.street_speeds`), or None
        self.street = street
        if street is not None and street.u_edge.shape[0] != net.n_edges:
            raise ValueError(f"street: made for {street.u_edge.shape[0]} edges, the network has {net.n_edges}")
        #: the motion model's turns: None uniform (the paper), else a turn model's ``cum`` (slots of net.succ)
        self.turn_cum = np.zeros(0) if turn_cum is None else np.ascontiguousarray(turn_cum, dtype=np.float64)
        if self.turn_cum.shape[0] not in (0, net.succ.shape[0]):
            raise ValueError(f"turn_cum: {self.turn_cum.shape[0]} slots, the network has {net.succ.shape[0]} turns")
        #: the destinations model: a :class:`cosim.world.routes.NextHopTable` of ``net``, or None
        self.next_hop = next_hop
        if next_hop is not None:
            if self.turn_cum.shape[0]:
                raise ValueError("turn_cum and next_hop: one motion model at a time")
            if next_hop.next_edge.shape[0] != net.n_edges:
                raise ValueError(f"next_hop: made for {next_hop.next_edge.shape[0]} edges, the network has "
                                 f"{net.n_edges}")
            self._nh_next = np.ascontiguousarray(next_hop.next_edge, dtype=np.int32)
            self._nh_cum = np.ascontiguousarray(next_hop.dest_cum, dtype=np.float64)
        else:
            self._nh_next, self._nh_cum = np.zeros((0, 0), dtype=np.int32), np.zeros(0)
        self.bins = Bins(net) if bins is None else bins  #: the pmfs' cells
        if self.bins.n_edges != net.n_edges:
            raise ValueError(f"bins: made for {self.bins.n_edges} edges, the network has {net.n_edges}")
        self.n_bins = self.bins.n  #: B, the length of every pmf the bank makes or takes
        self.U = int(n_uavs)
        self.N = int(n_particles)
        self.vmax = float(max_speed_mps)
        self.sigma = float(speed_noise_mps)
        self.refresh_prob = float(refresh_prob)
        self.resample_threshold = float(resample_threshold)
        self.rngs = _row_generators(rng, self.U)
        self.gens = numba.typed.List(self.rngs)  # what the kernels take (cheaper to pass than a Generator)
        # the prior (and a collapsed filter's restart) covers the search area; refresh the whole network
        self._prior_len = np.ascontiguousarray(net.area_length, dtype=np.float64)
        self._prior_cum = np.cumsum(self._prior_len)
        self._state = {"edge": np.empty((self.U, self.N), dtype=np.int32), "s": np.empty((self.U, self.N)),
                       "v": np.empty((self.U, self.N)), "w": np.full((self.U, self.N), 1.0 / self.N),
                       "resamples": np.zeros(self.U, dtype=np.int64), "collapses": np.zeros(self.U, dtype=np.int64),
                       "dest": np.zeros((self.U, self.N if next_hop is not None else 0), dtype=np.int32),
                       "wait": np.zeros((self.U, self.N if street is not None else 0)),
                       "lacc": np.zeros((self.U, self.U if channels else 0, self.N))}
        self._who = np.empty(self.N, dtype=np.int64)  # scratch of the kernels (particle indices of a row)
        #: run the rows of the comms ticks' kernels (and of :meth:`frame` by default) in parallel threads: None
        #: for :func:`parallel_rows`; the belief backend sets it (the result is the same either way)
        self.parallel: bool | None = None
        #: this frame's footprints and likelihood factors (:meth:`frame` fills them; the belief worker too)
        self.look_arrays = tuple(np.zeros((self.U, 2)) if f == "xy" else np.zeros(self.U) for f in LOOK_FIELDS)
        self.look = make_look(self.look_arrays)
        self._items = None  # (capacity, arrays, Look) of observe_items, made on first use
        self._scratch = None  # the FuseScratch of the comms ticks, made on first use
        self.set_sight(None)
        self.uniform_prior()

    # the particle arrays and counters: fixed arrays (the kernels' struct holds them); assigning writes in place
    def _get(name):  # noqa: N805 - a property factory in the class body
        def get(self) -> np.ndarray:
            return self._state[name]

        def put(self, value) -> None:
            self._state[name][...] = value

        return property(get, put, doc=f"``{name}`` of every UAV's filter (assigning to it writes in place)")

    edge, s, v, w = _get("edge"), _get("s"), _get("v"), _get("w")
    resamples, collapses = _get("resamples"), _get("collapses")
    #: with the destinations model each particle's destination: an index into ``next_hop.dest`` (U, N); (U, 0)
    #: without the model
    dest = _get("dest")
    #: with the street speeds each particle's remaining wait at a junction, s (U, N); (U, 0) without them
    wait = _get("wait")
    #: with ``channels`` each particle's log factors since the last exchange with each team mate (U, U, N)
    lacc = _get("lacc")
    del _get

    def set_sight(self, grid=None, hidden: np.ndarray | None = None, default_z_m: float = 0.0) -> None:
        """Camera occlusion (``camera.occlusion``): ``grid`` a :class:`cosim.world.buildings.HeightGrid`,
        ``hidden`` bool (E,) edges in tunnels; a particle in a footprint then counts as inside only if the
        camera sees it. ``default_z_m``: the camera height of frames that carry none. None: no occlusion."""
        self.sight = (grid, hidden, float(default_z_m))  #: what set_sight was given (to give another bank the same)
        if grid is None:
            sight = (False, np.zeros((1, 1), dtype=np.float32), 0.0, 0.0, 1.0, np.zeros(self.net.n_edges, bool))
        else:
            hid = np.zeros(self.net.n_edges, bool) if hidden is None else np.ascontiguousarray(hidden, dtype=np.bool_)
            sight = (True, *grid.args(), hid)
        self.sight_default_z = float(default_z_m)
        #: the bank as the kernels take it (:class:`FilterArrays`)
        #: the fields of :attr:`arrays` (to build another struct over the same arrays: the belief worker's own)
        self.arrays_fields = (self.edge, self.s, self.v, self.w, self.resamples, self.collapses, self.vmax,
                              self.refresh_prob, self.resample_threshold, self._prior_cum, self._prior_len, *sight,
                              *self.bins.fields, self.turn_cum, self.dest, self._nh_next, self._nh_cum,
                              *((*NO_STREET[:3], self.wait, *NO_STREET[4:]) if self.street is None
                                else self.street.fields(self.wait)), self.lacc)
        self.arrays = make_filter_arrays(self.arrays_fields)

    def set_measure(self, x: float, y: float, r_m: float) -> None:
        """The next frames also estimate where the car is and the mass within ``r_m`` of (``x``, ``y``), the car
        (the track measures; ``r_m`` = 0: not). Read them with :meth:`estimates`."""
        f = LOOK_FIELDS
        a = self.look_arrays
        a[f.index("tx")][:], a[f.index("ty")][:], a[f.index("near_r")][:] = x, y, r_m

    def estimates(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(est_x, est_y, mass_near), (U,) each, of the last frame that measured (:meth:`set_measure`)."""
        f, a = LOOK_FIELDS, self.look_arrays
        return a[f.index("est_x")], a[f.index("est_y")], a[f.index("mass_near")]

    @property
    def prior_mass(self) -> np.ndarray:
        """(U,) each row's mass inside its footprint before the last camera frame's update: C(S) of eq. 34 as the
        filter predicted it (the array the kernels write; copy what you keep)."""
        return self.look_arrays[LOOK_FIELDS.index("c_in")]

    def _parallel(self) -> bool:
        return parallel_rows(self.U) if self.parallel is None else bool(self.parallel)

    def _cz(self, z, n: int) -> np.ndarray:
        if z is None:
            return np.full(n, self.sight_default_z)
        return _per_uav(z, n) if np.ndim(z) == 0 else np.ascontiguousarray(z, dtype=np.float64).reshape(n)

    def fill_look(self, likelihood, uav_xy, yaw, half_along, half_across, uav_z) -> None:
        """Write a frame's footprints and likelihood factors into :attr:`look` (``likelihood`` None: the cameras
        are off and only ``uav_z`` matters)."""
        xy, yaw_, ha, hc, lk_in, lk_out, cz = self.look_arrays[:7]
        U = self.U
        if likelihood is None:
            for a in (xy, yaw_, ha, hc, lk_in, lk_out):
                a[...] = 0.0
        else:
            xy[:] = np.asarray(uav_xy, dtype=np.float64).reshape(U, 2)
            yaw_[:] = yaw
            ha[:], hc[:] = half_along, half_across
            lk_in[:], lk_out[:] = likelihood
        cz[:] = self._cz(uav_z, U)

    # ---------------------------------------------------------------- prior
    def _uniform_positions(self, gen: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``n`` points drawn from ``gen`` uniformly over the search area's roads (the whole network's without
        one): (edge, s)."""
        g = gen.random(n) * self._prior_cum[-1]
        e = np.searchsorted(self._prior_cum, g, side="right")
        e = np.minimum(e, self.net.n_edges - 1)
        start = self._prior_cum[e] - self._prior_len[e]
        s = np.clip(g - start, 0.0, self._prior_len[e])
        return e.astype(np.int32), s

    def uniform_prior(self, uav: int | None = None) -> None:
        """Reset UAV ``uav`` (or all) to the uniform prior over the search area's length
        (:attr:`~cosim.world.network.RoadNetwork.in_area`: the whole network without a search area)."""
        for i in range(self.U) if uav is None else (int(uav),):
            gen = self.rngs[i]  # ``random(N)`` positions, then ``random(N)`` speeds (as a collapsed frame does)
            self.edge[i], self.s[i] = self._uniform_positions(gen, self.N)
            self.v[i] = gen.random(self.N) * self.vmax
            if self.next_hop is not None:  # then ``random(N)`` destinations (:func:`draw_dest`)
                j = np.searchsorted(self._nh_cum, gen.random(self.N), side="right")
                self.dest[i] = np.minimum(j, self._nh_cum.shape[0] - 1)
            self.wait[i] = 0.0
            self.w[i] = 1.0 / self.N

    # -------------------------------------------------------------- predict
    def predict(self, dt: float) -> None:
        """Propagate every particle ``dt`` seconds with the road-graph motion model.

        Random numbers: row i draws from its own generator ``rngs[i]``, in this order:
        ``standard_normal(N)`` for the speeds (if σ > 0); one ``random()`` for each particle that
        passed its edge's end, in particle order (when a particle crosses several junctions in one
        frame the fractional remainder ``u·deg − j`` serves as the next uniform, which is again
        uniform and independent of the choice ``j``); then, if ``refresh_prob > 0``, the particles that
        re-appear: ``geometric(p)`` gaps between them (each particle independently with probability p;
        the draw that passes the row's end is the last), ``random()`` for each one's position, then
        ``random()`` for each one's speed.

        With the destinations model (``next_hop``) a particle past its edge's end draws no uniform for its
        turn: it takes the next hop towards its destination; on arriving there, or where the table has no
        route, it draws a new destination (``random()``, :func:`draw_dest`) until one has a route (at most
        :data:`MAX_DEST_DRAWS` times, then ``random()`` for a uniform turn). Re-appearing particles draw a
        destination after their speeds.
        """
        predict(self.gens, self.arrays, self._who, float(dt), self.sigma_sqrt(dt), self.net.arrays)

    def sigma_sqrt(self, dt: float) -> float:
        """σ √dt of the speed random walk over ``dt`` seconds (0 without noise)."""
        return self.sigma * math.sqrt(dt) if self.sigma > 0 else 0.0

    # ---------------------------------------------------------------- frame
    def frame(self, dt: float, likelihood: tuple[np.ndarray, np.ndarray] | None = None,
              uav_xy: np.ndarray | None = None, yaw: np.ndarray | None = None, half_along=None,
              half_across=None, uav_z=None, parallel: bool | None = None) -> np.ndarray:
        """One camera frame of every filter in one compiled pass; returns the edge pmfs ``(U, E)``.

        ``likelihood`` is ``(lk_in, lk_out)`` per UAV, the camera model's p(z | inside / outside the
        footprint) for this frame's detections (:func:`cosim.agents.sensor.likelihood_factors`).
        Row after row: :meth:`predict` (``dt``), then, when ``likelihood`` is given, the camera correction of
        :meth:`observe` (with its collapse recovery) and systematic resampling when due (one
        ``random()`` for the row), then the row's edge histogram (eq. 6). For one UAV it equals
        ``predict``, ``observe``, ``resample_if_needed`` and ``histogram`` called in turn, draw for
        draw; with several UAVs, too, since each row draws only from its own generator. With ``parallel``
        (default: :attr:`parallel`) the rows run in parallel threads; the result is the same.
        Without ``likelihood`` (camera off) the filters only predict.
        """
        hist = np.empty((self.U, self.n_bins))
        self.fill_look(likelihood, uav_xy, yaw, half_along, half_across, uav_z)
        par = self._parallel() if parallel is None else parallel
        (frame_par if par else frame)(self.gens, self.arrays, hist, self.net.arrays, self.look, float(dt),
                                      self.sigma_sqrt(dt), likelihood is not None)
        return hist

    # --------------------------------------------------------------- update
    def positions(self) -> np.ndarray:
        """Ground points ``(U, N, 2)`` of all particles."""
        return self.net.positions(self.edge, self.s)

    def observe(self, likelihood: tuple[np.ndarray, np.ndarray], uav_xy: np.ndarray, yaw: np.ndarray,
                half_along: np.ndarray, half_across: np.ndarray, uav_z=None) -> None:
        """Camera correction of every filter in one pass (eq. 3 with eq. 30-33).

        Equivalent to ``update(Cameras.likelihood(z, in_footprint(positions(), ...)))`` without the
        ``(U, N)`` temporaries: a particle inside UAV i's footprint is weighted by ``lk_in[i]``, one
        outside by ``lk_out[i]`` (``likelihood`` = :func:`cosim.agents.sensor.likelihood_factors`);
        then weights are renormalised (a row whose weights all vanish restarts from the prior, counted in
        ``collapses``).
        """
        U = self.U
        self.observe_items(np.arange(U), likelihood, np.asarray(uav_xy, dtype=np.float64).reshape(U, 2), yaw,
                           np.broadcast_to(np.asarray(half_along, dtype=np.float64), (U,)),
                           np.broadcast_to(np.asarray(half_across, dtype=np.float64), (U,)), uav_z)

    def observe_items(self, rows, likelihood: tuple[np.ndarray, np.ndarray], xy: np.ndarray, yaw: np.ndarray,
                      half_along: np.ndarray, half_across: np.ndarray, z=None) -> np.ndarray:
        """Camera frames applied to chosen rows, in order, in one compiled call (eq. 3 per frame).

        Item k multiplies row ``rows[k]``'s weights by the likelihood of one footprint (centre ``xy[k]``,
        ``yaw[k]``, half sizes) and detection (``likelihood`` = per-item ``(lk_in, lk_out)``), then
        normalises that row. A row whose weights all vanish restarts from the prior (counted in
        ``collapses``). Fusion rules that exchange camera frames use it (no predict, no resampling).
        Returns the rows touched, sorted.
        """
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        K = rows.size
        if K == 0:
            return rows
        if self._items is None or self._items[0] < K:  # per-item buffers, grown as needed
            cap = max(K, 2 * self.U)
            arrays = tuple(np.zeros((cap, 2)) if f == "xy" else np.zeros(cap) for f in LOOK_FIELDS)
            self._items = (cap, arrays, make_look(arrays))
        _, arrays, look = self._items
        bxy, byaw, bha, bhc, bin_, bout, bcz = arrays[:7]
        yaw = np.asarray(yaw, dtype=np.float64)
        bxy[:K] = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        bha[:K], bhc[:K] = half_along, half_across
        bin_[:K], bout[:K] = likelihood
        bcz[:K] = self._cz(z, K)
        ok = observe_items(rows, self.arrays, self.net.arrays, look, np.cos(yaw), np.sin(yaw))
        for i in np.unique(rows[~ok]):
            self.collapses[i] += 1
            self.uniform_prior(int(i))
        return np.unique(rows)

    def update(self, likelihood: np.ndarray) -> None:
        """Bayes correction (eq. 3) with ``likelihood (U, N)``; recovers from weight collapse."""
        self.w *= likelihood
        tot = self.w.sum(axis=1)
        bad = ~(tot > 0) | ~np.isfinite(tot)
        if bad.any():
            for i in np.nonzero(bad)[0]:
                self.collapses[i] += 1
                self.uniform_prior(int(i))  # the likelihood was of the old positions: start afresh, uniform
            tot = np.where(bad, 1.0, tot)
        self.w /= tot[:, None]

    def n_eff(self) -> np.ndarray:
        """1 / Σ w² per UAV (summed in particle order, as :meth:`frame` does)."""
        return 1.0 / sum_sq(self.w)

    def resample_if_needed(self) -> np.ndarray:
        """Systematic resampling of the UAVs whose N_eff < threshold · N; returns which resampled."""
        need = self.n_eff() < self.resample_threshold * self.N
        rows = np.nonzero(need)[0]
        if rows.size == 0:
            return need
        u0 = np.array([self.rngs[i].random() for i in rows])
        systematic(rows.astype(np.int64), u0, self.arrays)
        self.w[rows] = 1.0 / self.N
        self.resamples[rows] += 1
        return need

    # ------------------------------------------------------------ histogram
    def histogram(self) -> np.ndarray:
        """The pmfs of all UAVs over the cells, ``(U, B)``: the edge pmfs E_w(i, e) of eq. 6, or with sub-edge bins
        the same sums per bin."""
        B = self.n_bins
        flat = self.bins.of(self.edge, self.s) + (np.arange(self.U, dtype=np.int64) * B)[:, None]
        return np.bincount(flat.ravel(), weights=self.w.ravel(), minlength=self.U * B).reshape(self.U, B)

    def histogram_one(self, i: int) -> np.ndarray:
        """Row ``i`` of :meth:`histogram`."""
        return np.bincount(self.bins.of(self.edge[i], self.s[i]), weights=self.w[i], minlength=self.n_bins)

    def edge_pmf(self, pmf: np.ndarray) -> np.ndarray:
        """The edge pmfs ``(..., E)`` of pmfs over the cells ``(..., B)`` (the same array with whole edges)."""
        return self.bins.to_edges(pmf)

    # --------------------------------------------------------------- fusion
    @property
    def scratch(self) -> "FuseScratch":
        """The comms ticks' working arrays (:class:`FuseScratch`; the belief worker shares them)."""
        if self._scratch is None:
            U, E, N = self.U, self.n_bins, self.N
            length = np.asarray(self.bins.length, dtype=np.float64)  # the channel rule's floor: ε π by length
            floor = self.channel_floor * length / length.sum()
            self._scratch_arrays = (np.empty((U, E)), np.empty((U, E)), np.empty((U, N), dtype=np.int64),
                                    np.empty((U, N), dtype=self.edge.dtype), np.zeros(U, dtype=np.int64),
                                    np.ones(U, dtype=np.bool_), np.zeros(U, dtype=np.bool_), floor,
                                    np.zeros((U, U, E) if self.channels else (0, 0, 0)))
            self._scratch = make_fuse_scratch(self._scratch_arrays)
        return self._scratch

    @property
    def scratch_arrays(self) -> tuple:
        """The numpy arrays of :attr:`scratch`, in :data:`FUSE_FIELDS` order."""
        self.scratch  # noqa: B018 - made on first use
        return self._scratch_arrays

    def apply_pmf(self, i: int, fused: np.ndarray, own: np.ndarray | None = None,
                  out: np.ndarray | None = None) -> int:
        """Reweight UAV ``i``'s particles so its histogram equals ``fused`` (eq. 28), over the cells (edges, or
        with sub-edge bins the bins).

        ``w_k ← w_k F(e_k) / E_w(i, e_k)``, with ``own`` = E_w(i, ·), the row's current histogram
        (:meth:`histogram_one` if not given). Mass that ``fused`` puts on cells where UAV i has no
        particle would vanish under eq. 28, so particles are moved there (uniform along the cell):
        the lowest-weight particles are relocated, each new cell getting about ``F(e) N`` of them (at
        least one), and every cell's particles are finally scaled to sum to ``F(e)``. Returns the
        number of particles relocated; the row's new histogram is written into ``out`` if given.
        """
        own = np.ascontiguousarray(self.histogram_one(i) if own is None else own, dtype=np.float64)
        fused = np.ascontiguousarray(fused, dtype=np.float64)
        hist = np.empty(self.n_bins) if out is None else out
        cell = row_cells(self.arrays, int(i), np.empty(self.N, dtype=self.edge.dtype))
        moved = relocate_row(self.rngs[i], int(i), self.arrays, own, fused, self._who,
                             np.empty(self.N, dtype=self.edge.dtype), cell)
        # scale each edge's particles to sum to fused(e); within an edge the weights keep their ratios
        # (the histogram passed in is the row's when no particle moved)
        if not scale_to_pmf(i, self.arrays, fused, hist, _EMPTY if moved else own, cell):  # nothing left
            self.collapses[i] += 1
            self.uniform_prior(i)
            hist[:] = self.histogram_one(i)
        return moved

    def apply_pmfs(self, fused: np.ndarray, rows: np.ndarray, pmf: np.ndarray) -> np.ndarray:
        """:meth:`apply_pmf` for every UAV i with ``rows[i]``, in one compiled call (the same draws: each row
        draws only from its own generator); ``pmf (U, E)`` holds the UAVs' current histograms and receives the
        new ones. Returns the number of particles relocated per UAV."""
        self.scratch_arrays[1][:] = fused  # X.fused: the targets
        self.scratch_arrays[6][:] = np.asarray(rows, dtype=np.bool_).reshape(self.U)  # X.got: who takes them
        return self._post_fusion(GIVEN, pmf, _NO_PAYLOAD, _NO_DELIVERY)[0]

    def fuse_inboxes(self, pmf: np.ndarray, payload: np.ndarray, delivered: np.ndarray,
                     joint: bool = False, mode: int | None = None) -> np.ndarray:
        """A comms tick of the Hellinger rules in one compiled pass: every receiver's fused pmf
        (:func:`cosim.belief.fusion.fuse_inboxes`: the sequential fold of eq. 27, or with ``joint`` the
        barycentre of its own pmf and all its messages), then eq. 28 (:meth:`apply_pmfs`) for each receiver
        that got a message. ``pmf (U, E)`` holds the rows' histograms and receives the new ones; ``payload
        (U, E)`` the senders' pmfs, ``delivered[j, i]`` whether i got j's message. Draw for draw and bit for
        bit the two calls in turn (each receiver's row is independent, so the rows run in parallel threads
        when :func:`parallel_rows`); returns bool (U,): which receivers got anything. ``mode``
        :data:`~cosim.belief.frames.CHANNEL`: the channel filter instead (:mod:`cosim.belief.channel`; the bank needs
        ``channels``)."""
        U, E = self.U, self.n_bins
        if mode == CHANNEL and not self.channels:
            raise ValueError("the channel filter needs a bank made with channels=True")
        payload = _read_only(np.ascontiguousarray(payload, dtype=np.float32))
        delivered = _read_only(np.ascontiguousarray(delivered, dtype=np.bool_))
        if payload.shape != (U, E) or delivered.shape != (U, U):
            raise ValueError(f"payload: need ({U}, {E}), got {payload.shape}; delivered: need ({U}, {U}), "
                             f"got {delivered.shape}")
        return self._post_fusion((JOINT if joint else FOLD) if mode is None else mode, pmf, payload, delivered)[1]

    def _post_fusion(self, mode, pmf, payload, delivered) -> tuple[np.ndarray, np.ndarray]:
        U, E = self.U, self.n_bins
        if pmf.shape != (U, E) or pmf.dtype != np.float64 or not pmf.flags.c_contiguous or not pmf.flags.writeable:
            raise ValueError(f"pmf: need a writeable C-contiguous float64 ({U}, {E}) array (the rows' histograms)")
        X = self.scratch
        (fuse_rows_par if self._parallel() else fuse_rows)(self.gens, mode, self.arrays, self.net.arrays, pmf,
                                                            payload, delivered, X)
        moved, ok, got = self._scratch_arrays[4:7]
        self.restart_collapsed(pmf, ok)
        return moved.copy(), got.copy()

    def restart_collapsed(self, pmf: np.ndarray, ok: np.ndarray) -> None:
        """Restart the rows with nothing left after eq. 28's scaling (``ok`` False) from the uniform prior,
        counting each in ``collapses``; ``pmf`` gets their new histograms."""
        if not ok.all():
            for i in np.flatnonzero(~ok):
                self.collapses[i] += 1
                self.uniform_prior(int(i))
                pmf[i] = self.histogram_one(int(i))


def _read_only(a: np.ndarray) -> np.ndarray:
    if not a.flags.writeable:
        return a
    v = a.view()
    v.flags.writeable = False  # the engine's messages are read-only: one kernel signature for every caller
    return v


_NO_PAYLOAD = _read_only(np.zeros((0, 0), dtype=np.float32))  # what the kernels' GIVEN mode gets for messages
_NO_DELIVERY = _read_only(np.zeros((0, 0), dtype=np.bool_))
