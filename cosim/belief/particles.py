"""Particle filters over the road graph: one per UAV, batched in arrays ``[U, N]`` (paper §2.1, §3.2).

State of particle k of UAV i (the paper's θ = {e, p, v}, with p in metres instead of [0, 1]):
``edge[i, k]`` (int32), ``s[i, k]`` metres along the edge's polyline, ``v[i, k]`` m/s, and a
normalised weight ``w[i, k]``.

Motion model (the target's own model): ``s += v dt``; at an edge's end the particle carries its
overshoot onto a successor drawn uniformly (``succ[succ_ptr[e] + floor(u deg[e])]``), as the target
chooses at junctions (``filter.motion = "random_turns"``, the paper's), or from the turn model
P(next | edge) of :func:`cosim.world.routes.turn_model` (``"turn_model"``: the first ``j`` with
``u < cum[succ_ptr[e] + j]``, one uniform still); the speed follows a random walk ``v += N(0, σ² dt)`` reflected into
``[0, v_max]``. A particle also *re-appears* uniformly anywhere on the network with probability
``refresh_prob`` per frame (a mixture motion model). Without it, many frames of z = 0 plus resampling
can leave no particle where the target really is, and the filter would never find it again.

Correction (eq. 3): ``w ← w p(z | x)`` with the camera likelihood of :mod:`cosim.agents.sensor`, then
normalised. If every weight collapses to zero (e.g. α = 0 and a detection with no particle in the
footprint), the filter re-seeds that UAV uniformly over the network with uniform weights and counts
the event in ``collapses`` (documented recovery, never a division by zero); the next frame corrects it.

Resampling: systematic, when N_eff = 1 / Σ w² falls below ``resample_threshold · N`` (the paper's
eq. 4 drops the square; we use the usual definition).

Edge histogram E_w(i, e) (eq. 6): the sum of the weights of the particles on each edge.

Speed: the run loop calls :meth:`ParticleBank.frame`, one compiled (numba) pass per camera frame that
predicts, corrects, resamples and histograms each UAV's row while it is in cache. The kernels draw
from the filters' ``numpy.random.Generator`` objects themselves (numba implements numpy's Generator
methods on the same bit generator, number for number), so seeding stays numpy's and a junction uniform
is drawn only for the particles that actually reach a junction in the frame. Each UAV's filter has its
own generator, so the rows of a frame run in parallel threads with a result independent of the thread
count (``COSIM_THREADS``).

The kernels take the bank as one struct (:class:`FilterArrays`: the particle arrays, the counters, the
motion model's constants and the camera occlusion), the network as another
(:class:`~cosim.world.network.NetArrays`) and a frame's footprints and likelihood factors as a third
(:class:`Look`); the row kernels (:func:`frame_row`, :func:`fuse_row`, :func:`predict_row`) are public
for the belief worker (:mod:`cosim.belief.worker`) and the ``eig`` planner's look-ahead.

This module is the filters' face: their names, from the modules that hold them by job —
:mod:`cosim.belief.structs` (the kernels' structs, the pmf cell of a particle), :mod:`cosim.belief.motion` (the
motion model and the prior), :mod:`cosim.belief.update` (the camera update), :mod:`cosim.belief.resample`
(systematic resampling), :mod:`cosim.belief.relocate` (eq. 28's scaling and relocation),
:mod:`cosim.belief.frames` (a frame's and a comms tick's row loops) and :mod:`cosim.belief.bank`
(:class:`ParticleBank`).
"""

from cosim.belief.bank import ParticleBank
from cosim.belief.warmup import compile_kernels
from cosim.belief.frames import (FOLD, GIVEN, JOINT, PARALLEL_MIN_UAVS, frame, frame_par, frame_row, fuse_row, fuse_rows,
                                 fuse_rows_par, parallel_rows, predict)
from cosim.belief.fusion import SHARED_SUMS_MIN_UAVS
from cosim.belief.motion import MAX_DEST_DRAWS, draw_dest, predict_row, prior_row, uniform_point
from cosim.belief.relocate import kth_smallest, quickselect, relocate_row, relocation, scale_to_pmf
from cosim.belief.resample import sum_sq, systematic, systematic_row
from cosim.belief.structs import (FILTER_FIELDS, FUSE_FIELDS, LOOK_FIELDS, FilterArrays, FuseScratch, Look, bin_of,
                                  make_filter_arrays, make_fuse_scratch, make_look, row_cells)
from cosim.belief.update import observe_items, observe_row

__all__ = ["ParticleBank", "compile_kernels", "FOLD", "GIVEN", "JOINT", "PARALLEL_MIN_UAVS", "SHARED_SUMS_MIN_UAVS",
           "frame", "frame_par", "frame_row", "fuse_row", "fuse_rows", "fuse_rows_par", "parallel_rows", "predict",
           "MAX_DEST_DRAWS", "draw_dest", "predict_row", "prior_row", "uniform_point", "kth_smallest", "quickselect",
           "relocate_row", "relocation", "scale_to_pmf", "sum_sq", "systematic", "systematic_row", "FILTER_FIELDS",
           "FUSE_FIELDS", "LOOK_FIELDS", "FilterArrays", "FuseScratch", "Look", "bin_of", "make_filter_arrays",
           "make_fuse_scratch", "make_look", "row_cells", "observe_items", "observe_row"]
