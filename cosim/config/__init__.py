"""Configuration: scenario files validated into typed dataclasses with defaults
(:mod:`cosim.config.scenario`, whose defaults are the built-in lab-grid scenario) and the TOML reader
and ``--set`` overrides (:mod:`cosim.config.toml`). Validation resolves the planner and fusion rule a
scenario names, so an unknown name is an error at load time, naming the key."""

from cosim.config.scenario import Scenario, build_scenario, check_sandbox, load_scenario, resolve_components
from cosim.config.toml import parse_override, read_toml

__all__ = ["Scenario", "build_scenario", "check_sandbox", "load_scenario", "parse_override", "read_toml",
           "resolve_components"]
