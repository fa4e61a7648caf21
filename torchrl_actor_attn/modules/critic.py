"""Centralised critics: MAAC's attention critic and the head-less (centralised MLP) ablation."""

from __future__ import annotations

import math
from collections.abc import Mapping

import torch
from tensordict.utils import NestedKey
from torch import nn

from .._validation import (
    CheckedModule,
    check_agent_actions,
    check_agent_features,
    check_n_agents,
    check_positive_int,
)
from ..variants import Variant, get_variant
from .agent_layers import (
    AgentLinear,
    AgentMLP,
    masked_softmax_over_others,
    scale_grad,
    zero_diagonal,
)
from .groups import AgentGroups, AgentGroupSpec, CrossGroupModule, group_specs


def one_hot(actions: torch.Tensor, n_actions: int, dtype: torch.dtype) -> torch.Tensor:
    """One-hot by comparison (vmap-safe, unlike scatter-based ``F.one_hot``)."""
    return (actions.unsqueeze(-1) == torch.arange(n_actions, device=actions.device)).to(dtype)


class AttentionCriticNet(nn.Module):
    """MAAC's attention critic (Iqbal & Sha, 2019) on ``[*B, n_agents, ...]`` tensors.

    Per agent ``i``: a state-action encoder ``g_i(o_i, a_i)`` and a state encoder ``f_i(o_i)``
    (one LeakyReLU layer each). Shared by all agents: ``n_heads`` heads, each with query and key
    projections (no bias) and a LeakyReLU value projection, ``attend_dim`` wide. Agent ``i``'s query
    comes from ``f_i(o_i)``, keys and values from the other agents' ``g_j(o_j, a_j)``; logits are
    scaled by ``1/sqrt(attend_dim)``. A per-agent Q head maps ``[f_i(o_i), heads_i]`` to a Q-value
    for every action of agent ``i``: ``Q_i`` depends on the other agents' actions, not on ``a_i``.

    With ``continuous=True`` it is the critic for continuous actions, ``Q_i(o, a)``: both of agent
    ``i``'s encoders read its observation and its action vector (``n_actions`` is then the action
    width), so ``g_i(o_i, a_i)`` makes the keys and values that the other agents attend to and
    ``f_i(o_i, a_i)`` the query, and the Q head returns one value per agent.

    As in MAAC, the gradients of the parts that receive every agent's loss (the shared heads and
    the state-action encoders, which feed the other agents' keys and values) are scaled by
    ``1/n_agents`` (``scale_shared_grads``). With ``uniform=True`` every attention weight is
    ``1/(N-1)`` (MAAC's "uniform" control): the queries are multiplied by zero, so the logits are
    zero and the parameters and code path stay those of the attention critic.

    Forward:
        ``(observation [*B, N, obs_dim], action [*B, N] int)`` -> ``(action_value [*B, N, n_actions],
        attention [*B, N, n_heads, N], attention_logits [*B, N, n_heads, N])``; attention has a
        zero diagonal and rows summing to one; the logits' diagonal is zero (not used). Continuous:
        ``action [*B, N, n_actions]`` float and ``action_value [*B, N, 1]``.

    Example:
        >>> net = AttentionCriticNet(3, 18, 5, hidden=16, n_heads=2)
        >>> q, att, logits = net(torch.randn(4, 3, 18), torch.randint(5, (4, 3)))
        >>> q.shape, att.shape
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 2, 3]))
        >>> net = AttentionCriticNet(3, 18, 5, hidden=16, n_heads=2, continuous=True)
        >>> net(torch.randn(4, 3, 18), torch.rand(4, 3, 5))[0].shape
        torch.Size([4, 3, 1])
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        *,
        hidden: int = 128,
        n_heads: int = 4,
        attend_dim: int | None = None,
        scale_shared_grads: bool = True,
        uniform: bool = False,
        continuous: bool = False,
    ) -> None:
        super().__init__()
        check_n_agents(n_agents)
        for value, name in ((obs_dim, "obs_dim"), (n_actions, "n_actions"), (hidden, "hidden"), (n_heads, "n_heads")):
            check_positive_int(value, name)
        if attend_dim is None:
            if hidden % n_heads:
                raise ValueError(f"hidden={hidden} is not divisible by n_heads={n_heads}; pass attend_dim")
            attend_dim = hidden // n_heads
        check_positive_int(attend_dim, "attend_dim")
        self.n_agents, self.obs_dim, self.n_actions = n_agents, obs_dim, n_actions
        self.hidden, self.n_heads, self.attend_dim = hidden, n_heads, attend_dim
        self.grad_scale = 1.0 / n_agents if scale_shared_grads else 1.0
        self.uniform, self.continuous = bool(uniform), bool(continuous)
        self.state_action_encoder = AgentLinear(n_agents, obs_dim + n_actions, hidden, grad_scale=self.grad_scale)
        self.state_encoder = AgentLinear(n_agents, obs_dim + (n_actions if continuous else 0), hidden)
        # Shared heads, stacked [n_heads, hidden, attend_dim] and applied with one einsum each.
        bound = 1.0 / math.sqrt(hidden)
        self.head_query = nn.Parameter(torch.empty(n_heads, hidden, attend_dim).uniform_(-bound, bound))
        self.head_key = nn.Parameter(torch.empty(n_heads, hidden, attend_dim).uniform_(-bound, bound))
        self.head_value = nn.Parameter(torch.empty(n_heads, hidden, attend_dim).uniform_(-bound, bound))
        self.head_value_bias = nn.Parameter(torch.empty(n_heads, attend_dim).uniform_(-bound, bound))
        self.q_head = AgentMLP(n_agents, [hidden + n_heads * attend_dim, hidden, 1 if continuous else n_actions])

    def forward(self, observation: torch.Tensor, action: torch.Tensor):
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        action = _checked_actions(action, observation, self.n_agents, self.n_actions, self.continuous)
        return self._compute(observation, action)

    def _compute(self, observation: torch.Tensor, action: torch.Tensor):
        # The arithmetic of forward() on validated inputs (see ActorAttentionNet._compute).
        act, s = nn.functional.leaky_relu, self.grad_scale
        n, n_heads, d = self.n_agents, self.n_heads, self.attend_dim
        # Everything runs agent-major ([N, *B, ...]): per-agent layers are one baddbmm each on
        # contiguous memory, and the shared heads one GEMM over all N * B rows.
        obs = observation.movedim(-2, 0)  # [N, *B, obs]
        if self.continuous:
            state_action = torch.cat([obs, action.movedim(-2, 0).to(obs.dtype)], dim=-1)
            sa_enc = act(self.state_action_encoder.forward_agent_major(state_action))
            s_enc = act(self.state_encoder.forward_agent_major(state_action))  # f_i(o_i, a_i): Q_i reads a_i
        else:
            one_hot_actions = one_hot(action, self.n_actions, observation.dtype).movedim(-2, 0)
            sa_enc = act(self.state_action_encoder.forward_agent_major(torch.cat([obs, one_hot_actions], dim=-1)))
            s_enc = act(self.state_encoder.forward_agent_major(obs))  # [N, *B, hidden]
        # Shared heads as one [hidden, heads * d] matrix each; keys and values in one GEMM
        # ([k | v], the key part with a zero bias).
        wq = scale_grad(self.head_query, s).movedim(0, 1).flatten(1)
        wk = scale_grad(self.head_key, s).movedim(0, 1).flatten(1)
        wv = scale_grad(self.head_value, s).movedim(0, 1).flatten(1)
        bv = scale_grad(self.head_value_bias, s).flatten()
        q = (s_enc @ wq).unflatten(-1, (n_heads, d))  # [N, *B, H, d]
        if self.uniform:  # zero logits: the masked softmax gives exactly 1/(N-1)
            q = q * 0.0
        kv = torch.addmm(torch.cat([torch.zeros_like(bv), bv]), sa_enc.flatten(0, -2), torch.cat([wk, wv], dim=1))
        k, v = kv.view(*sa_enc.shape[:-1], 2, n_heads, d).unbind(-3)
        v = act(v)
        scale = math.sqrt(d)
        if n <= _BROADCAST_MAX_AGENTS:
            # Products over agent pairs by broadcasting, [N(i), N(j), *B, H]: for so few agents the
            # batched 3x3 matmuls are slower than one elementwise pass.
            heads, attention, logits = _attend_by_broadcast(q, k, v, scale)
            attention = attention.movedim(1, -1).movedim(0, -3)  # [*B, N(i), H, N(j)]
            logits = logits.movedim(1, -1).movedim(0, -3)
        else:
            q, k, v = (t.movedim(0, -2) for t in (q, k, v))  # [*B, H, N, d]
            logits = (q @ k.transpose(-1, -2)) / scale  # [*B, H, N(i), N(j)]
            attention = masked_softmax_over_others(logits)
            heads = (attention @ v).movedim(-2, 0)  # [N(i), *B, H, d]
            attention, logits = attention.movedim(-3, -2), zero_diagonal(logits).movedim(-3, -2)
        q_values = self.q_head.forward_agent_major(torch.cat([s_enc, heads.flatten(-2)], dim=-1))
        return q_values.movedim(0, -2), attention, logits


def _checked_actions(action, observation: torch.Tensor, n_agents: int, n_actions: int, continuous: bool):
    """Actions checked against the observation's batch: indices ``[*B, N]`` or, continuous, ``[*B, N, d]``."""
    if continuous:
        check_agent_features(action, "action", n_agents, n_actions)
        batch = tuple(action.shape[:-2])
    else:
        action = check_agent_actions(action, "action", n_agents, n_actions)
        batch = tuple(action.shape[:-1])
    if batch != tuple(observation.shape[:-2]):
        raise ValueError(f"observation batch {tuple(observation.shape[:-2])} and action batch {batch} differ")
    return action


def _attend_by_broadcast(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, scale: float):
    """Attention of agent-major ``q, k, v [N, *B, H, d]`` -> ``(heads [N(i), *B, H, d], attention,
    logits [N(i), N(j), *B, H])``; the logits' diagonal is zeroed."""
    n = q.shape[0]
    logits = (q.unsqueeze(1) * k.unsqueeze(0)).sum(-1) / scale
    eye = torch.eye(n, dtype=torch.bool, device=q.device).view(n, n, *([1] * (logits.dim() - 2)))
    attention = torch.softmax(logits.masked_fill(eye, float("-inf")), dim=1)
    heads = (attention.unsqueeze(-1) * v.unsqueeze(0)).sum(1)
    return heads, attention, logits.masked_fill(eye, 0.0)


# Up to this many agents the critic's attention products are computed by broadcasting; above it
# by batched matmuls (measured with batch 1024, 4 heads of 32: broadcasting is ~1.5x faster at
# N <= 4, matmuls ~1.2x faster at N = 6 and ~3x at N = 8).
_BROADCAST_MAX_AGENTS = 4


class CentralisedMLPCriticNet(nn.Module):
    """The "no critic head" ablation: a per-agent centralised MLP with the attention critic's I/O.

    Agent ``i``'s Q head reads every agent's observation and the *other* agents' actions (one-hot)
    and returns a Q-value for each of its own actions: two LeakyReLU hidden layers, per-agent
    parameters (a shared MLP would give all agents the same Q-vector, DESIGN §2). With
    ``continuous=True`` it reads every agent's action vector, its own included, and returns
    ``Q_i(o, a)`` ``[*B, N, 1]`` (TorchRL's centralised ``MultiAgentMLP`` critic of multi-agent SAC).

    Example:
        >>> net = CentralisedMLPCriticNet(3, 18, 5, hidden=16)
        >>> net(torch.randn(4, 3, 18), torch.randint(5, (4, 3))).shape
        torch.Size([4, 3, 5])
    """

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, *, hidden: int = 128,
                 continuous: bool = False) -> None:
        super().__init__()
        check_n_agents(n_agents)
        for value, name in ((obs_dim, "obs_dim"), (n_actions, "n_actions"), (hidden, "hidden")):
            check_positive_int(value, name)
        self.n_agents, self.obs_dim, self.n_actions = n_agents, obs_dim, n_actions
        self.continuous = bool(continuous)
        others = torch.tensor([[j for j in range(n_agents) if j != i] for i in range(n_agents)])
        self.register_buffer("others", others, persistent=False)  # [N, N-1]
        width = n_agents * obs_dim + (n_agents if continuous else n_agents - 1) * n_actions
        self.mlp = AgentMLP(n_agents, [width, hidden, hidden, 1 if continuous else n_actions])

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        action = _checked_actions(action, observation, self.n_agents, self.n_actions, self.continuous)
        n = self.n_agents
        batch = observation.shape[:-2]
        obs_all = observation.flatten(-2).unsqueeze(-2).expand(*batch, n, n * self.obs_dim)
        if self.continuous:
            actions = action.to(observation.dtype).flatten(-2).unsqueeze(-2).expand(*batch, n, n * self.n_actions)
            return self.mlp(torch.cat([obs_all, actions], dim=-1))
        other_actions = one_hot(action[..., self.others], self.n_actions, observation.dtype)  # [*B, N, N-1, A]
        x = torch.cat([obs_all, other_actions.flatten(-2)], dim=-1)
        return self.mlp(x)


class _CriticModule(CheckedModule):
    """Shared wrapper logic: named input checks before the network runs."""

    @property
    def net(self) -> nn.Module:
        """The wrapped plain network."""
        return self.module


class AttentionCritic(_CriticModule):
    """TensorDict wrapper of :class:`AttentionCriticNet` (MAAC's critic).

    Reads ``(group, "observation")`` and ``(group, "action")`` of all agents; writes
    ``(group, "action_value")`` ``[*B, N, n_actions]`` (``continuous=True``:
    ``(group, "state_action_value")`` ``[*B, N, 1]``, the key of TorchRL's ``SACLoss``), ``(group, "critic_attention")``
    ``[*B, N, n_heads, N]`` and ``(group, "critic_attention_logits")`` (used by the loss's
    attention regulariser). Every key can be overridden.

    Example:
        >>> from tensordict import TensorDict
        >>> critic = AttentionCritic(3, 18, 5, hidden=16, n_heads=2)
        >>> td = TensorDict({("agent", "observation"): torch.randn(2, 3, 18),
        ...                  ("agent", "action"): torch.randint(5, (2, 3))}, [2])
        >>> critic(td)["agent", "action_value"].shape
        torch.Size([2, 3, 5])
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        *,
        group: str = "agent",
        observation_key: NestedKey | None = None,
        action_key: NestedKey | None = None,
        action_value_key: NestedKey | None = None,
        attention_key: NestedKey | None = None,
        attention_logits_key: NestedKey | None = None,
        **net_kwargs,
    ) -> None:
        net = AttentionCriticNet(n_agents, obs_dim, n_actions, **net_kwargs)
        super().__init__(
            net,
            in_keys=[observation_key or (group, "observation"), action_key or (group, "action")],
            out_keys=[
                action_value_key or (group, _value_name(net.continuous)),
                attention_key or (group, "critic_attention"),
                attention_logits_key or (group, "critic_attention_logits"),
            ],
        )


class MLPCritic(_CriticModule):
    """TensorDict wrapper of :class:`CentralisedMLPCriticNet` (the "no critic head" ablation).

    Same inputs and ``(group, "action_value")`` output as :class:`AttentionCritic`.

    Example:
        >>> from tensordict import TensorDict
        >>> critic = MLPCritic(3, 18, 5, hidden=16)
        >>> td = TensorDict({("agent", "observation"): torch.randn(2, 3, 18),
        ...                  ("agent", "action"): torch.randint(5, (2, 3))}, [2])
        >>> critic(td)["agent", "action_value"].shape
        torch.Size([2, 3, 5])
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        *,
        group: str = "agent",
        observation_key: NestedKey | None = None,
        action_key: NestedKey | None = None,
        action_value_key: NestedKey | None = None,
        hidden: int = 128,
        continuous: bool = False,
    ) -> None:
        net = CentralisedMLPCriticNet(n_agents, obs_dim, n_actions, hidden=hidden, continuous=continuous)
        super().__init__(
            net,
            in_keys=[observation_key or (group, "observation"), action_key or (group, "action")],
            out_keys=[action_value_key or (group, _value_name(continuous))],
        )


def _value_name(continuous: bool) -> str:
    """A critic's output: Q of every discrete action, or Q(o, a) under TorchRL's ``SACLoss`` key."""
    return "state_action_value" if continuous else "action_value"


class CrossGroupCriticNet(nn.Module):
    """MAAC's attention critic (or the centralised MLP critic) over the agents of every group.

    Forward:
        one observation ``[*B, n_g, obs_dim_g]`` per group, then one action ``[*B, n_g]`` per group
        -> the Q-values ``[*B, n_g, n_actions_g]`` of every group; the attention critic then
        returns every group's attention ``[*B, n_g, n_heads, N]`` and then its attention logits.

    Args:
        group_map: group name -> :class:`~torchrl_actor_attn.envs.specs.AgentGroupSpec`.
        attention: MAAC's attention critic (:class:`~torchrl_actor_attn.modules.AttentionCriticNet`)
            or, with ``False``, the centralised MLP critic (:class:`~torchrl_actor_attn.modules.CentralisedMLPCriticNet`).
        **net_kwargs: keywords of that network (``hidden``; ``n_heads``, ``uniform``, ... of the attention critic).

    Example:
        >>> net = CrossGroupCriticNet({"a": AgentGroupSpec(2, 6, 5), "b": AgentGroupSpec(1, 3, 2)}, hidden=16, n_heads=2)
        >>> q_a, q_b, att_a, att_b, _, _ = net(torch.randn(4, 2, 6), torch.randn(4, 1, 3),
        ...                                    torch.randint(5, (4, 2)), torch.randint(2, (4, 1)))
        >>> q_a.shape, q_b.shape, att_b.shape
        (torch.Size([4, 2, 5]), torch.Size([4, 1, 2]), torch.Size([4, 1, 2, 3]))
    """

    def __init__(self, group_map: Mapping[str, AgentGroupSpec], *, attention: bool = True, **net_kwargs) -> None:
        super().__init__()
        self.groups = AgentGroups(group_map)
        g = self.groups
        network = AttentionCriticNet if attention else CentralisedMLPCriticNet
        self.continuous = any(spec.continuous for spec in g.specs.values())
        self.net = network(g.n_agents, g.max_obs_dim, g.max_actions, continuous=self.continuous, **net_kwargs)
        self.attention = attention
        self.n_actions = g.max_actions  # MAACLoss reads it (e.g. for target_entropy="auto")

    def forward(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        k = len(self.groups)
        if len(inputs) != 2 * k:
            raise ValueError(f"expected an observation and an action per group {self.groups.names} "
                             f"({2 * k} tensors), got {len(inputs)}")
        observations = inputs[:k]
        self.groups.check_observations(observations)
        action = self.groups.check_actions(inputs[k:], tuple(observations[0].shape[:-2]), continuous=self.continuous)
        observation = self.groups.pad(observations)
        if not self.attention:
            return self._per_group(self.net(observation, action))
        q_values, attention, logits = self.net._compute(observation, action)
        return (*self._per_group(q_values), *self.groups.split(attention, -3), *self.groups.split(logits, -3))

    def _per_group(self, q_values: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(part[..., :n] for part, n in zip(self.groups.split(q_values, -2), self.groups.n_actions))


class CrossGroupAttentionCritic(CrossGroupModule):
    """TensorDict wrapper of :class:`CrossGroupCriticNet` with MAAC's attention: writes every group's
    ``(group, "action_value")``, ``(group, "critic_attention")`` and ``(group, "critic_attention_logits")``.

    Example:
        >>> from tensordict import TensorDict
        >>> critic = CrossGroupAttentionCritic({"a": AgentGroupSpec(2, 6, 5), "b": AgentGroupSpec(1, 3, 2)},
        ...                                    hidden=16, n_heads=2)
        >>> td = critic(TensorDict({("a", "observation"): torch.randn(4, 2, 6), ("b", "observation"): torch.randn(4, 1, 3),
        ...                         ("a", "action"): torch.randint(5, (4, 2)), ("b", "action"): torch.randint(2, (4, 1))}, [4]))
        >>> td["b", "action_value"].shape, td["a", "critic_attention"].shape
        (torch.Size([4, 1, 2]), torch.Size([4, 2, 2, 3]))
    """

    _ATTENTION = True

    def __init__(self, group_map: Mapping[str, AgentGroupSpec], **net_kwargs) -> None:
        net = CrossGroupCriticNet(group_map, attention=self._ATTENTION, **net_kwargs)
        names = net.groups.names
        value = _value_name(net.continuous)
        outs = (value, "critic_attention", "critic_attention_logits") if self._ATTENTION else (value,)
        super().__init__(
            net,
            in_keys=[net.groups.obs_key(g) for g in names] + [net.groups.action_key(g) for g in names],
            out_keys=[(g, out) for out in outs for g in names],
        )


class CrossGroupMLPCritic(CrossGroupAttentionCritic):
    """TensorDict wrapper of :class:`CrossGroupCriticNet` without attention (the "no critic head"
    ablation): writes every group's ``(group, "action_value")``.

    Example:
        >>> critic = CrossGroupMLPCritic({"a": AgentGroupSpec(2, 6, 5), "b": AgentGroupSpec(1, 3, 2)}, hidden=16)
        >>> critic.out_keys
        [('a', 'action_value'), ('b', 'action_value')]
    """

    _ATTENTION = False


def make_critic(
    env, variant: str | Variant = "ac-head", *, hidden: int = 128, n_heads: int = 4, group: str | None = None
) -> AttentionCritic | MLPCritic | CheckedModule:
    """Build the critic of a paper variant for a multi-agent env, sized from its specs.

    Sizes and keys come from one read of the env's specs
    (:func:`~torchrl_actor_attn.envs.specs.group_specs`), as in :func:`~torchrl_actor_attn.make_policy`.
    An env with continuous actions gets the critic's ``continuous=True`` form, ``Q_i(o, a)`` at
    ``(group, "state_action_value")``, which TorchRL's ``SACLoss`` reads (docs/torchrl.md).
    Variants with a critic head get :class:`AttentionCritic`; the others :class:`MLPCritic`. An env
    with several agent groups and no ``group`` gets the critic over all of them
    (:class:`~torchrl_actor_attn.modules.critic.CrossGroupAttentionCritic` or
    :class:`~torchrl_actor_attn.modules.critic.CrossGroupMLPCritic`).

    Example:
        >>> from torchrl_actor_attn import make_simple_spread_env
        >>> env = make_simple_spread_env(seed=0)
        >>> type(make_critic(env, "c-head", hidden=16)).__name__, type(make_critic(env, "a-head", hidden=16)).__name__
        ('AttentionCritic', 'MLPCritic')
    """
    v = get_variant(variant)
    specs = group_specs(env, group)  # the one read of the env
    if len(specs) > 1:
        if v.critic_head:
            return CrossGroupAttentionCritic(specs, hidden=hidden, n_heads=n_heads, uniform=v.uniform_critic)
        return CrossGroupMLPCritic(specs, hidden=hidden)
    (group, spec), = specs.items()
    check_n_agents(spec.n_agents)
    if v.critic_head:
        return AttentionCritic(spec.n_agents, spec.obs_dim, spec.n_actions, group=group, hidden=hidden,
                               n_heads=n_heads, uniform=v.uniform_critic, continuous=spec.continuous)
    return MLPCritic(spec.n_agents, spec.obs_dim, spec.n_actions, group=group, hidden=hidden,
                     continuous=spec.continuous)
