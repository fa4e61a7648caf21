"""Agent groups: how the actor and critics across a TorchRL env's groups see heterogeneous agents.

TorchRL keeps each kind of agent in its own group (``env.group_map``), with its own observation
width and action count (``simple_tag``: adversaries and prey; ``collect_treasure``: collectors and
deposits). The modules across groups (:class:`~torchrl_actor_attn.modules.actor.CrossGroupActorAttention`,
:class:`~torchrl_actor_attn.modules.critic.CrossGroupAttentionCritic`,
:class:`~torchrl_actor_attn.modules.critic.CrossGroupMLPCritic`; :func:`~torchrl_actor_attn.make_policy`
and :func:`~torchrl_actor_attn.make_critic` build them for an env with several groups) take a
``group_map`` of :class:`~torchrl_actor_attn.envs.specs.AgentGroupSpec`, as TorchRL's own
:class:`~torchrl.modules.models.cross_group_critic.CrossGroupCritic` takes its
``CrossCriticGroupSpec`` s, read every group's observations (and actions) and write one output
per group, so every agent attends over every agent of every group. The builders read that
``group_map`` from the env once (:func:`~torchrl_actor_attn.envs.specs.group_specs`, re-exported
here, gives a :class:`~torchrl_actor_attn.envs.specs.GroupSpecs`) and hand it down; nothing in
this module reads an env.

**Agent order.** The key axis of every attention (its last dim) runs over all agents: groups in
``group_map`` order, agents of a group in their group order. :meth:`AgentGroups.agents` names
the agent behind each index (``[("adversary", 0), ..., ("agent", 0)]``); a group's attention
``[*B, n_agents of the group, n_heads?, N]`` has zeros at its own agents' columns.

**How different widths meet.** Agents keep their own parameters (the paper's non-shared head,
MAAC's per-agent encoders), so the single-group networks run on all ``N`` agents at once:

* the actor, where agent ``i``'s encoder reads *every* agent's observation, sees agent ``j``'s
  observation in a slot of its own group (observations laid side by side, zeros elsewhere:
  :meth:`AgentGroups.block`), so that ``E_i`` has separate weights for each kind of agent it
  looks at and never mixes the features of two kinds;
* the critics, whose encoders read only their own agent's observation, see observations
  zero-padded to the widest group (:meth:`AgentGroups.pad`); actions are one-hot over the
  largest action count;
* every agent's outputs (logits, Q-values) are computed for the largest action count and cut to
  its group's own: the extra outputs are never read, so their weights get no gradient.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict.utils import NestedKey
from torch import nn

from .._validation import CheckedModule, check_agent_actions, check_agent_features, check_int
from ..envs.specs import AgentGroupSpec, GroupSpecs, group_specs

__all__ = ["AgentGroupSpec", "AgentGroups", "CrossGroupModule", "GroupSpecs", "group_specs", "join_padded"]


def join_padded(parts: Sequence[torch.Tensor], width: int | None = None) -> torch.Tensor:
    """Per-group ``[*B, n_g, d_g]`` tensors zero-padded to ``width`` (default: the widest) and joined
    on the agent dim: ``[*B, N, width]``. Observations for the critics, continuous action vectors.

    Example:
        >>> join_padded([torch.ones(2, 3), torch.ones(1, 2)]).tolist()
        [[1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 0.0]]
    """
    width = max(p.shape[-1] for p in parts) if width is None else width
    return torch.cat([nn.functional.pad(p, (0, width - p.shape[-1])) for p in parts], dim=-2)


class AgentGroups:
    """The agents of several groups in one order (groups in ``group_map`` order, agents in theirs).

    Joins per-group tensors ``[*B, n_g, ...]`` into ``[*B, N, ...]`` over all ``N`` agents and
    splits them back.

    Example:
        >>> groups = AgentGroups({"adversary": AgentGroupSpec(2, 4, 5), "agent": AgentGroupSpec(1, 3, 2)})
        >>> groups.agents()
        [('adversary', 0), ('adversary', 1), ('agent', 0)]
        >>> groups.block([torch.ones(2, 4), torch.full((1, 3), 2.0)]).tolist()
        [[1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 2.0, 2.0, 2.0]]
        >>> [t.shape for t in groups.split(torch.zeros(7, 3, 5), dim=-2)]
        [torch.Size([7, 2, 5]), torch.Size([7, 1, 5])]
    """

    def __init__(self, group_map: Mapping[str, AgentGroupSpec]) -> None:
        if not isinstance(group_map, Mapping) or not group_map:
            raise TypeError(f"group_map must be a non-empty mapping of group name -> AgentGroupSpec, got {group_map!r}")
        for name, spec in group_map.items():
            if not isinstance(name, str):
                raise TypeError(f"group names must be str, got {name!r}")
            if not isinstance(spec, AgentGroupSpec):
                raise TypeError(f"group {name!r}: expected an AgentGroupSpec, got {type(spec).__name__}")
            for value, what in ((spec.n_agents, "n_agents"), (spec.obs_dim, "obs_dim"), (spec.n_actions, "n_actions")):
                check_int(value, f"group {name!r} {what}", 1)
        self.names = list(group_map)
        self.specs = dict(group_map)
        self.sizes = [s.n_agents for s in group_map.values()]
        self.n_agents = sum(self.sizes)
        if self.n_agents < 2:
            raise ValueError(f"the groups {self.names} hold {self.n_agents} agent: attention needs other agents")
        self.obs_dims = [s.obs_dim for s in group_map.values()]
        self.n_actions = [s.n_actions for s in group_map.values()]
        self.max_obs_dim, self.max_actions = max(self.obs_dims), max(self.n_actions)
        self.block_width = sum(self.obs_dims)
        self._block_offsets = [sum(self.obs_dims[:k]) for k in range(len(self.names))]

    def __len__(self) -> int:
        return len(self.names)

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}: {s.n_agents} x {s.obs_dim} ({s.n_actions})" for n, s in self.specs.items())
        return f"AgentGroups({inner})"

    def agents(self) -> list[tuple[str, int]]:
        """``(group, index in the group)`` of the agent behind each index of the joint agent axis."""
        return [(name, i) for name, size in zip(self.names, self.sizes) for i in range(size)]

    def obs_key(self, group: str) -> NestedKey:
        """The observation key of ``group``."""
        return self.specs[group].obs_key or (group, "observation")

    def action_key(self, group: str) -> NestedKey:
        """The action key of ``group``."""
        return self.specs[group].action_key or (group, "action")

    def block(self, observations: Sequence[torch.Tensor]) -> torch.Tensor:
        """``[*B, N, sum of obs_dims]``: each group's observation in its own slot, zeros in the others'."""
        width = self.block_width
        return torch.cat([nn.functional.pad(obs, (off, width - off - obs.shape[-1]))
                          for obs, off in zip(observations, self._block_offsets)], dim=-2)

    def pad(self, observations: Sequence[torch.Tensor]) -> torch.Tensor:
        """``[*B, N, max obs_dim]``: observations zero-padded to the widest group."""
        return join_padded(observations, self.max_obs_dim)

    def split(self, x: torch.Tensor, dim: int) -> list[torch.Tensor]:
        """``x`` cut along its agent dim ``dim`` into the groups' parts."""
        return list(torch.split(x, self.sizes, dim=dim))

    def check_observations(self, observations: Sequence[torch.Tensor]) -> None:
        """Named errors for a wrong count, shape, dtype, a non-finite value or differing batches."""
        if len(observations) != len(self):
            raise ValueError(f"expected one observation per group {self.names}, got {len(observations)}")
        for obs, name, spec in zip(observations, self.names, self.specs.values()):
            check_agent_features(obs, f"observation of group {name!r}", spec.n_agents, spec.obs_dim)
        batches = {tuple(obs.shape[:-2]) for obs in observations}
        if len(batches) > 1:
            raise ValueError(f"the groups' observations have different batch shapes {sorted(batches)}")

    def check_actions(self, actions: Sequence[torch.Tensor], batch: tuple[int, ...], *,
                      continuous: bool = False) -> torch.Tensor:
        """The groups' actions checked (count, dtype, range, batch) and joined ``[*B, N]``; continuous
        action vectors ``[*B, n_g, d_g]`` are zero-padded to the widest and joined ``[*B, N, max d]``."""
        if len(actions) != len(self):
            raise ValueError(f"expected one action per group {self.names}, got {len(actions)}")
        joined = []
        for a, name, spec in zip(actions, self.names, self.specs.values()):
            what = f"action of group {name!r}"
            if continuous:
                check_agent_features(a, what, spec.n_agents, spec.n_actions)
                a_batch = tuple(a.shape[:-2])
            else:
                a = check_agent_actions(a, what, spec.n_agents, spec.n_actions)
                a_batch = tuple(a.shape[:-1])
            if a_batch != batch:
                raise ValueError(f"{what} has batch {a_batch}, the observations {batch}")
            joined.append(a)
        return join_padded(joined, self.max_actions) if continuous else torch.cat(joined, dim=-1)


class CrossGroupModule(CheckedModule):
    """Base of the TensorDict modules across agent groups: their :class:`AgentGroups` and network."""

    @property
    def groups(self) -> AgentGroups:
        """The :class:`AgentGroups` (agent order of the attention's key axis: :meth:`AgentGroups.agents`)."""
        return self.module.groups

    @property
    def net(self) -> nn.Module:
        """The wrapped plain network."""
        return self.module
