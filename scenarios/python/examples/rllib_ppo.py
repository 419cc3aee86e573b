"""PPO (RLlib) on the multi-agent ParallelEnv, every agent sharing one policy.

RLlib trains across many machines (a Ray cluster). This example runs a local Ray on one
machine, with sampling in the driver. Ray 2.61 has dropped ``ray.init(local_mode=True)``.
It is not run in CI (Ray and torch are heavy). From a checkout, with the package installed:

    pip install "ray[rllib]>=2.40" torch
    python scenarios/python/examples/rllib_ppo.py --iterations 20

On a cluster, pass ``--address auto`` and raise ``--env-runners``. The ParallelEnv's
observation is a dict (``observation``, ``action_mask``); RLlib's default model takes a
flat box, so a small wrapper hands it the ``observation`` alone (a masked-out move is
allowed: the agent stays in place and pays the bump penalty).
"""

from __future__ import annotations

import argparse

import ray
from pettingzoo.utils import BaseParallelWrapper
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

import xface


class FlatObservations(BaseParallelWrapper):
    """The ParallelEnv with each observation's ``observation`` array alone."""

    def observation_space(self, agent):
        return self.env.observation_space(agent)["observation"]

    def reset(self, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        return {a: o["observation"] for a, o in obs.items()}, infos

    def step(self, actions):
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return {a: o["observation"] for a, o in obs.items()}, rewards, terms, truncs, infos


def make(config):
    env = xface.parallel_env(config.get("scenario", "C"), max_cycles=config.get("max_cycles", 1200))
    return ParallelPettingZooEnv(FlatObservations(env))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="C")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--address", default=None, help="a Ray cluster (default: a local Ray)")
    ap.add_argument("--env-runners", type=int, default=0, help="0: sample in the driver")
    args = ap.parse_args()

    ray.init(address=args.address)
    register_env("xface", make)
    config = (
        PPOConfig()
        .environment("xface", env_config={"scenario": args.scenario})
        .multi_agent(
            policies={"searcher"},
            policy_mapping_fn=lambda agent_id, episode, **kwargs: "searcher",
        )
        .env_runners(num_env_runners=args.env_runners)
        .training(train_batch_size=8000, minibatch_size=1000)
    )
    algo = config.build()
    for i in range(args.iterations):
        result = algo.train()
        ret = result.get("env_runners", {}).get("episode_return_mean", float("nan"))
        print(f"iteration {i + 1:3}: mean team return {ret:.1f}")
    algo.stop()
    ray.shutdown()


if __name__ == "__main__":
    main()
