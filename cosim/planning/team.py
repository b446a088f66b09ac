"""What team mates tell each other about their plans (``planner.coordinate``): the plan inboxes.

With coordination on, every message also carries its sender's plan (its current edge, how far along it is,
and the rest of its path: 4 bytes per edge id + 8), and each UAV keeps the latest plan it received from each
team mate, which its planner reads as :attr:`~cosim.planning.base.PlanView.team_plans`. UAVs that plan at the
same tick plan in id order, and a plan made at that tick by a lower-id UAV in radio range counts as received.
"""

from __future__ import annotations

import numpy as np

from cosim.planning.base import TeamPlan


class PlanInboxes:
    """Each UAV's latest plan from each team mate; ``on`` is ``planner.coordinate``."""

    def __init__(self, n_uavs: int, on: bool):
        self.on = bool(on)
        self.inbox: list[dict[int, TeamPlan]] = [{} for _ in range(n_uavs)]
        self._planned_tick = np.full(n_uavs, -1, dtype=np.int64)

    def before_plan(self, i: int, tick: int, xy: np.ndarray, radius_m: float, plan_of) -> None:
        """UAV ``i`` is about to plan at ``tick``: the plans lower-id UAVs made at this tick within ``radius_m``
        (``xy`` (U, 2) the team's positions; ``plan_of(j)`` a UAV's :class:`TeamPlan` now) count as received."""
        if not self.on:
            return
        for j in np.flatnonzero(self._planned_tick[:i] == tick):
            if radius_m > 0 and np.hypot(*(xy[j] - xy[i])) <= radius_m:
                self.inbox[i][int(j)] = plan_of(int(j))

    def planned(self, i: int, tick: int) -> None:
        self._planned_tick[i] = tick

    def outgoing(self, plans: list[TeamPlan]) -> np.ndarray | None:
        """The bytes each message carries for its sender's plan (None without coordination)."""
        return np.array([4 * len(q.edges) + 8 for q in plans]) if self.on else None

    def deliver(self, delivered: np.ndarray, plans: list[TeamPlan]) -> None:
        """A comms tick delivered ``delivered[j, i]``: receiver i now holds sender j's plan."""
        for j, i in zip(*np.nonzero(delivered)):
            self.inbox[int(i)][int(j)] = plans[int(j)]

    def received(self, i: int) -> dict[int, TeamPlan]:
        return dict(self.inbox[i])
