"""ac-local: the actor-attention over each agent's own observation, which needs no other agent's state."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_actor_attn import make_policy, make_simple_spread_env
from torchrl_actor_attn.envs import entities, make_env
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


def test_a_zeroed_slot_is_erased_from_the_attention_and_the_rest_renormalised():
    """Why ``faithfulness --baseline zeros`` is the exact attention erasure (Serrano & Smith 2019)
    for ac-local: a slot set to zeros reads as padding, so its weight goes to the other slots in
    proportion, ``att'_k = att_k / (1 - att_j)``, and nothing else about the head changes."""
    torch.manual_seed(0)
    net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16)
    obs = torch.randn(4, 3, 18)
    att = net(obs)[1]
    slots = net.layout.entities
    for j, slot in enumerate(slots):
        erased = obs.clone()
        erased[:, 0, slot.index] = 0.0  # agent 0's slot j, every column (an agent slot's message too)
        att2 = net(erased)[1]
        rest = [k for k in range(len(slots)) if k != j]
        assert (att2[:, 0, j] == 0).all()
        torch.testing.assert_close(att2[:, 0, rest], att[:, 0, rest] / (1 - att[:, 0, j : j + 1]))
        assert torch.equal(att2[:, 1:], att[:, 1:])


def test_the_loss_reads_the_entity_attention_and_other_envs_are_refused(monkeypatch):
    _, policy, critic, loss, _ = build_components(TrainConfig(variant="ac-local", hidden=16, n_heads=2))
    assert "actor_attention_entropy" in loss.out_keys
    assert loss.tensor_keys.actor_attention == ("agent", "entity_attention")
    with pytest.raises(ValueError, match="ac-local.*needs the entity layout.*no entity layout is declared"):
        env = make_env("simple_crypto")
        monkeypatch.delitem(entities._BUILDERS, "simple_crypto")  # as a scenario with no declared layout
        make_policy(env, "ac-local", hidden=8)


@pytest.mark.parametrize("scenario,kwargs", [("simple_tag", {}), ("simple_adversary", {}), ("rover_tower", {}),
                                             ("collect_treasure", {"num_collectors": 3, "num_deposits": 2}),
                                             ("simple_push", {}), ("simple_reference", {}), ("simple_speaker_listener", {}),
                                             ("simple_line", {}), ("simple_crypto", {}), ("simple_world_comm", {}),
                                             ("simple_spread", {"N": 6, "num_agent_neighbors": 2})])
def test_across_groups_and_partial_observability_each_agent_acts_from_its_own_observation(scenario, kwargs):
    torch.manual_seed(0)
    env = make_env(scenario, seed=0, **kwargs)
    policy = make_policy(env, "ac-local", hidden=16)
    td = env.rollout(3, policy)[-1].exclude("next")
    dist = policy.get_dist(td.clone())
    out = policy(td.clone())
    for group, names in env.group_map.items():
        att = out[group, "entity_attention"]
        assert torch.allclose(att.sum(-1), torch.ones(len(names)))
        for i in range(len(names)):
            changed = td.clone()  # every other agent's observation, of every group, arbitrarily
            for g in env.group_map:
                obs = changed[g, "observation"]
                rows = [j for j in range(obs.shape[0]) if (g, j) != (group, i)]
                obs[rows] = torch.randn(len(rows), obs.shape[-1]) * 10
            dist2, out2 = policy.get_dist(changed.clone()), policy(changed.clone())
            assert torch.equal(_group_logits(dist, group)[i], _group_logits(dist2, group)[i])
            assert torch.equal(att[i], out2[group, "entity_attention"][i])


def _group_logits(dist, group: str) -> torch.Tensor:
    return dist.dists[(group, "action")].logits if hasattr(dist, "dists") else dist.logits


def test_padded_partial_observability_slots_get_no_attention_in_the_env():
    env = make_env("simple_spread", N=3, num_agent_neighbors=4, seed=0)  # 2 other agents in 4 slots
    td = env.rollout(4, make_policy(env, "ac-local", hidden=16))
    att = td["agent", "entity_attention"]
    assert att.shape[-1] == 3 + 4 and (att[..., -2:] == 0).all()
    assert torch.allclose(att.sum(-1), torch.ones(att.shape[:-1]))


def test_per_agent_clipping_places_each_groups_agents():
    from torchrl_actor_attn.training.components import clip_grad_norm_per_agent

    a, b = torch.nn.Parameter(torch.zeros(2, 3)), torch.nn.Parameter(torch.zeros(1, 3))  # groups of 2 and 1
    a.per_agent = b.per_agent = True
    b.agent_offset = 2
    a.grad, b.grad = torch.full((2, 3), 1.0), torch.full((1, 3), 4.0)
    norms = clip_grad_norm_per_agent([a, b], 1.0, 3)
    torch.testing.assert_close(norms, torch.tensor([3.0, 3.0, 48.0]).sqrt())
    torch.testing.assert_close(b.grad.norm(), torch.tensor(1.0), rtol=1e-5, atol=0)  # agent 2 clipped on its own
    b.agent_offset = 3
    with pytest.raises(ValueError, match="does not fit 3 agents"):
        clip_grad_norm_per_agent([a, b], 1.0, 3)


def test_explanations_map_each_slot_to_the_entity_it_shows():
    from torchrl_actor_attn.explain import draw_attention_grid, explain_episode

    torch.manual_seed(0)
    env = make_env("simple_spread", N=4, num_agent_neighbors=2, num_landmark_neighbors=1, max_cycles=5)
    ep = explain_episode(make_policy(env, "ac-local", hidden=16), env, seed=1)
    assert ep.landmark_attention.shape == (5, 4, 4) and ep.actor_attention.shape == (5, 4, 4)
    total = ep.actor_attention.sum(-1) + ep.landmark_attention.sum(-1)
    np.testing.assert_allclose(total, 1.0, atol=1e-6)
    for t in range(5):  # one landmark slot: all landmark attention on the nearest landmark, in that state
        dist = np.linalg.norm(ep.agent_pos[t][:, None] - ep.landmark_pos[None], axis=-1)
        assert (np.count_nonzero(ep.landmark_attention[t], axis=-1) == 1).all()
        assert (ep.landmark_attention[t].argmax(-1) == dist.argmin(-1)).all()
        assert (np.count_nonzero(ep.actor_attention[t], axis=-1) == 2).all()  # the 2 nearest agents
        assert (np.diagonal(ep.actor_attention[t]) == 0).all()
    panel = draw_attention_grid(ep, [2], targets=[0], dpi=30).panel(0, 2)
    assert panel.landmark_attention == pytest.approx(dict(enumerate(ep.landmark_attention[1, 0])))
    assert panel.attention == pytest.approx({j: ep.actor_attention[1, 0, j] for j in (1, 2, 3)})


def test_the_losss_copies_keep_where_each_groups_agents_sit():
    from torchrl_actor_attn.training.components import make_maac_updater

    config = TrainConfig(scenario="simple_tag", variant="ac-local", hidden=8, n_heads=2)
    _, policy, _, loss, target = build_components(config)
    copies = list(loss.actor_network_params.values(True, True))
    assert all(p.per_agent for p in copies)
    assert sorted({getattr(p, "agent_offset", 0) for p in copies}) == [0, 3]  # adversaries 0-2, the prey 3
    updater = make_maac_updater(config, loss, target, n_agents=4)
    assert sorted({getattr(p, "agent_offset", 0) for p in updater.actor_params}) == [0, 3]  # what it clips
