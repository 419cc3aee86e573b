"""The batched world: buffers, autoreset, speed path semantics and bad input."""

import pickle

import numpy as np
import pytest

import xface


def test_buffers_are_allocated_once_and_filled_in_place():
    v = xface.VecWorld(8, "C", seed=1)
    obs = v.reset(seed=1)
    assert obs is v.observations
    assert v.observations.shape == (8, 6, v.obs_len) and v.observations.dtype == np.float32
    assert v.action_masks.shape == (8, 6, 5) and v.action_masks.dtype == np.int8
    for a in (v.rewards, v.terminals, v.truncations):
        assert a.shape == (8, 6)
    before = [id(x) for x in (v.observations, v.rewards, v.terminals)]
    out = v.step(np.full((8, 6), 4, np.int8))
    assert [id(x) for x in out[:3]] == before[:1] + before[1:]
    assert ((0 <= v.observations) & (v.observations <= 1)).all()


def test_missions_follow_their_seeds():
    v = xface.VecWorld(3, "A", seed=5)
    v.reset(seed=5)
    single = xface.VecWorld(1, "A", seed=5)
    single.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(50):
        actions = rng.integers(0, 5, (3, v.n_agents))
        v.step(actions)
        single.step(actions[:1])
        np.testing.assert_array_equal(v.observations[0], single.observations[0])
        np.testing.assert_array_equal(v.rewards[0], single.rewards[0])
    # Missions of other seeds are other worlds.
    assert not np.array_equal(v.observations[0], v.observations[1])


def test_autoreset_is_next_step():
    v = xface.VecWorld(2, "A", seed=3, max_cycles=3)
    first = v.reset(seed=3).copy()
    scan = np.full((2, v.n_agents), 4)
    for _ in range(2):
        v.step(scan)
        assert not v.truncations.any()
    v.step(scan)
    assert v.truncations.all() and not v.terminals.any()
    v.step(scan)  # ignored: the missions restart
    assert not v.truncations.any() and (v.rewards == 0).all()
    # Each restarted mission is its next one, not a replay of the first.
    assert not np.array_equal(v.observations, first)
    assert v.metadata["autoreset_mode"] == "NextStep"


@pytest.mark.parametrize(
    "make, error, message",
    [
        (lambda v: np.zeros((3, v.n_agents), np.int64), ValueError, "shape"),
        (lambda v: np.zeros((2, v.n_agents), np.float32), TypeError, "integer"),
        (lambda v: np.zeros((2, v.n_agents), bool), TypeError, "integer"),
        (lambda v: np.full((2, v.n_agents), 5), ValueError, "0..5"),
        (lambda v: np.full((2, v.n_agents), -1), ValueError, "0..5"),
        (lambda v: "north", TypeError, "integer"),
    ],
)
def test_bad_actions_raise_and_change_nothing(make, error, message):
    v = xface.VecWorld(2, "A", seed=0)
    v.reset(seed=0)
    before = v.observations.copy()
    with pytest.raises(error, match=message):
        v.step(make(v))
    np.testing.assert_array_equal(v.observations, before)
    v.step(np.zeros((2, v.n_agents), np.int32))


def test_lists_are_taken_as_arrays():
    v = xface.VecWorld(1, "A", seed=0)
    v.reset()
    v.step([[4] * v.n_agents])


def test_bad_sizes_raise():
    with pytest.raises(ValueError):
        xface.VecWorld(0, "A")
    with pytest.raises(ValueError, match="n_envs"):
        xface.VecWorld(1 << 17, "A")
    with pytest.raises(TypeError):
        xface.VecWorld(2.5, "A")
    with pytest.raises(ValueError, match="unknown scenario"):
        xface.VecWorld(2, "nowhere.toml")


def test_buffers_replaced_with_wrong_dtypes_raise():
    v = xface.VecWorld(2, "A", seed=0)
    v.reset()
    v.rewards = np.zeros((2, v.n_agents), np.float64)
    with pytest.raises(TypeError):
        v.step(np.zeros((2, v.n_agents), np.int64))


def test_pickles():
    v = xface.VecWorld(2, "A", seed=4)
    clone = pickle.loads(pickle.dumps(v))
    np.testing.assert_array_equal(v.reset(seed=4), clone.reset(seed=4))
