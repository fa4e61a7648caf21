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
mean over heads, are scored alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .._validation import check_int, check_seed
from ..evaluation.episodes import play_episode
from ..evaluation.statistics import mean_ci

__all__ = ["group_attention"]


def group_attention(policy, env, *, episodes: int = 100, seed: int = 0, critic=None,
                    deterministic: bool = True) -> dict[str, Any]:
    """Attention per (source group, target group) of ``policy`` (and ``critic``) on ``env``.

    Args:
        policy: a policy writing every group's ``(group, "actor_attention")`` over all agents
            (``make_policy(env)`` of a variant with an actor head, on an env with several groups).
        env: the env (:func:`~torchrl_actor_attn.envs.make_env`).
        episodes: seeded episodes ``seed, seed + 1, ...``.
        seed: first reset seed.
        critic: an attention critic scored at the actions taken, or ``None``.
        deterministic: arg-max actions.

    Returns:
        a dict with ``episodes``, ``seed``, ``groups`` (group -> its number of agents), and
        ``actor`` and ``critic`` (``None`` without a critic): source group -> target group ->
        ``mass`` and ``per_agent`` (each a mean with its 95% t-interval) and ``uniform_mass``,
        ``uniform_per_agent``.

    Raises:
        ValueError: the env has one group, or the policy writes no actor-attention.

    Example:
        >>> from torchrl_actor_attn import make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_tag", max_cycles=3)
        >>> r = group_attention(make_policy(env, hidden=8), env, episodes=2)
        >>> round(r["actor"]["adversary"]["agent"]["uniform_mass"], 4), r["groups"]
        (0.3333, {'adversary': 3, 'agent': 1})
    """
    check_int(episodes, "episodes", 1)
    check_seed(seed)
    groups = list(env.group_map)
    if len(groups) < 2:
        raise ValueError(f"group_attention compares agent groups; the env has one ({groups[0]!r})")
    sizes = [len(env.group_map[g]) for g in groups]
    member = np.repeat(np.arange(len(groups)), sizes)  # the group of each agent, in the key order
    n = len(member)
    values: dict[str, list] = {"actor": [], "critic": []}
    for k in range(episodes):
        rows: dict[str, list] = {"actor": [], "critic": []}

        def on_step(td, rows=rows):
            att = [td.get((g, "actor_attention"), None) for g in groups]
            if any(a is None for a in att):
                raise ValueError("the policy wrote no (group, 'actor_attention'): pass a policy with an actor head")
            rows["actor"].append(torch.cat(att, dim=-2).numpy())
            if critic is not None:
                keys = [key for g in groups for key in ((g, "observation"), (g, "action"))]
                out = critic(td.select(*keys).clone())
                rows["critic"].append(torch.cat([out.get((g, "critic_attention")) for g in groups], dim=-3)
                                      .mean(-2).numpy())

        play_episode(policy, env, seed + k, deterministic=deterministic, on_step=on_step)
        for source, steps in rows.items():
            if steps:
                att = np.stack(steps)  # [T, N, N]
                # mass[g, h]: mean over steps and g's agents of the attention on h's agents
                on_group = np.stack([att[..., member == h].sum(-1) for h in range(len(groups))], -1)  # [T, N, G]
                values[source].append(np.stack([on_group[:, member == g].mean((0, 1)) for g in range(len(groups))]))

    def summary(source: str) -> dict[str, Any] | None:
        if not values[source]:
            return None
        mass = np.stack(values[source])  # [episodes, G(source), G(target)]
        out: dict[str, Any] = {}
        for a, g in enumerate(groups):
            out[g] = {}
            for b, h in enumerate(groups):
                seen = sizes[b] - (a == b)  # an agent does not attend to itself
                if seen == 0:
                    continue
                out[g][h] = {"mass": mean_ci(mass[:, a, b]), "per_agent": mean_ci(mass[:, a, b] / seen),
                             "uniform_mass": seen / (n - 1), "uniform_per_agent": 1.0 / (n - 1)}
        return out

    return {"episodes": episodes, "seed": seed, "groups": dict(zip(groups, sizes)), "actor": summary("actor"),
            "critic": summary("critic")}
