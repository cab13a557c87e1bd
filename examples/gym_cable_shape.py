"""dloshape/CableShape-v0 through Gymnasium: a random policy, then the default MPC through the same interface.

Run it with ``python examples/gym_cable_shape.py`` (``--steps`` sets the random policy's length; the
MPC part drives the bundled model to the bundled demo target and takes about a minute on a CPU).
No RL library is needed: any agent that speaks Gymnasium plugs in where the random policy is.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import dloshape  # noqa: F401  (registers dloshape/CableShape-v0)
from dloshape.control.loop import TrialConfig, run_trial
from dloshape.envs import GymCell
from dloshape.models import load_model
from dloshape.pretrained import default_checkpoint, demo_target


def random_policy(steps: int, seed: int) -> None:
    env = gym.make("dloshape/CableShape-v0", cable="original", target="random", start="random", reward_type="dense")
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    print(f"random policy: start error {100 * info['error']:.1f} cm, observation {obs['observation'].shape}")
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        if terminated or truncated:
            print(f"  episode ended at step {k + 1}: {info['failure'] or 'success'}")
            obs, info = env.reset()
    # hindsight relabelling: the reward of the reached shape as if it had been the goal
    relabelled = env.unwrapped.compute_reward(obs["achieved_goal"], obs["achieved_goal"], info)
    print(f"  last reward {reward:.4f}, relabelled with its own shape {float(relabelled):.4f}")
    env.close()


def mpc_through_gym(time_limit: float) -> None:
    target = np.load(demo_target())
    env = gym.make("dloshape/CableShape-v0", target=target, start=0, time_limit=time_limit)
    cell = GymCell(env)  # run_trial drives any Cell; this one steps the Gym environment
    first = cell.reset(seed=0)
    result = run_trial(cell, load_model(default_checkpoint()), target, TrialConfig(time_limit=time_limit),
                       start=first)
    verdict = "success" if result.success else f"failed ({result.failure})"
    print(f"default MPC through Gymnasium: {verdict}, error {100 * result.final_error_m:.2f} cm after "
          f"{result.time_s:.2f} s")
    env.close()


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=100, help="random-policy steps (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=0, help="episode seed (default: %(default)s)")
    parser.add_argument("--time-limit", type=float, default=30.0, help="MPC trial limit, s (default: %(default)s)")
    parser.add_argument("--no-mpc", action="store_true", help="skip the MPC part")
    args = parser.parse_args()
    random_policy(args.steps, args.seed)
    if not args.no_mpc:
        mpc_through_gym(args.time_limit)
