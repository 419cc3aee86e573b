"""PPO (Stable-Baselines3) on the single-agent env, scored against random play.

Not run in CI (torch is heavy). From a checkout, with the package installed:

    pip install "stable-baselines3>=2.4" "sb3-contrib>=2.4"
    python scenarios/python/examples/sb3_ppo.py --steps 1000000          # MaskablePPO
    python scenarios/python/examples/sb3_ppo.py --steps 1000000 --plain  # PPO, no masks

The learner is agent 0 of scenario C, and greedy drives its five companions. The trained
policy and uniformly random valid actions are scored on the same held-out missions (seeds
1000 to 1009): the learner's return, and the survivors the whole team found.
MaskablePPO reads the env's ``action_masks()``. Plain PPO does not, so it first has to
learn from the observation's blocked channel not to walk into walls.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env

import xface

HELD_OUT = range(1000, 1010)


def score(pick, scenario: str) -> tuple[float, float]:
    """Mean return of the learner and mean survivors the team found, over the held-out
    missions."""
    returns, found = [], []
    for seed in HELD_OUT:
        env = xface.gym_env(scenario, seed=seed)
        obs, info = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, info = env.step(pick(obs, info["action_mask"]))
            total += r
            done = term or trunc
        returns.append(total)
        found.append(env.metrics()["survivors_found"])
    return float(np.mean(returns)), float(np.mean(found))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="C")
    ap.add_argument("--steps", type=int, default=1_000_000)
    ap.add_argument("--envs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--plain", action="store_true", help="PPO without action masks")
    args = ap.parse_args()

    venv = make_vec_env(lambda: xface.gym_env(args.scenario), n_envs=args.envs, seed=args.seed)
    kwargs = dict(n_steps=512, batch_size=1024, gamma=0.995, seed=args.seed, verbose=0)
    if args.plain:
        model = PPO("MlpPolicy", venv, **kwargs)
    else:
        from sb3_contrib import MaskablePPO

        model = MaskablePPO("MlpPolicy", venv, **kwargs)
    started = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    print(f"trained {args.steps} steps in {time.perf_counter() - started:.0f} s")

    rng = np.random.default_rng(args.seed)

    def trained(obs, mask):
        if args.plain:
            return int(model.predict(obs, deterministic=False)[0])
        return int(model.predict(obs, action_masks=mask.astype(bool), deterministic=False)[0])

    def random_valid(obs, mask):
        return int(rng.choice(np.flatnonzero(mask)))

    for name, pick in (("trained", trained), ("random", random_valid)):
        mean_return, found = score(pick, args.scenario)
        print(f"{name:8} mean return {mean_return:8.2f}, team found {found:5.1f} survivors")


if __name__ == "__main__":
    main()
