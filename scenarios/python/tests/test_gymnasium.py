"""The single-agent env against Gymnasium's checker, and its semantics."""

import pickle

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import xface


def test_check_env():
    # Through the registry, so that the checker also tries every render mode.
    check_env(
        gymnasium.make("xface/Search-v0", scenario="C", seed=0).unwrapped, skip_render_check=False
    )


def test_check_env_through_the_registry():
    env = gymnasium.make("xface/Search-v0", scenario="A", companions="sweep")
    check_env(env.unwrapped)
    obs, info = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape
    env.close()


def test_a_step_is_one_decision_of_the_learner():
    env = xface.gym_env("C", seed=4)
    obs, info = env.reset(seed=4)
    env.step(4)  # a scan keeps the learner busy for its 6 ticks
    assert env.unwrapped._core.cycles == 6
    assert env.action_masks().dtype == bool and env.action_masks()[4]


def test_companions_can_be_any_acting_policy():
    for name in ("random-walk", "sweep", "assigned", "adaptive", "ddqn:default"):
        env = xface.gym_env("A", seed=1, companions=name, max_cycles=40)
        env.reset(seed=1)
        done = False
        while not done:
            _, r, term, trunc, _ = env.step(env.action_space.sample(mask=env.unwrapped._mask))
            assert isinstance(r, float)
            done = term or trunc
    with pytest.raises(ValueError, match="truth"):
        xface.gym_env("A", companions="greedy-truth")
    with pytest.raises(ValueError, match="two teams"):
        xface.gym_env("A", companions="teams-shared")
    with pytest.raises(ValueError, match="unknown policy"):
        xface.gym_env("A", companions="oracle")


def test_bad_actions_raise():
    env = xface.gym_env("A", seed=0)
    env.reset(seed=0)
    for bad, error in ((5, ValueError), (-1, ValueError), (1.0, TypeError), (None, TypeError)):
        with pytest.raises(error):
            env.step(bad)
    env.step(np.int64(4))


def test_searching_well_earns_more_than_random_play():
    """The reward rewards search: in the same missions, seat 0 played by greedy out-earns
    seat 0 played at random (its companions greedy either way)."""
    greedy = xface.policy("greedy")

    def seat_return(seed, random_seat):
        env = xface.parallel_env("C")
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        total = 0.0
        while env.agents:
            actions = greedy.act(env)
            if random_seat:
                actions["responder_0"] = int(
                    rng.choice(np.flatnonzero(obs["responder_0"]["action_mask"]))
                )
            obs, rewards, *_ = env.step(actions)
            total += rewards["responder_0"]
        return total

    seeds = range(3)
    good = np.mean([seat_return(s, False) for s in seeds])
    rand = np.mean([seat_return(s, True) for s in seeds])
    assert good > rand + 30, (good, rand)


def test_pickles():
    env = xface.gym_env("B", seed=2, companions="sweep")
    clone = pickle.loads(pickle.dumps(env))
    a, _ = env.reset(seed=2)
    b, _ = clone.reset(seed=2)
    np.testing.assert_array_equal(a, b)
