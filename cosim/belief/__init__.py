"""What the UAVs believe: one particle filter per UAV over the road graph, batched in ``(U, N)`` arrays
with compiled kernels (:mod:`cosim.belief.particles`), the fusion maths of the paper's §3.2 (eq. 8–13,
27: :mod:`cosim.belief.fusion`) and the fusion rules a scenario picks (:mod:`cosim.belief.rules`)."""
