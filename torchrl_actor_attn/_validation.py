"""Input checks shared by the TensorDict modules: clear errors instead of deep torch traces.

The checks of plain Python arguments (:func:`check_int`, :func:`check_positive`, seeds, output
paths) live in the torch-free :mod:`._checks` (so that ``actor-attn --help`` and a bad flag answer
without importing torch) and are re-exported here: import them from this module.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from ._checks import (  # noqa: F401 (re-exported: the package imports every check from here)
    MAX_EPISODES,
    MAX_SEED,
    ArgumentTypeError,
    check_finite,
    check_int,
    check_output_dir,
    check_output_file,
    check_positive,
    check_seed,
)


def get_entry(tensordict: TensorDictBase, key: NestedKey, owner: str) -> torch.Tensor:
    """Read ``key`` or raise a ``ValueError`` naming the key and what the tensordict holds."""
    if not isinstance(tensordict, TensorDictBase):
        raise TypeError(f"{owner} expects a TensorDict, got {type(tensordict).__name__}")
    value = tensordict.get(key, None)
    if value is None:
        present = sorted(str(k) for k in tensordict.keys(include_nested=True, leaves_only=True))
        raise ValueError(f"{owner}: missing input key {key!r}; the tensordict holds {present}")
    return value


def check_agent_features(x: torch.Tensor, name: str, n_agents: int, features: int) -> None:
    """Require ``x`` to be a finite float tensor shaped ``[*batch, n_agents, features]``.

    Example:
        >>> x = torch.zeros(4, 3, 2)
        >>> check_agent_features(x, "observation", 3, 2)
        >>> x[1, 2, 0] = float("nan")
        >>> check_agent_features(x, "observation", 3, 2)
        Traceback (most recent call last):
        ...
        ValueError: observation of agent 2 is not finite (NaN or inf in 1 of 24 values)
    """
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if x.dim() < 2 or x.shape[-2] != n_agents or x.shape[-1] != features:
        raise ValueError(
            f"{name} must have shape [*batch, n_agents={n_agents}, {features}], got {tuple(x.shape)}"
        )
    check_finite_per_agent(x, name, agent_dim=-2)


def check_finite_per_agent(x: torch.Tensor, name: str, agent_dim: int = -2) -> None:
    """Raise a ``ValueError`` naming the agent(s) whose entries of ``x`` hold a NaN or an inf.

    Non-finite inputs would not fail on their own: softmax over a NaN key gives NaN attention for
    every agent that attends to it, and arg-max of NaN logits is action 0. The common case costs
    one reduction and one sync: the sum of ``x`` is finite only if every entry is (a NaN or an inf
    survives any sum), and is ~15x cheaper than ``isfinite(x).all()`` on a 1024-transition batch,
    which runs only when the sum is not finite (an overflow of finite values passes it); which
    agent is bad is computed only on failure. Skipped for a vmap-batched tensor
    (``DiscreteSACLoss`` runs its critics under ``torch.vmap``, where a data-dependent ``bool``
    cannot be taken), as :func:`check_agent_actions` does.

    Example:
        >>> check_finite_per_agent(torch.tensor([[0.0, float("inf")], [1.0, float("nan")]]), "x", 0)
        Traceback (most recent call last):
        ...
        ValueError: x of agents 0, 1 is not finite (NaN or inf in 2 of 4 values)
    """
    if torch._C._functorch.is_batchedtensor(x) or bool(x.detach().sum().isfinite()):
        return
    if bool(torch.isfinite(x).all()):
        return  # finite values whose sum overflowed
    bad = ~torch.isfinite(x.detach())
    per_agent = bad.movedim(agent_dim, 0).flatten(1).any(1)
    agents = per_agent.nonzero().flatten().tolist()
    who = f"agent {agents[0]}" if len(agents) == 1 else "agents " + ", ".join(map(str, agents))
    raise ValueError(
        f"{name} of {who} is not finite (NaN or inf in {int(bad.sum())} of {x.numel()} values)"
    )


def check_agent_actions(a: torch.Tensor, name: str, n_agents: int, n_actions: int) -> torch.Tensor:
    """Require integer action indices ``[*batch, n_agents]`` (or ``[..., n_agents, 1]``) in range.

    Returns the actions shaped ``[*batch, n_agents]``.
    """
    if not isinstance(a, torch.Tensor):
        raise TypeError(f"{name} must be a tensor, got {type(a).__name__}")
    if a.is_floating_point() or a.dtype == torch.bool:
        raise TypeError(
            f"{name} must hold integer action indices in [0, {n_actions}), got dtype {a.dtype} "
            "(one-hot or float actions are not accepted)"
        )
    if a.dim() >= 2 and a.shape[-1] == 1 and a.shape[-2] == n_agents:
        a = a.squeeze(-1)
    if a.dim() < 1 or a.shape[-1] != n_agents:
        raise ValueError(f"{name} must have shape [*batch, n_agents={n_agents}], got {tuple(a.shape)}")
    # Under torch.vmap over the data (e.g. per-sample gradients) the range check would turn a
    # batched tensor into Python ints, which vmap refuses: skip it there. No public predicate
    # exists; tests/test_private_internals.py checks this private one.
    if not torch._C._functorch.is_batchedtensor(a) and a.numel():
        # One pass over the data and one sync (cheaper than two comparisons and two .any()).
        low, high = (int(v) for v in torch.aminmax(a))
        if low < 0 or high >= n_actions:
            raise ValueError(f"{name} holds indices outside [0, {n_actions}): min {low}, max {high}")
    return a


def check_n_agents(n_agents: int) -> None:
    check_int(n_agents, "n_agents", 2, why="attention needs other agents")


def check_positive_int(value: int, name: str) -> None:
    check_int(value, name, 1)


class CheckedModule(TensorDictModule):
    """A ``TensorDictModule`` that names a missing input key (``ValueError``) before its network runs."""

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        for key in self.in_keys:
            get_entry(tensordict, key, type(self).__name__)
        return super().forward(tensordict, *args, **kwargs)

    def _write_to_tensordict(self, tensordict, tensors, tensordict_out=None, out_keys=None):
        # Overrides a private TensorDictModule hook (tests/test_private_internals.py checks that it
        # is still called and gives the stock result). The stock one passes every output through
        # TensorDict.from_any, whose fall-through type checks end in an importlib lookup (for pandas)
        # per tensor: 13 per MAAC update, 2 per env step; for a plain tensor from_any is the identity.
        # Measured on a shared 2-core machine: the stock path made a batch-1 policy step about a
        # fifth slower. Plain tensors written in place need none of it.
        out_keys = self.out_keys_source if out_keys is None else out_keys
        if (tensordict_out is not None or self.inplace is not True or len(out_keys) != len(tensors)
                or not all(isinstance(t, torch.Tensor) for t in tensors)):
            return super()._write_to_tensordict(tensordict, tensors, tensordict_out, out_keys)
        for key, tensor in zip(out_keys, tensors):
            if key != "_":
                tensordict.set(key, tensor)
        return tensordict
