#!/usr/bin/env python3
"""Writes agent-client/fixtures/cartpole_traj.json: CartPole-v1 trajectories from gymnasium.

Episodes 0-3 use random actions (they terminate); episode 4 uses a PD controller that keeps
the pole up until the 500-step time limit truncates it. Each episode records the float64
initial state, then per step the action, the float64 state after it (env.unwrapped.state),
the float32 observation, reward, terminated and truncated. The Rust test starts from the same
initial states and compares to 1e-6.

Run from the repo root:  python3 agent-client/scripts/cartpole_fixture.py
"""
import json
import os

import gymnasium as gym
import numpy as np


def main():
    env = gym.make("CartPole-v1")
    rng = np.random.default_rng(7)
    episodes = []
    for ep in range(5):
        obs, _ = env.reset(seed=100 + ep)
        init = [float(v) for v in env.unwrapped.state]
        steps = []
        while True:
            if ep < 4:
                action = int(rng.integers(2))
            else:
                x, x_dot, theta, theta_dot = env.unwrapped.state
                action = int(theta + 0.3 * theta_dot + 0.01 * x + 0.05 * x_dot > 0)
            obs, reward, terminated, truncated, _ = env.step(action)
            steps.append({
                "action": action,
                "state": [float(v) for v in env.unwrapped.state],
                "obs": [float(v) for v in obs],
                "reward": float(reward),
                "terminated": bool(terminated),
                "truncated": bool(truncated),
            })
            if terminated or truncated:
                break
        episodes.append({"initial_state": init, "steps": steps})
    out = {"generator": "agent-client/scripts/cartpole_fixture.py",
           "gymnasium": gym.__version__, "episodes": episodes}
    path = os.path.join(os.path.dirname(__file__), "..", "fixtures", "cartpole_traj.json")
    with open(path, "w") as f:
        json.dump(out, f)
    print(f"wrote {os.path.normpath(path)}:",
          [(len(e["steps"]), e["steps"][-1]["terminated"], e["steps"][-1]["truncated"]) for e in episodes])


if __name__ == "__main__":
    main()
