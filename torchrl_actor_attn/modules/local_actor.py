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
  (or sparsemax / 1.5-entmax with ``attention=``, exact zeros);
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
from .agent_layers import AgentLinear, AgentMLP, key_value_agent_major, scale_grad
from .attention_maps import attention_weights, check_attention_map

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
        attention: ``"softmax"`` (default), ``"sparsemax"`` or ``"entmax15"``
            (:mod:`~torchrl_actor_attn.modules.attention_maps`): the sparse mappings give unattended
            slots weight exactly 0, and such a slot has no local influence on the action.

    Forward:
        ``observation [*B, N, obs_dim]`` -> ``(logits [*B, N, n_actions], entity_attention [*B, N, E])``
        over the layout's ``E`` entity slots in observation order. Optional ``attention [*B, N, E]``
        replaces the head's weights by the given ones (the values and policy net stay the model's).

    Example:
        >>> net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=16)
        >>> logits, att = net(torch.randn(4, 3, 18))
        >>> logits.shape, att.shape, bool(torch.allclose(att.sum(-1), torch.ones(4, 3)))
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 5]), True)
    """

    def __init__(self, layout: EntityLayout | ObservationLayout, n_actions: int, *, hidden: int = 128,
                 attend_dim: int = 32, self_only: bool = True, attention: str = "softmax") -> None:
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
        self.attention = check_attention_map(attention, "attention")
        entities = layout.entities
        if not entities:
            raise ValueError("the layout has no entity slots to attend over")
        self.layout, self.n_agents, self.obs_dim, self.n_actions = layout, n, layout.obs_dim, n_actions
        self.hidden, self.attend_dim, self.self_only = hidden, attend_dim, self_only
        self.n_entities = len(entities)
        # One encoder per entity kind (per agent: the paper's non-shared head). All slots are encoded
        # by ONE batched product: each slot's input is gathered to the widest kind's width (zero
        # columns past its own) and multiplied by its kind's weights, zero-padded to that width, so
        # the forward pass has no loop over entities, kinds or agents, and no join of token blocks.
        self.kinds = list(dict.fromkeys(t.kind for t in entities))
        width = max(len(t.index) for t in entities)
        zero_column = layout.obs_dim  # the index of a zero column appended to the observation
        index, presence, kind_of_slot = [], [], []
        for t in entities:
            index.append(list(t.index) + [zero_column] * (width - len(t.index)))
            # Columns that tell padding: the relative position (zero only for padding), else all.
            columns = [f.quantity for f in t.fields for _ in range(f.width)]
            tell = [c for c, q in enumerate(columns) if q == "rel_pos"] or range(len(columns))
            presence.append([c in tell for c in range(width)])
            kind_of_slot.append(self.kinds.index(t.kind))
        own = layout.self_token.index if layout.self_token is not None else []
        # Index tensors as plain attributes, not buffers: the loss's functional copies of the actor
        # (and its target) would otherwise hold them as parameters to update.
        self._indices = {"index": torch.tensor(index),  # [E, width] in observation order
                         "presence": torch.tensor(presence),  # [E, width]
                         "kind": torch.tensor(kind_of_slot),  # [E]
                         "padding": torch.tensor([t.padding for t in entities]),
                         "own": torch.tensor(own, dtype=torch.long)}
        self._width = width
        self._on_device: dict = {}
        own_width = max(len(own), 1)  # no self slot (simple_adversary): the encoder's bias is the query
        widths = {t.kind: len(t.index) for t in entities}
        self.encoders = nn.ModuleDict({kind: AgentLinear(n, widths[kind], hidden) for kind in self.kinds})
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

    def forward(self, observation: torch.Tensor, *, attention: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        shape = (*observation.shape[:-2], self.n_agents, self.n_entities)
        if attention is not None and (not isinstance(attention, torch.Tensor) or tuple(attention.shape) != shape):
            raise ValueError(f"attention must be a tensor of shape [*batch, n_agents, n_entities] = {list(shape)}, "
                             f"got {list(getattr(attention, 'shape', [type(attention).__name__]))}")
        act = nn.functional.leaky_relu
        ix = self._gather_indices(observation.device)
        # Agent-major and slot-major ([N, E, *B, ...], as ActorAttentionNet's [N, N-1, *B, ...]): every
        # per-agent layer is one baddbmm over contiguous rows (slots x batch folded together).
        obs = observation.movedim(-2, 0)  # [N, *B, F]
        own = obs[..., ix["own"]] if ix["own"].numel() else obs[..., :1] * 0
        padded_obs = torch.cat([obs, obs.new_zeros(*obs.shape[:-1], 1)], dim=-1)
        slots = padded_obs[..., ix["index"]].movedim(-2, 1).contiguous()  # [N, E, *B, width]
        tokens = act(self._encode_slots(slots, ix["kind"]))  # [N, E, *B, H]
        # A slot whose relative position is exactly zero is padding (mpe2's partial observability
        # zero-pads missing entities; a real entity at exactly the agent's position has probability
        # zero): never attended.
        padded = self._padded(slots, ix)  # [N, E, *B]
        q = self.query.forward_agent_major(act(self.self_encoder.forward_agent_major(own)))  # [N, *B, d]
        k, v = key_value_agent_major(self.key, self.value, tokens)  # [N, E, *B, d] each, one product
        scores = (k * q.unsqueeze(1)).sum(-1) / math.sqrt(self.attend_dim)  # [N, E, *B]
        if attention is None:
            att = attention_weights(scores, self.attention, dim=1, mask=padded)
        else:  # given weights (explain's adversarial search) in place of the head's: [N, E, *B]
            att = attention.movedim(-2, 0).movedim(-1, 1)
        x = (att.unsqueeze(-1).to(v.dtype) * act(v)).sum(1)  # [N, *B, d]
        h = act(self.mlp_actor.forward_agent_major(own if self.self_only else obs))
        logits = self.policy.forward_agent_major(torch.cat([h, x], dim=-1)).movedim(0, -2)
        return logits, att.movedim(1, -1).movedim(0, -2)

    def attendable(self, observation: torch.Tensor) -> torch.Tensor:
        """``[*B, N, E]`` bool: the slots each agent can attend (not padding), whatever the mapping.

        Example:
            >>> net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=8)
            >>> obs = torch.randn(2, 3, 18)
            >>> obs[0, 1, 4:6] = 0.0  # agent 1's first landmark slot reads as padding
            >>> net.attendable(obs)[0, 1].tolist()
            [False, True, True, True, True]
        """
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        ix = self._gather_indices(observation.device)
        obs = observation.movedim(-2, 0)
        slots = torch.cat([obs, obs.new_zeros(*obs.shape[:-1], 1)], dim=-1)[..., ix["index"]].movedim(-2, 1)
        return ~self._padded(slots, ix).movedim(1, -1).movedim(0, -2)

    def _padded(self, slots: torch.Tensor, ix: dict) -> torch.Tensor:
        """``[N, E, *B]``: slots whose telling columns are all exactly zero, or declared padding."""
        lead = (1,) * (slots.dim() - 3)
        presence = ix["presence"].view(-1, *lead, self._width)
        return (slots.eq(0) | ~presence).all(-1) | ix["padding"].view(-1, *lead)

    def _encode_slots(self, slots: torch.Tensor, kind: torch.Tensor) -> torch.Tensor:
        """Every slot through its kind's encoder in one product: ``[N, E, *B, width] -> [N, E, *B, H]``.

        The kinds' weights ``[N, w_k, H]`` are zero-padded to ``width`` rows and gathered per slot
        (``[N, E, width, H]``, small); the rows ``*B`` of every (agent, slot) pair then go through
        one ``baddbmm``.
        """
        weights, biases = [], []
        for name in self.kinds:  # the kinds' parameters (2 in simple_spread), not the data
            enc = self.encoders[name]
            w = scale_grad(enc.weight, enc.grad_scale)
            weights.append(nn.functional.pad(w, (0, 0, 0, self._width - w.shape[-2])))
            biases.append(scale_grad(enc.bias, enc.grad_scale))
        weight = torch.stack(weights, 1)[:, kind]  # [N, E, width, H]
        bias = torch.stack(biases, 1)[:, kind]  # [N, E, H]
        n, e = slots.shape[:2]
        rows = slots.reshape(n * e, -1, self._width)
        out = torch.baddbmm(bias.reshape(n * e, 1, -1), rows, weight.reshape(n * e, self._width, -1))
        return out.view(*slots.shape[:-1], out.shape[-1])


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
