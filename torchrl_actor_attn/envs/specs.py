"""The agent groups of a TorchRL env as the modules need them, read from its specs in one call.

:func:`group_specs` is the one place where the policy and critic builders
(:func:`~torchrl_actor_attn.make_policy`, :func:`~torchrl_actor_attn.make_critic`) read an env: it
returns a :class:`GroupSpecs`, a mapping of group name -> :class:`AgentGroupSpec` (the
``group_map`` that the modules across groups take, as TorchRL's
:class:`~torchrl.modules.models.cross_group_critic.CrossGroupCritic` takes its
``CrossCriticGroupSpec`` s) that also carries each group's action spec and, when asked, its
:class:`~torchrl_actor_attn.envs.entities.EntityLayout`. The builders below take that object, not
the env.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

from tensordict.utils import NestedKey

from .entities import EntityLayout, entity_layouts
from .utils import _group_map, _read_group

__all__ = ["AgentGroupSpec", "EntityLayoutError", "GroupSpecs", "group_specs"]


@dataclass(frozen=True)
class AgentGroupSpec:
    """One agent group, as the cross-group modules see it (TorchRL's ``CrossCriticGroupSpec`` convention).

    Args:
        n_agents: agents in the group (>= 1; all groups together need >= 2).
        obs_dim: width of one agent's observation.
        n_actions: number of discrete actions of one agent or, with ``continuous``, the width of
            its action vector.
        obs_key: the group's observation key; ``None``: ``(group, "observation")``.
        action_key: the group's action key; ``None``: ``(group, "action")``.
        continuous: the actions are real vectors in a box (mpe2's ``continuous_actions=True``),
            not categorical indices.
    """

    n_agents: int
    obs_dim: int
    n_actions: int
    obs_key: NestedKey | None = None
    action_key: NestedKey | None = None
    continuous: bool = False


class EntityLayoutError(ValueError):
    """The env's observation has no declared entity layout (or no mpe2 env is behind it)."""


@dataclass(frozen=True, eq=False)
class GroupSpecs(Mapping):
    """The agent groups of an env, read once by :func:`group_specs`: a mapping group -> :class:`AgentGroupSpec`.

    It is itself the ``group_map`` of the modules across groups
    (:class:`~torchrl_actor_attn.modules.groups.AgentGroups` and the ``CrossGroup*`` modules take
    it as it is), in the env's ``group_map`` order, and compares equal to a plain dict of the same
    :class:`AgentGroupSpec` s.

    Args:
        groups: group name -> :class:`AgentGroupSpec`.
        action_specs: group name -> the env's spec of ``(group, "action")`` (the ``spec`` of a
            :class:`~torchrl.modules.ProbabilisticActor` over that group); ``None`` for specs built by hand.
        layouts: group name -> :class:`~torchrl_actor_attn.envs.entities.EntityLayout` of the
            group's observation; ``None`` when not read (``group_specs(..., layouts=False)``).

    Example:
        >>> specs = GroupSpecs({"adversary": AgentGroupSpec(3, 16, 5), "agent": AgentGroupSpec(1, 14, 5)})
        >>> list(specs), specs["agent"].obs_dim, specs.layouts is None
        (['adversary', 'agent'], 14, True)
        >>> specs
        GroupSpecs(adversary: 3 x 16 (5), agent: 1 x 14 (5))
    """

    groups: Mapping[str, AgentGroupSpec]
    action_specs: Mapping[str, Any] | None = field(default=None, repr=False)
    layouts: Mapping[str, EntityLayout] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "groups", dict(self.groups))
        for name, part in (("action_specs", self.action_specs), ("layouts", self.layouts)):
            if part is not None:
                if list(part) != list(self.groups):
                    raise ValueError(f"{name} must name the groups {list(self.groups)}, got {list(part)}")
                object.__setattr__(self, name, dict(part))

    def __getitem__(self, group: str) -> AgentGroupSpec:
        return self.groups[group]

    def __iter__(self) -> Iterator[str]:
        return iter(self.groups)

    def __len__(self) -> int:
        return len(self.groups)

    def __repr__(self) -> str:
        inner = ", ".join(f"{n}: {s.n_agents} x {s.obs_dim} ({'box ' if s.continuous else ''}{s.n_actions})"
                          for n, s in self.groups.items())
        return f"GroupSpecs({inner})"

    @property
    def continuous(self) -> bool:
        """Whether the groups' actions are continuous boxes (:func:`group_specs` refuses a mix of kinds)."""
        return any(s.continuous for s in self.groups.values())


def group_specs(env, group: str | None = None, *, layouts: bool = False) -> GroupSpecs:
    """Read the agent groups of a TorchRL multi-agent env from its specs: one call, one :class:`GroupSpecs`.

    Args:
        env: a TorchRL env with a ``group_map``, a flat per-agent observation at
            ``(group, "observation")`` and discrete or bounded continuous actions at ``(group, "action")`` for the groups read.
        group: read this group only; ``None`` (default): every group, in ``group_map`` order.
        layouts: also read each group's entity layout
            (:func:`~torchrl_actor_attn.envs.entities.entity_layouts`), checked against its observation.

    Raises:
        TypeError: ``env`` has no ``group_map``.
        ValueError: ``group`` is not in the env, or a group's observation or actions are not as
            above (the message names the group), or a layout does not match the observation.
        EntityLayoutError: ``layouts=True`` and the env's scenario declares no entity layout (a
            ``ValueError``).

    Example:
        >>> from torchrl_actor_attn.envs import make_env
        >>> specs = group_specs(make_env("simple_tag"))
        >>> specs
        GroupSpecs(adversary: 3 x 16 (5), agent: 1 x 14 (5))
        >>> specs["adversary"]
        AgentGroupSpec(n_agents=3, obs_dim=16, n_actions=5, obs_key=None, action_key=None, continuous=False)
        >>> specs = group_specs(make_env("simple_tag"), "agent", layouts=True)
        >>> list(specs), specs.action_specs["agent"].space.n, len(specs.layouts["agent"].entities)
        (['agent'], 5, 5)
    """
    group_map = _group_map(env)
    names = list(group_map) if group is None else [group]
    observation_spec, full_action_spec = env.observation_spec, env.full_action_spec  # each built once
    read = {g: _read_group(group_map, observation_spec, full_action_spec, g) for g in names}  # dims, action spec
    groups = {g: AgentGroupSpec(*dims[:3], continuous=dims[4]) for g, dims in read.items()}
    kinds = {g: spec.continuous for g, spec in groups.items()}
    if len(set(kinds.values())) > 1:
        raise ValueError(f"the groups mix discrete and continuous actions ({', '.join(g for g, c in kinds.items() if c)} "
                         "continuous): one policy needs one kind")
    found = None
    if layouts:
        try:
            every = entity_layouts(env)
        except (TypeError, ValueError) as err:
            raise EntityLayoutError(str(err)) from None
        found = {g: every[g] for g in names}
        for g, layout in found.items():
            spec = groups[g]
            if (layout.n_agents, layout.obs_dim) != (spec.n_agents, spec.obs_dim):
                raise ValueError(f"group {g!r}: the env's observation is {spec.n_agents} x {spec.obs_dim}, its "
                                 f"declared entity layout {layout.n_agents} x {layout.obs_dim} (a transform changed it?)")
    return GroupSpecs(groups, {g: dims[3] for g, dims in read.items()}, found)
