"""Every mpe2 scenario through :func:`torchrl_actor_attn.make_env`: specs, groups, seeding, bad input."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_actor_attn.envs.scenarios import list_scenarios, make_env, scenario_arguments


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("scenario", list_scenarios())
def test_every_scenario_passes_check_env_specs_and_is_seeded(scenario):
    env = make_env(scenario, seed=0, max_cycles=5)
    check_env_specs(env, seed=0)
    a, b = make_env(scenario, seed=1).reset(), make_env(scenario, seed=1).reset()
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), (scenario, key)
    td = env.rollout(5, break_when_any_done=False)
    assert td.batch_size == torch.Size([5]) and bool(td["next", "truncated"][-1])


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("scenario, groups", [
    ("simple_tag", {"adversary": (3, 16, 5), "agent": (1, 14, 5)}),
    ("simple_adversary", {"adversary": (1, 8, 5), "agent": (2, 10, 5)}),
    ("simple_speaker_listener", {"speaker": (1, 3, 3), "listener": (1, 11, 5)}),
    ("simple_world_comm", {"leadadversary": (1, 34, 20), "adversary": (3, 34, 5), "agent": (2, 28, 5)}),
    ("collect_treasure", {"collectors": (6, 86, 5), "deposits": (2, 84, 5)}),
])
def test_groups_of_the_heterogeneous_scenarios(scenario, groups):
    """Each group: (agents, observation width, actions), as TorchRL's wrapper groups them."""
    env = make_env(scenario)
    found = {}
    for group, agents in env.group_map.items():
        obs = env.observation_spec[group, "observation"].shape
        actions = env.full_action_spec[group, "action"].space.n
        found[group] = (len(agents), obs[-1], actions)
    assert found == groups


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_scenario_arguments_pass_through():
    assert {g: len(a) for g, a in make_env("simple_tag", num_adversaries=2, num_good=2).group_map.items()} == {
        "adversary": 2, "agent": 2}
    assert make_env("simple_spread", N=5).n_agents == 5
    assert make_env("simple_tag_v3").group_map.keys() == {"adversary", "agent"}  # mpe2's own name
    assert "num_adversaries" in scenario_arguments("simple_tag")


@pytest.mark.parametrize("call, error, match", [
    (lambda: make_env("simple_spreed"), ValueError, r"unknown scenario 'simple_spreed'; the mpe2 scenarios are: "
                                                    r"collect_treasure, .*simple_world_comm"),
    (lambda: make_env("simple_tag", num_adversary=2), ValueError, r"'simple_tag' takes no argument 'num_adversary'; "
                                                                  r"it takes: .*num_adversaries"),
    (lambda: make_env("simple_tag", continuous_actions="yes"), TypeError, r"continuous_actions must be a bool"),
    (lambda: make_env("simple_tag", render_mode="human"), ValueError, r"render_mode is set by make_env"),
    (lambda: make_env(3), TypeError, r"scenario must be a str, got int"),
    (lambda: make_env("simple_tag", max_cycles=0), ValueError, r"max_cycles"),
])
def test_bad_scenarios_and_arguments_are_named(call, error, match):
    with pytest.raises(error, match=match):
        call()
