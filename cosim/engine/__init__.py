"""The engine: the steppable :class:`Simulation` of one trial, its builder, seeds, record, state views, summary
and observers.

Everything that runs trials drives it: ``cosim run``, sweeps (one :class:`Runner` per worker keeps SUMO
and loaded networks across trials), ``tools/bench.py`` (stage timings through an observer) and users.
"""

from cosim.common.errors import ComponentError
from cosim.engine.build import TrialParts, build, check_start_positions, compile_kernels, planner_args
from cosim.engine.observers import STAGES, Observer, Progress, StageTimes
from cosim.engine.record import TrialRecord
from cosim.engine.runner import Interruptible, LiveSimulationError, Runner, TrialRunner
from cosim.engine.seeds import Streams, make_streams
from cosim.engine.simulation import CHECK_TICKS, STATUSES, Simulation
from cosim.engine.state import Event, Particles, State, plan_view, readonly
from cosim.engine.summary import format_result, versions

__all__ = ["Simulation", "Runner", "TrialRunner", "TrialParts", "TrialRecord", "State", "Event", "Particles", "Observer",
           "Progress", "StageTimes", "STAGES", "STATUSES", "CHECK_TICKS", "ComponentError", "Interruptible",
           "LiveSimulationError", "Streams", "make_streams", "build", "check_start_positions", "compile_kernels",
           "format_result", "versions", "readonly", "plan_view", "planner_args"]
