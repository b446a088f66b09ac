"""Camera occlusion (``camera.occlusion``): buildings and tunnels between the cameras and the ground.

A target inside a footprint counts as seen only when its edge is not in a tunnel and the ray from it to the
camera clears the buildings (:func:`cosim.world.buildings.sight_clear`); each frame also measures the road
under each footprint and the part of it the camera sees (:func:`cosim.world.buildings.visible_road`), for the
summary's ``canyon`` figures. docs/method.md, "Urban canyon", has the model.
"""

from __future__ import annotations

import math

import numpy as np

from cosim.world.buildings import HeightGrid, sight_clear, visible_road
from cosim.world.network import RoadNetwork


class Occlusion:
    """What the cameras of a trial cannot see: ``grid`` the buildings' height grid, ``hidden`` bool (E,) the
    edges in tunnels."""

    def __init__(self, net: RoadNetwork, grid: HeightGrid, hidden: np.ndarray):
        self.net = net
        self.grid = grid
        self.hidden = np.ascontiguousarray(hidden, dtype=np.bool_)

    def apply(self, target_x: float, target_y: float, target_edge: int, inside: np.ndarray, xyz: np.ndarray,
              yaw: np.ndarray, along: np.ndarray, across: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clear ``inside[i]`` (in place) where camera i cannot see the target; returns the visible road and the
        road under each footprint at this frame, m (U,) each."""
        g, U = self.grid.args(), len(xyz)
        hidden = self.hidden[target_edge]
        al, ac = np.broadcast_to(along, (U,)), np.broadcast_to(across, (U,))
        vis, tot = np.zeros(U), np.zeros(U)
        for i in range(U):
            if inside[i]:
                inside[i] = not hidden and sight_clear(target_x, target_y, xyz[i, 0], xyz[i, 1], xyz[i, 2], *g)
            vis[i], tot[i] = visible_road(xyz[i, 0], xyz[i, 1], xyz[i, 2], math.cos(yaw[i]), math.sin(yaw[i]),
                                          float(al[i]), float(ac[i]), self.hidden, self.net.arrays, g)
        return vis, tot
