"""Critics: MAAC attention properties, whose action Q_i depends on, shared-gradient scaling."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torch.nn import functional as F

from torchrl_actor_attn import (
    AttentionCritic,
    AttentionCriticNet,
    CentralisedMLPCriticNet,
    MLPCritic,
    make_critic,
)

NETS = {
    "attention": lambda n, obs, a: AttentionCriticNet(n, obs, a, hidden=16, n_heads=2),
    "mlp": lambda n, obs, a: CentralisedMLPCriticNet(n, obs, a, hidden=16),
}


def _q(net, obs, action):
    out = net(obs, action)
    return out[0] if isinstance(out, tuple) else out


@pytest.mark.parametrize("n_agents", [2, 3, 5])
@pytest.mark.parametrize("batch", [(), (4,), (3, 2)])
def test_critic_attention_rows_sum_to_one_with_zero_diagonal(n_agents, batch):
    net = AttentionCriticNet(n_agents, 6 * n_agents, 5, hidden=16, n_heads=4)
    obs = torch.randn(*batch, n_agents, 6 * n_agents)
    q, att, logits = net(obs, torch.randint(5, (*batch, n_agents)))
    assert q.shape == (*batch, n_agents, 5)
    assert att.shape == (*batch, n_agents, 4, n_agents)
    assert logits.shape == (*batch, n_agents, 4, n_agents)
    # att[..., i, h, i] is agent i's attention on itself in head h.
    self_att = att.diagonal(dim1=-3, dim2=-1)  # [*B, heads, N]
    assert torch.equal(self_att, torch.zeros(*batch, 4, n_agents))
    assert torch.equal(logits.diagonal(dim1=-3, dim2=-1), torch.zeros(*batch, 4, n_agents))
    torch.testing.assert_close(att.sum(-1), torch.ones(*batch, n_agents, 4))
    assert bool((att >= 0).all())


def _reference_maac(net: AttentionCriticNet, obs, action):
    """MAAC's critic written with explicit loops over agents and heads (the original code's form)."""
    n, heads, d = net.n_agents, net.n_heads, net.attend_dim
    act = F.leaky_relu
    sa_layer, s_layer = net.state_action_encoder, net.state_encoder
    q_all, att_all = [], []
    for i in range(n):
        sa = [act(torch.cat([obs[:, j], F.one_hot(action[:, j], net.n_actions).float()], -1)
                  @ sa_layer.weight[j] + sa_layer.bias[j]) for j in range(n)]
        s_i = act(obs[:, i] @ s_layer.weight[i] + s_layer.bias[i])
        head_out, head_att = [], []
        for h in range(heads):
            query = s_i @ net.head_query[h]
            others = [j for j in range(n) if j != i]
            keys = torch.stack([sa[j] @ net.head_key[h] for j in others], 1)
            values = torch.stack([act(sa[j] @ net.head_value[h] + net.head_value_bias[h]) for j in others], 1)
            w = torch.softmax((keys @ query.unsqueeze(-1)).squeeze(-1) / math.sqrt(d), -1)
            head_out.append((w.unsqueeze(-1) * values).sum(1))
            full = torch.zeros(obs.shape[0], n)
            full[:, others] = w
            head_att.append(full)
        x = torch.cat([s_i, *head_out], -1)
        l0, l1 = net.q_head.layers
        q_all.append(act(x @ l0.weight[i] + l0.bias[i]) @ l1.weight[i] + l1.bias[i])
        att_all.append(torch.stack(head_att, 1))
    return torch.stack(q_all, 1), torch.stack(att_all, 1)


def test_attention_critic_matches_looped_maac_reference():
    net = AttentionCriticNet(3, 18, 5, hidden=16, n_heads=4)
    obs, action = torch.randn(6, 3, 18), torch.randint(5, (6, 3))
    with torch.no_grad():
        q, att, _ = net(obs, action)
        q_ref, att_ref = _reference_maac(net, obs, action)
    torch.testing.assert_close(q, q_ref)
    torch.testing.assert_close(att, att_ref)


@pytest.mark.parametrize("kind", list(NETS))
@pytest.mark.parametrize("n_agents", [2, 3])
def test_q_i_ignores_own_action_and_depends_on_others(kind, n_agents):
    net = NETS[kind](n_agents, 6 * n_agents, 5)
    obs = torch.randn(16, n_agents, 6 * n_agents)
    action = torch.randint(5, (16, n_agents))
    with torch.no_grad():
        q = _q(net, obs, action)
        for i in range(n_agents):
            own = action.clone()
            own[:, i] = (own[:, i] + torch.randint(1, 5, (16,))) % 5  # a different own action
            torch.testing.assert_close(_q(net, obs, own)[:, i], q[:, i], rtol=0, atol=0)
            for j in range(n_agents):
                if j == i:
                    continue
                other = action.clone()
                other[:, j] = (other[:, j] + torch.randint(1, 5, (16,))) % 5
                assert not torch.allclose(_q(net, obs, other)[:, i], q[:, i])


@pytest.mark.parametrize("kind", list(NETS))
def test_q_i_depends_on_other_agents_observations(kind):
    net = NETS[kind](3, 18, 5)
    obs, action = torch.randn(16, 3, 18), torch.randint(5, (16, 3))
    obs2 = obs.clone()
    obs2[:, 2] += torch.randn(16, 18)
    with torch.no_grad():
        q, q2 = _q(net, obs, action), _q(net, obs2, action)
    assert not torch.allclose(q2[:, 0], q[:, 0]) and not torch.allclose(q2[:, 1], q[:, 1])


@pytest.mark.parametrize("kind", list(NETS))
def test_q_head_parameters_are_per_agent(kind):
    net = NETS[kind](3, 18, 5)
    obs, action = torch.randn(16, 3, 18), torch.randint(5, (16, 3))
    mlp = net.q_head if kind == "attention" else net.mlp
    with torch.no_grad():
        q = _q(net, obs, action)
        for layer in mlp.layers:
            layer.weight[1] += torch.randn_like(layer.weight[1])
        q2 = _q(net, obs, action)
    torch.testing.assert_close(q2[:, [0, 2]], q[:, [0, 2]], rtol=0, atol=0)
    assert not torch.allclose(q2[:, 1], q[:, 1])


def test_mlp_critic_does_not_give_every_agent_the_same_q():
    net = CentralisedMLPCriticNet(3, 18, 5, hidden=16)
    q = net(torch.randn(8, 3, 18), torch.randint(5, (8, 3)))
    assert not torch.allclose(q[:, 0], q[:, 1])


SHARED = ("head_query", "head_key", "head_value", "head_value_bias")


def _grads(scale_shared_grads):
    torch.manual_seed(1)
    net = AttentionCriticNet(3, 18, 5, hidden=16, n_heads=2, scale_shared_grads=scale_shared_grads)
    torch.manual_seed(2)
    obs, action = torch.randn(8, 3, 18), torch.randint(5, (8, 3))
    q, _, _ = net(obs, action)
    q.square().sum().backward()
    return {name: p.grad.clone() for name, p in net.named_parameters()}, q.detach()


def test_shared_heads_gradients_are_scaled_by_one_over_n():
    scaled, q_scaled = _grads(True)
    plain, q_plain = _grads(False)
    torch.testing.assert_close(q_scaled, q_plain)  # forward unchanged
    for name in SHARED:
        assert plain[name].abs().max() > 0
        torch.testing.assert_close(scaled[name], plain[name] / 3)
    # MAAC also scales the state-action encoders (they feed every other agent's keys/values).
    for name in ("state_action_encoder.weight", "state_action_encoder.bias"):
        torch.testing.assert_close(scaled[name], plain[name] / 3)
    # Parts used by one agent only are not scaled.
    for name in ("state_encoder.weight", "q_head.layers.0.weight", "q_head.layers.1.weight"):
        torch.testing.assert_close(scaled[name], plain[name])


@pytest.mark.parametrize("kind", list(NETS))
def test_critic_runs_under_vmap_over_parameters(kind):
    net = NETS[kind](3, 18, 5)
    params = {k: torch.stack([v, v * 0.5]) for k, v in net.named_parameters()}
    obs, action = torch.randn(4, 3, 18), torch.randint(5, (4, 3))

    def call(p):
        return _q(lambda o, a: torch.func.functional_call(net, p, (o, a)), obs, action)

    out = torch.vmap(call)(params)
    assert out.shape == (2, 4, 3, 5)
    torch.testing.assert_close(out[0], _q(net, obs, action))


def test_critic_accepts_actions_with_trailing_singleton():
    net = AttentionCriticNet(3, 18, 5, hidden=16, n_heads=2)
    obs, action = torch.randn(4, 3, 18), torch.randint(5, (4, 3))
    torch.testing.assert_close(net(obs, action.unsqueeze(-1))[0], net(obs, action)[0])


def test_attention_critic_module_writes_keys_and_allows_overrides():
    critic = AttentionCritic(3, 18, 5, hidden=16, n_heads=2)
    td = TensorDict({("agent", "observation"): torch.randn(2, 3, 18),
                     ("agent", "action"): torch.randint(5, (2, 3))}, [2])
    critic(td)
    assert td["agent", "action_value"].shape == (2, 3, 5)
    assert td["agent", "critic_attention"].shape == (2, 3, 2, 3)
    assert td["agent", "critic_attention_logits"].shape == (2, 3, 2, 3)
    custom = AttentionCritic(3, 18, 5, hidden=16, n_heads=2, group="robots", action_value_key="q")
    td = custom(TensorDict({("robots", "observation"): torch.randn(2, 3, 18),
                            ("robots", "action"): torch.randint(5, (2, 3))}, [2]))
    assert td["q"].shape == (2, 3, 5) and ("robots", "critic_attention") in td.keys(True)
    mlp = MLPCritic(3, 18, 5, hidden=16, observation_key="o", action_key="a")
    td = mlp(TensorDict({"o": torch.randn(2, 3, 18), "a": torch.randint(5, (2, 3))}, [2]))
    assert td["agent", "action_value"].shape == (2, 3, 5)


def test_attend_dim_must_divide_hidden_or_be_given():
    with pytest.raises(ValueError, match="divisible"):
        AttentionCriticNet(3, 18, 5, hidden=10, n_heads=4)
    assert AttentionCriticNet(3, 18, 5, hidden=10, n_heads=4, attend_dim=8).attend_dim == 8


def test_make_critic_variants():
    from torchrl_actor_attn import make_simple_spread_env

    env = make_simple_spread_env(n_agents=2, seed=0)
    for variant, cls in (("ac-head", AttentionCritic), ("c-head", AttentionCritic),
                         ("a-head", MLPCritic), ("no-head", MLPCritic), ("mlp-head-share", AttentionCritic)):
        critic = make_critic(env, variant, hidden=16, n_heads=2)
        assert type(critic) is cls
        assert critic.net.n_agents == 2 and critic.net.obs_dim == 12 and critic.net.n_actions == 5
    td = env.reset()
    td["agent", "action"] = env.full_action_spec.rand()["agent", "action"]
    make_critic(env, hidden=16, n_heads=2)(td)
    assert td["agent", "action_value"].shape == (2, 5)
