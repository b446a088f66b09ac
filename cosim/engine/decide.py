"""Who chooses a UAV's next path: the decision interface of the trial loop.

When a UAV reaches a junction (and once at the start, for its first leg), the loop asks the trial's
:class:`Decider` for the UAV's path: a chain of directed edges starting at its junction, of which the UAV flies
the first and its team mates hear the rest. Two deciders come with cosim:

- :class:`PlannerDecider` (the default): each UAV's own planner (``planner.kind``) decides from what that UAV
  knows (:class:`~cosim.planning.base.PlanView`);
- :class:`ExternalDecider`: the paths come from outside the loop (the PettingZoo env ``cosim.env``,
  ``Simulation.step(actions)``). The loop pauses where UAVs must decide and after every camera frame, and goes
  on when it is given their paths; a UAV at a pause may also ask its own planner (``Simulation.plan_pending``),
  which is how the env's built-in policies reproduce ``cosim run``.

Both sit behind the same call, :meth:`Decider.path`, made by the one place that applies a decision
(:meth:`cosim.engine.trial.Trial.plan`: the team's coordination state, the UAV's new path, the error message
naming who decided). A decider of your own (a scripted policy) subclasses :class:`Decider` and is passed as
``Simulation(..., decider=...)``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from cosim.planning.base import PlanView


class Decider:
    """Base class: :meth:`path` gives UAV ``i``'s path at a junction."""

    #: the loop pauses where UAVs must decide (and at camera frames), for decisions made outside it
    pauses: bool = False

    def path(self, trial: Any, i: int, view: "PlanView") -> np.ndarray:
        """UAV ``i``'s next path (edge indices, a chain from ``view.node``), given what it knows (``view``)."""
        raise NotImplementedError

    def who(self, trial: Any, i: int) -> str:
        """Who decides for UAV ``i``, for error messages."""
        return type(self).__name__


class PlannerDecider(Decider):
    """Each UAV's planner decides (``planner.kind``; the trial's ``parts.planners``)."""

    def path(self, trial: Any, i: int, view: "PlanView") -> np.ndarray:
        return trial.parts.planners[i].plan(view)

    def who(self, trial: Any, i: int) -> str:
        return f"planner {trial.scenario.planner.kind!r}"


class ExternalDecider(Decider):
    """The paths come from outside the loop: set ``actions[i]`` for each pending UAV before the loop goes on."""

    pauses = True

    def __init__(self) -> None:
        self.actions: dict[int, np.ndarray] = {}  #: the paths given for the UAVs that must decide now

    def path(self, trial: Any, i: int, view: "PlanView") -> np.ndarray:
        return self.actions.pop(i)

    def who(self, trial: Any, i: int) -> str:
        return "the external decision"


__all__ = ["Decider", "PlannerDecider", "ExternalDecider"]
