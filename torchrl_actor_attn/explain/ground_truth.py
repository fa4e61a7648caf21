"""Explanations checked against a right answer: attention on the partner a scenario declares.

Where a scenario says whom each agent should attend to (Rover-Tower: each rover its own tower,
:func:`~torchrl_actor_attn.envs.scenarios.attention_ground_truth`), an attention can be scored
directly, with no importance estimate in between:

* **mean attention on the partner**: the weight an agent's row puts on its true partner;
* **top-1 hit rate**: how often the partner has the row's largest weight (a tie for the largest
  counts ``1 / k`` among ``k`` tied agents, as a random tie-break would on average, so uniform
  attention scores ``1 / (N - 1)`` here too).

Both are averaged over every step of seeded episodes and over the agents of each group, with a
t-interval over episodes. Uniform attention scores ``1 / (N - 1)`` on the first by construction,
and a re-initialised model of the same architecture shows what an untrained attention does.
The actor-attention (the paper's explanation) and the critic's attention (MAAC's Fig. 5: mean
over heads, and each head) are scored alike.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .._validation import check_int, check_seed
from ..envs.scenarios import attention_ground_truth
from ..envs.utils import env_world
from ..evaluation.episodes import play_episode
from ..evaluation.statistics import mean_ci
from .faithfulness import _top1

__all__ = ["ground_truth_report", "partner_attention"]


def _groups(env) -> list[str]:
    return list(env.group_map)


def partner_attention(policy, env, scenario: str, *, episodes: int = 100, seed: int = 0, critic=None,
                      deterministic: bool = True) -> dict[str, Any]:
    """Score ``policy``'s actor-attention (and ``critic``'s attention) against the scenario's true partners.

    Args:
        policy: the policy played; its every group's ``(group, "actor_attention")`` is scored when it
            writes one (a variant with an actor head: ``make_policy(env)``), and only the critic's
            attention otherwise (c-head, c-uniform).
        env: the scenario's env (:func:`~torchrl_actor_attn.envs.make_env`).
        scenario: its name; it must declare a ground truth (``rover_tower``).
        episodes: seeded episodes ``seed, seed + 1, ...``.
        seed: first reset seed.
        critic: an attention critic (:func:`~torchrl_actor_attn.training.load_critic`), scored at the
            actions taken; ``None`` skips it.
        deterministic: arg-max actions.

    Returns:
        ``{"episodes", "seed", "n_agents", "uniform", "actor": {group: scores} or None, "critic": ... or None}``,
        where ``scores`` are ``{"mean_attention": {mean, ci95, ...}, "top1": {...}, "elsewhere": {target
        group: {...}}}`` for the group's agents that have a partner: ``elsewhere`` is the weight a row
        puts on each group's agents other than the partner, so with ``mean_attention`` it sums to 1;
        ``per_agent`` is each agent's mean attention on its partner (the heads are not shared).
        The critic's also has ``"heads"``: the mean attention on the partner of each head.

    Example:
        >>> from torchrl_actor_attn import make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("rover_tower", max_cycles=3)
        >>> r = partner_attention(make_policy(env, hidden=8), env, "rover_tower", episodes=2)
        >>> sorted(r["actor"]), round(r["uniform"], 4)
        (['rover', 'tower'], 0.1429)
    """
    truth = attention_ground_truth(scenario)
    if truth is None:
        raise ValueError(f"scenario {scenario!r} declares no ground truth for attention (rover_tower does)")
    check_int(episodes, "episodes", 1)
    check_seed(seed)
    groups = _groups(env)
    names = [name for g in groups for name in env.group_map[g]]
    index = {name: k for k, name in enumerate(names)}
    group_of = [g for g in groups for _ in env.group_map[g]]
    members = {g: [i for i, h in enumerate(group_of) if h == g] for g in groups}  # each group's agent indices
    world = env_world(env)
    # per episode, per group: the attention on the partner and the hit of every (step, agent)
    scores: dict[str, dict[str, list]] = {s: {g: [] for g in groups} for s in ("actor", "critic")}
    heads: dict[str, list] = {g: [] for g in groups}
    for k in range(episodes):
        partner = np.full(len(names), -1)
        rows: dict[str, list] = {"actor": [], "critic": []}

        def on_reset(td, partner=partner):
            for name, other in truth(world).items():
                partner[index[name]] = index[other]

        def on_step(td, rows=rows):
            if (groups[0], "actor_attention") in td.keys(True):
                rows["actor"].append(torch.cat([td.get((g, "actor_attention")) for g in groups], dim=-2).numpy())
            if critic is not None:
                keys = [key for g in groups for key in ((g, "observation"), (g, "action"))]
                out = critic(td.select(*keys).clone())
                rows["critic"].append(torch.cat([out.get((g, "critic_attention")) for g in groups], dim=-3).numpy())

        play_episode(policy, env, seed + k, deterministic=deterministic, on_reset=on_reset, on_step=on_step)
        agents = np.flatnonzero(partner >= 0)
        for source in ("actor", "critic"):
            if not rows[source]:
                continue
            att = np.stack(rows[source])  # [T, N, N], or the critic's [T, N, H, N]
            if att.ndim == 4:
                heads_k = np.take_along_axis(att[:, agents], partner[agents][None, :, None, None], -1)[..., 0]
                att = att.mean(axis=2)  # [T, agents, H] per head above; mean over heads from here
            on_partner = att[:, agents, partner[agents]]  # [T, agents]
            # the suite's top-1 against a one-hot importance on the partner: ties split the same way
            rows_agents = np.arange(len(agents))
            is_partner, valid = torch.zeros(len(agents), len(names)), torch.ones(len(agents), len(names), dtype=torch.bool)
            is_partner[rows_agents, partner[agents]] = 1.0
            valid[rows_agents, agents] = False  # an agent's own column
            hit = _top1(torch.from_numpy(att[:, agents]), is_partner, 0.0, valid).numpy()  # [T, agents]
            # where the rest of the row goes: the weight on each group's agents, the partner left out
            rest = att[:, agents] * (1 - is_partner.numpy())
            elsewhere = {h: rest[..., members[h]].sum(-1) for h in groups}
            for g in groups:
                mine = [a for a, i in enumerate(agents) if group_of[i] == g]
                if mine:
                    scores[source][g].append({"on_partner": on_partner[:, mine].mean(), "top1": hit[:, mine].mean(),
                                              "per_agent": on_partner[:, mine].mean(0),
                                              **{("elsewhere", h): w[:, mine].mean() for h, w in elsewhere.items()}})
                    if source == "critic":
                        heads[g].append(heads_k[:, mine].mean(axis=(0, 1)))

    def summary(source: str) -> dict[str, Any] | None:
        if not any(scores[source].values()):
            return None
        out = {}
        for g, values in scores[source].items():
            if values:
                column = {key: np.array([v[key] for v in values]) for key in values[0]}  # one entry per episode
                out[g] = {"mean_attention": mean_ci(column["on_partner"]), "top1": mean_ci(column["top1"]),
                          "elsewhere": {h: mean_ci(column["elsewhere", h]) for h in groups},
                          "per_agent": [float(x) for x in column["per_agent"].mean(0)]}
                if source == "critic":
                    out[g]["heads"] = [float(h) for h in np.mean(heads[g], axis=0)]
        return out

    return {"episodes": episodes, "seed": seed, "n_agents": len(names), "uniform": 1.0 / (len(names) - 1),
            "actor": summary("actor"), "critic": summary("critic")}


def ground_truth_report(policy, env, scenario: str, *, fresh_policy, episodes: int = 100, seed: int = 0,
                        critic=None, fresh_critic=None) -> dict[str, Any]:
    """:func:`partner_attention` of the trained model beside a re-initialised one and uniform attention.

    Args:
        policy, critic: the trained model (``critic`` optional).
        fresh_policy, fresh_critic: the same architecture with fresh weights (the control).
        env, scenario, episodes, seed: as :func:`partner_attention`.

    Returns:
        ``{"trained": ..., "reinitialized": ..., "uniform": 1 / (N - 1)}``.
    """
    trained = partner_attention(policy, env, scenario, episodes=episodes, seed=seed, critic=critic)
    fresh = partner_attention(fresh_policy, env, scenario, episodes=episodes, seed=seed, critic=fresh_critic)
    return {"trained": trained, "reinitialized": fresh, "uniform": trained["uniform"]}
