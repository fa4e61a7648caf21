"""The decentralised actor-attention ("ac-local"): each agent attends over what it itself observes.

The paper's actor (:class:`~torchrl_actor_attn.modules.actor.ActorAttentionNet`) encodes the
*other agents' own observations*, so an agent cannot act from what it sees alone; the paper's
conclusion names this as its limit. Here agent ``i``'s head attends over the entity tokens of its
*own* observation (mpe2's observations are lists of entities: :class:`~torchrl_actor_attn.envs.layout.ObservationLayout`):

* tokens: every landmark's relative position, and every other agent's relative position with its
  communication, each kind with its own encoder (per agent: the paper's non-shared head);
* query from agent ``i``'s self slot (its velocity and position), keys and values from the tokens,
  ``att_ik = softmax_k(q_i . k_ik / sqrt(d))`` over landmarks and agents together;
* MLP actor ``h_i = M_i(self slot)`` (``self_only=True``, default): the entities reach the action only
  through the head, so the attention is the only route by which what agent ``i`` sees of the others
  enters its policy; ``self_only=False`` lets ``M_i`` read the whole observation (as ac-head's does),
  to measure what that restriction costs;
* ``logits_i = P_i([h_i, x_i])``.

The policy needs nothing but the agent's own observation, so execution is decentralised; the
critic stays MAAC's centralised one (centralised training, decentralised execution).

The attention is written as ``(group, "entity_attention")`` ``[*B, N, L + N - 1]``: the ``L``
landmarks in observation order, then the other agents in
:meth:`~torchrl_actor_attn.envs.layout.ObservationLayout.other_agent_index` order.
"""

from __future__ import annotations

import math

import torch
from tensordict.utils import NestedKey
from torch import nn

from .._validation import CheckedModule, check_agent_features, check_n_agents, check_positive_int
from ..envs.layout import ObservationLayout
from .agent_layers import AgentLinear, AgentMLP

__all__ = ["LocalActorAttention", "LocalActorAttentionNet"]


class LocalActorAttentionNet(nn.Module):
    """Per-agent attention over the entities of the agent's own observation (see the module docstring).

    Args:
        layout: where self, landmarks, other agents and messages sit in an observation.
        n_actions: number of discrete actions.
        hidden: hidden width.
        attend_dim: width of query, key and value.
        self_only: the MLP actor reads the self slot only (default) or the whole observation.

    Forward:
        ``observation [*B, N, obs_dim]`` -> ``(logits [*B, N, n_actions], entity_attention [*B, N, L + N - 1])``.

    Example:
        >>> net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16)
        >>> logits, att = net(torch.randn(4, 3, 18))
        >>> logits.shape, att.shape, bool(torch.allclose(att.sum(-1), torch.ones(4, 3)))
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 5]), True)
    """

    def __init__(self, layout: ObservationLayout, n_actions: int, *, hidden: int = 128, attend_dim: int = 32,
                 self_only: bool = True) -> None:
        super().__init__()
        if not isinstance(layout, ObservationLayout):
            raise TypeError(f"layout must be an ObservationLayout, got {type(layout).__name__}")
        n = layout.n_agents
        check_n_agents(n)
        for value, name in ((n_actions, "n_actions"), (hidden, "hidden"), (attend_dim, "attend_dim")):
            check_positive_int(value, name)
        if not isinstance(self_only, bool):
            raise TypeError(f"self_only must be a bool, got {self_only!r}")
        self.layout, self.n_agents, self.obs_dim, self.n_actions = layout, n, layout.obs_dim, n_actions
        self.hidden, self.attend_dim, self.self_only = hidden, attend_dim, self_only
        self.n_entities = layout.n_landmarks + n - 1
        own = 4  # velocity and position
        self.landmark_encoder = AgentLinear(n, 2, hidden)
        self.agent_encoder = AgentLinear(n, 2 + layout.dim_c, hidden)
        self.self_encoder = AgentLinear(n, own, hidden)
        self.query = AgentLinear(n, hidden, attend_dim, bias=False)
        self.key = AgentLinear(n, hidden, attend_dim, bias=False)
        self.value = AgentLinear(n, hidden, attend_dim)
        self.mlp_actor = AgentLinear(n, own if self_only else layout.obs_dim, hidden)
        self.policy = AgentMLP(n, [hidden + attend_dim, hidden, n_actions])

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        act = nn.functional.leaky_relu
        parts = self.layout.split(observation)
        own = torch.cat([parts["velocity"], parts["position"]], dim=-1)  # [*B, N, 4]
        others = torch.cat([parts["other_agents"], parts["communication"]], dim=-1)  # [*B, N, N-1, 2 + c]
        tokens = torch.cat([act(self.landmark_encoder(parts["landmarks"], agent_dim=-3)),
                            act(self.agent_encoder(others, agent_dim=-3))], dim=-2)  # [*B, N, L + N - 1, H]
        # A slot of exact zeros is padding (mpe2's partial observability zero-pads missing entities;
        # a real entity at exactly the agent's position has probability zero): never attended.
        padded = torch.cat([parts["landmarks"], parts["other_agents"]], dim=-2).eq(0).all(-1)
        q = self.query(act(self.self_encoder(own)))  # [*B, N, d]
        k = self.key(tokens, agent_dim=-3)
        v = act(self.value(tokens, agent_dim=-3))
        scores = (k * q.unsqueeze(-2)).sum(-1) / math.sqrt(self.attend_dim)
        attention = torch.softmax(scores.masked_fill(padded, float("-inf")), dim=-1).nan_to_num(0.0)
        x = (attention.unsqueeze(-1) * v).sum(-2)
        h = act(self.mlp_actor(own if self.self_only else observation))
        return self.policy(torch.cat([h, x], dim=-1)), attention


class LocalActorAttention(CheckedModule):
    """TensorDict wrapper of :class:`LocalActorAttentionNet`: ``(group, "observation")`` in,
    ``(group, "logits")`` and ``(group, "entity_attention")`` out.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = LocalActorAttention(ObservationLayout(3), 5, hidden=16)
        >>> td = actor(TensorDict({("agent", "observation"): torch.randn(2, 3, 18)}, [2]))
        >>> td["agent", "entity_attention"].shape
        torch.Size([2, 3, 5])
    """

    def __init__(self, layout: ObservationLayout, n_actions: int, *, group: str = "agent",
                 observation_key: NestedKey | None = None, logits_key: NestedKey | None = None,
                 attention_key: NestedKey | None = None, **net_kwargs) -> None:
        net = LocalActorAttentionNet(layout, n_actions, **net_kwargs)
        super().__init__(net, in_keys=[observation_key or (group, "observation")],
                         out_keys=[logits_key or (group, "logits"), attention_key or (group, "entity_attention")])

    @property
    def net(self) -> LocalActorAttentionNet:
        """The wrapped plain network."""
        return self.module
