"""ac-local: the actor-attention over each agent's own observation, which needs no other agent's state."""

from __future__ import annotations

import pytest
import torch

from torchrl_actor_attn import make_policy, make_simple_spread_env
from torchrl_actor_attn.envs import make_env
from torchrl_actor_attn.envs.layout import ObservationLayout
from torchrl_actor_attn.modules.local_actor import LocalActorAttentionNet
from torchrl_actor_attn.training import TrainConfig
from torchrl_actor_attn.training.components import build_components


@pytest.mark.parametrize("self_only", [True, False])
def test_each_agents_policy_reads_its_own_observation_only(self_only):
    torch.manual_seed(0)
    net = LocalActorAttentionNet(ObservationLayout(4), 5, hidden=16, self_only=self_only)
    obs = torch.randn(6, 4, 24)
    logits, att = net(obs)
    for i in range(4):
        changed = obs.clone()
        others = [j for j in range(4) if j != i]
        changed[:, others] = torch.randn(6, 3, 24) * 10  # the other agents' observations, arbitrarily
        logits2, att2 = net(changed)
        assert torch.equal(logits[:, i], logits2[:, i]) and torch.equal(att[:, i], att2[:, i])


def test_the_policy_of_an_env_acts_from_own_observations():
    env = make_simple_spread_env(seed=0)
    policy = make_policy(env, "ac-local", hidden=16)
    td = env.reset()
    dist = policy.get_dist(td.clone())
    td2 = td.clone()
    td2["agent", "observation"][1:] = torch.randn(2, 18)
    dist2 = policy.get_dist(td2)
    assert torch.equal(dist.logits[0], dist2.logits[0])
    out = policy(td.clone())
    assert out["agent", "entity_attention"].shape == (3, 5)  # 3 landmarks + 2 other agents
    assert torch.allclose(out["agent", "entity_attention"].sum(-1), torch.ones(3))


def test_entities_reach_the_action_only_through_the_head():
    torch.manual_seed(0)
    net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16)
    with torch.no_grad():  # cut the head's output: x_i = 0 whatever the entities
        net.value.weight.zero_()
        net.value.bias.fill_(-1.0)  # leaky_relu(-1) is a constant
    obs = torch.randn(4, 3, 18)
    moved = obs.clone()
    moved[..., 4:14] += 1.0  # every landmark and other agent moves
    torch.testing.assert_close(net(obs)[0], net(moved)[0], rtol=0, atol=1e-6)  # x_i = sum_k att_ik * c
    wide = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16, self_only=False)
    with torch.no_grad():
        wide.value.weight.zero_()
    assert not torch.equal(wide(obs)[0], wide(moved)[0])  # its MLP reads the whole observation


def test_padded_slots_get_no_attention():
    torch.manual_seed(0)
    net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16)
    obs = torch.randn(2, 3, 18)
    obs[:, 0, 6:8] = 0.0  # agent 0's second landmark slot is padding
    obs[:, 1, 12:14] = 0.0  # agent 1's second other-agent slot
    att = net(obs)[1]
    assert (att[:, 0, 1] == 0).all() and (att[:, 1, 4] == 0).all()
    assert torch.allclose(att.sum(-1), torch.ones(2, 3))


def test_the_loss_reads_the_entity_attention_and_other_envs_are_refused():
    _, policy, critic, loss, _ = build_components(TrainConfig(variant="ac-local", hidden=16, n_heads=2))
    assert "actor_attention_entropy" in loss.out_keys
    assert loss.tensor_keys.actor_attention == ("agent", "entity_attention")
    with pytest.raises(ValueError, match="entity layout"):
        make_policy(make_env("simple_tag"), "ac-local", hidden=8)
