"""``python -m xface.bench [--json]``: the package's speed, measured side by side in one run.

- ``vec_agent_steps_per_s``: :class:`xface.VecWorld` stepped from Python (``--n-envs``
  missions, every agent acting, uniformly random actions drawn beforehand).
- ``native_agent_steps_per_s``: the same work in Rust without Python (the same world code,
  buffers and action plans).
- ``parallel_env_steps_per_s``: :func:`xface.parallel_env` steps (dict in, five dicts out).
- ``gym_steps_per_s``: :func:`xface.gym_env` steps with greedy companions (each a decision
  of the learner, companions planning as they go).

All on ``--scenario`` (default C), one thread. Extra keys name the work (n_envs, agents).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from . import _core, gym_env, parallel_env
from ._vec import VecWorld

PLANS = 16


def bench_vec(scenario: str, n_envs: int, seconds: float, seed: int) -> float:
    v = VecWorld(n_envs, scenario, seed=seed)
    v.reset(seed=seed)
    rng = np.random.default_rng(seed)
    plans = [rng.integers(0, 5, (n_envs, v.n_agents), dtype=np.uint8) for _ in range(PLANS)]
    for p in plans[:2]:
        v.step(p)
    steps, started = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - started) < seconds:
        for p in plans:
            v.step(p)
        steps += PLANS
    return steps * n_envs * v.n_agents / elapsed


def bench_native(scenario: str, n_envs: int, seconds: float, seed: int) -> float:
    agent_steps, elapsed = _core.native_bench(scenario, n_envs, seconds, seed)
    return agent_steps / elapsed


def bench_parallel(scenario: str, seconds: float, seed: int) -> tuple[float, int]:
    env = parallel_env(scenario, seed=seed)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    plans = [
        {
            a: int(x)
            for a, x in zip(
                env.possible_agents, rng.integers(0, 5, len(env.possible_agents)), strict=False
            )
        }
        for _ in range(PLANS)
    ]
    steps, started = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - started) < seconds:
        for p in plans:
            if not env.agents:
                env.reset()
            env.step(p)
        steps += PLANS
    return steps / elapsed, len(env.possible_agents)


def bench_gym(scenario: str, seconds: float, seed: int) -> float:
    env = gym_env(scenario, seed=seed, companions="greedy")
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    plans = rng.integers(0, 5, 4096).tolist()
    steps, started = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - started) < seconds:
        for a in plans[(steps % 4096) : (steps % 4096) + 64]:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        steps += 64
    return steps / elapsed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m xface.bench", description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--scenario", default="C")
    ap.add_argument("--n-envs", type=int, default=1024)
    ap.add_argument("--seconds", type=float, default=3.0, help="per measurement")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--parallel-scenario",
        default=None,
        help="also time the ParallelEnv on this scenario (e.g. D: 8 agents)",
    )
    args = ap.parse_args(argv)
    if args.n_envs < 1 or args.seconds <= 0:
        ap.error("--n-envs must be at least 1 and --seconds positive")
    log = (lambda *a: None) if args.json else (lambda *a: print(*a, file=sys.stderr, flush=True))
    out: dict[str, float | int | str] = {}
    log(f"VecWorld, {args.n_envs} missions of {args.scenario} ...")
    out["vec_agent_steps_per_s"] = bench_vec(args.scenario, args.n_envs, args.seconds, args.seed)
    log("the same in Rust ...")
    out["native_agent_steps_per_s"] = bench_native(
        args.scenario, args.n_envs, args.seconds, args.seed
    )
    log("ParallelEnv ...")
    out["parallel_env_steps_per_s"], agents = bench_parallel(args.scenario, args.seconds, args.seed)
    log("gym_env with greedy companions ...")
    out["gym_steps_per_s"] = bench_gym(args.scenario, args.seconds, args.seed)
    out.update(scenario=args.scenario, n_envs=args.n_envs, agents=agents)
    out["vec_over_native"] = out["vec_agent_steps_per_s"] / out["native_agent_steps_per_s"]
    if args.parallel_scenario:
        rate, n = bench_parallel(args.parallel_scenario, args.seconds, args.seed)
        out[f"parallel_env_steps_per_s_{args.parallel_scenario}"] = rate
        out[f"agents_{args.parallel_scenario}"] = n
    if args.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k:32} {v:,.3f}" if isinstance(v, float) else f"{k:32} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
