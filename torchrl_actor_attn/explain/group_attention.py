"""Whom each kind of agent looks at: attention per agent group, over seeded episodes.

In an env with several groups (``simple_tag``: predators ``adversary`` and prey ``agent``), the
question "do the predators look at the prey?" is about attention mass per *group*. For every
source group ``g`` and target group ``h`` this gives, averaged over the steps of seeded episodes and
the agents of ``g``:

* **mass**: the attention an agent of ``g`` puts on all agents of ``h`` together (rows sum to one
  over the groups);
* **per agent**: that mass divided by the number of ``h`` agents it attends to, comparable across
  groups of different sizes;
* **uniform**: what uniform attention gives, ``|h| / (N - 1)`` (``|h| - 1`` for ``h = g``).

Each has a t-interval over episodes. The actor-attention and (optionally) the critic's attention,
mean over heads, are scored alike. ``ac-local``'s attention over the entities an agent observes is
mapped to the agents and landmarks behind its slots, and the landmarks are one more target.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .._validation import check_int, check_seed
from ..evaluation.statistics import mean_ci

__all__ = ["group_attention"]

#: Entity kinds of the layouts that are landmarks, not agents (simple_adversary's goal is one).
_LANDMARK_KINDS = ("landmark", "treasure", "goal", "key", "food", "forest")


def group_attention(policy, env, *, episodes: int = 100, seed: int = 0, critic=None,
                    deterministic: bool = True) -> dict[str, Any]:
    """Attention per (source group, target group) of ``policy`` (and ``critic``) on ``env``.

    Args:
        policy: a policy writing every group's ``(group, "actor_attention")`` over all agents
            (``make_policy(env)`` of a variant with an actor head, on an env with several groups),
            or ``ac-local``'s ``(group, "entity_attention")`` over the entities each agent observes:
            its slots are mapped to the agents and landmarks behind them (as in
            :func:`~torchrl_actor_attn.explain.explain_episode`), and the landmarks form one more
            target, ``"landmarks"``.
        env: the env (:func:`~torchrl_actor_attn.envs.make_env`).
        episodes: seeded episodes ``seed, seed + 1, ...``.
        seed: first reset seed.
        critic: an attention critic scored at the actions taken, or ``None``.
        deterministic: arg-max actions.

    Returns:
        a dict with ``episodes``, ``seed``, ``groups`` (group -> its number of agents), and
        ``actor`` and ``critic`` (``None`` without a critic): source group -> target group ->
        ``mass`` and ``per_agent`` (each a mean with its 95% t-interval) and ``uniform_mass``,
        ``uniform_per_agent``. For ``ac-local`` the uniform reference spreads over every entity
        slot of the source group's layout, each counted for the group it shows (under partial
        observability the slots a target group fills vary from step to step, and the reference is
        the full-observability one). A target an agent never observes (simple_crypto's eve does
        not see bob) is left out.

    Raises:
        ValueError: the env has one group, or the policy writes no actor-attention.

    Example:
        >>> from torchrl_actor_attn import make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_tag", max_cycles=3)
        >>> r = group_attention(make_policy(env, hidden=8), env, episodes=2)
        >>> round(r["actor"]["adversary"]["agent"]["uniform_mass"], 4), r["groups"]
        (0.3333, {'adversary': 3, 'agent': 1})
        >>> r = group_attention(make_policy(env, "ac-local", hidden=8), env, episodes=2)
        >>> sorted(r["actor"]["agent"]), round(r["actor"]["agent"]["landmarks"]["uniform_mass"], 4)
        (['adversary', 'landmarks'], 0.4)
    """
    from .record import explain_episode

    check_int(episodes, "episodes", 1)
    check_seed(seed)
    groups = list(env.group_map)
    if len(groups) < 2:
        raise ValueError(f"group_attention compares agent groups; the env has one ({groups[0]!r})")
    sizes = [len(env.group_map[g]) for g in groups]
    member = np.repeat(np.arange(len(groups)), sizes)  # the group of each agent, in the key order
    n = len(member)
    values: dict[str, list] = {"actor": [], "critic": []}
    local = False
    for k in range(episodes):
        ep = explain_episode(policy, env, seed + k, steps=(1,), critic=critic, deterministic=deterministic)
        local = ep.landmark_attention is not None
        sources = {"actor": (ep.actor_attention, ep.landmark_attention)}
        if ep.critic_attention is not None:
            sources["critic"] = (ep.critic_attention.mean(-2), None)  # [T, N, heads, N] -> mean over heads
        for source, (att, on_landmarks) in sources.items():
            # mass[g, h]: mean over steps and g's agents of the attention on h's agents (and on the landmarks)
            on_group = [att[..., member == h].sum(-1) for h in range(len(groups))]
            if on_landmarks is not None:
                on_group.append(on_landmarks.sum(-1))
            on_group = np.stack(on_group, -1)  # [T, N, G (+1)]
            values[source].append(np.stack([on_group[:, member == g].mean((0, 1)) for g in range(len(groups))]))

    layouts = None
    if local:
        from ..envs.entities import entity_layouts
        from ..envs.utils import env_world

        layouts = entity_layouts(env)
        group_of = {name: h for h, g in enumerate(groups) for name in env.group_map[g]}
        world_order = [a.name for a in env_world(env).agents]

    def uniform(a: int, b: int | None) -> tuple[float, int]:
        """(uniform mass, entities seen) of group ``a``'s agents on group ``b`` (``None``: the landmarks)."""
        if layouts is None:
            seen = sizes[b] - (a == b)  # an agent does not attend to itself
            return seen / (n - 1), seen
        slots = [t for t in layouts[groups[a]].entities if not t.padding]
        on_agents = [t for t in slots if t.kind not in _LANDMARK_KINDS]
        if b is None:
            seen = len(slots) - len(on_agents)
        elif all(t.ref[0] == "other" for t in on_agents):
            # Fixed slots: slot ("other", j) shows the same group's agent to every observer of group a
            # (groups are contiguous in the world's order), so count those of group b.
            others = [name for name in world_order if name != env.group_map[groups[a]][0]]
            seen = sum(group_of[others[t.ref[1]]] == b for t in on_agents)
        else:  # nearest-first slots: which groups fill them varies; as many as could
            seen = min(sizes[b] - (a == b), len(on_agents))
        return seen / len(slots), seen

    def summary(source: str) -> dict[str, Any] | None:
        if not values[source]:
            return None
        mass = np.stack(values[source])  # [episodes, G(source), G(target) (+ landmarks)]
        targets = list(enumerate(groups)) + ([(len(groups), "landmarks")] if mass.shape[-1] > len(groups) else [])
        out: dict[str, Any] = {}
        for a, g in enumerate(groups):
            out[g] = {}
            for b, h in targets:
                u, seen = uniform(a, b if b < len(groups) else None)
                if seen == 0:
                    continue
                out[g][h] = {"mass": mean_ci(mass[:, a, b]), "per_agent": mean_ci(mass[:, a, b] / seen),
                             "uniform_mass": u, "uniform_per_agent": u / seen}
        return out

    return {"episodes": episodes, "seed": seed, "groups": dict(zip(groups, sizes)), "actor": summary("actor"),
            "critic": summary("critic")}
