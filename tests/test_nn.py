"""Per-agent layers: stacked weights act like N independent nn.Linear, in one batched call."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from torchrl_actor_attn.modules.agent_layers import (
    AgentLinear,
    AgentMLP,
    masked_softmax_over_others,
    scale_grad,
    zero_diagonal,
)


@pytest.mark.parametrize("batch", [(), (4,), (2, 3)])
def test_agent_linear_matches_per_agent_linear(batch):
    layer = AgentLinear(3, 4, 2)
    x = torch.randn(*batch, 3, 4)
    out = layer(x)
    for i in range(3):
        ref = nn.functional.linear(x[..., i, :], layer.weight[i].T, layer.bias[i])
        torch.testing.assert_close(out[..., i, :], ref)


def test_agent_linear_agent_dim_minus3_applies_agent_i_weights_to_all_rows():
    layer = AgentLinear(3, 4, 2)
    x = torch.randn(5, 3, 7, 4)
    out = layer(x, agent_dim=-3)
    assert out.shape == (5, 3, 7, 2)
    for i in range(3):
        ref = x[:, i] @ layer.weight[i] + layer.bias[i]
        torch.testing.assert_close(out[:, i], ref)


def test_agent_linear_shared_uses_one_matrix():
    layer = AgentLinear(3, 4, 2, shared=True)
    assert layer.weight.shape == (4, 2) and layer.bias.shape == (2,)
    x = torch.randn(1, 4).expand(3, 4)
    out = layer(x)
    torch.testing.assert_close(out[0], out[1])
    torch.testing.assert_close(out[0], out[2])


def test_agent_linear_weights_are_independent_per_agent():
    layer = AgentLinear(3, 4, 2)
    assert not torch.allclose(layer.weight[0], layer.weight[1])


def test_agent_linear_rejects_bad_agent_dim():
    with pytest.raises(ValueError, match="agent_dim"):
        AgentLinear(3, 4, 2)(torch.zeros(3, 4), agent_dim=-1)


def test_agent_linear_grad_scale():
    x = torch.randn(6, 3, 4)
    plain, scaled = AgentLinear(3, 4, 2), AgentLinear(3, 4, 2, grad_scale=0.25)
    scaled.load_state_dict(plain.state_dict())
    plain(x).square().sum().backward()
    scaled(x).square().sum().backward()
    torch.testing.assert_close(scaled(x), plain(x))
    torch.testing.assert_close(scaled.weight.grad, 0.25 * plain.weight.grad)
    torch.testing.assert_close(scaled.bias.grad, 0.25 * plain.bias.grad)


def test_agent_mlp_is_vmappable_over_parameters():
    mlp = AgentMLP(3, [4, 8, 5])
    params = {k: torch.stack([v, v + 0.1]) for k, v in mlp.named_parameters()}
    x = torch.randn(2, 3, 4)
    out = torch.vmap(lambda p: torch.func.functional_call(mlp, p, (x,)))(params)
    assert out.shape == (2, 2, 3, 5)
    torch.testing.assert_close(out[0], mlp(x))


def test_agent_mlp_needs_two_widths():
    with pytest.raises(ValueError, match="widths"):
        AgentMLP(3, [4])


def test_scale_grad_identity_forward_scaled_backward():
    p = torch.randn(3, requires_grad=True)
    y = scale_grad(p, 0.1)
    torch.testing.assert_close(y, p)
    (y * torch.tensor([1.0, 2.0, 3.0])).sum().backward()
    torch.testing.assert_close(p.grad, torch.tensor([0.1, 0.2, 0.3]))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_masked_softmax_over_others(n):
    att = masked_softmax_over_others(torch.randn(4, n, n))
    assert torch.equal(att.diagonal(dim1=-2, dim2=-1), torch.zeros(4, n))
    torch.testing.assert_close(att.sum(-1), torch.ones(4, n))
    # The diagonal logit is ignored: changing it does not change the result.
    logits = torch.randn(n, n)
    bumped = logits + 100 * torch.eye(n)
    torch.testing.assert_close(masked_softmax_over_others(logits), masked_softmax_over_others(bumped))


def test_zero_diagonal_out_of_place():
    x = torch.ones(2, 3, 3)
    y = zero_diagonal(x)
    assert torch.equal(y.diagonal(dim1=-2, dim2=-1), torch.zeros(2, 3))
    assert torch.equal(x, torch.ones(2, 3, 3))
