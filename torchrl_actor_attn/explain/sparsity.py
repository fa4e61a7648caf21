"""How sparse is an actor's attention: the share of exact zeros and the keys kept per row.

Counted over the keys an agent *could* attend: the other agents for ac-head's actor (the diagonal
is structurally zero), the non-padding entity slots for ac-local
(:meth:`~torchrl_actor_attn.modules.local_actor.LocalActorAttentionNet.attendable`). Under softmax
the share is 0 by construction; under sparsemax or 1.5-entmax a zero weight means the key has no
local influence on the action (``tests/test_sparse_attention.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from .._validation import check_int, check_seed
from ..evaluation.episodes import play_episode
from ..modules.actor import ActorAttentionNet, CrossGroupActorAttentionNet
from ..modules.local_actor import LocalActorAttention

__all__ = ["attention_sparsity"]


def _heads(policy) -> list[tuple]:
    """``(attention key, observation key or None, attendable(obs) or None, self column offset)`` per group."""
    locals_ = [m for m in policy.modules() if isinstance(m, LocalActorAttention)]
    if locals_:
        return [(m.out_keys[1], m.in_keys[0], m.net.attendable, None) for m in locals_]
    cross = next((m for m in policy.modules() if isinstance(m, CrossGroupActorAttentionNet)), None)
    if cross is not None and cross.head:
        g = cross.groups
        return [((name, "actor_attention"), None, None, sum(g.sizes[:k])) for k, name in enumerate(g.names)]
    net = next((m for m in policy.modules() if isinstance(m, ActorAttentionNet)), None)
    if net is None or not net.head:
        raise ValueError("the policy has no actor attention head (a variant with an actor head is needed)")
    key = next(k for k in policy.out_keys if isinstance(k, tuple) and k[-1] == "actor_attention")
    return [(key, None, None, 0)]


def attention_sparsity(policy, env, *, episodes: int = 20, seed: int = 0) -> dict:
    """The actor-attention's sparsity over ``episodes`` deterministic episodes reset from ``seed`` on.

    Returns:
        ``{"episodes", "seed", "rows", "keys", "exact_zero_share", "mean_keys_kept",
        "mean_attendable_keys", "kept_histogram"}``: ``rows`` (agent, step) attention rows with at
        least one attendable key, ``keys`` attendable keys over all rows, ``exact_zero_share`` the
        share of those with weight exactly 0, ``kept_histogram[k]`` the rows that keep ``k`` keys.
        With several agent groups, ``"groups"`` holds the same figures for each group's rows.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=3)
        >>> s = attention_sparsity(make_policy(env, hidden=8), env, episodes=1)
        >>> s["rows"], s["exact_zero_share"], s["mean_keys_kept"]  # softmax keeps every other agent
        (9, 0.0, 2.0)
    """
    episodes = check_int(episodes, "episodes", 1)
    seed = check_seed(seed)
    heads = _heads(policy)
    # per attention key (one per agent group): the keys kept and the attendable keys of every row
    kept: dict = {key: [] for key, *_ in heads}
    attendable_counts: dict = {key: [] for key, *_ in heads}

    def on_step(td) -> None:
        for att_key, obs_key, attendable, offset in heads:
            att = td.get(att_key)
            if attendable is not None:
                mask = attendable(td.get(obs_key))
            else:  # actor_attention [n_g, N_total]: every agent but itself
                n_g, n = att.shape[-2:]
                mask = torch.ones(att.shape, dtype=torch.bool)
                mask[..., torch.arange(n_g), offset + torch.arange(n_g)] = False
            mask = mask.reshape(-1, att.shape[-1])
            nonzero = (att.reshape(-1, att.shape[-1]) != 0) & mask
            rows = mask.any(-1)
            kept[att_key].append(nonzero.sum(-1)[rows].numpy())
            attendable_counts[att_key].append(mask.sum(-1)[rows].numpy())

    def summary(kept_all: np.ndarray, total: np.ndarray) -> dict:
        return {"rows": int(kept_all.size), "keys": int(total.sum()),
                "exact_zero_share": float(1 - kept_all.sum() / total.sum()), "mean_keys_kept": float(kept_all.mean()),
                "mean_attendable_keys": float(total.mean()),
                "kept_histogram": np.bincount(kept_all, minlength=int(total.max()) + 1).tolist()}

    for k in range(episodes):
        play_episode(policy, env, seed + k, on_step=on_step)
    per_key = {key: (np.concatenate(kept[key]), np.concatenate(attendable_counts[key])) for key in kept}
    out = {"episodes": episodes, "seed": seed, **summary(*(np.concatenate(p) for p in zip(*per_key.values())))}
    if len(per_key) > 1:  # several agent groups: each group's rows too
        out["groups"] = {key[0]: summary(*counts) for key, counts in per_key.items()}
    return out
