"""The agents: UAV kinematics and altitude-based collision avoidance (:mod:`cosim.agents.uav`), the
downward camera — footprints, the detection model with false-positive rate α and false-negative rate β,
and the only place the likelihood and the α/β defaults are written (:mod:`cosim.agents.camera`) — and
the radio that carries beliefs between UAVs (:mod:`cosim.agents.radio`)."""
