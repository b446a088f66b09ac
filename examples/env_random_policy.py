"""A random policy in the PettingZoo environment (needs the env extra: pip install 'cosim[env]').

    python examples/env_random_policy.py [--episodes 3] [--seed 0]

Each step every UAV at a junction picks one of its junction's out-edges at random (from its
observation's action_mask); the script prints each episode's return, length and outcome.
"""

from __future__ import annotations

import argparse

import numpy as np

from cosim.env import parallel_env


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-time", type=float, default=60.0)
    args = ap.parse_args(argv)
    env = parallel_env(None, overrides=[f"sim.max_time_s={args.max_time}"])  # the built-in lab grid
    rng = np.random.default_rng(args.seed)
    try:
        for ep in range(args.episodes):
            obs, infos = env.reset(seed=args.seed + ep)
            ret, steps = 0.0, 0
            while env.agents:
                actions = {a: int(rng.choice(np.flatnonzero(o["action_mask"]))) for a, o in obs.items()
                           if o["action_mask"].any()}
                obs, rewards, terms, truncs, infos = env.step(actions)
                ret += rewards["uav_0"]
                steps += 1
            s = env.sim.summary()
            print(f"episode {ep}: return {ret:.2f}, {steps} steps, {s['status']} at {s['sim_time_s']:.2f} s")
    finally:
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
