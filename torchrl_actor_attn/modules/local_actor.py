"""The decentralised actor-attention ("ac-local"): each agent attends over what it itself observes.

The paper's actor (:class:`~torchrl_actor_attn.modules.actor.ActorAttentionNet`) encodes the
*other agents' own observations*, so an agent cannot act from what it sees alone; the paper's
conclusion names this as its limit. Here agent ``i``'s head attends over the entity tokens of its
*own* observation (mpe2's observations are lists of entities, declared per scenario and group by
:class:`~torchrl_actor_attn.envs.entities.EntityLayout`):

* tokens: the entity slots (simple_spread: every landmark's relative position, and every other
  agent's relative position with its message), each kind with its own encoder (per agent: the
  paper's non-shared head);
* query from agent ``i``'s self slot (its velocity and position), keys and values from the tokens,
  ``att_ik = softmax_k(q_i . k_ik / sqrt(d))`` over landmarks and agents together;
* MLP actor ``h_i = M_i(self slot)`` (``self_only=True``, default): the entities reach the action only
  through the head, so the attention is the only route by which what agent ``i`` sees of the others
  enters its policy; ``self_only=False`` lets ``M_i`` read the whole observation (as ac-head's does),
  to measure what that restriction costs;
* ``logits_i = P_i([h_i, x_i])``.

The policy needs nothing but the agent's own observation, so execution is decentralised; the
critic stays MAAC's centralised one (centralised training, decentralised execution).

The attention is written as ``(group, "entity_attention")`` ``[*B, N, E]`` over the layout's entity
slots in observation order (simple_spread: the ``L`` landmarks, then the other agents in
:meth:`~torchrl_actor_attn.envs.layout.ObservationLayout.other_agent_index` order;
:meth:`~torchrl_actor_attn.envs.entities.EntityLayout.entity_names` labels them). In an env with
several groups each group has its own layout and actor (:func:`~torchrl_actor_attn.make_policy`), since no agent
reads another's observation. Under partial observability a slot is the ``r``-th nearest entity.
"""

from __future__ import annotations

import math

import torch
from tensordict.utils import NestedKey
from torch import nn

from .._validation import CheckedModule, check_agent_features, check_positive_int
from ..envs.entities import EntityLayout
from ..envs.layout import ObservationLayout
from .agent_layers import AgentLinear, AgentMLP

__all__ = ["LocalActorAttention", "LocalActorAttentionNet"]


class LocalActorAttentionNet(nn.Module):
    """Per-agent attention over the entities of the agent's own observation (see the module docstring).

    Args:
        layout: the entity slots of the group's observation
            (:class:`~torchrl_actor_attn.envs.entities.EntityLayout`, e.g. from
            :func:`~torchrl_actor_attn.envs.entities.entity_layouts`); simple_spread's
            :class:`~torchrl_actor_attn.envs.layout.ObservationLayout` is accepted too.
        n_actions: number of discrete actions.
        hidden: hidden width.
        attend_dim: width of query, key and value.
        self_only: the MLP actor reads the self slot only (default) or the whole observation.

    Forward:
        ``observation [*B, N, obs_dim]`` -> ``(logits [*B, N, n_actions], entity_attention [*B, N, E])``
        over the layout's ``E`` entity slots in observation order.

    Example:
        >>> net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16)
        >>> logits, att = net(torch.randn(4, 3, 18))
        >>> logits.shape, att.shape, bool(torch.allclose(att.sum(-1), torch.ones(4, 3)))
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 5]), True)
    """

    def __init__(self, layout: EntityLayout | ObservationLayout, n_actions: int, *, hidden: int = 128,
                 attend_dim: int = 32, self_only: bool = True) -> None:
        super().__init__()
        if isinstance(layout, ObservationLayout):
            layout = layout.entities()
        if not isinstance(layout, EntityLayout):
            raise TypeError(f"layout must be an EntityLayout (or ObservationLayout), got {type(layout).__name__}")
        n = layout.n_agents
        check_positive_int(n, "n_agents")
        for value, name in ((n_actions, "n_actions"), (hidden, "hidden"), (attend_dim, "attend_dim")):
            check_positive_int(value, name)
        if not isinstance(self_only, bool):
            raise TypeError(f"self_only must be a bool, got {self_only!r}")
        entities = layout.entities
        if not entities:
            raise ValueError("the layout has no entity slots to attend over")
        self.layout, self.n_agents, self.obs_dim, self.n_actions = layout, n, layout.obs_dim, n_actions
        self.hidden, self.attend_dim, self.self_only = hidden, attend_dim, self_only
        self.n_entities = len(entities)
        # One encoder per entity kind (per agent: the paper's non-shared head); the slots of one kind
        # are gathered with one index, so the forward pass has no loop over entities or agents.
        self.kinds = list(dict.fromkeys(t.kind for t in entities))
        index, presence, order = {}, {}, []
        for kind in self.kinds:
            slots = [k for k, t in enumerate(entities) if t.kind == kind]
            order += slots
            index[kind] = torch.tensor([entities[k].index for k in slots])  # [E_k, w_k]
            # Columns that tell padding: the relative position (zero only for padding), else all.
            columns = [f.quantity for f in entities[slots[0]].fields for _ in range(f.width)]
            presence[kind] = torch.tensor([c for c, q in enumerate(columns) if q == "rel_pos"] or range(len(columns)))
        own = layout.self_token.index if layout.self_token is not None else []
        # Index tensors as plain attributes, not buffers: the loss's functional copies of the actor
        # (and its target) would otherwise hold them as parameters to update.
        self._indices = {"index": index, "presence": presence, "order": torch.argsort(torch.tensor(order)),
                         "padding": torch.tensor([t.padding for t in entities]),
                         "own": torch.tensor(own, dtype=torch.long)}
        self._on_device: dict = {}
        own_width = max(len(own), 1)  # no self slot (simple_adversary): the encoder's bias is the query
        self.encoders = nn.ModuleDict({kind: AgentLinear(n, index[kind].shape[-1], hidden) for kind in self.kinds})
        self.self_encoder = AgentLinear(n, own_width, hidden)
        self.query = AgentLinear(n, hidden, attend_dim, bias=False)
        self.key = AgentLinear(n, hidden, attend_dim, bias=False)
        self.value = AgentLinear(n, hidden, attend_dim)
        self.mlp_actor = AgentLinear(n, own_width if self_only else layout.obs_dim, hidden)
        self.policy = AgentMLP(n, [hidden + attend_dim, hidden, n_actions])

    def _gather_indices(self, device: torch.device) -> dict:
        if device not in self._on_device:
            move = lambda x: {k: move(v) for k, v in x.items()} if isinstance(x, dict) else x.to(device)  # noqa: E731
            self._on_device[device] = move(self._indices)
        return self._on_device[device]

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        act = nn.functional.leaky_relu
        ix = self._gather_indices(observation.device)
        own = observation[..., ix["own"]] if ix["own"].numel() else observation[..., :1] * 0
        slots = [observation[..., ix["index"][kind]] for kind in self.kinds]  # [*B, N, E_k, w_k]
        tokens = torch.cat([act(self.encoders[kind](x, agent_dim=-3)) for kind, x in zip(self.kinds, slots)],
                           dim=-2)[..., ix["order"], :]  # [*B, N, E, H] in observation order
        # A slot whose relative position is exactly zero is padding (mpe2's partial observability
        # zero-pads missing entities; a real entity at exactly the agent's position has probability
        # zero): never attended.
        padded = torch.cat([x[..., ix["presence"][kind]].eq(0).all(-1) for kind, x in zip(self.kinds, slots)],
                           dim=-1)[..., ix["order"]] | ix["padding"]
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
