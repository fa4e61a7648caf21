"""Input checks shared by the TensorDict modules: clear errors instead of deep torch traces."""

from __future__ import annotations

import math
import numbers

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey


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
    """Require ``x`` to be a float tensor shaped ``[*batch, n_agents, features]``."""
    if not isinstance(x, torch.Tensor):
        raise TypeError(f"{name} must be a tensor, got {type(x).__name__}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got dtype {x.dtype}")
    if x.dim() < 2 or x.shape[-2] != n_agents or x.shape[-1] != features:
        raise ValueError(
            f"{name} must have shape [*batch, n_agents={n_agents}, {features}], got {tuple(x.shape)}"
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


class ArgumentTypeError(TypeError, ValueError):
    """An argument of the wrong type. A ``TypeError`` that is also a ``ValueError``, so that code
    written against either of the two exceptions the package used to raise still catches it."""


def check_int(value, name: str, low: int | None = None, high: int | None = None, *, why: str = "") -> int:
    """``value`` as an int, or a clear error: :class:`ArgumentTypeError` if it is not an int (bools
    are not), ``ValueError`` if it lies outside ``[low, high]``. Every argument check of the package
    uses it, so the same mistake gets the same exception and message everywhere:
    ``"<name> must be an int <bounds>[ (<why>)], got <value>"``.

    Example:
        >>> check_int(3, "n_agents", 2, 10)
        3
        >>> check_int(0, "episodes", 1)
        Traceback (most recent call last):
        ...
        ValueError: episodes must be an int >= 1, got 0
        >>> check_int("3", "seed", 0)
        Traceback (most recent call last):
        ...
        torchrl_actor_attn._validation.ArgumentTypeError: seed must be an int >= 0, got '3' (str)
    """
    if low is not None and high is not None:
        bounds = f" in [{low}, {high}]"
    else:
        bounds = f" >= {low}" if low is not None else (f" <= {high}" if high is not None else "")
    expected = f"{name} must be an int{bounds}{f' ({why})' if why else ''}"
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ArgumentTypeError(f"{expected}, got {value!r} ({type(value).__name__})")
    value = int(value)
    if (low is not None and value < low) or (high is not None and value > high):
        raise ValueError(f"{expected}, got {value}")
    return value


def check_positive(value, name: str) -> float:
    """``value`` as a float, or a clear error: :class:`ArgumentTypeError` if it is not a real number,
    ``ValueError`` if it is not finite and > 0.

    Example:
        >>> check_positive(0.5, "dt")
        0.5
        >>> check_positive(-1, "dt")
        Traceback (most recent call last):
        ...
        ValueError: dt must be a finite number > 0, got -1
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ArgumentTypeError(f"{name} must be a number, got {value!r} ({type(value).__name__})")
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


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
