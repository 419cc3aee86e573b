"""The PettingZoo ParallelEnv."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from . import _core
from ._common import max_cycles_arg, render, render_mode_arg, scenario_arg, seed_arg, shape_args


def _rebuild(kwargs: dict[str, Any]) -> SearchParallelEnv:
    return SearchParallelEnv(**kwargs)


class SearchParallelEnv(ParallelEnv):
    """Every agent of a scenario searching at once, one tick per step.

    Agents are named by kind and index (``responder_0``, ``drone_4``). Each observation is a
    dict: ``observation`` (float32, the agent's local view, the coarse map and its scalars)
    and ``action_mask`` (int8, 5). Actions: 0-3 move N/E/S/W, 4 scans. An agent that is
    scanning or out of battery ignores its action (its mask is Scan alone). All agents end
    together: terminated when every survivor is found or every battery is empty, truncated
    when the mission's time or ``max_cycles`` ticks are over. Pickling keeps the
    constructor's arguments, not the episode (SuperSuit and SB3 vector envs reset after).
    """

    metadata = {
        "name": "xface_search_v0",
        "render_modes": ["human", "rgb_array", "ansi"],
        "is_parallelizable": True,
        "render_fps": 4,
    }

    def __init__(
        self,
        scenario: str | os.PathLike[str] = "C",
        seed: int | None = None,
        max_cycles: int | None = None,
        render_mode: str | None = None,
        window: int = 5,
        coarse: int = 4,
        reward: dict[str, float] | None = None,
    ):
        self._kwargs = dict(
            scenario=scenario,
            seed=seed,
            max_cycles=max_cycles,
            render_mode=render_mode,
            window=window,
            coarse=coarse,
            reward=reward,
        )
        self.render_mode = render_mode_arg(render_mode)
        self._seed = seed_arg(seed) or 0
        self._max_cycles = max_cycles_arg(max_cycles)
        window, coarse = shape_args(window, coarse)
        self._core = _core.Env(
            scenario_arg(scenario),
            seed=self._seed,
            window=window,
            coarse=coarse,
            max_cycles=self._max_cycles,
            reward=reward,
        )
        self.possible_agents = list(self._core.agent_names)
        self.agents: list[str] = []
        n = self._core.obs_len
        obs_space = spaces.Dict(
            {
                "observation": spaces.Box(0.0, 1.0, (n,), np.float32),
                "action_mask": spaces.Box(0, 1, (5,), np.int8),
            }
        )
        # PettingZoo's API test asks for the same space object on every call.
        self.observation_spaces = {
            a: obs_space if i == 0 else _copy_space(obs_space)
            for i, a in enumerate(self.possible_agents)
        }
        self.action_spaces = {a: spaces.Discrete(5) for a in self.possible_agents}
        self.state_space = spaces.Box(0.0, 1.0, (n * len(self.possible_agents),), np.float32)
        self._started = False

    @property
    def max_cycles(self) -> int | None:
        return self._max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int | None) -> None:
        # PettingZoo's parallel_api_test sets it; it takes effect from the next reset.
        self._max_cycles = max_cycles_arg(value)
        self._kwargs["max_cycles"] = self._max_cycles
        self._core.set_max_cycles(self._max_cycles)

    def observation_space(self, agent: str) -> spaces.Space:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self.action_spaces[agent]

    def reset(self, seed: int | None = None, options: dict | None = None):
        self._core.reset(seed_arg(seed))
        self._started = True
        self.agents = self.possible_agents[:]
        return self._observations(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]):
        if not self._started:
            raise RuntimeError("reset() before step()")
        if not self.agents:
            raise RuntimeError("the episode is over: reset() first")
        if not isinstance(actions, dict):
            raise TypeError(f"actions must be a dict by agent name, got {type(actions).__name__}")
        rewards, terminated, truncated = self._core.step_dict(actions)
        agents = self.agents
        obs = self._observations()
        r = dict(zip(agents, rewards.tolist()))
        term = dict.fromkeys(agents, terminated)
        trunc = dict.fromkeys(agents, truncated)
        infos = {a: {} for a in agents}
        if terminated or truncated:
            self.agents = []
        return obs, r, term, trunc, infos

    def _observations(self) -> dict[str, dict[str, np.ndarray]]:
        obs, masks = self._core.observe()
        return {
            a: {"observation": o, "action_mask": m}
            for a, o, m in zip(self.possible_agents, obs, masks)
        }

    def state(self) -> np.ndarray:
        """Every agent's observation, concatenated."""
        return self._core.observations().reshape(-1)

    def render(self):
        return render(self._core, self.render_mode, "parallel_env")

    def close(self) -> None:
        pass

    def metrics(self) -> dict[str, float]:
        """The mission's figures so far, as ``xface-eval`` measures a run."""
        return self._core.metrics()

    def __reduce__(self):
        return (_rebuild, (dict(self._kwargs),))


def _copy_space(space: spaces.Dict) -> spaces.Dict:
    return spaces.Dict({k: v for k, v in space.spaces.items()})
