"""One trial with the usual trimmings: recording, progress, a wall-time limit (what ``cosim run`` does)."""

from __future__ import annotations

from typing import Any, Iterable

from cosim.config.scenario import Scenario
from cosim.engine import Interruptible, Observer, Progress, Runner, Simulation


def trial_observers(*, rrd: str | None = None, spawn: bool = False, progress: bool = False) -> list[Observer]:
    """The built-in observers for a recording (``rrd`` file and/or live viewer) and a progress line."""
    out: list[Observer] = []
    if progress:
        out.append(Progress())
    if rrd or spawn:
        from cosim.viz import RecorderObserver

        out.append(RecorderObserver(rrd, spawn=spawn))
    return out


def run_trial(sc: Scenario | str | None, seed: int, agent_seed: int | None = None, *, rrd: str | None = None,
              spawn: bool = False, progress: bool = False, trial_timeout_s: float | None = None,
              observers: Iterable[Observer] = (), runner: Runner | None = None) -> dict[str, Any]:
    """Run one trial to its end and return its summary.

    ``rrd`` records it into a Rerun file, ``spawn`` streams it to a live viewer, ``progress`` prints a
    progress line on stderr; ``observers`` are added after those. Without ``runner`` SUMO is started for
    this trial and closed after it.
    """
    with Interruptible():  # from here on a Ctrl-C ends the trial at its first event (imports, network load)
        obs = trial_observers(rrd=rrd, spawn=spawn, progress=progress) + list(observers)
        with Simulation(sc, seed, agent_seed, obs, runner=runner, trial_timeout_s=trial_timeout_s) as sim:
            return sim.run()


def observer_class(spec: str, *, base_dir: str | None = None, key: str = "--observer"):
    """The observer ``spec`` names (``"module:attr"``: an :class:`~cosim.engine.Observer` subclass, or any
    callable that returns an Observer when called with no arguments), imported as planners are
    (:func:`cosim.common.registry.load_attr`: ``base_dir``, the current folder, then ``sys.path``). A
    :class:`~cosim.common.errors.UserError` naming ``key`` when it cannot be imported or is no observer."""
    from cosim.common.errors import UserError
    from cosim.common.registry import load_attr

    if not isinstance(spec, str) or ":" not in spec:
        raise UserError(f"must be 'module:attr' (an Observer subclass of your own), got {spec!r}", key=key)
    obj = load_attr(spec, base_dir=base_dir, key=key, what="observer")
    if isinstance(obj, type) and not issubclass(obj, Observer):
        raise UserError(f"{spec!r} is a class but not a cosim.Observer subclass", key=key)
    if not callable(obj):
        raise UserError(f"{spec!r} is not an Observer subclass (nor a callable that returns one)", key=key)
    return obj


def make_observers(specs, *, base_dir: str | None = None, key: str = "--observer") -> list[Observer]:
    """One new observer per spec (see :func:`observer_class`)."""
    from cosim.common.errors import UserError

    out = []
    for spec in specs:
        obs = observer_class(spec, base_dir=base_dir, key=key)()
        if not isinstance(obs, Observer):
            raise UserError(f"{spec!r} returned a {type(obs).__name__}, not a cosim.Observer", key=key)
        out.append(obs)
    return out
