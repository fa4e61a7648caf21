"""Facts about a simple_spread env: the task-info mixin of the env classes and introspection helpers."""

from __future__ import annotations

from torchrl.envs import EnvBase, TransformedEnv

from .._validation import check_n_agents
from .layout import ObservationLayout


class _TaskInfo:
    """Read-only facts about the task shared by the single and the batched env; each sets
    ``_group``, ``_agent_names``, ``_n_agents``, ``_n_actions`` and ``_layout``."""

    @property
    def group(self) -> str:
        """Name of the agents' group in the tensordicts (``"agent"``)."""
        return self._group

    @property
    def agent_names(self) -> list[str]:
        """PettingZoo agent names in group (index) order."""
        return list(self._agent_names)

    @property
    def n_agents(self) -> int:
        """Number of agents ``N`` (in every sub-env of a batched env)."""
        return self._n_agents

    @property
    def n_actions(self) -> int:
        """Number of discrete actions per agent (5)."""
        return self._n_actions

    @property
    def observation_layout(self) -> ObservationLayout:
        """The :class:`ObservationLayout` of the per-agent observations."""
        return self._layout




def base_env(env: EnvBase) -> EnvBase:
    """``env`` without its :class:`~torchrl.envs.TransformedEnv` layers."""
    while isinstance(env, TransformedEnv):
        env = env.base_env
    return env


def env_world(env: EnvBase):
    """The mpe2 ``World`` behind ``env``: ``env.world``, or the wrapped PettingZoo env's.

    Raises:
        TypeError: ``env`` is not an mpe2 simple_spread env.
    """
    base = base_env(env)
    for get in (lambda e: e.world, lambda e: e._env.unwrapped.world):
        try:
            world = get(base)
        except AttributeError:
            continue
        if hasattr(world, "agents") and hasattr(world, "landmarks"):
            return world
    raise TypeError(
        "expected an mpe2 simple_spread env (make_simple_spread_env, or a PettingZooWrapper around "
        f"mpe2) exposing its world; cannot find one in {type(env).__name__}"
    )


def env_max_cycles(env: EnvBase) -> int | None:
    """Episode length of ``env`` (mpe2's ``max_cycles``), or ``None`` where the env does not say."""
    base = base_env(env)
    for get in (lambda e: e.max_cycles, lambda e: e._env.unwrapped.max_cycles):
        try:
            value = get(base)
        except AttributeError:
            continue
        if isinstance(value, int):
            return value
    return None


def env_group(env: EnvBase) -> str:
    """Name of the env's single agent group.

    Raises:
        TypeError: the env is not multi-agent or has several groups.
    """
    group = getattr(env, "group", None)
    if isinstance(group, str):
        return group
    group_map = getattr(env, "group_map", None) or {}
    if len(group_map) != 1:
        raise TypeError(f"expected an env with one agent group, got {type(env).__name__} with groups {list(group_map)}")
    return next(iter(group_map))


def env_dims(env, group: str | None = None) -> tuple[str, int, int, int]:
    """``(group, n_agents, obs_dim, n_actions)`` read from a multi-agent env's specs (one group, >= 2 agents)."""
    group_map = _group_map(env)
    if group is None:
        if len(group_map) != 1:
            raise ValueError(f"the env has several agent groups {list(group_map)}; pass group=")
        group = next(iter(group_map))
    dims = group_dims(env, group)
    check_n_agents(dims[1])
    return (group, *dims)


def group_dims(env, group: str) -> tuple[int, int, int]:
    """``(n_agents, obs_dim, n_actions)`` of one agent group, read from the env's specs.

    Raises:
        ValueError: ``group`` is not in the env, or its observation is not a flat per-agent vector
            at ``(group, "observation")``, or its actions are not discrete (the message names the group).

    Example:
        >>> from torchrl_actor_attn.envs import make_env
        >>> group_dims(make_env("simple_tag"), "agent")
        (1, 14, 5)
    """
    group_map = _group_map(env)
    return _read_group(group_map, env.observation_spec, env.full_action_spec, group)[:3]


def _read_group(group_map: dict, observation_spec, full_action_spec, group: str) -> tuple[int, int, int, object, bool]:
    """``(n_agents, obs_dim, n_actions, action spec, continuous)`` of one group from an env's group map
    and specs; for continuous actions ``n_actions`` is the width of one agent's action vector."""
    if group not in group_map:
        raise ValueError(f"unknown group {group!r}; the env has {list(group_map)}")
    n_agents = len(group_map[group])
    obs_spec = observation_spec.get((group, "observation"), None)
    # Batched envs add leading dims ([num_envs, n_agents, obs_dim]); the last two are per joint step.
    if obs_spec is None or len(obs_spec.shape) < 2 or obs_spec.shape[-2] != n_agents:
        raise ValueError(f"the env needs a flat per-agent observation at {(group, 'observation')!r}")
    action_spec = full_action_spec.get((group, "action"), None)
    n_actions = getattr(getattr(action_spec, "space", None), "n", None)
    if n_actions is not None:
        return n_agents, int(obs_spec.shape[-1]), int(n_actions), action_spec, False
    # Continuous: a bounded box [*, n_agents, action_dim] (mpe2's continuous_actions=True: [0, 1]^5).
    if (getattr(action_spec, "domain", None) == "continuous" and hasattr(action_spec.space, "low")
            and len(action_spec.shape) >= 2 and action_spec.shape[-2] == n_agents):
        return n_agents, int(obs_spec.shape[-1]), int(action_spec.shape[-1]), action_spec, True
    kind = "no action spec" if action_spec is None else type(action_spec).__name__
    raise ValueError(f"actions of group {group!r} at {(group, 'action')!r} must be categorical or a bounded "
                     f"continuous box [n_agents, action_dim], got {kind}")


def _group_map(env) -> dict:
    group_map = getattr(env, "group_map", None)
    if not group_map:
        raise TypeError(f"expected a multi-agent TorchRL env with a group_map, got {type(env).__name__}")
    return group_map
