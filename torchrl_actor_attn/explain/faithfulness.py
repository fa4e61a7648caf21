"""Is the actor-attention faithful to the policy? Masking tests on the trained actor and controls."""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
import torch

from .._validation import check_int
from ..modules.actor import ActorAttentionNet
from .record import explain_episode

# ---------------------------------------------------------------------------------------- faithfulness


def actor_net(policy) -> ActorAttentionNet:
    """The :class:`~torchrl_actor_attn.ActorAttentionNet` inside a policy (or the net itself).

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> type(actor_net(make_policy(make_simple_spread_env(), hidden=8))).__name__
        'ActorAttentionNet'
    """
    if isinstance(policy, ActorAttentionNet):
        net = policy
    elif isinstance(policy, torch.nn.Module):
        nets = [m for m in policy.modules() if isinstance(m, ActorAttentionNet)]
        if len(nets) != 1:
            raise TypeError(f"expected one ActorAttentionNet inside the policy, found {len(nets)}")
        net = nets[0]
    else:
        raise TypeError(f"expected a policy module or an ActorAttentionNet, got {type(policy).__name__}")
    if not net.head:
        raise ValueError("the actor has no attention head (variant without actor-attention)")
    return net


def reinitialized_actor(policy, seed: int = 0) -> ActorAttentionNet:
    """A freshly initialised copy of the policy's actor net (same architecture, new weights).

    The sanity check of :func:`faithfulness`: an untrained actor's attention carries no learned
    meaning, so masking its most-attended agent should not matter systematically more.

    Example:
        >>> net = ActorAttentionNet(3, 18, 5, hidden=8)
        >>> fresh = reinitialized_actor(net, seed=1)
        >>> bool(torch.equal(fresh.encoder.weight, net.encoder.weight)), fresh.hidden
        (False, 8)
    """
    net = actor_net(policy)
    seed = check_int(seed, "seed", 0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        fresh = ActorAttentionNet(net.n_agents, net.obs_dim, net.n_actions, hidden=net.hidden, head=True,
                                  share_encoder=net.share_encoder, share_head=net.share_head)
    return fresh


def sample_states(policy, env, states: int = 500, seed: int = 0, *, deterministic: bool = True) -> torch.Tensor:
    """Observations ``[states, N, obs_dim]`` met by ``policy`` in seeded episodes.

    Episodes ``seed, seed + 1, ...`` are played (arg-max actions by default) and every step's
    joint observation is kept, in order, until ``states`` are collected.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=4)
        >>> sample_states(make_policy(env, hidden=8), env, states=6).shape
        torch.Size([6, 3, 18])
    """
    states = check_int(states, "states", 1)
    seed = check_int(seed, "seed", 0)
    chunks, total, k = [], 0, 0
    while total < states:
        ep = explain_episode(policy, env, seed + k, steps=(1,), deterministic=deterministic)
        chunks.append(ep.observations)
        total += len(ep.observations)
        k += 1
    return torch.as_tensor(np.concatenate(chunks)[:states], dtype=torch.float32)


def _kl(logits_p: torch.Tensor, logits_q: torch.Tensor) -> torch.Tensor:
    logp, logq = logits_p.log_softmax(-1), logits_q.log_softmax(-1)
    return (logp.exp() * (logp - logq)).sum(-1).clamp_min(0.0)


@torch.no_grad()
def faithfulness(
    policy,
    env=None,
    states: int | torch.Tensor = 500,
    seed: int = 0,
    *,
    baseline: str | torch.Tensor = "mean",
    tie_tol: float = 1e-10,
) -> dict[str, Any]:
    """Does the actor-attention say which other agent the action depends on?

    For every sampled state and agent ``i``: find the most- and the least-attended other agent
    (``argmax``/``argmin`` of ``att_ij`` over ``j != i``), replace *that agent's observation
    ``s_j`` in agent ``i``'s attention input only* by a neutral value (agent ``i``'s own
    observation and every other agent's view stay as they are; via the ``others`` argument of
    :meth:`ActorAttentionNet.forward`), and measure ``KL(pi_i(.|original) || pi_i(.|masked))``.
    A faithful attention changes the policy more when the most-attended agent is masked.

    **Neutral value.** ``baseline="mean"`` (default) uses the mean of agent ``j``'s observation over
    the sampled states: an "average agent j" that stays inside the data distribution on average,
    so the change measures the information lost about ``j`` rather than the network's reaction to
    an impossible input. ``"zeros"`` uses all-zero observations (an agent at the origin, at rest,
    on top of every landmark and every other agent: off-distribution). A tensor ``[N, obs_dim]``
    gives an explicit value per agent ``j``.

    Args:
        policy: the policy (or its :class:`ActorAttentionNet`, e.g. :func:`reinitialized_actor`).
        env: the env the states are sampled from (needed when ``states`` is an int).
        states: number of states to sample with :func:`sample_states` (episodes from ``seed``), or
            the observations themselves ``[S, N, obs_dim]``.
        seed: first episode seed for sampling.
        baseline: ``"mean"``, ``"zeros"`` or a tensor ``[N, obs_dim]``.
        tie_tol: ``|KL_most - KL_least| <= tie_tol`` counts as a tie (half a win each).

    Returns:
        a dict with ``fraction_most_greater`` (fraction of (state, agent) pairs where masking the
        most-attended agent changes the policy more; ties count 1/2; 0.5 = no relation),
        ``ties``, ``mean_kl_most``, ``mean_kl_least``, ``ratio_of_means`` (``mean_kl_most /
        mean_kl_least``), ``median_ratio`` (median of the per-pair ratios), ``mean_log10_ratio``,
        ``mean_attention_most``/``_least`` and ``fraction_per_agent``.

    Example:
        >>> net = ActorAttentionNet(3, 18, 5, hidden=8)
        >>> r = faithfulness(net, states=torch.randn(32, 3, 18))
        >>> r["pairs"], 0.0 <= r["fraction_most_greater"] <= 1.0
        (96, True)
    """
    net = actor_net(policy)
    n, d = net.n_agents, net.obs_dim
    if n < 3:
        raise ValueError(f"faithfulness compares the most- and least-attended agents: needs >= 3 agents, got {n}")
    if isinstance(states, torch.Tensor):
        obs = states.detach().to(torch.float32)
        if obs.dim() != 3 or obs.shape[1:] != (n, d) or obs.shape[0] < 1:
            raise ValueError(f"states must be [S >= 1, n_agents={n}, obs_dim={d}], got {list(obs.shape)}")
    elif isinstance(states, numbers.Integral) and not isinstance(states, bool):
        if env is None:
            raise ValueError("pass env= to sample states (or pass the states as a tensor)")
        if isinstance(policy, ActorAttentionNet):
            raise TypeError("sampling states needs the TensorDict policy, not its net: pass states as a tensor")
        obs = sample_states(policy, env, int(states), seed)
    else:
        raise TypeError(f"states must be an int or a tensor [S, N, obs_dim], got {type(states).__name__}")
    if isinstance(baseline, str):
        if baseline == "mean":
            base = obs.mean(0)
        elif baseline == "zeros":
            base = torch.zeros(n, d)
        else:
            raise ValueError(f"baseline must be 'mean', 'zeros' or a tensor [N, obs_dim], got {baseline!r}")
    elif isinstance(baseline, torch.Tensor):
        if baseline.shape != (n, d):
            raise ValueError(f"baseline tensor must be [n_agents={n}, obs_dim={d}], got {list(baseline.shape)}")
        base = baseline.to(torch.float32)
    else:
        raise TypeError(f"baseline must be a str or a tensor, got {type(baseline).__name__}")
    was_training = net.training
    net.eval()
    try:
        logits, att = net(obs)
        eye = torch.eye(n, dtype=torch.bool)
        most = att.masked_fill(eye, -1.0).argmax(-1)  # [S, N]
        least = att.masked_fill(eye, 2.0).argmin(-1)
        obs_all = obs.unsqueeze(1).expand(-1, n, n, d)  # [S, N(i), N(j), D]: s_j as i sees it
        base_all = base.expand(obs.shape[0], n, n, d)
        kls = []
        for who in (most, least):
            mask = torch.nn.functional.one_hot(who, n).bool().unsqueeze(-1)  # [S, N(i), N(j), 1]
            masked_logits, _ = net(obs, torch.where(mask, base_all, obs_all))
            kls.append(_kl(logits, masked_logits))
    finally:
        net.train(was_training)
    kl_most, kl_least = kls
    diff = kl_most - kl_least
    ties = diff.abs() <= tie_tol
    wins = (diff > tie_tol).double() + 0.5 * ties.double()
    eps = 1e-12
    ratio = (kl_most + eps) / (kl_least + eps)
    att_most = att.gather(-1, most.unsqueeze(-1)).squeeze(-1)
    att_least = att.gather(-1, least.unsqueeze(-1)).squeeze(-1)
    mean_least = float(kl_least.mean())
    return {
        "states": int(obs.shape[0]),
        "pairs": int(kl_most.numel()),
        "baseline": baseline if isinstance(baseline, str) else "tensor",
        "fraction_most_greater": float(wins.mean()),
        "ties": int(ties.sum()),
        "mean_kl_most": float(kl_most.mean()),
        "mean_kl_least": mean_least,
        "ratio_of_means": float(kl_most.mean()) / mean_least if mean_least > 0 else (1.0 if float(kl_most.mean()) == 0 else math.inf),
        "median_ratio": float(ratio.median()),
        "mean_log10_ratio": float(ratio.log10().mean()),
        "mean_attention_most": float(att_most.mean()),
        "mean_attention_least": float(att_least.mean()),
        "fraction_per_agent": [float(x) for x in wins.mean(0)],
    }


