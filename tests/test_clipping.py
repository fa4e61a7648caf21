"""Per-agent gradient clipping (MAAC clips each agent's policy on its own) and the ``per_agent`` tags it reads."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from torchrl_actor_attn import VARIANTS, MAACLoss, make_critic, make_policy, make_simple_spread_env
from torchrl_actor_attn.modules.agent_layers import AgentLinear
from torchrl_actor_attn.training import clip_grad_norm_per_agent

N = 3


def _param(grad: torch.Tensor, per_agent: bool) -> nn.Parameter:
    p = nn.Parameter(torch.zeros_like(grad))
    p.grad = grad.clone()
    p.per_agent = per_agent
    return p


def _row_norms(*params) -> torch.Tensor:
    return sum(p.grad.pow(2).reshape(N, -1).sum(-1) for p in params).sqrt()


def test_per_agent_rows_are_clipped_separately():
    # Agent norms 5, 0.3 and 2 over two stacked parameters; max_norm 1.
    w = _param(torch.tensor([[3.0, 0.0], [0.3, 0.0], [0.0, 2.0]]), per_agent=True)
    b = _param(torch.tensor([[4.0], [0.0], [0.0]]), per_agent=True)
    w_before, b_before = w.grad.clone(), b.grad.clone()
    norms = clip_grad_norm_per_agent([w, b], 1.0, N)
    torch.testing.assert_close(norms, torch.tensor([5.0, 0.3, 2.0]))  # the norms before clipping
    torch.testing.assert_close(_row_norms(w, b), torch.tensor([1.0, 0.3, 1.0]), atol=1e-5, rtol=0)
    # Each row is scaled by its own factor (direction kept); the small one is untouched.
    torch.testing.assert_close(w.grad[0], w_before[0] / 5, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(b.grad[0], b_before[0] / 5, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(w.grad[1], w_before[1], rtol=0, atol=0)
    torch.testing.assert_close(w.grad[2], w_before[2] / 2, atol=1e-6, rtol=1e-5)


def test_shared_parameters_count_for_every_agent_and_take_the_smallest_factor():
    stacked = _param(torch.tensor([[3.0], [0.0], [1.0]]), per_agent=True)
    shared = _param(torch.tensor([4.0, 0.0]), per_agent=False)  # no agent dim
    untagged = nn.Parameter(torch.zeros(2))
    untagged.grad = torch.tensor([0.0, 0.0])  # no per_agent attribute at all: treated as shared
    stacked_before, shared_before = stacked.grad.clone(), shared.grad.clone()
    norms = clip_grad_norm_per_agent([stacked, shared, untagged], 2.0, N)
    # Agent norm = sqrt(own rows**2 + all shared**2): 5, 4, sqrt(17).
    expected = torch.tensor([5.0, 4.0, 17**0.5])
    torch.testing.assert_close(norms, expected)
    factors = 2.0 / expected
    torch.testing.assert_close(stacked.grad.squeeze(-1), stacked_before.squeeze(-1) * factors, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(shared.grad, shared_before * factors.min(), atol=1e-6, rtol=1e-5)


def test_parameters_without_grad_are_skipped():
    stacked = _param(torch.tensor([[3.0], [4.0], [0.0]]), per_agent=True)
    no_grad_stacked = nn.Parameter(torch.ones(N, 2))
    no_grad_stacked.per_agent = True
    no_grad_shared = nn.Parameter(torch.ones(5))
    norms = clip_grad_norm_per_agent([no_grad_stacked, stacked, no_grad_shared], 10.0, N)
    torch.testing.assert_close(norms, torch.tensor([3.0, 4.0, 0.0]))
    assert no_grad_stacked.grad is None and no_grad_shared.grad is None
    torch.testing.assert_close(stacked.grad, torch.tensor([[3.0], [4.0], [0.0]]))  # under max_norm: unchanged


@pytest.fixture(scope="module")
def env():
    return make_simple_spread_env(seed=0)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_make_policy_tags_stacked_parameters_per_agent(env, variant):
    policy = make_policy(env, variant, hidden=8)
    layers = [m for m in policy.modules() if isinstance(m, AgentLinear)]
    tagged = {id(p) for layer in layers for p in layer.parameters()}
    assert all(id(p) in tagged for p in policy.parameters()), "an actor parameter outside AgentLinear: clipped as shared"
    for layer in layers:
        for p in layer.parameters():
            assert p.per_agent is (not layer.shared)
            if p.per_agent:
                assert p.shape[0] == env.n_agents
    v = VARIANTS[variant]
    if not (v.share_encoder or v.share_head):
        assert all(p.per_agent for p in policy.parameters())
    # The trainer clips the loss's copies of the actor parameters: they must keep the tag.
    loss = MAACLoss(policy, make_critic(env, variant, hidden=8, n_heads=2))
    copies = list(loss.actor_network_params.values(True, True))
    assert [getattr(p, "per_agent", None) for p in copies] == [p.per_agent for p in policy.parameters()]


def test_clipping_the_actor_leaves_the_other_agents_alone(env):
    """One agent's huge gradient is clipped without shrinking another agent's (fails if tags are lost)."""
    policy = make_policy(env, "ac-head", hidden=8)
    params = list(policy.parameters())
    td = env.rollout(5, policy)
    logits = policy(td.exclude(("agent", "logits")))["agent", "logits"]  # [T, N, A]
    weights = torch.tensor([100.0, 1e-3, 1.0]).view(1, N, 1)
    (weights * logits).pow(2).sum().backward()
    before = [p.grad.clone() for p in params]
    norms = clip_grad_norm_per_agent(params, 0.5, env.n_agents)
    assert norms[0] > 0.5 > norms[1]
    after = _row_norms(*params)
    torch.testing.assert_close(after[0], torch.tensor(0.5), atol=1e-4, rtol=0)
    for p, g in zip(params, before):
        torch.testing.assert_close(p.grad[1], g[1], rtol=0, atol=0)  # agent 1 kept its gradient exactly
