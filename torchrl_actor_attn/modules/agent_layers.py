"""Per-agent layers: every agent's weights stacked in one tensor and applied in one batched call."""

from __future__ import annotations

import functools
import math

import torch
from torch import nn


class AgentLinear(nn.Module):
    """A linear layer with one weight matrix per agent (or one shared by all).

    Inputs are ``[*batch, n_agents, in_features]`` (``agent_dim=-2``) or
    ``[*batch, n_agents, M, in_features]`` (``agent_dim=-3``, where agent ``i``'s weights are
    applied to all ``M`` rows of its slice — used when each agent encodes *every* agent's
    observation with its own encoder). All agents are computed by one broadcast ``matmul``:
    no Python loop over agents, and vmap-safe (no in-place ops).

    Args:
        n_agents: number of agents.
        in_features: input width.
        out_features: output width.
        shared: if ``True`` one weight matrix serves all agents.
        bias: whether to add a bias.
        grad_scale: multiplies the gradient reaching this layer's parameters (MAAC scales the
            parts that receive every agent's loss by ``1/n_agents``).

    Example:
        >>> layer = AgentLinear(3, 4, 2)
        >>> layer(torch.zeros(5, 3, 4)).shape
        torch.Size([5, 3, 2])
        >>> layer(torch.zeros(5, 3, 7, 4), agent_dim=-3).shape
        torch.Size([5, 3, 7, 2])
    """

    def __init__(
        self,
        n_agents: int,
        in_features: int,
        out_features: int,
        *,
        shared: bool = False,
        bias: bool = True,
        grad_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.grad_scale = grad_scale
        self.n_agents, self.in_features, self.out_features = n_agents, in_features, out_features
        self.shared = shared
        stack = () if shared else (n_agents,)
        # Same initialisation as nn.Linear, drawn independently for every agent.
        bound = 1.0 / math.sqrt(in_features)
        self.weight = nn.Parameter(torch.empty(*stack, in_features, out_features).uniform_(-bound, bound))
        self.bias = (
            nn.Parameter(torch.empty(*stack, out_features).uniform_(-bound, bound)) if bias else None
        )
        # Tag stacked parameters so that per-agent tools (e.g. per-agent grad clipping) find them.
        for p in (self.weight, self.bias):
            if p is not None:
                p.per_agent = not shared

    def forward(self, x: torch.Tensor, agent_dim: int = -2) -> torch.Tensor:
        weight = scale_grad(self.weight, self.grad_scale)
        bias = None if self.bias is None else scale_grad(self.bias, self.grad_scale)
        # einsum folds the batch into one bmm per agent; a broadcast `x @ weight` would instead
        # materialise a copy of the weights for every batch element.
        if self.shared:
            out = x @ weight
        elif agent_dim == -2:
            out = torch.einsum("...ni,nio->...no", x, weight)
        elif agent_dim == -3:
            out = torch.einsum("...nmi,nio->...nmo", x, weight)
            bias = None if bias is None else bias.unsqueeze(-2)
        else:
            raise ValueError(f"agent_dim must be -2 or -3, got {agent_dim}")
        return out if bias is None else out + bias

    def forward_agent_major(self, x: torch.Tensor) -> torch.Tensor:
        """The layer on agent-major input ``[n_agents, *M, in_features]`` -> ``[n_agents, *M, out_features]``.

        Agent ``i``'s weights are applied to every row of ``x[i]`` (for ``shared=True`` one matrix to
        all rows). One ``baddbmm`` with the bias fused in; when ``x`` is contiguous nothing is copied,
        and the output is contiguous agent-major again, so that a stack of these layers (with
        elementwise ops between them) never permutes memory. Same values as :meth:`forward` on the
        corresponding ``[*M, n_agents, in]`` layout.
        """
        weight = scale_grad(self.weight, self.grad_scale)
        bias = None if self.bias is None else scale_grad(self.bias, self.grad_scale)
        return agent_major_linear(x, weight, bias, shared=self.shared)

    def extra_repr(self) -> str:
        return (
            f"n_agents={self.n_agents}, in_features={self.in_features}, "
            f"out_features={self.out_features}, shared={self.shared}, bias={self.bias is not None}"
        )


def agent_major_linear(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None = None, *, shared: bool = False
) -> torch.Tensor:
    """``x [N, *M, in]`` times stacked ``weight [N, in, out]`` (or one ``[in, out]`` if ``shared``) plus ``bias``.

    Per-agent weights: one ``bmm``/``baddbmm`` over the agent dim (rows ``*M`` folded into the matrix
    rows, a view for contiguous ``x``). Shared weights: one ``mm``/``addmm`` over all rows.
    """
    n, f_in = x.shape[0], x.shape[-1]
    rows = math.prod(x.shape[1:-1])
    if shared:
        flat = x.reshape(n * rows, f_in)
        out = flat @ weight if bias is None else torch.addmm(bias, flat, weight)
    else:
        flat = x.reshape(n, rows, f_in)
        out = torch.bmm(flat, weight) if bias is None else torch.baddbmm(bias.unsqueeze(-2), flat, weight)
    return out.view(*x.shape[:-1], weight.shape[-1])


def key_value_agent_major(key: AgentLinear, value: AgentLinear, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Keys (``key`` has no bias) and values of agent-major ``x [N, *M, in]`` in one product.

    ``[W_k | W_v]`` is applied with a bias that is zero on the key part: one ``baddbmm`` instead
    of two, same values as ``key.forward_agent_major(x), value.forward_agent_major(x)``.

    Example:
        >>> k, v = AgentLinear(3, 4, 2, bias=False), AgentLinear(3, 4, 2)
        >>> x = torch.randn(3, 5, 4)
        >>> keys, values = key_value_agent_major(k, v, x)
        >>> bool(torch.allclose(keys, k.forward_agent_major(x))), bool(torch.allclose(values, v.forward_agent_major(x)))
        (True, True)
    """
    if key.bias is not None or value.bias is None or key.shared != value.shared:
        raise ValueError("key_value_agent_major needs a bias-free key layer and a value layer with a bias, "
                         "both per-agent or both shared")
    w_kv = torch.cat([scale_grad(key.weight, key.grad_scale), scale_grad(value.weight, value.grad_scale)], dim=-1)
    b_v = scale_grad(value.bias, value.grad_scale)
    b_kv = torch.cat([torch.zeros_like(b_v), b_v], dim=-1)
    kv = agent_major_linear(x, w_kv, b_kv, shared=key.shared)
    if key.out_features == value.out_features:  # unbind's backward is one stack, a slice's a zero fill each
        return kv.unflatten(-1, (2, key.out_features)).unbind(-2)
    return kv[..., : key.out_features], kv[..., key.out_features:]


class AgentMLP(nn.Module):
    """A stack of :class:`AgentLinear` layers with LeakyReLU between them (and none at the end).

    Example:
        >>> mlp = AgentMLP(3, [4, 8, 5])
        >>> mlp(torch.zeros(2, 3, 4)).shape
        torch.Size([2, 3, 5])
    """

    def __init__(
        self, n_agents: int, widths: list[int], *, shared: bool = False, activate_last: bool = False
    ) -> None:
        super().__init__()
        if len(widths) < 2:
            raise ValueError(f"widths needs an input and an output width, got {widths}")
        self.layers = nn.ModuleList(
            AgentLinear(n_agents, a, b, shared=shared) for a, b in zip(widths[:-1], widths[1:])
        )
        self.activate_last = activate_last

    def forward(self, x: torch.Tensor, agent_dim: int = -2) -> torch.Tensor:
        for k, layer in enumerate(self.layers):
            x = layer(x, agent_dim=agent_dim)
            if k < len(self.layers) - 1 or self.activate_last:
                x = nn.functional.leaky_relu(x)
        return x

    def forward_agent_major(self, x: torch.Tensor) -> torch.Tensor:
        """The MLP on agent-major input ``[n_agents, *M, in]`` (see :meth:`AgentLinear.forward_agent_major`)."""
        for k, layer in enumerate(self.layers):
            x = layer.forward_agent_major(x)
            if k < len(self.layers) - 1 or self.activate_last:
                x = nn.functional.leaky_relu(x)
        return x


def scale_grad(x: torch.Tensor, scale: float) -> torch.Tensor:
    """Identity in the forward pass, gradient multiplied by ``scale`` in the backward pass.

    Written with plain ops (no autograd.Function, no in-place) so that it works under
    ``torch.vmap`` and with functional parameters swapped in by TorchRL losses.

    Example:
        >>> p = torch.ones(2, requires_grad=True)
        >>> scale_grad(p, 0.5).sum().backward()
        >>> p.grad
        tensor([0.5000, 0.5000])
    """
    if scale == 1.0:
        return x
    return x * scale + (x * (1.0 - scale)).detach()


@functools.cache
def others_index(n: int, device: torch.device | None = None) -> torch.Tensor:
    """``[n, n-1]`` int64: row ``i`` lists the other agents ``[j for j in range(n) if j != i]``.

    Example:
        >>> others_index(3).tolist()
        [[1, 2], [0, 2], [0, 1]]
    """
    with torch.inference_mode(False):  # cached: must not be an inference tensor
        return torch.tensor([[j for j in range(n) if j != i] for i in range(n)], device=device)


def masked_softmax_over_others(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over the last dim of ``[*, N, N]`` logits with the diagonal (self) excluded.

    Row ``i`` holds agent ``i``'s scores for every agent ``j``; the result has an exact zero on
    the diagonal and each row sums to one over ``j != i``.

    Example:
        >>> att = masked_softmax_over_others(torch.zeros(3, 3))
        >>> att.diagonal().tolist(), att.sum(-1).tolist()
        ([0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    """
    n = logits.shape[-1]
    eye = torch.eye(n, dtype=torch.bool, device=logits.device)
    return torch.softmax(logits.masked_fill(eye, float("-inf")), dim=-1)


def zero_diagonal(x: torch.Tensor) -> torch.Tensor:
    """Zero the ``[..., N, N]`` diagonal out of place (the self-entries of attention logits)."""
    n = x.shape[-1]
    return x.masked_fill(torch.eye(n, dtype=torch.bool, device=x.device), 0.0)
