"""Is the actor-attention faithful to the policy? Masking tests on the trained actor and controls."""

from __future__ import annotations

import math
import numbers
import os
from typing import Any

import numpy as np
import torch

from .._validation import check_int
from ..evaluation.episodes import play_episode
from ..evaluation.statistics import bootstrap_ratio_ci
from ..modules.actor import ActorAttentionNet
from ..modules.local_actor import LocalActorAttentionNet
from .importance import (
    METHODS,
    CriticKeyInputs,
    KeyInputs,
    _action_mask,
    _attention_order,
    check_baseline,
    eval_mode,
    is_continuous,
    key_importance,
)
from .nets import _cross_groups, _local_actors, actor_net, reinitialized_actor
from .record import explain_episode

# ---------------------------------------------------------------------------------------- faithfulness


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
    groups = _cross_groups(policy)
    chunks, total, k = [], 0, 0
    while total < states:
        if groups is None:
            chunks.append(explain_episode(policy, env, seed + k, steps=(1,), deterministic=deterministic).observations)
        else:  # several groups: each agent's observation in its group's slot of the block (CrossGroupActorAttentionNet's input)
            chunks.append(np.stack(_block_observations(policy, env, seed + k, groups, deterministic)))
        total += len(chunks[-1])
        k += 1
    return torch.as_tensor(np.concatenate(chunks)[:states], dtype=torch.float32)


def _block_observations(policy, env, seed: int, groups, deterministic: bool) -> list[np.ndarray]:
    steps = []
    play_episode(policy, env, seed, deterministic=deterministic, on_step=lambda td: steps.append(
        groups.block([td.get((g, "observation")) for g in groups.names]).numpy()))
    return steps


def _prepare(policy, env, states, seed, baseline, what: str, random_seed: int = 0) -> KeyInputs:
    """The actor's keys on the observations (:class:`~torchrl_actor_attn.explain.importance.KeyInputs`:
    the states ``[S, N, obs_dim]``, every key's entries and their baseline)."""
    net = actor_net(policy)
    n, d = net.n_agents, net.obs_dim
    check_baseline(baseline)
    if isinstance(states, torch.Tensor):
        obs = states.detach().to(torch.float32)
        if obs.dim() != 3 or obs.shape[1:] != (n, d) or obs.shape[0] < 1:
            raise ValueError(f"states must be [S >= 1, n_agents={n}, obs_dim={d}], got {list(obs.shape)}")
    elif isinstance(states, numbers.Integral) and not isinstance(states, bool):
        if env is None:
            raise ValueError("pass env= to sample states (or pass the states as a tensor)")
        if isinstance(policy, (ActorAttentionNet, LocalActorAttentionNet)):
            raise TypeError("sampling states needs the TensorDict policy, not its net: pass states as a tensor")
        obs = sample_states(policy, env, int(states), seed)
    else:
        raise TypeError(f"states must be an int or a tensor [S, N, obs_dim], got {type(states).__name__}")
    continuous = is_continuous(policy)
    keys = KeyInputs(net, obs[:1], "zeros", action_mask=_action_mask(policy), continuous=continuous)  # checks the keys first
    if keys.n_keys < 2:
        need = f"entity slots to rank, got {keys.n_keys}" if keys.local else f"agents, got {n}"
        raise ValueError(f"{what}: needs >= {2 if keys.local else 3} {need}")
    return KeyInputs(net, obs, baseline, action_mask=_action_mask(policy), seed=random_seed, continuous=continuous)


_eval_mode = eval_mode


def _masked_kl(keys: KeyInputs, mask: torch.Tensor) -> torch.Tensor:
    """``KL(pi_i(.|s) || pi_i(.|masked))`` ``[M, S, N]`` for masks ``[M, S, N(i), K]``, one batched pass."""
    return keys.divergence(keys.logits, keys.masked_logits(mask))


def _mean_ci(values: torch.Tensor, block: int, *, resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Mean of per-state ``values [S]`` and a 95% percentile-bootstrap CI over blocks of ``block`` states.

    Consecutive states of one episode are correlated, so whole blocks (episodes) are resampled;
    ``block=1`` treats the states as independent.
    """
    x = values.double()
    sums = [float(c.sum()) for c in x.split(block)]
    sizes = [float(len(c)) for c in x.split(block)]
    mean = float(x.mean())
    if len(sums) < 2:
        return {"mean": mean, "ci95": [mean, mean], "blocks": len(sums)}
    lo, hi = bootstrap_ratio_ci(sums, sizes, resamples=resamples, seed=seed)
    return {"mean": mean, "ci95": [lo, hi], "blocks": len(sums)}


def _sign(x: torch.Tensor, tol: float) -> torch.Tensor:
    return torch.where(x.abs() <= tol, torch.zeros_like(x), x.sign())


def _kendall_tau(att: torch.Tensor, importance: torch.Tensor, tie_tol: float,
                 valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Kendall's tau-b over the valid keys (``valid [N, K]``) between two ``[*B, N, K]`` scores; 0 where
    either is constant.

    Returns ``(tau [*B, N], undefined [*B, N])``: ``undefined`` marks rows where a ranking is all ties.
    """
    k = att.shape[-1]
    idx = torch.arange(k)
    # Pairs (j, l) with j < l, both valid for agent i: [N(i), K(j), K(l)].
    pairs = valid[:, :, None] & valid[:, None, :] & (idx[:, None] < idx[None, :])
    da = _sign(att.unsqueeze(-1) - att.unsqueeze(-2), 0.0) * pairs
    di = _sign(importance.unsqueeze(-1) - importance.unsqueeze(-2), tie_tol) * pairs
    num = (da * di).sum((-1, -2))
    untied = (da != 0).sum((-1, -2)) * (di != 0).sum((-1, -2))
    undefined = untied == 0
    tau = torch.where(undefined, torch.zeros_like(num), num / untied.clamp_min(1).to(num.dtype).sqrt())
    return tau, undefined


def _most(att: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """The most-attended valid key ``[*B, N]``."""
    return att.masked_fill(~valid, -math.inf).argmax(-1)


def _top1(att: torch.Tensor, importance: torch.Tensor, tie_tol: float, valid: torch.Tensor) -> torch.Tensor:
    """1 where the most-attended key is the most important one. Ties on either side are broken at
    random in expectation: ``|A ∩ I| / (|A| |I|)`` for the sets ``A`` of keys tied for the largest
    attention (within 1e-6: uniform attention ties them all) and ``I`` tied for the largest importance."""
    def tied(x: torch.Tensor, tol: float) -> torch.Tensor:
        x = x.masked_fill(~valid, -math.inf)
        return (x >= x.amax(-1, keepdim=True) - tol) & valid

    top_att, top_imp = tied(att, 1e-6), tied(importance, tie_tol)
    both = (top_att & top_imp).sum(-1).double()
    return both / (top_att.sum(-1).double() * top_imp.sum(-1).double())


def _random_rows(shape, valid: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Random attention rows ``[*shape, N, K]``: uniform on the simplex over the valid keys (Dirichlet(1))."""
    e = -torch.rand(*shape, *valid.shape, generator=generator).clamp_min(1e-12).log()  # Exp(1) draws
    e = e.masked_fill(~valid, 0.0)
    return e / e.sum(-1, keepdim=True)


def _random_keys(shape, valid: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """A uniformly random valid key ``[*shape, N]`` per agent."""
    return _random_rows(shape, valid, generator).argmax(-1)


@torch.no_grad()
def faithfulness(
    policy,
    env=None,
    states: int | torch.Tensor = 500,
    seed: int = 0,
    *,
    baseline: str | torch.Tensor = "resample",
    tie_tol: float = 1e-10,
) -> dict[str, Any]:
    """Does the actor-attention say which other agent the action depends on?

    For every sampled state and agent ``i``: find the most- and the least-attended other agent
    (``argmax``/``argmin`` of ``att_ij`` over ``j != i``), replace *that agent's observation
    ``s_j`` in agent ``i``'s attention input only* by a neutral value (agent ``i``'s own
    observation and every other agent's view stay as they are; via the ``others`` argument of
    :meth:`ActorAttentionNet.forward`), and measure ``KL(pi_i(.|original) || pi_i(.|masked))``.
    A faithful attention changes the policy more when the most-attended agent is masked.

    **Baseline** (the value of a removed key; see :mod:`torchrl_actor_attn.explain.importance`):
    ``"resample"`` (default) takes the same key from another sampled state, drawn at random per
    (state, agent, key), so the change measures the information lost about this state's key
    rather than the network's reaction to an impossible input; ``"mean"`` uses the key's mean over
    the states; ``"zeros"`` all-zero entries (an agent at the origin, at rest: off-distribution).
    A tensor ``[N, obs_dim]`` gives an explicit neutral observation per agent.

    Args:
        policy: the policy (or its :class:`ActorAttentionNet`, e.g. :func:`reinitialized_actor`).
        env: the env the states are sampled from (needed when ``states`` is an int).
        states: number of states to sample with :func:`sample_states` (episodes from ``seed``), or
            the observations themselves ``[S, N, obs_dim]``.
        seed: first episode seed for sampling.
        baseline: ``"resample"``, ``"mean"``, ``"zeros"`` or a tensor ``[N, obs_dim]``.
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
    keys = _prepare(policy, env, states, seed, baseline, "faithfulness compares the most- and least-attended agents")
    obs, att = keys.obs, keys.attention
    with _eval_mode(keys.net):
        most = _most(att, keys.valid)  # [S, N]
        least = att.masked_fill(~keys.valid, math.inf).argmin(-1)
        # Both masks in one batched pass: [2, S, N(i), K], True where i's head sees the baseline.
        masks = torch.nn.functional.one_hot(torch.stack([most, least]), att.shape[-1]).bool()
        kls = _masked_kl(keys, masks)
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
        "baseline": keys.baseline_name,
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



# -------------------------------------------------------------------- rank agreement and deletion


def _random_seed(random_seed) -> torch.Generator:
    return torch.Generator().manual_seed(check_int(random_seed, "random_seed", 0))


@torch.no_grad()
def rank_agreement(
    policy,
    env=None,
    states: int | torch.Tensor = 500,
    seed: int = 0,
    *,
    baseline: str | torch.Tensor = "resample",
    draws: int = 20,
    random_seed: int = 0,
    block: int = 1,
    n_samples: int = 25,
    tie_tol: float = 1e-6,
) -> dict[str, Any]:
    """Does the actor-attention rank the keys as the policy's dependence on them does?

    Per (state, target agent ``i``), the importance of every key ``k`` of agent ``i``'s attention
    is its Captum attribution (:func:`~torchrl_actor_attn.explain.importance.key_importance`) of
    the taken action's log-probability, ranked by absolute value: Shapley value sampling (the
    reference), single-key ablation and integrated gradients, all against the same ``baseline``.
    Compared with the attention row ``att_i.``:

    * **top-1 agreement**: 1 if the most-attended key is the most important one (``1/k`` when
      ``k`` keys tie, so an actor whose action ignores its keys scores exactly chance, one over
      the number of keys);
    * **Kendall's tau-b** between attention and importance (importance differences within
      ``tie_tol`` are ties; a row where either ranking is all ties has tau 0 and is counted in
      ``undefined_tau``).

    With ``N = 3`` agents ac-head ranks two keys, so tau is ``-1`` or ``1`` and top-1 agreement is
    the informative number.

    **Controls.** ``random_attention``: the same importances against random attention rows
    (``draws`` Dirichlet(1) draws per pair); its expectation is chance for top-1 and 0 for tau.
    Run this function on :func:`reinitialized_actor` for the re-initialised-actor control.

    **CI.** Values are averaged over agents per state, then over states; the 95% CI is a percentile
    bootstrap over blocks of ``block`` consecutive states (the episode length for states from
    :func:`sample_states`: steps of one episode are correlated).

    Args:
        policy, env, states, seed, baseline: as in :func:`faithfulness` (default baseline:
            ``"resample"``).
        draws: random attention draws per (state, agent).
        random_seed: seed of the random draws, of the resampled baseline and of Shapley's orders.
        block: states per bootstrap block (>= 1).
        n_samples: key orders of Shapley value sampling.
        tie_tol: importance differences within it are ties.

    Returns:
        a dict with ``importance_method`` and ``baseline``; ``top1`` and ``kendall_tau`` against
        Shapley (each ``{"mean", "ci95", "blocks"}``), ``chance_top1``, ``undefined_tau``,
        ``top1_per_agent``, ``mean_importance_by_attention_rank`` (mean ``|Shapley|`` of the most-,
        second-most-, ... attended key), ``random_attention`` (``top1``, ``kendall_tau``),
        ``ablation`` and ``integrated_gradients`` (``top1``, ``kendall_tau`` of the attention against
        that method, ``kendall_tau_with_shapley``), and ``decision_flip`` (``most_attended``,
        ``random_key``: the fraction of pairs whose arg-max action changes when that one key is
        at its baseline; Serrano & Smith 2019).

    **Keys.** For an :class:`ActorAttentionNet` the keys are the other agents (what agent ``i``'s
    head sees of them); for ac-local's
    :class:`~torchrl_actor_attn.modules.local_actor.LocalActorAttentionNet` the entity slots of
    the agent's own observation; ``chance_top1`` is one over the number of keys.

    **Critics.** Pass a :class:`~torchrl_actor_attn.explain.importance.CriticKeyInputs` as
    ``states`` (``policy`` is then ignored) to rank a MAAC critic's keys by their importance to
    ``Q_i`` of the taken action (:func:`critic_rank_agreement`).

    Example:
        >>> net = ActorAttentionNet(4, 10, 5, hidden=8)
        >>> r = rank_agreement(net, states=torch.randn(16, 4, 10), draws=4, n_samples=2)
        >>> r["pairs"], r["chance_top1"], r["baseline"], -1.0 <= r["kendall_tau"]["mean"] <= 1.0
        (64, 0.3333333333333333, 'resample', True)
    """
    draws = check_int(draws, "draws", 1)
    block = check_int(block, "block", 1)
    g = _random_seed(random_seed)
    keys = states if isinstance(states, KeyInputs) else _prepare(policy, env, states, seed, baseline,
                                                                 "rank agreement ranks the other agents", random_seed)
    valid, n_keys, obs, att = keys.valid, keys.n_keys, keys.obs, keys.attention
    imp = {m: key_importance(None, keys, method=m, n_samples=n_samples, seed=random_seed).abs() for m in METHODS}
    shapley = imp["shapley"]
    top1 = _top1(att, shapley, tie_tol, valid)  # [S, N]
    tau, undefined = _kendall_tau(att, shapley, tie_tol, valid)
    rand_att = _random_rows((draws, obs.shape[0]), valid, g)
    rand_top1 = _top1(rand_att, shapley, tie_tol, valid).mean(0)
    rand_tau = _kendall_tau(rand_att, shapley, tie_tol, valid)[0].mean(0)
    random_keys = _random_keys((draws, obs.shape[0]), valid, g)
    uniform = valid.to(att.dtype).expand_as(att) / n_keys
    # Importance of the r-th most-attended key (ties at random: drawn after the controls' draws).
    order = _attention_order(att, valid, g)
    by_rank = shapley.gather(-1, order[..., :n_keys]).mean((0, 1))
    # Decision flips (Serrano & Smith 2019): does removing the most-attended key change the arg-max
    # action, more often than removing a random one?
    k = att.shape[-1]
    erase = torch.cat([order[..., 0].unsqueeze(0), random_keys])
    erased = keys.masked_logits(torch.nn.functional.one_hot(erase, k).bool())  # [1 + draws, S, N, A]
    flips = keys.changed(erased, keys.logits)

    def versus(method: str) -> dict[str, Any]:
        return {"top1": _mean_ci(_top1(att, imp[method], tie_tol, valid).mean(-1), block),
                "kendall_tau": _mean_ci(_kendall_tau(att, imp[method], tie_tol, valid)[0].mean(-1), block),
                "kendall_tau_with_shapley": _mean_ci(_kendall_tau(shapley, imp[method], tie_tol, valid)[0].mean(-1),
                                                     block)}

    return {
        "states": int(obs.shape[0]),
        "pairs": int(top1.numel()),
        "n_agents": keys.net.n_agents,
        "keys": n_keys,
        "baseline": keys.baseline_name,
        "importance_method": f"captum ShapleyValueSampling (n_samples={n_samples}) of the taken action's "
                             f"{_target_name(keys)}, keys grouped by feature_mask, |value| ranked",
        "n_samples": n_samples,
        "draws": draws,
        "block": block,
        "chance_top1": 1.0 / n_keys,
        "top1": _mean_ci(top1.mean(-1), block),
        "kendall_tau": _mean_ci(tau.mean(-1), block),
        "undefined_tau": int(undefined.sum()),
        "top1_per_agent": [float(x) for x in top1.mean(0)],
        "mean_importance_by_attention_rank": [float(x) for x in by_rank],
        "random_attention": {"top1": _mean_ci(rand_top1.mean(-1), block),
                             "kendall_tau": _mean_ci(rand_tau.mean(-1), block)},
        "uniform_attention": {"top1": _mean_ci(_top1(uniform, shapley, tie_tol, valid).mean(-1), block)},
        "ablation": versus("ablation"),
        "integrated_gradients": versus("integrated_gradients"),
        "decision_flip": {"most_attended": _mean_ci(flips[0].mean(-1), block),
                          "random_key": _mean_ci(flips[1:].mean(0).mean(-1), block)},
    }


def _target_name(keys: KeyInputs) -> str:
    if isinstance(keys, CriticKeyInputs):
        return "Q-value"
    return "log-density (before the TanhNormal's squash)" if keys.continuous else "log-probability"


def critic_net(critic):
    """The one :class:`~torchrl_actor_attn.modules.critic.AttentionCriticNet` inside a critic module (or the net)."""
    from ..modules.critic import AttentionCriticNet

    if isinstance(critic, AttentionCriticNet):
        return critic
    nets = [m for m in critic.modules() if isinstance(m, AttentionCriticNet)] if isinstance(critic, torch.nn.Module) else []
    if len(nets) != 1:
        raise TypeError(f"expected one AttentionCriticNet (MAAC's critic of one agent group) inside the critic, found "
                        f"{len(nets)}")
    return nets[0]


def reinitialized_critic(critic, seed: int = 0):
    """A freshly initialised copy of the critic's :class:`~torchrl_actor_attn.modules.critic.AttentionCriticNet`."""
    from ..modules.critic import AttentionCriticNet

    net = critic_net(critic)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(check_int(seed, "seed", 0))
        return AttentionCriticNet(net.n_agents, net.obs_dim, net.n_actions, hidden=net.hidden, n_heads=net.n_heads,
                                  attend_dim=net.attend_dim, uniform=net.uniform, continuous=net.continuous)


def sample_state_actions(policy, env, states: int = 500, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Observations ``[states, N, obs_dim]`` and the actions ``[states, N]`` (continuous:
    ``[states, N, action_dim]``) that ``policy`` took in them, from its deterministic episodes of
    seeds ``seed, seed + 1, ...`` (one agent group).

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=4)
        >>> obs, actions = sample_state_actions(make_policy(env, "c-head", hidden=8), env, states=6)
        >>> obs.shape, actions.shape
        (torch.Size([6, 3, 18]), torch.Size([6, 3]))
    """
    states, seed = check_int(states, "states", 1), check_int(seed, "seed", 0)
    if len(env.group_map) != 1:
        raise ValueError(f"sample_state_actions takes an env of one agent group, got groups {list(env.group_map)}")
    group = next(iter(env.group_map))
    obs, actions, k = [], [], 0
    while len(obs) < states:
        play_episode(policy, env, seed + k, deterministic=True, on_step=lambda td: (
            obs.append(td.get((group, "observation")).to(torch.float32)), actions.append(td.get((group, "action")))))
        k += 1
    actions = torch.stack(actions[:states])
    if actions.is_floating_point() and not is_continuous(policy):  # one-hot actions
        actions = actions.argmax(-1)
    return torch.stack(obs[:states]), (actions.float() if actions.is_floating_point() else actions.long())


@torch.no_grad()
def critic_rank_agreement(critic, policy, env, states: int = 500, seed: int = 0, *, baseline: str = "resample",
                          draws: int = 20, random_seed: int = 0, n_samples: int = 25) -> dict[str, Any]:
    """Does MAAC's critic attention rank the other agents as ``Q_i`` depends on them?

    :func:`rank_agreement` on the critic's keys (:class:`~torchrl_actor_attn.explain.importance.CriticKeyInputs`:
    agent ``j``'s observation and action for agent ``i``, the target ``Q_i`` of the action ``i``
    took, the attention the mean over heads), on the states and actions of ``policy``'s
    deterministic episodes (:func:`sample_state_actions`), for the trained critic and for
    :func:`reinitialized_critic` (seed ``random_seed``). The CI resamples whole episodes.

    Args:
        critic: the attention critic (e.g. :func:`~torchrl_actor_attn.load_critic`) or its net.
        policy, env: the policy whose episodes give the states and actions, and its env.
        states, seed, baseline, draws, random_seed, n_samples: as :func:`rank_agreement`.

    Returns:
        ``{"trained", "random_critic"}``: :func:`rank_agreement`'s dict of each; ``target``: what is attributed.

    Example:
        >>> from torchrl_actor_attn import make_critic, make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=4)
        >>> r = critic_rank_agreement(make_critic(env, "c-head", hidden=8, n_heads=2), make_policy(env, "c-head", hidden=8),
        ...                           env, states=8, draws=2, n_samples=2)
        >>> r["trained"]["keys"], r["trained"]["chance_top1"], r["random_critic"]["pairs"]
        (2, 0.5, 24)
    """
    from ..envs.utils import env_max_cycles

    check_baseline(baseline)
    net = critic_net(critic)
    obs, actions = sample_state_actions(policy, env, states, seed)
    extra = {"draws": draws, "random_seed": random_seed, "block": env_max_cycles(env) or 1, "n_samples": n_samples}
    return {
        "target": "Q_i(o, a)[a_i]: the critic's value of the action agent i took; keys: (o_j, a_j) of every other agent j",
        "trained": rank_agreement(None, states=CriticKeyInputs(net, obs, actions, baseline, seed=random_seed), **extra),
        "random_critic": rank_agreement(None, states=CriticKeyInputs(reinitialized_critic(net, random_seed), obs, actions,
                                                                     baseline, seed=random_seed), **extra),
    }


@torch.no_grad()
def deletion_curve(
    policy,
    env=None,
    states: int | torch.Tensor = 500,
    seed: int = 0,
    *,
    baseline: str | torch.Tensor = "resample",
    draws: int = 20,
    random_seed: int = 0,
    block: int = 1,
) -> dict[str, Any]:
    """The policy change as the other agents are masked one by one, most-attended first vs at random.

    Per (state, target agent ``i``): the other agents are masked *cumulatively* in agent ``i``'s
    attention input (the masking of :func:`faithfulness`), in decreasing order of ``att_ij`` (exact
    ties in a random order), and, as the control, in ``draws`` uniformly random orders; after each
    deletion ``KL(pi_i(.|s) || pi_i(.|masked))`` is measured. Both curves start at 0 (nothing masked) and end
    at the same value (all ``N - 1`` others masked). A faithful attention puts the agents the
    action depends on first, so its curve rises faster.

    ``area_between`` is the area between the two mean curves over the deleted fraction
    ``k / (N - 1)`` (trapezoid rule), divided by the mean KL with all others masked: 0 = attention
    order no better than random, positive = better. With ``N = 3`` only the first deletion
    differs, and the area is half the gap there (in those units).

    Args:
        policy, env, states, seed, baseline: as in :func:`faithfulness`.
        draws: random orders per (state, agent).
        random_seed: seed of the random orders.
        block: states per bootstrap block of the area's 95% CI (see :func:`rank_agreement`).

    Returns:
        a dict with ``deleted`` (``0 .. N-1``), ``kl_attention_order`` and ``kl_random_order`` (mean
        KL after each number of deletions), ``kl_all_masked``, ``area_between`` and ``area_ci95``.

    Example:
        >>> net = ActorAttentionNet(4, 10, 5, hidden=8)
        >>> r = deletion_curve(net, states=torch.randn(16, 4, 10), draws=3)
        >>> r["deleted"], r["kl_attention_order"][0], len(r["kl_random_order"])
        ([0, 1, 2, 3], 0.0, 4)
    """
    draws = check_int(draws, "draws", 1)
    block = check_int(block, "block", 1)
    g = _random_seed(random_seed)
    keys = _prepare(policy, env, states, seed, baseline, "the deletion curve orders the other agents", random_seed)
    obs, att = keys.obs, keys.attention
    n, s, m = keys.net.n_agents, obs.shape[0], keys.n_keys
    k = torch.arange(1, m + 1).view(-1, 1, 1, 1)  # deletions 1 .. (number of keys)
    with _eval_mode(keys.net):
        kl_rand = 0.0
        for _ in range(draws):  # a loop over random orders, not agents: bounds the batch's memory
            rank_r = torch.rand(s, *keys.valid.shape, generator=g).masked_fill(~keys.valid, math.inf).argsort(-1).argsort(-1)
            kl_rand = kl_rand + _masked_kl(keys, rank_r < k)
        kl_rand = kl_rand / draws  # [m, S, N]
        # rank[s, i, j]: position of key j in i's deletion order; invalid keys last (never masked),
        # ties at random (after the random orders: see rank_agreement).
        rank = _attention_order(att, keys.valid, g).argsort(-1)
        kl_att = _masked_kl(keys, rank < k)
    zero = kl_att.new_zeros(1, s, n)
    diff = torch.cat([zero, kl_att - kl_rand])  # [m + 1, S, N(i)]
    # Trapezoid over x = k / m, per pair; normalised by the mean KL with every key masked.
    area_pair = ((diff[1:] + diff[:-1]) / 2).sum(0) / m
    kl_all = float(torch.cat([kl_att[-1], kl_rand[-1]]).mean())
    area_state = area_pair.mean(-1) / kl_all if kl_all > 0 else torch.zeros(s)
    area = _mean_ci(area_state, block)
    return {
        "states": s,
        "pairs": s * n,
        "n_agents": n,
        "keys": m,
        "baseline": keys.baseline_name,
        "draws": draws,
        "block": block,
        "deleted": list(range(m + 1)),
        "kl_attention_order": [0.0] + [float(x) for x in kl_att.mean((1, 2))],
        "kl_random_order": [0.0] + [float(x) for x in kl_rand.mean((1, 2))],
        "kl_all_masked": kl_all,
        "area_between": area["mean"],
        "area_ci95": area["ci95"],
    }


def plot_deletion_curves(curves: dict[str, dict[str, Any]], path, *, dpi: int = 100):
    """PNG of deletion curves (:func:`deletion_curve` results), one panel per actor, written atomically.

    Each panel: mean KL after each number of masked agents, attention order vs random order, the
    area between them shaded and its normalised value in the title.

    Args:
        curves: panel title -> a :func:`deletion_curve` result.
        path: the PNG file.
        dpi: resolution.

    Returns:
        the path written.

    Example:
        >>> import tempfile, pathlib
        >>> net = ActorAttentionNet(3, 6, 5, hidden=8)
        >>> r = deletion_curve(net, states=torch.randn(8, 3, 6), draws=2)
        >>> plot_deletion_curves({"untrained": r}, pathlib.Path(tempfile.mkdtemp()) / "d.png").suffix
        '.png'
    """
    from .draw import _figure, _render, _save_png

    if not isinstance(curves, dict) or not curves:
        raise ValueError("curves must be a non-empty dict of panel title -> deletion_curve result")
    fig = _figure(4.2 * len(curves), 3.4, check_int(dpi, "dpi", 10))
    axes = fig.subplots(1, len(curves), squeeze=False)[0]
    for ax, (title, r) in zip(axes, curves.items(), strict=True):
        x, a, b = r["deleted"], r["kl_attention_order"], r["kl_random_order"]
        ax.plot(x, a, "o-", color="tab:red", label="most-attended first")
        ax.plot(x, b, "s--", color="tab:gray", label=f"random order (mean of {r['draws']})")
        ax.fill_between(x, a, b, color="tab:red", alpha=0.15)
        ax.set_title(f"{title}\narea between (normalised) {r['area_between']:.3f}", fontsize=9)
        ax.set_xlabel("other agents masked in the target's attention input")
        ax.set_ylabel("mean KL(pi || pi masked)")
        ax.set_xticks(x)
        ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
        ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return _save_png(_render(fig), path)


def _suite(policy, sampled: torch.Tensor, baseline, extra: dict, checks: dict) -> tuple[dict, ...]:
    """(masking, its re-initialised control, rank agreements, deletion curves, sanity checks) of one actor."""
    from .sanity import (
        adversarial_attention,
        cascading_randomization,
        sufficiency_comprehensiveness,
    )

    fresh = reinitialized_actor(policy, extra["random_seed"])
    common = {"states": sampled, "baseline": baseline}
    trained, random = faithfulness(policy, **common), faithfulness(fresh, **common)
    ranks = {"trained": rank_agreement(policy, **common, **extra, n_samples=checks["n_samples"]),
             "random_actor": rank_agreement(fresh, **common, **extra, n_samples=checks["n_samples"])}
    deletion = {"trained": deletion_curve(policy, **common, **extra),
                "random_actor": deletion_curve(fresh, **common, **extra)}
    sanity: dict[str, Any] = {}
    if checks["sanity"]:
        seed = extra["random_seed"]
        some = sampled[: checks["adversarial_states"]]
        sanity = {
            "randomization": cascading_randomization(policy, sampled, baseline=baseline, n_samples=checks["n_samples"],
                                                     random_seed=seed),
            "sufficiency": {name: sufficiency_comprehensiveness(
                _prepare(model, None, sampled, 0, baseline, "sufficiency ranks the keys", seed), random_seed=seed)
                for name, model in (("trained", policy), ("random_actor", fresh))},
            "adversarial": {name: adversarial_attention(model, some, steps=checks["adversarial_steps"], random_seed=seed)
                            for name, model in (("trained", policy), ("random_actor", fresh))},
        }
    return trained, random, ranks, deletion, sanity


def _group_states(policy, env, groups: list[str], states: int, seed: int) -> dict[str, torch.Tensor]:
    """Each group's observations ``[states, n_g, obs_g]`` met in the policy's deterministic seeded episodes."""
    states = check_int(states, "states", 1)
    rows: dict[str, list] = {g: [] for g in groups}
    k = 0
    while len(rows[groups[0]]) < states:
        play_episode(policy, env, seed + k, on_step=lambda td: [rows[g].append(td.get((g, "observation")).clone())
                                                                for g in groups])
        k += 1
    return {g: torch.stack(r[:states]).to(torch.float32) for g, r in rows.items()}


def faithfulness_report(policy, env, *, states: int = 500, seed: int = 0, baseline: str = "resample",
                        random_seed: int = 0, draws: int = 20, label: str = "trained",
                        plot: str | os.PathLike | None = None, n_samples: int = 25, sanity: bool = True,
                        adversarial_states: int = 100, adversarial_steps: int = 100) -> dict[str, Any]:
    """The whole faithfulness suite of ``policy`` against a re-initialised actor, as one report.

    :func:`faithfulness` (most- vs least-attended masking), :func:`rank_agreement` (attention
    against Captum's Shapley, ablation and integrated-gradients importance) and
    :func:`deletion_curve` on ``states`` states of the policy's own seeded episodes
    (:func:`sample_states`), for the trained actor and for :func:`reinitialized_actor`; the CIs
    resample whole episodes. With ``sanity`` the field's sanity checks too
    (:mod:`~torchrl_actor_attn.explain.sanity`): cascading randomisation, sufficiency and
    comprehensiveness at every ``k`` (trained and re-initialised), and adversarial attention on the
    first ``adversarial_states`` states. With ``plot``, the deletion curves are drawn there
    (:func:`plot_deletion_curves`) and the report names the file.

    Args:
        policy, env: the actor-attention policy and its env.
        states, seed: states sampled from the deterministic episodes of seeds ``seed, seed+1, ...``.
        baseline: the value of a removed key: ``"resample"`` (the same key from another sampled
            state), ``"mean"`` or ``"zeros"`` (:mod:`~torchrl_actor_attn.explain.importance`).
        random_seed: seed of the re-initialised actor, the random attention rows/orders, the
            resampled baseline and Shapley's key orders.
        draws: random attention rows and random deletion orders per (state, agent).
        label: the trained curve's name in the plot.
        n_samples: key orders of Shapley value sampling.
        sanity: run the sanity checks.
        adversarial_states, adversarial_steps: states and Adam steps of the adversarial search.

    Returns:
        the report; for ``ac-local`` across several groups (one decentralised net per group) its
        ``trained``, ``random_actor``, ``rank_agreement``, ``deletion`` and ``sanity`` hold one entry
        per group, each on that group's own observations.
    """
    from ..envs.utils import env_max_cycles

    check_baseline(baseline)
    extra = {"draws": draws, "random_seed": random_seed, "block": env_max_cycles(env) or 1}
    checks = {"n_samples": check_int(n_samples, "n_samples", 1), "sanity": bool(sanity),
              "adversarial_states": check_int(adversarial_states, "adversarial_states", 1),
              "adversarial_steps": check_int(adversarial_steps, "adversarial_steps", 1)}
    local = _local_actors(policy)
    if local is None:
        trained, random, ranks, deletion, checked = _suite(policy, sample_states(policy, env, states, seed), baseline,
                                                           extra, checks)
        curves = {label: deletion["trained"], "re-initialised actor": deletion["random_actor"]}
    else:  # ac-local across groups: one decentralised net per group, each on its own group's observations
        sampled = _group_states(policy, env, list(local), states, seed)
        parts = {g: _suite(net, sampled[g], baseline, extra, checks) for g, net in local.items()}
        trained, random, ranks, deletion, checked = ({g: part[k] for g, part in parts.items()} for k in range(5))
        curves = {f"{g}: {name}": deletion[g][key] for g in local
                  for name, key in ((label, "trained"), ("re-initialised actor", "random_actor"))}
    if plot is not None:
        plot_deletion_curves(curves, plot)
        deletion["plot"] = os.path.basename(os.fspath(plot))
    return {
        "states": states, "seed": seed, "baseline": baseline, "random_seed": random_seed, "draws": draws,
        "n_samples": n_samples,
        "baseline_method": BASELINE_METHOD.get(baseline) if isinstance(baseline, str) else "a tensor [N, obs_dim]",
        "method": "per (state, agent i): KL(pi_i(.|s) || pi_i(.|s with key k at the baseline in agent i's "
                  "attention input only)) for k = most- and least-attended key; states from "
                  "deterministic episodes of the trained policy (seeds seed, seed+1, ...)",
        "trained": trained,
        "random_actor": random,
        "rank_agreement_method": "per (state, agent i): importance of each key k = |Captum attribution| of the taken "
                                 "action's log-probability to k's entries (grouped by feature_mask) against the "
                                 "baseline: ShapleyValueSampling (top1, kendall_tau), FeatureAblation (ablation) and "
                                 "IntegratedGradients (integrated_gradients); top-1 agreement (most-attended key is the "
                                 "most important; 1/k on k-way ties) and Kendall's tau-b between attention and "
                                 "importance; mean over agents, then states, 95% bootstrap CI over episodes; "
                                 "random_attention: the same importances against Dirichlet(1) attention rows (draws "
                                 "per pair), uniform_attention against uniform rows (exactly chance: all keys tie); "
                                 "decision_flip: the fraction of pairs whose arg-max action changes when the most-"
                                 "attended key alone is at the baseline, against a random key (Serrano & Smith 2019)",
        "rank_agreement": ranks,
        "deletion_method": "per (state, agent i): the keys set to the baseline cumulatively in agent i's attention input, "
                           "most-attended first vs random orders (draws per pair); mean KL after each deletion; "
                           "area between the curves over the deleted fraction, divided by the KL with all masked",
        "deletion": deletion,
        "sanity_method": SANITY_METHOD if checks["sanity"] else None,
        "sanity": checked,
    }


BASELINE_METHOD = {
    "resample": "a removed key takes the same key's value from another sampled state of the same rollouts, drawn at "
                "random per (state, agent, key)",
    "mean": "a removed key takes its mean over the sampled states",
    "zeros": "a removed key's entries are set to zero (off the data distribution)",
}

SANITY_METHOD = {
    "randomization": "cascading parameter randomisation (Adebayo et al. 2018): the actor's layers re-initialised "
                     "cumulatively, top layer first; mean Spearman rho per (state, agent) row of the attention and of "
                     "|Shapley| with the trained model's, after each layer",
    "sufficiency": "ERASER (DeYoung et al. 2020), k = 1 .. K-1: sufficiency = probability of the original action with "
                   "only the k most-attended keys kept (the rest at the baseline); comprehensiveness = its drop with "
                   "them removed; random k keys beside both",
    "adversarial": "Jain & Wallace 2019: per (state, agent), the largest Jensen-Shannon divergence (bits) from the "
                   "model's attention reached by optimising free attention logits while KL(pi || pi adversarial) <= "
                   "kl_bound; controls: uniform attention, and a copy whose output ignores its attention",
}
