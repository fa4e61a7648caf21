"""envs.specs: the one read of an env's agent groups, and the builders that take it instead of the env."""

from __future__ import annotations

from unittest import mock

import pytest
import torch

from torchrl_actor_attn import make_critic, make_policy
from torchrl_actor_attn.envs import make_env, make_simple_spread_env
from torchrl_actor_attn.envs.specs import AgentGroupSpec, EntityLayoutError, GroupSpecs, group_specs
from torchrl_actor_attn.modules import actor as actor_module
from torchrl_actor_attn.modules import critic as critic_module


def test_group_specs_reads_every_group_or_the_one_asked_for():
    env = make_env("simple_tag", seed=0)
    specs = group_specs(env)
    assert specs == {"adversary": AgentGroupSpec(3, 16, 5), "agent": AgentGroupSpec(1, 14, 5)}
    assert list(specs) == list(env.group_map) and specs.layouts is None
    assert all(specs.action_specs[g] is not None and specs.action_specs[g].space.n == 5 for g in specs)
    one = group_specs(env, "agent", layouts=True)
    assert list(one) == ["agent"] and list(one.layouts) == ["agent"]
    assert one.layouts["agent"].obs_dim == 14
    with pytest.raises(ValueError, match="unknown group 'robots'"):
        group_specs(env, "robots")
    with pytest.raises(TypeError, match="group_map"):
        group_specs(object())


def test_hand_built_group_specs_are_checked_and_plug_into_the_modules():
    specs = GroupSpecs({"a": AgentGroupSpec(2, 6, 5), "b": AgentGroupSpec(1, 3, 2)})
    net = actor_module.CrossGroupActorAttentionNet(specs, hidden=8)
    assert net.groups.agents() == [("a", 0), ("a", 1), ("b", 0)]
    with pytest.raises(ValueError, match="layouts must name the groups"):
        GroupSpecs({"a": AgentGroupSpec(2, 6, 5)}, layouts={"b": None})
    assert issubclass(EntityLayoutError, ValueError)


class _Reads:
    """Stands in for ``group_specs`` in a builder's module: reads the real env, counts the calls."""

    def __init__(self, env):
        self.env, self.results = env, []
        self.real = group_specs

    def __call__(self, env, *args, **kwargs):
        assert env is _NO_ENV  # the builder hands its env argument to the reader, untouched
        self.results.append(self.real(self.env, *args, **kwargs))
        return self.results[-1]


# Not an env: a builder that touches it other than through the patched group_specs fails.
_NO_ENV = object()

SCENARIOS = {"simple_spread": lambda: make_simple_spread_env(seed=0), "simple_tag": lambda: make_env("simple_tag", seed=0)}


@pytest.mark.parametrize("variant", ["ac-head", "ac-local"])
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_make_policy_reads_the_env_once_and_hands_the_specs_down(scenario, variant):
    env = SCENARIOS[scenario]()
    reads = _Reads(env)
    lower = {name: mock.Mock(wraps=getattr(actor_module, name))
             for name in ("_categorical_actor", "_make_local_policy", "CrossGroupActorAttention")}
    with mock.patch.object(actor_module, "group_specs", reads), mock.patch.multiple(actor_module, **lower):
        policy = make_policy(_NO_ENV, variant, hidden=8)
    assert len(reads.results) == 1
    specs = reads.results[0]
    assert isinstance(specs, GroupSpecs) and list(specs) == list(env.group_map)
    assert (specs.layouts is not None) == (variant == "ac-local")
    # The builders below make_policy got the one spec object.
    if variant == "ac-local":
        assert lower["_make_local_policy"].call_args.args[0] is specs
    elif len(specs) > 1:
        assert lower["CrossGroupActorAttention"].call_args.args[0] is specs
    else:
        assert lower["_categorical_actor"].call_args.args[1] is specs
    for call in lower["_categorical_actor"].call_args_list:
        assert call.args[1] is specs
    # The same policy as one built from the env itself: parameter names and shapes, and outputs.
    torch.manual_seed(0)
    direct = make_policy(env, variant, hidden=8)
    assert {k: v.shape for k, v in policy.state_dict().items()} == {k: v.shape for k, v in direct.state_dict().items()}
    policy.load_state_dict(direct.state_dict())
    td = env.reset()
    for g in env.group_map:
        torch.testing.assert_close(policy(td.clone()).get((g, "logits")), direct(td.clone()).get((g, "logits")))


@pytest.mark.parametrize("variant", ["c-head", "a-head"])
@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
def test_make_critic_reads_the_env_once_and_hands_the_specs_down(scenario, variant):
    env = SCENARIOS[scenario]()
    reads = _Reads(env)
    lower = {name: mock.Mock(wraps=getattr(critic_module, name))
             for name in ("CrossGroupAttentionCritic", "CrossGroupMLPCritic")}
    with mock.patch.object(critic_module, "group_specs", reads), mock.patch.multiple(critic_module, **lower):
        critic = make_critic(_NO_ENV, variant, hidden=8, n_heads=2)
    assert len(reads.results) == 1
    specs = reads.results[0]
    if len(specs) > 1:
        built = lower["CrossGroupAttentionCritic" if variant == "c-head" else "CrossGroupMLPCritic"]
        assert built.call_args.args[0] is specs
    else:
        assert not any(m.called for m in lower.values())
    direct = make_critic(env, variant, hidden=8, n_heads=2)
    assert type(critic) is type(direct)
    assert {k: v.shape for k, v in critic.state_dict().items()} == {k: v.shape for k, v in direct.state_dict().items()}


def test_one_group_of_a_multi_group_env_reads_only_that_group():
    env = make_env("simple_tag", seed=0)
    reads = _Reads(env)
    with mock.patch.object(actor_module, "group_specs", reads):
        policy = make_policy(_NO_ENV, "ac-local", hidden=8, group="adversary")
    assert list(reads.results[0]) == ["adversary"]
    assert policy(env.reset())["adversary", "action"].shape == (3,)
