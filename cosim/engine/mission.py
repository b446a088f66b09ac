"""What a trial is for, as the loop's end condition: when it ends and with which status.

The loop asks its mission after every event tick (:meth:`Mission.end`) and once it reaches ``sim.max_time_s``
(:meth:`Mission.at_limit`). Two missions:

- :class:`Search` (``sim.mission = "search"``, the default, the paper's): the trial ends at the acquisition, the
  first camera frame in which a UAV's footprint holds the target and its detector says 1 (status
  ``"captured"``); a trial that reaches the limit is ``"censored"``.
- :class:`Track` (``"track"``): the acquisition is an event with its time, and the trial goes on to
  ``sim.max_time_s``: the team keeps custody of the car. At the limit its status is ``"captured"`` if the car
  was acquired at some time (so a sweep's acquisition statistics keep their meaning), else ``"censored"``.
"""

from __future__ import annotations

from typing import Any

from cosim.config.scenario import MISSIONS as MISSION_NAMES


class Mission:
    """Base class: the trial loop's end condition."""

    name: str = ""
    #: the calibration measure stops each UAV's sum at its first positive (a search), else at the fixed end
    calibration_stops_at_positive: bool = False
    #: the trial measures custody after the acquisition (:mod:`cosim.engine.custody`: the summary's ``track``)
    measures_custody: bool = False

    def end(self, trial: Any, acquired: bool) -> str | None:
        """After an event tick (``acquired``: that tick's camera frame was the trial's first acquisition): the final
        status if the trial ends now, else None."""
        return None

    def at_limit(self, trial: Any) -> str:
        """The final status of a trial that reached ``sim.max_time_s``."""
        return "censored"


class Search(Mission):
    """End at the acquisition (the paper's search)."""

    name = "search"
    calibration_stops_at_positive = True

    def end(self, trial: Any, acquired: bool) -> str | None:
        return "captured" if acquired else None


class Track(Mission):
    """Run to ``sim.max_time_s``: find the car, then keep it in view."""

    name = "track"
    measures_custody = True

    def at_limit(self, trial: Any) -> str:
        return "captured" if trial.record.acquisition is not None else "censored"


#: the missions by ``sim.mission`` (the names the scenario loader accepts)
MISSIONS: dict[str, type[Mission]] = {"search": Search, "track": Track}
assert tuple(MISSIONS) == MISSION_NAMES, "cosim.config.scenario.MISSIONS and the engine's missions differ"


def make_mission(name: str) -> Mission:
    """The mission ``name`` (``sim.mission``; validated by the scenario loader)."""
    try:
        return MISSIONS[name]()
    except KeyError:
        raise ValueError(f"unknown mission {name!r}; known: {', '.join(MISSIONS)}") from None


__all__ = ["Mission", "Search", "Track", "MISSIONS", "make_mission"]
