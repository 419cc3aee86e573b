"""The Gymnasium single-agent env."""

from __future__ import annotations

import operator
import os
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _core
from ._common import max_cycles_arg, render, render_mode_arg, scenario_arg, seed_arg, shape_args
from ._policy import Policy, as_core


class SearchGymEnv(gymnasium.Env):
    """Agent 0 learns; a baseline (``companions``) drives the rest of the team.

    A step is one decision of the learner: the world runs until it can decide again (a scan
    keeps it busy for several ticks) and the reward is its sum over those ticks. The
    observation is agent 0's (float32, as in the ParallelEnv); its action mask is in
    ``info["action_mask"]`` and :meth:`action_masks` (for sb3-contrib's MaskablePPO).
    ``reset(seed=s)`` plays mission ``s``; a reset without a seed plays the next mission.
    """

    metadata = {"render_modes": ["human", "rgb_array", "ansi"], "render_fps": 4}

    def __init__(
        self,
        scenario: str | os.PathLike[str] = "C",
        seed: int | None = None,
        companions: str | Policy = "greedy",
        max_cycles: int | None = None,
        render_mode: str | None = None,
        window: int = 5,
        coarse: int = 4,
        reward: dict[str, float] | None = None,
    ):
        self._kwargs = dict(
            scenario=scenario,
            seed=seed,
            companions=companions if isinstance(companions, str) else companions.name,
            max_cycles=max_cycles,
            render_mode=render_mode,
            window=window,
            coarse=coarse,
            reward=reward,
        )
        self.render_mode = render_mode_arg(render_mode)
        window, coarse = shape_args(window, coarse)
        self._core = _core.Solo(
            scenario_arg(scenario),
            as_core(companions),
            seed=seed_arg(seed) or 0,
            window=window,
            coarse=coarse,
            max_cycles=max_cycles_arg(max_cycles),
            reward=reward,
        )
        n = self._core.obs_len
        self.observation_space = spaces.Box(0.0, 1.0, (n,), np.float32)
        self.action_space = spaces.Discrete(5)
        self._obs = np.zeros(n, np.float32)
        self._mask = np.zeros(5, np.int8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._core.reset(seed_arg(seed))
        self._core.observe(self._obs, self._mask)
        return self._obs.copy(), {"action_mask": self._mask.copy()}

    def step(self, action: Any):
        if isinstance(action, (bool, np.bool_)):
            raise TypeError("action must be an int 0-4, got bool")
        try:
            a = operator.index(action)
        except TypeError:
            raise TypeError(f"action must be an int 0-4, got {type(action).__name__}") from None
        reward, terminated, truncated = self._core.step(a)
        self._core.observe(self._obs, self._mask)
        return (
            self._obs.copy(),
            float(reward),
            terminated,
            truncated,
            {"action_mask": self._mask.copy()},
        )

    def action_masks(self) -> np.ndarray:
        """The learner's valid actions now, as booleans (MaskablePPO's ``action_masks``)."""
        return self._mask.astype(bool)

    def metrics(self) -> dict[str, float]:
        """The mission's figures so far (the whole team's), as ``xface-eval`` measures a run."""
        return self._core.metrics()

    def render(self):
        return render(self._core, self.render_mode, "gym_env")

    def __reduce__(self):
        return (_rebuild, (dict(self._kwargs),))


def _rebuild(kwargs: dict[str, Any]) -> SearchGymEnv:
    return SearchGymEnv(**kwargs)
