"""The baselines and the shipped DDQN as Python policies."""

from __future__ import annotations

from typing import Any

from . import _core


class Policy:
    """A search policy by name: a baseline (``xface.baselines()``), ``ddqn:default`` (the
    shipped model) or ``ddqn:PATH``, optionally with belief settings in brackets
    (``adaptive[prior_pull=2]``), as ``xface-eval --policy`` takes them.

    It plays in :func:`xface.evaluate`, drives the companions of :func:`xface.gym_env`, and
    acts in a ParallelEnv with :meth:`act`. Policies decide from the team's knowledge and the
    agents' states only, never from the world's truth; the evaluation-only ceilings
    (``greedy-truth``, ``greedy-revealed``) and the two-team ``teams-*`` run in
    :func:`xface.evaluate` only.
    """

    def __init__(self, name: str):
        if not isinstance(name, str):
            raise TypeError(f"a policy name is a str, got {type(name).__name__}")
        self._core = _core.policy(name)

    @property
    def name(self) -> str:
        return self._core.name

    def act(self, env: Any) -> dict[str, int]:
        """The policy's action for every agent of a ParallelEnv (or its AEC form) now."""
        core = getattr(getattr(env, "unwrapped", env), "_core", None)
        if not isinstance(core, _core.Env):
            raise TypeError("Policy.act takes an xface.parallel_env (or its AEC form)")
        actions = core.policy_actions(self._core)
        return dict(zip(core.agent_names, actions.tolist()))

    def __repr__(self) -> str:
        return f"xface.policy({self.name!r})"

    def __reduce__(self):
        return (Policy, (self.name,))


def policy(name: str) -> Policy:
    """A policy by name (see :class:`Policy`)."""
    return Policy(name)


def as_core(p: str | Policy) -> Any:
    if isinstance(p, Policy):
        return p._core
    if isinstance(p, str):
        return _core.policy(p)
    raise TypeError(f"companions must be a policy name or an xface.Policy, got {type(p).__name__}")


__all__ = ["Policy", "policy"]
