"""The lean wrapper of every mpe2 scenario returns what TorchRL's stock PettingZooWrapper returns, bit for bit."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_actor_attn.envs import list_scenarios, make_env
from torchrl_actor_attn.envs.lean_mpe import LeanMPEWrapper

SCENARIOS = [s for s in list_scenarios() if s not in ("simple", "simple_spread")]


def _rollout(scenario: str, lean: bool, **kwargs):
    env = make_env(scenario, seed=0, max_cycles=6, lean=lean, **kwargs)
    torch.manual_seed(1)
    return env, env.rollout(15, break_when_any_done=False)  # across two episode ends and resets


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_the_lean_step_equals_the_stock_one(scenario):
    lean_env, lean = _rollout(scenario, True)
    stock_env, stock = _rollout(scenario, False)
    assert isinstance(lean_env, LeanMPEWrapper) and lean_env.lean and type(stock_env) is not LeanMPEWrapper
    assert set(lean.keys(True, True)) == set(stock.keys(True, True))
    for key in stock.keys(True, True):
        a, b = lean.get(key), stock.get(key)
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), key
    check_env_specs(lean_env)


@pytest.mark.parametrize("scenario", [*SCENARIOS, "simple_spread"])
def test_the_lean_continuous_step_equals_the_stock_one(scenario):
    """mpe2's continuous actions: the lean step clips as mpe2's ClipOutOfBoundsWrapper does (a random
    action of the spec is inside the box; tests/test_continuous.py sends one outside it)."""
    lean_env, lean = _rollout(scenario, True, continuous_actions=True)
    stock = _rollout(scenario, False, continuous_actions=True)[1]
    assert lean_env.lean
    for key in stock.keys(True, True):
        assert torch.equal(lean.get(key), stock.get(key)), key
    check_env_specs(lean_env)


def test_partial_observability_simple_spread_goes_lean_too():
    env, lean = _rollout("simple_spread", True, num_agent_neighbors=1)
    assert isinstance(env, LeanMPEWrapper) and env.lean
    assert torch.equal(lean["next", "agent", "observation"],
                       _rollout("simple_spread", False, num_agent_neighbors=1)[1]["next", "agent", "observation"])


def test_the_spawn_rng_state_redraws_the_next_episode():
    env = make_env("rover_tower", seed=0)
    first = env.reset()
    env.set_spawn_rng_state(env.spawn_rng_state(before_last_reset=True))
    again = env.reset()
    for group in env.group_map:
        assert torch.equal(first[group, "observation"], again[group, "observation"])  # pairing and goals too


def test_bad_actions_are_named():
    env = make_env("simple_tag", seed=0)
    td = env.rand_action(env.reset())
    del td["adversary", "action"]
    with pytest.raises(ValueError, match=r"shape \(3,\) at \('adversary', 'action'\), got NoneType"):
        env.step(td)
    td["adversary", "action"] = torch.tensor([0, 1, 7])
    with pytest.raises(ValueError, match=r"must be in \[0, 5\), got \[0, 1, 7\]"):
        env.step(td)
    td["adversary", "action"] = torch.zeros(3)
    with pytest.raises(TypeError, match="integer indices"):
        env.step(td)
