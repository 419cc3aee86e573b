"""X-FACE's disaster search-and-rescue world for reinforcement learning.

A team of responders, drones and robots searches a disaster area for survivors with noisy
sensors (a detection needs several positive scans to confirm). The world is X-FACE's own
simulator, in Rust; this package gives it the interfaces RL code expects:

- :func:`parallel_env` / :func:`env`: PettingZoo ParallelEnv / AEC env, one agent per
  scenario agent, action masks in the observations.
- :func:`gym_env` (also ``gymnasium.make("xface/Search-v0")``): one learning agent, the
  others driven by a baseline.
- :class:`VecWorld`: many missions stepped in one call into arrays allocated once.
- :func:`policy` and :func:`evaluate`: the baselines and the shipped DDQN, and the
  evaluation ``xface-eval --json`` runs.

Observations, actions, rewards and episodes are documented in the package README and in
:mod:`xface._core` (``help(xface)``).
"""

from __future__ import annotations

import json
import os
from typing import Any

import gymnasium

from . import _core
from ._gym import SearchGymEnv
from ._parallel import SearchParallelEnv
from ._policy import Policy, policy
from ._vec import VecWorld

__all__ = [
    "ACTIONS",
    "SCENARIOS",
    "Policy",
    "SearchGymEnv",
    "SearchParallelEnv",
    "VecWorld",
    "baselines",
    "env",
    "evaluate",
    "gym_env",
    "parallel_env",
    "policy",
]

#: The action indices, in order.
ACTIONS = ("north", "east", "south", "west", "scan")
#: The embedded evaluation scenarios (a scenario can also be a file's path).
SCENARIOS = tuple(_core.EVALUATION_SCENARIOS)


def parallel_env(
    scenario: str | os.PathLike[str] = "C",
    seed: int | None = None,
    max_cycles: int | None = None,
    render_mode: str | None = None,
    **kwargs: Any,
) -> SearchParallelEnv:
    """A PettingZoo ParallelEnv of ``scenario`` (``"A"``-``"D"`` or a scenario file)."""
    return SearchParallelEnv(
        scenario, seed=seed, max_cycles=max_cycles, render_mode=render_mode, **kwargs
    )


def env(
    scenario: str | os.PathLike[str] = "C",
    seed: int | None = None,
    max_cycles: int | None = None,
    render_mode: str | None = None,
    **kwargs: Any,
):
    """The AEC form of :func:`parallel_env` (``pettingzoo.utils.parallel_to_aec``)."""
    from pettingzoo.utils import parallel_to_aec

    return parallel_to_aec(
        parallel_env(scenario, seed=seed, max_cycles=max_cycles, render_mode=render_mode, **kwargs)
    )


def gym_env(
    scenario: str | os.PathLike[str] = "C",
    seed: int | None = None,
    companions: str | Policy = "greedy",
    **kwargs: Any,
) -> SearchGymEnv:
    """A Gymnasium env: agent 0 learns, the ``companions`` policy drives the others."""
    return SearchGymEnv(scenario, seed=seed, companions=companions, **kwargs)


def baselines() -> list[str]:
    """The baseline names :func:`policy` takes (besides ``ddqn:default`` and ``ddqn:PATH``)."""
    return list(_core.baselines())


def evaluate(
    policy: str | Policy,
    scenario: str | os.PathLike[str] = "C",
    runs: int = 30,
    seed: int = 1,
    consecutive_seeds: bool = False,
) -> dict[str, Any]:
    """Evaluates ``policy`` over ``runs`` seeded missions: the same report (and, for the same
    seeds, the same figures) as ``xface-eval --scenario S --policy P --runs N --seed K --json``.
    """
    p = policy if isinstance(policy, Policy) else Policy(str(policy))
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise ValueError(f"runs must be a positive integer, got {runs!r}")
    text = _core.evaluate(p._core, os.fspath(scenario), runs, seed, consecutive_seeds)
    return json.loads(text)


gymnasium.register(id="xface/Search-v0", entry_point="xface._gym:SearchGymEnv")
