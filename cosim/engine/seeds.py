"""The trial's random streams: two seeds, each expanded with ``numpy.random.SeedSequence``.

``seed`` (the world: target start and turns, SUMO's ``--seed``, background traffic) and ``agent_seed``
(cameras, filters, radio loss, planners) are each expanded into one generator per component, always
in the same order, so adding a component at the end never shifts another's draws. Observers (the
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
    filter: np.random.Generator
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
        filter=np.random.default_rng(agents[1]),
        radio=np.random.default_rng(agents[2]),
        planners=[np.random.default_rng(s) for s in agents[3].spawn(n_uavs)],
        fusion=np.random.default_rng(agents[4]),
    )
