"""The world the UAVs search: the road network (:mod:`cosim.world.network`: SUMO net → arrays, CSR
successors, position lookup tables, lon/lat), the target and background traffic in SUMO
(:mod:`cosim.world.traffic`, the only module that imports libsumo) and the per-user network cache with
the built-in grids (:mod:`cosim.world.cache`)."""

from cosim.world.network import RoadNetwork, load_network

__all__ = ["RoadNetwork", "load_network"]
