"""The private torch / tensordict internals the package relies on still behave as relied on.

Two are kept: ``CheckedModule._write_to_tensordict`` overrides a private ``TensorDictModule`` hook
(it skips ``TensorDict.from_any``, which made batch-1 policy steps measurably slower), and
``torch._C._functorch.is_batchedtensor`` lets the critics' action range check step aside under
``torch.vmap`` over the data (without it vmap refuses the check). An upgrade that changes either
fails here, by name, rather than silently falling back to the slow path or breaking vmap.

A third: ``torch.library.Library._destroy`` (``training/bfloat16.py``), which takes the float32-products
kernels off ``aten::mm`` and friends when the context exits, so that the native kernels are back.
"""

from __future__ import annotations

import inspect

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torch import nn

from torchrl_actor_attn import (
    ActorAttention,
    AttentionCritic,
    AttentionCriticNet,
    CentralisedMLPCriticNet,
    MLPCritic,
)
from torchrl_actor_attn._validation import CheckedModule

N, OBS, A = 3, 18, 5


def _stock_write(self, tensordict, tensors, tensordict_out=None, out_keys=None):
    return TensorDictModule._write_to_tensordict(self, tensordict, tensors, tensordict_out, out_keys)


def _input(batch=4):
    return TensorDict(
        {("agent", "observation"): torch.randn(batch, N, OBS), ("agent", "action"): torch.randint(A, (batch, N))},
        [batch],
    )


MODULES = {
    "actor": lambda: ActorAttention(N, OBS, A, hidden=8),
    "attention_critic": lambda: AttentionCritic(N, OBS, A, hidden=8, n_heads=2),
    "mlp_critic": lambda: MLPCritic(N, OBS, A, hidden=8),
}


def test_write_hook_has_the_overridden_signature():
    params = list(inspect.signature(TensorDictModule._write_to_tensordict).parameters)
    assert params == ["self", "tensordict", "tensors", "tensordict_out", "out_keys"], (
        "tensordict changed TensorDictModule._write_to_tensordict: update CheckedModule's override"
    )


def test_forward_goes_through_the_write_hook(monkeypatch):
    calls = []
    original = CheckedModule._write_to_tensordict

    def spy(self, *args, **kwargs):
        calls.append(args)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(CheckedModule, "_write_to_tensordict", spy)
    actor = MODULES["actor"]()
    actor(_input())
    assert len(calls) == 1, "TensorDictModule.forward no longer calls _write_to_tensordict: the override is dead code"
    # The attributes the override reads.
    assert actor.inplace is True and list(actor.out_keys_source) == list(actor.out_keys)


def test_from_any_is_the_identity_on_plain_tensors():
    """Skipping from_any is only equivalent while it returns a plain tensor unchanged."""
    t = torch.randn(3)
    assert TensorDict.from_any(t) is t


@pytest.mark.parametrize("name", list(MODULES))
def test_fast_write_skips_from_any_and_gives_the_stock_result(monkeypatch, name):
    module = MODULES[name]()
    td = _input()
    with monkeypatch.context() as m:
        m.setattr(CheckedModule, "_write_to_tensordict", _stock_write)
        expected = module(td.clone())
    with monkeypatch.context() as m:
        def refuse(*args, **kwargs):
            raise AssertionError("the fast path called TensorDict.from_any")

        m.setattr(TensorDict, "from_any", refuse)
        fast = module(td.clone())
    assert sorted(fast.keys(True, True)) == sorted(expected.keys(True, True))
    for key in expected.keys(True, True):
        assert type(fast[key]) is type(expected[key])
        torch.testing.assert_close(fast[key], expected[key], msg=str(key))


def test_write_hook_falls_back_to_the_stock_path():
    """Not in place, or an explicit tensordict_out: the stock behaviour (new tensordict / that one)."""
    module = CheckedModule(nn.Linear(OBS, 2), in_keys=[("agent", "observation")], out_keys=["y"], inplace=False)
    td = _input()
    out = module(td)
    assert out is not td and "y" in out.keys() and "y" not in td.keys()
    inplace = CheckedModule(nn.Linear(OBS, 2), in_keys=[("agent", "observation")], out_keys=["y"])
    target = TensorDict(batch_size=[4])
    assert inplace(td, tensordict_out=target) is target and "y" in target.keys() and "y" not in td.keys()


def test_is_batchedtensor_tells_vmapped_tensors_apart():
    is_batched = torch._C._functorch.is_batchedtensor
    x = torch.zeros(4, N, dtype=torch.long)
    assert is_batched(x) is False
    seen = []
    torch.vmap(lambda a: seen.append(is_batched(a)) or a.float().sum())(x)
    assert seen == [True]


@pytest.mark.parametrize("make_net", [
    lambda: AttentionCriticNet(N, OBS, A, hidden=8, n_heads=2),
    lambda: CentralisedMLPCriticNet(N, OBS, A, hidden=8),
])
def test_critics_run_under_vmap_over_the_data_and_still_check_ranges(make_net):
    net = make_net()
    obs, act = torch.randn(2, 5, N, OBS), torch.randint(A, (2, 5, N))

    def q(o, a):
        out = net(o, a)
        return out[0] if isinstance(out, tuple) else out

    torch.testing.assert_close(torch.vmap(q)(obs, act), q(obs, act))
    with pytest.raises(ValueError, match="outside"):
        q(obs, act + A)


def _cpu_kernels(op: str) -> list[str]:
    return [line for line in torch._C._dispatch_dump(op).splitlines() if line.startswith("CPU")]


def test_float32_products_register_python_cpu_kernels_and_take_them_off_again():
    from torchrl_actor_attn.training.bfloat16 import _KERNELS, bfloat16_gemms_in_float32

    ops = [f"aten::{name}" for name in _KERNELS]
    native = {op: _cpu_kernels(op) for op in ops}
    assert all(len(k) == 1 for k in native.values())
    with bfloat16_gemms_in_float32():
        for op in ops:  # ours first, the native kernel kept behind it (inactive)
            active, *inactive = _cpu_kernels(op)
            assert "training/bfloat16.py" in active, active
            assert inactive and "(inactive)" in inactive[-1] and "RegisterCPU" in inactive[-1]
    assert {op: _cpu_kernels(op) for op in ops} == native


def test_serial_env_keeps_its_sub_envs_in_envs():
    """The trainer reads a SerialEnv's sub-envs (``_envs``) for their spawn-RNG states (exact resume)."""
    import functools

    from torchrl.envs import SerialEnv

    from torchrl_actor_attn.envs import make_env
    from torchrl_actor_attn.training.trainer import _sub_envs

    env = SerialEnv(2, functools.partial(make_env, "simple_tag"))
    env.reset()
    subs = _sub_envs(env)
    assert len(subs) == 2 and all(hasattr(e, "spawn_rng_state") for e in subs), "SerialEnv changed _envs"
