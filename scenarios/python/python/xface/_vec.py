"""The batched world."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from gymnasium import spaces

from . import _core
from ._common import max_cycles_arg, scenario_arg, seed_arg, shape_args


class VecWorld:
    """``n_envs`` missions of one scenario stepped in one call, every agent acting.

    The arrays are allocated once and filled in place by every :meth:`reset` and
    :meth:`step` (which return them): ``observations`` (n_envs, n_agents, obs_len) float32,
    ``action_masks`` (n_envs, n_agents, 5) int8, ``rewards``, ``terminals`` and
    ``truncations`` (n_envs, n_agents). Copy what you keep across steps. The GIL is
    released while stepping.

    Autoreset is Gymnasium's ``NEXT_STEP``: the step that ends a mission reports its last
    observation with ``terminals`` or ``truncations`` set; the next step ignores that
    mission's actions, starts its next mission and reports the first observation with zero
    rewards and both flags clear. Mission ``e`` of ``reset(seed=s)`` is the mission of seed
    ``derive(s, e)``; without a seed every mission moves on to its next.
    """

    metadata = {"autoreset_mode": "NextStep"}

    def __init__(
        self,
        n_envs: int,
        scenario: str | os.PathLike[str] = "C",
        seed: int = 0,
        window: int = 5,
        coarse: int = 4,
        max_cycles: int | None = None,
        reward: dict[str, float] | None = None,
    ):
        if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)):
            raise TypeError(f"n_envs must be an int, got {type(n_envs).__name__}")
        self._kwargs = dict(
            n_envs=int(n_envs),
            scenario=scenario,
            seed=seed,
            window=window,
            coarse=coarse,
            max_cycles=max_cycles,
            reward=reward,
        )
        window, coarse = shape_args(window, coarse)
        self._core = _core.VecCore(
            int(n_envs),
            scenario_arg(scenario),
            seed=seed_arg(seed) or 0,
            window=window,
            coarse=coarse,
            max_cycles=max_cycles_arg(max_cycles),
            reward=reward,
        )
        e, a, n = self._core.n_envs, self._core.n_agents, self._core.obs_len
        self.n_envs, self.n_agents, self.obs_len = e, a, n
        self.agent_names = list(self._core.agent_names)
        self.observations = np.zeros((e, a, n), np.float32)
        self.action_masks = np.zeros((e, a, 5), np.int8)
        self.rewards = np.zeros((e, a), np.float32)
        self.terminals = np.zeros((e, a), np.bool_)
        self.truncations = np.zeros((e, a), np.bool_)
        self.single_observation_space = spaces.Box(0.0, 1.0, (n,), np.float32)
        self.single_action_space = spaces.Discrete(5)
        self._seed = seed_arg(seed) or 0
        self._reset_done = False

    def _buffers(self):
        return (
            self.observations,
            self.action_masks,
            self.rewards,
            self.terminals,
            self.truncations,
        )

    def reset(self, seed: int | None = None) -> np.ndarray:
        """Starts every mission afresh; returns ``observations``."""
        self._core.reset(seed_arg(seed), *self._buffers())
        self._reset_done = True
        return self.observations

    def step(self, actions: Any):
        """Steps every mission with ``actions``, an integer array (n_envs, n_agents) of
        0-4; returns ``(observations, rewards, terminals, truncations)``."""
        if not self._reset_done:
            self.reset(self._seed)
        if not isinstance(actions, np.ndarray):
            actions = np.asarray(actions)
        self._core.step(actions, *self._buffers())
        return self.observations, self.rewards, self.terminals, self.truncations

    def __reduce__(self):
        return (_rebuild, (dict(self._kwargs),))


def _rebuild(kwargs: dict[str, Any]) -> VecWorld:
    return VecWorld(**kwargs)
