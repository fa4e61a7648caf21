"""Assertions shared by the env test files."""

import torch
from tensordict import TensorDictBase


def assert_identical(a: TensorDictBase, b: TensorDictBase) -> None:
    """Same structure, batch sizes, devices, dtypes and bit-identical values at every leaf."""
    assert a.batch_size == b.batch_size
    assert a.device == b.device
    assert set(a.keys(True)) == set(b.keys(True))
    for key in a.keys(True):
        x, y = a.get(key), b.get(key)
        if isinstance(x, TensorDictBase):
            assert isinstance(y, TensorDictBase), key
            assert x.batch_size == y.batch_size and x.device == y.device, key
            continue
        assert x.dtype == y.dtype and x.shape == y.shape and x.device == y.device, key
        if x.dtype == torch.float32:  # bit patterns: also tells -0.0 from 0.0
            x, y = x.view(torch.int32), y.view(torch.int32)
        assert torch.equal(x, y), key
