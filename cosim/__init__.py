"""cosim: a UAV team searches a SUMO-driven city for a moving car.

The package in layers, each importing only the ones before it::

    common    errors, atomic files, registries
    world     road network, SUMO traffic, the network cache
    agents    UAVs, the camera model (the likelihood, α/β defaults), the radio
    belief    particle filters, fusion maths and fusion rules
    planning  the Planner base class, the paper's MI planner, the random baselines
    config    scenarios: TOML, defaults, validation, --set overrides
    osm       importing OpenStreetMap cities
    engine    Simulation (the steppable trial), seeds, state views, summary, observers
    env       the PettingZoo environment (extra 'env')
    viz       Rerun recording
    study     one trial with recording (run_trial), sweeps, the results store, executors
    report    statistics and figures
    cli       the command line

The public names below are imported on first use, so ``import cosim`` stays cheap.
"""

__version__ = "0.1.0"

_PUBLIC = {
    "Simulation": "cosim.engine", "Runner": "cosim.engine", "State": "cosim.engine", "Observer": "cosim.engine",
    "Progress": "cosim.engine", "StageTimes": "cosim.engine", "Event": "cosim.engine",
    "Planner": "cosim.planning", "PlanView": "cosim.planning", "PlannerContext": "cosim.planning",
    "PLANNERS": "cosim.planning",
    "FusionRule": "cosim.belief.rules", "Messages": "cosim.belief.rules", "CameraFrame": "cosim.belief.rules",
    "FUSION_RULES": "cosim.belief.rules",
    "Scenario": "cosim.config.scenario", "load_scenario": "cosim.config.scenario",
    "RoadNetwork": "cosim.world.network", "load_network": "cosim.world.network",
    "RecorderObserver": "cosim.viz", "run_trial": "cosim.study.trial", "UserError": "cosim.common.errors",
}

__all__ = ["__version__", *_PUBLIC]


def __getattr__(name: str):
    mod = _PUBLIC.get(name)
    if mod is None:
        raise AttributeError(f"module 'cosim' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(__all__)
