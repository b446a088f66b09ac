"""The filter kernels compiled (or loaded from numba's cache) ahead of a trial, on tiny banks over the trial's
network: every kernel the loop calls, with the argument types it calls them with."""

from __future__ import annotations

import numba
import numpy as np

from cosim.belief.bank import ParticleBank
from cosim.belief.frames import CHANNEL
from cosim.world.network import RoadNetwork


def compile_kernels(net: RoadNetwork, parallel: bool | None = None) -> None:
    """Compile (or load from numba's cache) the filter kernels on a two-particle bank over ``net``;
    draws nothing from any generator the caller owns. ``parallel``: the row-parallel variants too (None: when
    this process may use more than one thread now, the only case in which :func:`parallel_rows` picks them;
    they take about a quarter of the filters' cold compile, which a one-thread sweep or test worker skips)."""
    if parallel is None:
        parallel = numba.get_num_threads() > 1
    variants = (False, True) if parallel else (False,)
    bank = ParticleBank(net, 1, 2, max_speed_mps=1.0, refresh_prob=0.5, rng=np.random.default_rng(0))
    one = np.ones(1)
    lk = (np.full(1, 0.9), np.full(1, 0.1))
    for par in variants:
        bank.frame(0.1, lk, np.zeros((1, 2)), np.zeros(1), one, one, parallel=par)
        bank.frame(0.1, parallel=par)
    bank.predict(0.1)
    bank.observe(lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.observe_items(np.zeros(1, dtype=np.int64), lk, np.zeros((1, 2)), np.zeros(1), one, one)
    bank.resample_if_needed()
    bank.w[:] = [[1.0, 0.0]]
    bank.resample_if_needed()
    own = bank.histogram_one(0)
    B = bank.n_bins
    bank.apply_pmf(0, np.full(B, 1.0 / B), own, np.empty(B))
    bank.apply_pmfs(np.full((1, B), 1.0 / B), np.ones(1, dtype=bool), bank.histogram())
    # a two-UAV bank: the reweighting kernels, rows one after another (and in parallel threads with
    # ``parallel``), and the Hellinger rules' comms tick with read-only messages as the engine passes them
    two = ParticleBank(net, 2, 2, max_speed_mps=1.0, rng=np.random.default_rng(0))
    for par in variants:
        two.parallel = par
        two.apply_pmfs(np.full((2, B), 1.0 / B), np.ones(2, dtype=bool), two.histogram())
        two.fuse_inboxes(two.histogram(), two.histogram(), ~np.eye(2, dtype=bool))
    ch = ParticleBank(net, 2, 2, max_speed_mps=1.0, rng=np.random.default_rng(0), channels=True)
    for par in variants:
        ch.parallel = par
        ch.frame(0.1, (np.full(2, 0.9), np.full(2, 0.1)), np.zeros((2, 2)), np.zeros(2), np.ones(2), np.ones(2),
                 parallel=par)
        ch.fuse_inboxes(ch.histogram(), ch.histogram(), ~np.eye(2, dtype=bool), mode=CHANNEL)
