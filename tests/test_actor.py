"""ActorAttention: attention properties, who depends on whom, parameter sharing, TorchRL wrapping."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_actor_attn import ActorAttention, ActorAttentionNet, make_policy
from torchrl_actor_attn.modules.agent_layers import AgentLinear

HEAD_KWARGS = {
    "ac-head": {},
    "mlp-share": {"share_encoder": True},
    "head-share": {"share_head": True},
    "mlp-head-share": {"share_encoder": True, "share_head": True},
}


def _per_agent_layers(net):
    return [m for m in net.modules() if isinstance(m, AgentLinear) and not m.shared]


@torch.no_grad()
def _perturb_agent(net, j, scale=0.5):
    """Add noise to index ``j`` of every stacked per-agent weight (shared weights untouched)."""
    for layer in _per_agent_layers(net):
        layer.weight[j] += scale * torch.randn_like(layer.weight[j])
        if layer.bias is not None:
            layer.bias[j] += scale * torch.randn_like(layer.bias[j])


@pytest.mark.parametrize("n_agents", [2, 3, 5])
@pytest.mark.parametrize("batch", [(), (4,), (3, 2)])
@pytest.mark.parametrize("variant", list(HEAD_KWARGS))
def test_attention_rows_sum_to_one_over_others_with_zero_diagonal(n_agents, batch, variant):
    net = ActorAttentionNet(n_agents, 6 * n_agents, 5, hidden=8, **HEAD_KWARGS[variant])
    logits, att = net(torch.randn(*batch, n_agents, 6 * n_agents))
    assert logits.shape == (*batch, n_agents, 5)
    assert att.shape == (*batch, n_agents, n_agents)
    assert torch.equal(att.diagonal(dim1=-2, dim2=-1), torch.zeros(*batch, n_agents))
    torch.testing.assert_close(att.sum(-1), torch.ones(*batch, n_agents))
    assert bool((att >= 0).all())


def test_attention_is_not_trivially_uniform():
    net = ActorAttentionNet(3, 18, 5, hidden=16)
    _, att = net(3 * torch.randn(64, 3, 18))
    off_diag = att[..., ~torch.eye(3, dtype=torch.bool)]
    assert off_diag.std() > 1e-3


@pytest.mark.parametrize("j", [0, 1, 2])
def test_no_sharing_perturbing_agent_j_params_changes_only_agent_j(j):
    net = ActorAttentionNet(3, 18, 5, hidden=16)
    assert all(not m.shared for m in net.modules() if isinstance(m, AgentLinear))
    obs = torch.randn(10, 3, 18)
    with torch.no_grad():
        logits, att = net(obs)
        _perturb_agent(net, j)
        logits2, att2 = net(obs)
    others = [i for i in range(3) if i != j]
    torch.testing.assert_close(logits2[:, others], logits[:, others], rtol=0, atol=0)
    torch.testing.assert_close(att2[:, others], att[:, others], rtol=0, atol=0)
    assert not torch.allclose(logits2[:, j], logits[:, j])
    assert not torch.allclose(att2[:, j], att[:, j])


def test_no_sharing_gradient_of_agent_i_reaches_only_slice_i():
    net = ActorAttentionNet(3, 18, 5, hidden=16)
    logits, _ = net(torch.randn(10, 3, 18))
    logits[:, 1].square().sum().backward()
    for layer in _per_agent_layers(net):
        assert layer.weight.grad[[0, 2]].abs().max() == 0
        assert layer.weight.grad[1].abs().max() > 0


@pytest.mark.parametrize("variant", ["mlp-share", "head-share", "mlp-head-share"])
def test_shared_parts_have_one_weight_set(variant):
    kw = HEAD_KWARGS[variant]
    net = ActorAttentionNet(3, 18, 5, hidden=16, **kw)
    assert net.encoder.shared == kw.get("share_encoder", False)
    for layer in (net.query, net.key, net.value):
        assert layer.shared == kw.get("share_head", False)
    shared_enc = ActorAttentionNet(3, 18, 5, hidden=16, share_encoder=True).encoder.weight
    assert shared_enc.shape == (18, 16)
    # The MLP actor and policy net stay per-agent in every variant.
    assert net.mlp_actor.weight.shape[0] == 3 and not net.mlp_actor.shared


@torch.no_grad()
def _copy_agent0_to_all(net):
    for layer in _per_agent_layers(net):
        layer.weight.copy_(layer.weight[:1].expand_as(layer.weight))
        if layer.bias is not None:
            layer.bias.copy_(layer.bias[:1].expand_as(layer.bias))


@pytest.mark.parametrize("perm", [[1, 2, 0], [2, 1, 0], [1, 0, 2]])
def test_fully_shared_actor_is_permutation_equivariant(perm):
    net = ActorAttentionNet(3, 18, 5, hidden=16, share_encoder=True, share_head=True)
    _copy_agent0_to_all(net)
    obs = torch.randn(7, 3, 18)
    perm = torch.tensor(perm)
    with torch.no_grad():
        logits, att = net(obs)
        logits_p, att_p = net(obs[:, perm])
    torch.testing.assert_close(logits_p, logits[:, perm])
    torch.testing.assert_close(att_p, att[:, perm][:, :, perm])


def test_unshared_actor_is_not_permutation_equivariant():
    """Sanity check of the test above: without shared weights, permuting agents changes outputs."""
    net = ActorAttentionNet(3, 18, 5, hidden=16)
    obs = torch.randn(7, 3, 18)
    perm = torch.tensor([1, 2, 0])
    with torch.no_grad():
        logits, _ = net(obs)
        logits_p, _ = net(obs[:, perm])
    assert not torch.allclose(logits_p, logits[:, perm])


@pytest.mark.parametrize("variant", list(HEAD_KWARGS))
def test_with_head_logits_depend_on_other_agents_observations(variant):
    net = ActorAttentionNet(3, 18, 5, hidden=16, **HEAD_KWARGS[variant])
    obs = torch.randn(10, 3, 18)
    obs2 = obs.clone()
    obs2[:, 2] += torch.randn(10, 18)
    with torch.no_grad():
        (logits, att), (logits2, att2) = net(obs), net(obs2)
    for i in (0, 1):
        assert not torch.allclose(logits2[:, i], logits[:, i])
        assert not torch.allclose(att2[:, i], att[:, i])


def test_without_head_logits_depend_only_on_own_observation():
    net = ActorAttentionNet(3, 18, 5, hidden=16, head=False)
    obs = torch.randn(10, 3, 18)
    obs2 = obs.clone()
    obs2[:, 2] += torch.randn(10, 18)
    with torch.no_grad():
        (logits, att), (logits2, _) = net(obs), net(obs2)
    assert att is None
    torch.testing.assert_close(logits2[:, :2], logits[:, :2], rtol=0, atol=0)
    assert not torch.allclose(logits2[:, 2], logits[:, 2])


def test_head_false_rejects_sharing():
    with pytest.raises(ValueError, match="head=True"):
        ActorAttentionNet(3, 18, 5, head=False, share_head=True)


# -- TensorDict wrapper and make_policy ----------------------------------------------------------


@pytest.mark.parametrize("batch", [(), (4,), (3, 2)])
def test_actor_attention_module_writes_logits_and_attention(batch):
    actor = ActorAttention(3, 18, 5, hidden=8)
    td = TensorDict({("agent", "observation"): torch.randn(*batch, 3, 18)}, batch)
    actor(td)
    assert td["agent", "logits"].shape == (*batch, 3, 5)
    att = td["agent", "actor_attention"]
    assert att.shape == (*batch, 3, 3)
    assert torch.equal(att.diagonal(dim1=-2, dim2=-1), torch.zeros(*batch, 3))


def test_actor_attention_module_keys_are_overridable():
    actor = ActorAttention(
        2, 4, 3, hidden=8, group="robots", observation_key="obs", logits_key=("out", "l"),
        attention_key="gaze",
    )
    td = actor(TensorDict({"obs": torch.randn(5, 2, 4)}, [5]))
    assert td["out", "l"].shape == (5, 2, 3) and td["gaze"].shape == (5, 2, 2)
    no_head = ActorAttention(2, 4, 3, hidden=8, group="robots", head=False)
    assert no_head.out_keys == [("robots", "logits")]
    td = no_head(TensorDict({("robots", "observation"): torch.randn(5, 2, 4)}, [5]))
    assert ("robots", "actor_attention") not in td.keys(True)


@pytest.fixture(scope="module")
def env():
    from torchrl_actor_attn import make_simple_spread_env

    return make_simple_spread_env(seed=0)


def test_make_policy_on_env_writes_documented_keys(env):
    policy = make_policy(env, "ac-head", hidden=16)
    td = policy(env.reset())
    assert td["agent", "action"].shape == (3,) and td["agent", "action"].dtype == torch.int64
    assert td["agent", "action_log_prob"].shape == (3,)
    assert td["agent", "logits"].shape == (3, 5)
    assert td["agent", "actor_attention"].shape == (3, 3)
    rollout = env.rollout(5, policy)
    att = rollout["agent", "actor_attention"]
    assert att.shape == (5, 3, 3)
    torch.testing.assert_close(att.sum(-1), torch.ones(5, 3))


@pytest.mark.parametrize("variant", ["c-head", "no-head"])
def test_make_policy_headless_variants_have_no_attention(env, variant):
    policy = make_policy(env, variant, hidden=16)
    td = policy(env.reset())
    assert ("agent", "actor_attention") not in td.keys(True)
    assert not policy.module[0].net.head


def test_make_policy_variants_map_to_sharing_flags(env):
    net = make_policy(env, "mlp-head-share", hidden=16).module[0].net
    assert net.share_encoder and net.share_head and net.head


def test_deterministic_exploration_takes_argmax(env):
    policy = make_policy(env, "ac-head", hidden=16)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = policy(env.reset())
    assert torch.equal(td["agent", "action"], td["agent", "logits"].argmax(-1))
