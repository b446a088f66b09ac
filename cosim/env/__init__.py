"""A PettingZoo ``ParallelEnv`` over the engine: learned or scripted policies choose the UAVs' next edges.

``cosim.env.parallel_env(scenario=None, **options)`` (needs the ``env`` extra: ``pip install
'cosim[env]'``). Filters, fusion, cameras, radio and SUMO run exactly as in ``cosim run``; only the next
edge of each UAV at a junction comes from outside. See docs/api.md (the env section).

- Agents ``uav_0 … uav_{U-1}``. A step ends at the next camera frame or when any UAV reaches a
  junction, whichever comes first, so every decision is taken at the tick the engine would take it.
- Action: ``Discrete(D)``, D the network's largest out-degree: the index of the next edge among the
  junction's out-edges (``net.out_edges(node)``, in that order). Only agents at a decision point act;
  ``observation["action_mask"]`` marks the valid indices (all zero for an agent not deciding), and the
  actions of the others are ignored (``infos[agent]["deciding"]`` says which). An invalid index at a
  decision point is a ``ValueError``.
- Observation (Dict): ``pose`` (x, y, z m, yaw rad), ``pmf`` (the agent's edge pmf; zeros when no
  filter runs), ``team_xyz`` (every UAV's position), ``team_in_range`` (team mates within the comm
  radius), ``action_mask``.
- Reward, every agent, every step: ``-time_penalty_per_s`` × the simulated seconds the step took, plus
  ``capture_bonus`` at acquisition. ``terminations`` at acquisition, ``truncations`` at
  ``sim.max_time_s``.
- Track mode (``sim.mission = "track"``): the episode runs to ``sim.max_time_s`` (no termination at the
  acquisition, a truncation at the end). ``reward="custody"`` (an option; the default ``"search"`` is the reward
  above) keeps the search part until the acquisition and the bonus at it, then pays ``custody_reward_per_s`` ×
  the seconds of the step's camera frames with the car in custody (inside some footprint and seen): over an
  episode that part sums to ``custody_reward_per_s`` × ``track.custody`` × ``track.frames`` × the camera period.
- ``reset(seed=s)`` sets the world seed and the agent seed to ``s`` (``options={"agent_seed": a}`` sets
  the second apart).
- libsumo runs one simulation per process: a second live env in one process is an error. Run several
  in subprocesses (one env per process, e.g. a vector env with subprocess workers).

``MIPolicy(env)`` and ``RandomPolicy(env)`` give the built-in planners' choices (each UAV's engine
planner with its own random stream and that tick's κ, decided through the engine's own decision step), so a
learned policy can be compared with the paper's on the same seeds.

The code: :mod:`cosim.env.parallel` (the env), :mod:`cosim.env.policies` (the built-in planners as policies).
"""

from cosim.env.parallel import CosimParallelEnv, parallel_env
from cosim.env.policies import EIGPolicy, MIPolicy, PlannerPolicy, RandomPolicy

__all__ = ["CosimParallelEnv", "parallel_env", "MIPolicy", "EIGPolicy", "PlannerPolicy", "RandomPolicy"]
