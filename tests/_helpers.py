"""Helpers shared by the env test files: the stock wrapper, a replay policy, bit-identity."""

import torch
from mpe2 import simple_spread_v3
from tensordict import TensorDictBase
from torchrl.envs import PettingZooWrapper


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


def stock_env(
    n_agents: int, max_cycles: int, seed: int, device="cpu", **kwargs
) -> PettingZooWrapper:
    """The plain TorchRL wrapper, built and seeded the way make_simple_spread_env does."""
    env = PettingZooWrapper(
        simple_spread_v3.parallel_env(
            N=n_agents, max_cycles=max_cycles, continuous_actions=False, **kwargs
        ),
        use_mask=False,
        categorical_actions=True,
        device=device,
    )
    env.set_seed(seed)
    return env


def replay_policy(actions: torch.Tensor, group: str = "agent"):
    """A policy that plays a pre-drawn action sequence, one row (``[E, N]`` or ``[N]``) per call."""
    rows = iter(actions)

    def policy(td):
        td.set((group, "action"), next(rows).clone())
        return td

    return policy
