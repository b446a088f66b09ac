"""What trials share in one process: loaded networks, the one SUMO instance and the measure of free cores."""

from __future__ import annotations

from pathlib import Path

from cosim.common.threads import CoreMonitor
from cosim.world.network import RoadNetwork, load_network
from cosim.world.traffic import Traffic


class Resources:
    """What trials may share in one process: loaded networks, the one SUMO instance (libsumo allows one per
    process) and the measure of free cores (:class:`~cosim.common.threads.CoreMonitor`). A
    :class:`~cosim.engine.simulation.Simulation` without one makes its own; sweeps keep a
    :class:`~cosim.engine.runner.Runner` (one of these that also runs trials) per worker, so a trial's start-up
    is a SUMO reload, not a start."""

    def __init__(self) -> None:
        self.networks: dict[tuple[str, float], RoadNetwork] = {}  #: loaded networks by (path, mtime)
        self.traffic: Traffic | None = None
        self.cores = CoreMonitor()

    def network(self, path: Path) -> RoadNetwork:
        """The network at ``path``, loaded once per file version."""
        path = Path(path).resolve()
        key = (str(path), path.stat().st_mtime if path.exists() else 0.0)
        net = self.networks.get(key)
        if net is None:
            net = load_network(path)
            self.networks[key] = net
        return net

    def traffic_for(self, net: RoadNetwork, dt: float) -> Traffic:
        """The process's SUMO wrapper, set to ``net`` and ``dt`` (started or reloaded by the trial)."""
        if self.traffic is None:
            self.traffic = Traffic(net, dt)
        else:
            self.traffic.net = net
            self.traffic.dt = dt
        return self.traffic

    def close(self) -> None:
        """Close SUMO (the networks stay loaded)."""
        if self.traffic is not None:
            self.traffic.close()
            self.traffic = None

    def __enter__(self) -> "Resources":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
