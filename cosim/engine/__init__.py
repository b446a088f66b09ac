"""The engine: the steppable :class:`Simulation` of one trial, the :class:`~cosim.engine.trial.Trial` loop that owns
its run-time state, its builder, deciders and missions, seeds, record, state views, summary and observers.

Everything that runs trials drives it: ``cosim run``, sweeps (one :class:`Runner` per worker keeps SUMO
and loaded networks across trials), ``tools/bench.py`` (stage timings through an observer) and users.

The modules import in one direction: ``simulation`` (the face) → ``trial`` (the loop) → ``decide``, ``mission``,
``state`` → ``record``; ``build`` → ``seeds``; ``runner`` (a :class:`Resources` that runs trials) above
``simulation``; ``control``, ``observers``, ``summary`` import nothing of the engine.
"""

from cosim.common.errors import ComponentError
from cosim.engine.build import TrialParts, build, check_start_positions, compile_kernels, planner_args, scenario_sensor
from cosim.engine.control import Interruptible, LiveSimulationError
from cosim.engine.decide import Decider, ExternalDecider, PlannerDecider
from cosim.engine.mission import MISSIONS, Mission, Search, Track
from cosim.engine.observers import STAGES, Observer, Progress, StageTimes
from cosim.engine.record import Event, TrialRecord
from cosim.engine.resources import Resources
from cosim.engine.runner import Runner, TrialRunner
from cosim.engine.seeds import Streams, make_streams
from cosim.engine.simulation import CHECK_TICKS, STATUSES, Simulation
from cosim.engine.state import Particles, State, plan_view, readonly
from cosim.engine.summary import format_result, versions
from cosim.engine.trial import Trial

__all__ = ["Simulation", "Trial", "Runner", "Resources", "TrialRunner", "TrialParts", "TrialRecord", "State", "Event",
           "Particles", "Observer", "Progress", "StageTimes", "STAGES", "STATUSES", "CHECK_TICKS", "ComponentError",
           "Interruptible", "LiveSimulationError", "Streams", "make_streams", "build", "check_start_positions",
           "compile_kernels", "format_result", "versions", "readonly", "plan_view", "planner_args", "Decider",
           "PlannerDecider", "ExternalDecider", "Mission", "Search", "Track", "MISSIONS", "scenario_sensor"]
