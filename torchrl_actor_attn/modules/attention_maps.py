"""The mappings from attention scores to weights: softmax, sparsemax and 1.5-entmax.

Softmax gives every key some weight, so a reader cannot tell which keys were truly ignored.
sparsemax (Martins & Astudillo, 2016) and 1.5-entmax (Peters et al., 2019) give exact zeros: a key
outside the support has weight 0, and the Jacobian of the weights with respect to its score is 0,
so a key that reaches the output only through the attention has no local influence at all.

Both are written here with plain differentiable ops (sort, cumsum, gather, clamp) rather than taken
from the ``entmax`` package: its autograd Functions lack ``setup_context`` and fail under
``torch.vmap``, which TorchRL's losses use. The support is found on detached values (it is piecewise
constant), and the threshold is then computed from the support's scores alone, so autograd yields
the exact sparse Jacobian and no gradient passes through a score outside the support. The tests
check both mappings against the ``entmax`` package.

Scores are computed in float32 (under bfloat16 autocast the sort and threshold would lose the
exactness of the zeros' boundary) and the weights are returned in float32.
"""

from __future__ import annotations

import torch

__all__ = ["ATTENTION_MAPS", "attention_weights", "check_attention_map", "entmax15", "sparsemax"]

#: The names ``actor_attention=`` takes; ``"softmax"`` is the paper's (and the default).
ATTENTION_MAPS = ("softmax", "sparsemax", "entmax15")


def check_attention_map(name: object, what: str = "actor_attention") -> str:
    """``name`` if it is one of :data:`ATTENTION_MAPS`, else a ``ValueError`` (``TypeError`` for a non-str).

    Example:
        >>> check_attention_map("sparsemax")
        'sparsemax'
        >>> check_attention_map("sparse")
        Traceback (most recent call last):
        ...
        ValueError: actor_attention must be one of softmax, sparsemax, entmax15, got 'sparse'
    """
    if not isinstance(name, str):
        raise TypeError(f"{what} must be a str (one of {', '.join(ATTENTION_MAPS)}), got {type(name).__name__}")
    if name not in ATTENTION_MAPS:
        raise ValueError(f"{what} must be one of {', '.join(ATTENTION_MAPS)}, got {name!r}")
    return name


def _sorted_cumulative(z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Scores sorted in descending order along the last dim, and the ranks 1..K as the same dtype."""
    z_sorted = torch.sort(z, dim=-1, descending=True).values
    ranks = torch.arange(1, z.shape[-1] + 1, device=z.device, dtype=z.dtype)
    return z_sorted, ranks


def sparsemax(scores: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """``argmin_p ||p - z||^2`` over the simplex: Euclidean projection, exact zeros.

    Example:
        >>> sparsemax(torch.tensor([2.0, 1.0, -1.0])).tolist()
        [1.0, 0.0, 0.0]
        >>> [round(x, 4) for x in sparsemax(torch.tensor([0.5, 0.3, -1.0])).tolist()]
        [0.6, 0.4, 0.0]
    """
    z = scores.float().movedim(dim, -1)
    z = z - z.detach().amax(-1, keepdim=True)
    z_sorted, ranks = _sorted_cumulative(z.detach())
    k = (1 + ranks * z_sorted > z_sorted.cumsum(-1)).sum(-1, keepdim=True)  # >= 1
    threshold = (z_sorted.cumsum(-1).gather(-1, k - 1) - 1) / k.to(z.dtype)
    # The support is the scores strictly above the threshold, and tau is taken over it alone, with its
    # gradient. A score exactly at the threshold (frequent when bfloat16 rounds the scores) then gets
    # weight 0 *and* no gradient: clamp(z - tau, min=0) would pass its gradient at the boundary.
    support = z.detach() > threshold
    tau = ((z * support).sum(-1, keepdim=True) - 1) / support.sum(-1, keepdim=True).to(z.dtype)
    return torch.where(support, (z - tau).clamp(min=0), torch.zeros_like(z)).movedim(-1, dim)


def entmax15(scores: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """1.5-entmax (Peters et al., 2019): between softmax and sparsemax, exact zeros.

    ``p_i = [z_i / 2 - tau]_+^2`` with ``tau`` such that the weights sum to one (the exact
    sort-based threshold of the paper's Algorithm 2).

    Example:
        >>> p = entmax15(torch.tensor([3.0, 1.0, -2.0]))
        >>> [round(x, 4) for x in p.tolist()], float(p.sum())
        ([1.0, 0.0, 0.0], 1.0)
        >>> p = entmax15(torch.tensor([0.5, 0.3, -2.0]))
        >>> [round(x, 4) for x in p.tolist()], bool(p[2] == 0)
        ([0.5705, 0.4295, 0.0], True)
    """
    z = scores.float().movedim(dim, -1) / 2
    z = z - z.detach().amax(-1, keepdim=True)

    def threshold(top: torch.Tensor, ranks: torch.Tensor) -> torch.Tensor:
        mean = top.cumsum(-1) / ranks
        mean_sq = (top * top).cumsum(-1) / ranks
        delta = (1 - ranks * (mean_sq - mean * mean)) / ranks
        return mean, delta

    z_sorted, ranks = _sorted_cumulative(z.detach())
    mean, delta = threshold(z_sorted, ranks)
    support = (mean - torch.sqrt(delta.clamp(min=0)) <= z_sorted).sum(-1, keepdim=True)  # >= 1
    top = torch.sort(z, dim=-1, descending=True).values
    mean, delta = threshold(top, ranks)
    k = support - 1
    # On the support delta > 0; the clamp only guards a tie at the boundary from sqrt(0)'s gradient.
    tau = mean.gather(-1, k) - torch.sqrt(delta.gather(-1, k).clamp(min=1e-12))
    return torch.clamp(z - tau, min=0).square().movedim(-1, dim)


def attention_weights(scores: torch.Tensor, mapping: str = "softmax", *, dim: int = -1,
                      mask: torch.Tensor | None = None) -> torch.Tensor:
    """Attention weights from ``scores`` along ``dim`` by ``mapping``; ``mask`` (True = never attend).

    A row whose keys are all masked gets all-zero weights. Softmax keeps the scores' dtype (as
    before this option existed); the sparse mappings compute and return float32.

    Example:
        >>> s = torch.tensor([[1.0, 0.9, -3.0], [0.0, 0.0, 0.0]])
        >>> [round(x, 4) for x in attention_weights(s, "sparsemax")[0].tolist()]
        [0.55, 0.45, 0.0]
        >>> mask = torch.tensor([[False, True, False], [True, True, True]])
        >>> attention_weights(s, "entmax15", mask=mask).round(decimals=4).tolist()
        [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    """
    if mapping == "softmax":
        if mask is None:
            return torch.softmax(scores, dim=dim)
        return torch.softmax(scores.masked_fill(mask, float("-inf")), dim=dim).nan_to_num(0.0)
    fn = {"sparsemax": sparsemax, "entmax15": entmax15}.get(mapping)
    if fn is None:
        check_attention_map(mapping, "mapping")
    if mask is None:
        return fn(scores, dim=dim)
    # A finite fill (not -inf, whose arithmetic in the threshold would give NaN): any score more than
    # the row's range below the others lies outside the support of both mappings.
    scores = scores.float()
    low = scores.detach().masked_fill(mask, float("inf")).amin(dim, keepdim=True).nan_to_num(0.0, posinf=0.0)
    filled = scores.masked_fill(mask, 0.0) + mask * (low - 1e4)
    return fn(filled, dim=dim).masked_fill(mask, 0.0)
