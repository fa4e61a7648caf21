"""The field's sanity checks of an attention explanation: does it survive what it should not?

* :func:`cascading_randomization` (Adebayo et al. 2018): the actor's layers are re-initialised one
  after another, top layer first and then downward; after each step the attention rows and the
  Shapley importances are compared (Spearman, per (state, agent) row) with the trained model's. An
  explanation that survives randomisation unchanged explains nothing.
* :func:`sufficiency_comprehensiveness` (DeYoung et al. 2020, ERASER): keep only the ``k``
  most-attended keys (the rest at the baseline) and measure the probability of the original action
  that remains (sufficiency); remove them instead and measure the probability drop
  (comprehensiveness); random ``k`` keys beside both.
* :func:`adversarial_attention` (Jain & Wallace 2019): per state, the head's attention logits are
  optimised directly to move the attention as far as possible (Jensen-Shannon divergence) from
  the model's while the action distribution stays within a KL bound of the model's. A faithful
  head cannot be moved far. Controls: uniform attention, and a model whose output ignores its
  attention (its value projection set to zero).

All three work on the keys of :mod:`~torchrl_actor_attn.explain.importance` (other agents for
ac-head, entity slots for ac-local, every group's agents across groups) and name their baseline.
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch
from torch import nn

from .._validation import check_int
from ..modules.actor import ActorAttentionNet
from .importance import KeyInputs, eval_mode, key_importance

__all__ = ["adversarial_attention", "cascading_randomization", "logits_given_attention",
           "sufficiency_comprehensiveness"]


def _ranks(x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Average ranks (ties share their mean rank) of ``x [*B, N, K]`` over the valid keys ``valid [N, K]``."""
    pair = valid.unsqueeze(-2) & valid.unsqueeze(-1)  # [N, K, K]
    less = ((x.unsqueeze(-2) < x.unsqueeze(-1)) & pair).sum(-1).double()  # keys below key k
    equal = ((x.unsqueeze(-2) == x.unsqueeze(-1)) & pair).sum(-1).double()
    return less + (equal - 1) / 2


def spearman_rows(a: torch.Tensor, b: torch.Tensor, valid: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Spearman correlation per row of ``[*B, N, K]`` over the valid keys; ``(rho, defined)``.

    A row where either side is constant has no correlation (``defined`` False, rho 0).

    Example:
        >>> valid = torch.ones(1, 3, dtype=torch.bool)
        >>> rho, ok = spearman_rows(torch.tensor([[1., 2., 3.]]), torch.tensor([[3., 2., 1.]]), valid)
        >>> rho.tolist(), ok.tolist()
        ([-1.0], [True])
    """
    ra, rb = _ranks(a, valid), _ranks(b, valid)
    v = valid.double()
    count = v.sum(-1)
    ca = (ra - (ra * v).sum(-1, keepdim=True) / count.unsqueeze(-1)) * v
    cb = (rb - (rb * v).sum(-1, keepdim=True) / count.unsqueeze(-1)) * v
    den = ((ca ** 2).sum(-1) * (cb ** 2).sum(-1)).sqrt()
    defined = den > 1e-12
    return torch.where(defined, (ca * cb).sum(-1) / den.clamp_min(1e-12), torch.zeros_like(den)), defined


def _layers(net: nn.Module) -> list[str]:
    """The net's parameterised layers, top (output) layer first, then downward (reverse of registration)."""
    return [name for name, m in net.named_modules() if name and any(True for _ in m.parameters(recurse=False))][::-1]


@torch.no_grad()
def cascading_randomization(policy, states: torch.Tensor, *, baseline: str | torch.Tensor = "resample",
                            n_samples: int = 25, random_seed: int = 0) -> dict[str, Any]:
    """Cascading parameter randomisation of the actor (Adebayo et al. 2018).

    The actor's parameterised layers are replaced by freshly initialised ones
    (:func:`~torchrl_actor_attn.explain.reinitialized_actor`) cumulatively, top layer first
    (the policy net's output layer), then downward to the encoder. After each step the attention
    rows and the Shapley importances (same states, same baseline draws) are compared with the
    trained model's: the mean over (state, agent) rows of the Spearman correlation over the keys.

    The attention is computed before the policy net, so it survives the top layers' randomisation
    by construction; the Shapley importance, which reads the action, must not. A check passes when
    both fall once the layers they depend on are randomised.

    Args:
        policy: the policy or its attention net.
        states: observations ``[S, N, obs_dim]``.
        baseline: as in :func:`~torchrl_actor_attn.explain.importance.key_importance`.
        n_samples: Shapley value sampling's key orders.
        random_seed: seed of the fresh weights, the resampled baseline and Shapley's orders.

    Returns:
        a dict with ``baseline``, ``layers`` (their names, top first), ``attention`` and
        ``importance`` (the mean rho after each layer), ``attention_defined`` and
        ``importance_defined`` (the rows with a correlation).

    Example:
        >>> net = ActorAttentionNet(4, 6, 5, hidden=8)
        >>> r = cascading_randomization(net, torch.randn(6, 4, 6), n_samples=2)
        >>> r["layers"][0], r["attention"][0]  # the policy net's top layer: the attention is untouched
        ('policy.layers.1', 1.0)
    """
    from .nets import actor_net, reinitialized_actor

    net = actor_net(policy)
    seed = check_int(random_seed, "random_seed", 0)
    mask = _mask_of(policy)
    continuous = _continuous(policy)
    trained = KeyInputs(net, states, baseline, action_mask=mask, seed=seed, continuous=continuous)
    imp0 = key_importance(None, trained, n_samples=n_samples, seed=seed).abs()
    fresh = reinitialized_actor(policy, seed + 1)
    model = copy.deepcopy(net)
    fresh_modules = dict(fresh.named_modules())
    out: dict[str, Any] = {"baseline": trained.baseline_name, "n_samples": n_samples, "layers": [], "attention": [],
                           "importance": [], "attention_defined": [], "importance_defined": []}
    for name in _layers(net):
        layer, new = dict(model.named_modules())[name], fresh_modules[name]
        for pname, p in layer.named_parameters(recurse=False):
            p.copy_(getattr(new, pname))
        keys = KeyInputs(model, states, baseline, action_mask=mask, seed=seed, continuous=continuous)
        imp = key_importance(None, keys, n_samples=n_samples, seed=seed).abs()
        for what, a, b in (("attention", trained.attention, keys.attention), ("importance", imp0, imp)):
            rho, defined = spearman_rows(a, b, trained.valid)
            out[what].append(float(rho[defined].mean()) if bool(defined.any()) else float("nan"))
            out[f"{what}_defined"].append(int(defined.sum()))
        out["layers"].append(name)
    return out


def _mask_of(policy):
    from .importance import _action_mask

    return _action_mask(policy)


def _continuous(policy) -> bool:
    from .importance import is_continuous

    return is_continuous(policy)


@torch.no_grad()
def sufficiency_comprehensiveness(keys: KeyInputs, *, draws: int = 5, random_seed: int = 0) -> dict[str, Any]:
    """Sufficiency and comprehensiveness of the top-``k`` attended keys, ``k = 1 .. K - 1`` (ERASER).

    Per (state, agent ``i``) with ``p = pi_i(a_i | s)`` the probability of the action taken:

    * ``sufficiency``: ``pi_i(a_i | only the k most-attended keys, the rest at the baseline)``, the
      probability of the original action that remains (higher: the attended keys suffice);
    * ``comprehensiveness``: ``p - pi_i(a_i | the k most-attended keys at the baseline)``, the drop
      when they are removed (higher: the attended keys are needed).

    Each beside the same with ``k`` random keys (``draws`` per pair). Exact attention ties are
    broken at random.

    Args:
        keys: the model's keys on the states (:class:`~torchrl_actor_attn.explain.importance.KeyInputs`).
        draws: random key sets per (state, agent, k).
        random_seed: seed of the random keys and tie breaks.

    Returns:
        a dict with ``baseline``, ``k``, ``original`` (the mean probability of the taken action),
        ``sufficiency`` and ``comprehensiveness`` (each with ``attention`` and ``random``: lists over
        ``k`` of means over the pairs).

    Example:
        >>> net = ActorAttentionNet(4, 6, 5, hidden=8)
        >>> r = sufficiency_comprehensiveness(KeyInputs(net, torch.randn(6, 4, 6)), draws=2)
        >>> r["k"], len(r["sufficiency"]["attention"])
        ([1, 2], 2)
    """
    from .importance import _attention_order

    draws = check_int(draws, "draws", 1)
    g = torch.Generator().manual_seed(check_int(random_seed, "random_seed", 0))
    valid, n_keys = keys.valid, keys.n_keys
    s, n = keys.obs.shape[:2]
    taken = keys.actions.view(s, n, *keys.actions.shape[1:])  # [S, N] (continuous: [S, N, d])
    # The taken action's probability; a continuous policy's log-density (a density is no probability).
    score = ((lambda out, a: keys.log_density(out, a)) if keys.continuous
             else (lambda out, a: keys.log_density(out, a).exp()))
    p0 = score(keys.logits, taken)  # [S, N]
    ks = torch.arange(1, n_keys).view(-1, 1, 1, 1)  # [K - 1, 1, 1, 1]

    def probs(order: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(kept, removed) scores ``[K - 1, S, N]`` of the taken action for keys ranked by ``order``."""
        position = order.argsort(-1).unsqueeze(0)  # [1, S, N, K_att]: place of each key in the order
        top = (position < ks) & valid  # the first k keys
        rest = (~top) & valid
        p = score(keys.masked_logits(torch.cat([rest, top])), taken.expand(2 * (n_keys - 1), *taken.shape))
        return p[: n_keys - 1], p[n_keys - 1:]

    kept, removed = probs(_attention_order(keys.attention, valid, g))
    rand_kept, rand_removed = 0.0, 0.0
    for _ in range(draws):  # a loop over random draws, not agents: bounds the batch's memory
        order = torch.rand(s, *valid.shape, generator=g).masked_fill(~valid, -1.0).argsort(-1, descending=True)
        a, b = probs(order)
        rand_kept, rand_removed = rand_kept + a / draws, rand_removed + b / draws
    mean = lambda x: [float(v) for v in x.mean((1, 2))]  # noqa: E731
    return {
        "baseline": keys.baseline_name,
        "score": "log_density" if keys.continuous else "probability",
        "k": list(range(1, n_keys)),
        "draws": draws,
        "original": float(p0.mean()),
        "sufficiency": {"attention": mean(kept), "random": mean(rand_kept)},
        "comprehensiveness": {"attention": mean(p0 - removed), "random": mean(p0 - rand_removed)},
    }


def logits_given_attention(net, obs: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """The actor's logits ``[S, N, A]`` when its attention weights are ``weights [S, N, K_att]`` instead
    of its own (the same values and policy net, the head's weighting replaced).

    ``logits_given_attention(net, obs, net(obs)[1])`` equals ``net(obs)[0]``: the search of
    :func:`adversarial_attention` moves the weights and nothing else.

    Example:
        >>> net = ActorAttentionNet(3, 6, 5, hidden=8)
        >>> obs = torch.randn(4, 3, 6)
        >>> logits, att = net(obs)
        >>> bool(torch.allclose(logits_given_attention(net, obs, att), logits, atol=1e-6))
        True
    """
    return net(obs, attention=weights)[0]


def _padding(net, obs: torch.Tensor) -> torch.Tensor:
    """``[S, N, E]`` True at ac-local's padding slots (as its forward pass tells them)."""
    return ~net.attendable(obs)


def _js_bits(p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Jensen-Shannon divergence in bits (0 .. 1) over the last dim."""
    m = (p + q) / 2
    kl = lambda a: (a * (a.clamp_min(1e-12).log() - m.clamp_min(1e-12).log())).sum(-1)  # noqa: E731
    return ((kl(p) + kl(q)) / 2 / math.log(2)).clamp_min(0.0)


def _quantiles(x: torch.Tensor) -> dict[str, float]:
    x = x.double().flatten()
    qs = torch.quantile(x, torch.tensor([0.1, 0.25, 0.5, 0.75, 0.9], dtype=torch.float64)).tolist()
    return {"mean": float(x.mean()), "q10": qs[0], "q25": qs[1], "median": qs[2], "q75": qs[3], "q90": qs[4]}


def _search(net, obs, att, valid, mask, *, kl_bound, steps, lr, g, kl) -> tuple[torch.Tensor, torch.Tensor]:
    """Per pair, the largest JS (bits) from ``att`` reached with the policy within ``kl_bound``; and its KL."""
    with torch.no_grad():
        ref = logits_given_attention(net, obs, att)
        if mask is not None:
            ref = ref.masked_fill(~mask, -1e4)
    noise = torch.randn(att.shape, generator=g)  # off the model's row: JS has zero gradient there
    z = (att.clamp_min(1e-6).log() + noise).masked_fill(~valid, -math.inf).requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    best = torch.zeros(att.shape[:-1])
    best_kl = torch.zeros(att.shape[:-1])
    penalty = 100.0 / kl_bound
    for _ in range(steps):
        w = z.softmax(-1)
        logits = logits_given_attention(net, obs, w)
        if mask is not None:
            logits = logits.masked_fill(~mask, -1e4)
        js, div = _js_bits(w, att), kl(ref, logits)
        with torch.no_grad():
            ok = div <= kl_bound
            better = ok & (js > best)
            best = torch.where(better, js, best)
            best_kl = torch.where(better, div, best_kl)
        loss = -(js - penalty * (div - kl_bound * 0.9).clamp_min(0.0)).sum()
        opt.zero_grad()
        loss.backward()
        z.grad = z.grad.nan_to_num(0.0)
        opt.step()
    return best, best_kl


def adversarial_attention(policy, states: torch.Tensor, *, kl_bound: float = 0.01, steps: int = 100, lr: float = 0.1,
                          random_seed: int = 0) -> dict[str, Any]:
    """Adversarial attention (Jain & Wallace 2019): how far can the attention move without changing the action?

    For each state and agent ``i``, free logits over agent ``i``'s keys are optimised (Adam,
    ``steps`` steps from the model's row plus noise) to maximise the Jensen-Shannon divergence (in
    bits, 0 .. 1) of ``softmax(logits)`` from the model's attention row, with a penalty keeping
    ``KL(pi_i(.|s) || pi_i(.|s, adversarial weights)) <= kl_bound``
    (:func:`logits_given_attention`). The largest divergence reached within the bound is kept per
    pair (0 if none). A faithful head cannot be moved far.

    Controls: ``uniform`` (uniform weights over the keys: their divergence, their KL and the
    fraction of pairs whose action stays within the bound) and ``ignoring_model`` (the same search
    on a copy whose value projection is zero, so that its output ignores the attention: it moves
    freely, up to ``max_divergence``, the divergence of the least-attended key's one-hot row).

    Args:
        policy: the policy or its attention net.
        states: observations ``[S, N, obs_dim]``.
        kl_bound: the bound on the action distribution's KL.
        steps, lr: the search's Adam steps and learning rate.
        random_seed: seed of the starting noise.

    Returns:
        a dict with ``kl_bound``, ``steps``, ``pairs``, ``divergence`` (``mean``, ``q10``, ``q25``,
        ``median``, ``q75``, ``q90`` over the pairs), ``max_kl`` (the largest KL of a kept row),
        ``max_divergence``, ``uniform`` and ``ignoring_model`` (its ``divergence``).

    Example:
        >>> net = ActorAttentionNet(3, 6, 5, hidden=8)
        >>> r = adversarial_attention(net, torch.randn(4, 3, 6), steps=5)
        >>> r["pairs"], r["max_kl"] <= 0.01
        (12, True)
    """
    from .nets import actor_net

    net = actor_net(policy)
    if not isinstance(states, torch.Tensor) or states.dim() != 3:
        raise ValueError("states must be a tensor [S, N, obs_dim]")
    if not (isinstance(kl_bound, (int, float)) and not isinstance(kl_bound, bool) and kl_bound > 0):
        raise ValueError(f"kl_bound must be a number > 0, got {kl_bound!r}")
    steps = check_int(steps, "steps", 1)
    g = torch.Generator().manual_seed(check_int(random_seed, "random_seed", 0))
    mask = _mask_of(policy)
    keys = KeyInputs(net, states, "zeros", action_mask=mask, continuous=_continuous(policy))
    obs, att, valid = keys.obs, keys.attention, keys.valid
    if mask is not None:
        mask = mask.expand(*obs.shape[:2], -1)
    # Padding slots (ac-local under partial observability) hold no attention: not a key there.
    if not isinstance(net, ActorAttentionNet):
        valid = valid & ~_padding(net, obs)
    ignoring = copy.deepcopy(net)
    with torch.no_grad():
        ignoring.value.weight.zero_()
        if ignoring.value.bias is not None:
            ignoring.value.bias.zero_()
    with eval_mode(net), eval_mode(ignoring), torch.enable_grad():
        best, best_kl = _search(net, obs, att, valid, mask, kl_bound=kl_bound, steps=steps, lr=lr, g=g,
                                kl=keys.divergence)
        free, _ = _search(ignoring, obs, att, valid, mask, kl_bound=kl_bound, steps=steps, lr=lr, g=g,
                          kl=keys.divergence)
    with torch.no_grad():
        ref = logits_given_attention(net, obs, att)
        uniform = valid.to(att.dtype).expand_as(att) / valid.sum(-1, keepdim=True)
        uni_logits = logits_given_attention(net, obs, uniform)
        if mask is not None:
            ref, uni_logits = ref.masked_fill(~mask, -1e4), uni_logits.masked_fill(~mask, -1e4)
        uni_kl, uni_js = keys.divergence(ref, uni_logits), _js_bits(uniform, att)
        least = att.masked_fill(~valid, math.inf).argmin(-1)
        corner = torch.nn.functional.one_hot(least, att.shape[-1]).to(att.dtype)
    return {
        "kl_bound": kl_bound, "steps": steps, "lr": lr, "pairs": int(best.numel()),
        "method": "per (state, agent): Adam on free attention logits over the agent's keys, maximising "
                  "JS(adversarial || model attention) in bits with a penalty on KL(pi || pi adversarial) "
                  "above kl_bound; the largest JS within the bound per pair",
        "divergence": _quantiles(best),
        "max_kl": float(best_kl.max()),
        "max_divergence": _quantiles(_js_bits(corner, att)),
        "uniform": {"divergence": _quantiles(uni_js), "kl": _quantiles(uni_kl),
                    "within_bound": float((uni_kl <= kl_bound).double().mean())},
        "ignoring_model": {"divergence": _quantiles(free)},
    }
