"""The baselines and the shipped DDQN as Python policies, and the evaluation."""

import json
import pickle
import subprocess

import pytest

import xface
from conftest import ROOT


def test_every_baseline_and_the_shipped_model_load():
    for name in xface.baselines() + ["ddqn:default", "adaptive[prior_pull=2]"]:
        assert xface.policy(name).name == name
    with pytest.raises(ValueError, match="unknown policy"):
        xface.policy("oracle")
    with pytest.raises(ValueError):
        xface.policy("ddqn:/nowhere/model.xfm")
    with pytest.raises(TypeError):
        xface.policy(3)


def test_policies_pickle():
    p = pickle.loads(pickle.dumps(xface.policy("ddqn:default")))
    assert p.name == "ddqn:default"


def test_the_shipped_model_acts_in_the_env():
    env = xface.parallel_env("A", max_cycles=60)
    env.reset(seed=2)
    model = xface.policy("ddqn:default")
    while env.agents:
        actions = model.act(env)
        assert set(actions) == set(env.possible_agents)
        env.step(actions)


@pytest.mark.parametrize("policy", ["greedy", "ddqn:default"])
def test_evaluate_gives_xface_evals_figures(xface_eval, policy):
    runs, seed = 3, 5
    model = str(ROOT / "agent-client/models/default.xfm")
    arg = f"ddqn:{model}" if policy == "ddqn:default" else policy
    out = subprocess.run(
        [
            xface_eval,
            "--scenario",
            str(ROOT / "scenarios/eval/B.toml"),
            "--policy",
            arg,
            "--runs",
            str(runs),
            "--seed",
            str(seed),
            "--json",
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=600,
    )
    want = json.loads(out.stdout)
    got = xface.evaluate(policy, "B", runs=runs, seed=seed)
    assert got["runs"] == want["runs"]
    for key in (
        "audc",
        "audc_2h",
        "ttfd_h",
        "t90_h",
        "survivors_found",
        "false_confirmations",
        "coverage",
    ):
        assert got[key] == want[key], key
    assert got["agent_steps"] == want["agent_steps"]
    assert got["policy"] == policy and got["scenario"] == "B"


def test_evaluate_refuses_bad_input():
    with pytest.raises(ValueError, match="runs"):
        xface.evaluate("greedy", "A", runs=0)
    with pytest.raises(ValueError, match="unknown scenario"):
        xface.evaluate("greedy", "E", runs=1)
