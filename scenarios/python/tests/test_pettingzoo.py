"""The ParallelEnv and its AEC form against PettingZoo's own checks."""

import pickle
import sys

import numpy as np
import pytest
from pettingzoo.test import (
    api_test,
    max_cycles_test,
    parallel_api_test,
    parallel_seed_test,
    render_test,
    seed_test,
    state_test,
)

import xface
from conftest import ROOT, need


def test_parallel_api():
    parallel_api_test(xface.parallel_env("C", seed=0), num_cycles=1000)


def test_parallel_api_on_another_scenario():
    parallel_api_test(xface.parallel_env("B", seed=2), num_cycles=300)


def test_parallel_seed():
    parallel_seed_test(lambda: xface.parallel_env("A"), num_cycles=500)


def test_max_cycles():
    max_cycles_test(sys.modules["xface"])


def test_render():
    render_test(lambda render_mode=None: xface.env("A", render_mode=render_mode))


def test_aec_api():
    api_test(xface.env("A", seed=1), num_cycles=300)


def test_aec_seed():
    seed_test(lambda: xface.env("A"), num_cycles=300)


def test_state():
    state_test(xface.env("A", seed=2), xface.parallel_env("A", seed=2), num_cycles=20)


def test_agents_and_spaces_are_as_documented():
    env = xface.parallel_env("C")
    assert env.possible_agents == [f"responder_{i}" for i in range(6)]
    obs, infos = env.reset(seed=5)
    space = env.observation_space("responder_0")
    assert space is env.observation_space("responder_0")
    o = obs["responder_0"]
    assert o["observation"].dtype == np.float32 and o["observation"].shape == (5 * 5 * 4 + 16 + 8,)
    assert o["action_mask"].dtype == np.int8 and o["action_mask"].tolist() == [0, 1, 1, 0, 1]
    assert space.contains(o)
    assert env.action_space("responder_0").n == 5


def test_rgb_render_is_the_map():
    env = xface.parallel_env("C", render_mode="rgb_array")
    env.reset(seed=1)
    img = env.render()
    assert img.shape == (25 * 8, 25 * 8, 3) and img.dtype == np.uint8
    text = xface.parallel_env("C", render_mode="ansi")
    text.reset(seed=1)
    assert text.render().count("\n") == 26


def test_pickles_and_plays_again():
    env = xface.parallel_env("C", seed=3, max_cycles=50)
    env.reset(seed=3)
    clone = pickle.loads(pickle.dumps(env))
    a, _ = env.reset(seed=3)
    b, _ = clone.reset(seed=3)
    for k in a:
        np.testing.assert_array_equal(a[k]["observation"], b[k]["observation"])
    assert clone.max_cycles == 50


def test_the_same_seed_is_the_same_mission():
    def play(seed):
        env = xface.parallel_env("C")
        env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        out = []
        for _ in range(300):
            actions = {
                a: int(rng.choice(np.flatnonzero(m["action_mask"])))
                for a, m in env._observations().items()
            }
            obs, rewards, *_ = env.step(actions)
            out.append((obs["responder_0"]["observation"].copy(), rewards["responder_2"]))
        return out

    first, second, other = play(7), play(7), play(8)
    assert all(
        np.array_equal(x[0], y[0]) and x[1] == y[1] for x, y in zip(first, second, strict=True)
    )
    assert not all(np.array_equal(x[0], y[0]) for x, y in zip(first, other, strict=True))


def test_a_policy_through_the_env_plays_the_evaluated_mission():
    """Greedy stepped from Python finds the survivors at the same ticks as in the Rust
    evaluation of the same mission seed."""
    greedy = xface.policy("greedy")
    for seed in (11, 12):
        env = xface.parallel_env("C")
        env.reset(seed=seed)
        while env.agents:
            env.step(greedy.act(env))
        got = env.metrics()
        want = xface.evaluate(greedy, "C", runs=1, seed=seed, consecutive_seeds=True)["runs"][0]
        assert want["seed"] == seed
        assert got["survivors_found"] == want["survivors_found"]
        assert got["audc_2h"] == pytest.approx(want["audc_2h"], abs=1e-12)
        assert got["ttfd_h"] == pytest.approx(want["ttfd_h"], abs=1e-12)


@pytest.mark.parametrize(
    "actions, error",
    [
        ({"responder_0": 5}, ValueError),
        ({"responder_0": -1}, ValueError),
        ({"responder_0": 1.5}, TypeError),
        ({"responder_0": True}, TypeError),
        ({"responder_0": "north"}, TypeError),
        ({"nobody": 1}, ValueError),
        ([1, 2], TypeError),
    ],
)
def test_bad_actions_raise(actions, error):
    env = xface.parallel_env("A")
    env.reset(seed=0)
    with pytest.raises(error):
        env.step(actions)
    env.step({})  # the env still works


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="unknown scenario"):
        xface.parallel_env("Z")
    with pytest.raises(ValueError, match="render_mode"):
        xface.parallel_env("A", render_mode="window")
    with pytest.raises(ValueError, match="window"):
        xface.parallel_env("A", window=4)
    with pytest.raises(ValueError, match="reward weight"):
        xface.parallel_env("A", reward={"speed": 1.0})
    with pytest.raises(ValueError, match="max_cycles"):
        xface.parallel_env("A", max_cycles=0)
    with pytest.raises(TypeError):
        xface.parallel_env(42)


def test_a_bad_scenario_file_raises_with_its_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\nwidth = 0\n')
    with pytest.raises(ValueError, match="bad.toml"):
        xface.parallel_env(bad)
    ranged = tmp_path / "ranged.toml"
    src = (ROOT / "scenarios/eval/A.toml").read_text()
    ranged.write_text(src.replace("responder = 4", "responder = [2, 4]"))
    with pytest.raises(ValueError, match="fixed agent counts"):
        xface.parallel_env(ranged)


def test_an_imported_real_map_is_a_scenario():
    env = xface.parallel_env(ROOT / "deploy/field/alofi.toml", max_cycles=20)
    obs, _ = env.reset(seed=1)
    assert env.possible_agents[:1] == ["responder_0"] and "drone_4" in env.possible_agents
    parallel_api_test(env, num_cycles=20)


def test_supersuit_vector_envs_take_it():
    """SuperSuit's Markov vector env and its concatenation (which cloudpickles the env)."""
    ss = need("supersuit")
    env = xface.parallel_env("A", max_cycles=50)
    vec = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0, base_class="gymnasium"
    )
    obs, _ = vec.reset(seed=0)
    agents = 2 * len(env.possible_agents)
    assert obs["observation"].shape == (agents, env._core.obs_len)
    truncated_at = None
    for t in range(60):
        obs, rewards, terms, truncs, _ = vec.step(np.full(agents, 4))
        if truncs.all() and truncated_at is None:
            truncated_at = t + 1
    assert truncated_at == 50 and rewards.shape == (agents,)


@pytest.mark.parametrize(
    "kwargs, error",
    [
        ({"window": -1}, ValueError),
        ({"window": 33}, ValueError),
        ({"window": 2.0}, TypeError),
        ({"coarse": 0}, ValueError),
        ({"seed": -3}, ValueError),
        ({"seed": "7"}, TypeError),
        ({"reward": {"confirm": "high"}}, TypeError),
    ],
)
def test_bad_keywords_raise(kwargs, error):
    with pytest.raises(error):
        xface.parallel_env("A", **kwargs)
