"""The trial's random streams: two seeds, each expanded with ``numpy.random.SeedSequence``.

``seed`` (the world: target start and turns, SUMO's ``--seed``, background traffic) and ``agent_seed``
(cameras, filters, radio loss, planners) are each expanded into one generator per component, always
in the same order, so adding a component at the end never shifts another's draws. The filters and the
planners have one generator per UAV (children of their component's seed), so UAVs can run in parallel
threads without their draws depending on the order. Observers (the
recorder, progress) draw nothing, so they cannot change a run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Streams:
    """The trial's random generators, one per component."""

    target: np.random.Generator
    sumo_seed: int
    camera: np.random.Generator
    filters: list[np.random.Generator]  #: one per UAV's filter (so the filters' rows can run in parallel)
    radio: np.random.Generator
    planners: list[np.random.Generator]
    fusion: np.random.Generator  #: the fusion rule's own (the centralised team filter draws from it)


def make_streams(seed: int, agent_seed: int, n_uavs: int) -> Streams:
    world = np.random.SeedSequence(int(seed)).spawn(2)
    agents = np.random.SeedSequence(int(agent_seed)).spawn(5)  # children 0-3 are those of spawn(4): unchanged
    return Streams(
        target=np.random.default_rng(world[0]),
        sumo_seed=int(world[1].generate_state(1)[0] % (2**31 - 1)),
        camera=np.random.default_rng(agents[0]),
        filters=[np.random.default_rng(s) for s in agents[1].spawn(n_uavs)],
        radio=np.random.default_rng(agents[2]),
        planners=[np.random.default_rng(s) for s in agents[3].spawn(n_uavs)],
        fusion=np.random.default_rng(agents[4]),
    )
