"""cosim: a UAV team searches a SUMO-driven city for a moving car.

Data flow of one trial: network -> traffic (SUMO) -> sensing -> filter -> fusion -> planner -> uav,
with the run loop in :mod:`cosim.sim` and the Rerun recorder in :mod:`cosim.viz` on the side.
"""

__version__ = "0.1.0"
