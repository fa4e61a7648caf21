"""The shared gradient step (MAACUpdater) and TensorBoard logger of training/: what the Trainer and
the example script both run."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode

from torchrl_actor_attn.training import (
    MAACUpdater,
    RewardNormalizer,
    TensorboardLogger,
    TrainConfig,
    Trainer,
    bfloat16_gemms_in_float32,
    build_components,
    components,
    has_fast_bfloat16,
    make_maac_updater,
)
from torchrl_actor_attn.training.bfloat16 import (
    _KERNELS,
    bfloat16_gemms_in_float32_active,
    resolve_precision,
)

CFG = dict(episodes=8, batch_size=64, num_envs=1, hidden=16, eval_every=0, progress=False)


def _batch(n: int = 64, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    zeros = torch.zeros(n, 3, 1, dtype=torch.bool)
    return TensorDict({
        ("agent", "observation"): torch.randn(n, 3, 18, generator=g),
        ("agent", "action"): torch.randint(5, (n, 3), generator=g),
        ("next", "agent", "observation"): torch.randn(n, 3, 18, generator=g),
        ("next", "agent", "reward"): torch.randn(n, 3, 1, generator=g) - 2.0,
        ("next", "agent", "done"): zeros, ("next", "agent", "terminated"): zeros,
        ("next", "done"): zeros[:, 0], ("next", "terminated"): zeros[:, 0],
    }, [n])


def _updater(**kwargs):
    torch.manual_seed(0)
    _, _, _, loss, target = build_components(TrainConfig(**CFG))
    return MAACUpdater(loss, target, n_agents=3, **kwargs)


def test_trainer_update_is_the_updater_built_by_hand(tmp_path):
    """The example builds MAACUpdater from keyword arguments, the Trainer from its config: same seed,
    same batches -> bit-identical losses and weights."""
    cfg = TrainConfig(**CFG, run_dir=str(tmp_path / "run"))
    trainer = Trainer(cfg)
    torch.manual_seed(cfg.seed)
    _, _, _, loss, target = build_components(cfg)
    norm = RewardNormalizer(3)
    by_hand = MAACUpdater(
        loss, target, n_agents=3, lr_actor=cfg.lr_actor, lr_critic=cfg.lr_critic,
        critic_weight_decay=cfg.critic_weight_decay, lr_alpha=cfg.lr_alpha, actor_grad_clip=cfg.actor_grad_clip,
        critic_grad_clip=cfg.critic_grad_clip, reward_norm=norm, precision=resolve_precision(cfg.precision),
    )
    for r in (trainer.reward_norm, norm):
        r.update(_batch(seed=9)["next", "agent", "reward"])
    for i in range(3):
        torch.manual_seed(100 + i)
        a = trainer.update(_batch(seed=i))
        torch.manual_seed(100 + i)
        b = by_hand.step(_batch(seed=i))
        for key in ("loss_qvalue", "loss_actor", "loss_alpha", "critic_grad_norm", "actor_grad_norm"):
            assert torch.equal(a[key], b[key]), key
    assert trainer.updates == 3
    for (k, x), (_, y) in zip(trainer.loss.state_dict().items(), loss.state_dict().items()):
        assert torch.equal(x, y), k
    # the Trainer's names are the updater's objects
    assert trainer.critic_optim is trainer.maac_updater.critic_optim
    assert trainer.alpha_optim is trainer.maac_updater.alpha_optim
    assert trainer.maac_updater.reward_norm is trainer.reward_norm


def test_make_maac_updater_follows_the_config():
    torch.manual_seed(0)
    cfg = TrainConfig(**CFG, learn_alpha=False, normalize_rewards=False, critic_grad_clip=7.0, precision="bfloat16")
    _, _, _, loss, target = build_components(cfg)
    up = make_maac_updater(cfg, loss, target, RewardNormalizer(3))
    assert up.alpha_optim is None and up.reward_norm is None
    assert up.critic_grad_clip == 7.0 and up.precision == "bfloat16"
    assert make_maac_updater(TrainConfig(**CFG), loss, target).critic_grad_clip == 30.0  # MAAC: 10 * N


def test_fixed_alpha_is_not_trained():
    up = _updater(lr_alpha=None)
    before = up.loss.log_alpha.detach().clone()
    up.step(_batch())
    assert up.alpha_optim is None and up.state_dict()["alpha_optim"] is None
    assert torch.equal(up.loss.log_alpha, before)
    learned = _updater(lr_alpha=1e-2)
    learned.step(_batch())
    assert not torch.equal(learned.loss.log_alpha, before)


def test_gradients_are_clipped_and_norms_reported_before_clipping():
    up = _updater(critic_grad_clip=1e-4, actor_grad_clip=1e-5)
    out = up.step(_batch())
    critic = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in up.critic_params if p.grad is not None]))
    assert out["critic_grad_norm"] > 1e-4 and critic <= 1e-4 * 1.001
    assert out["actor_grad_norm"] > 1e-5
    # every agent's own gradient (stacked parameters, row i) is clipped separately
    stacked = [p for p in up.actor_params if p.grad is not None and getattr(p, "per_agent", False)]
    assert stacked  # the ac-head actor has no shared parameters
    per_agent = sum(p.grad.pow(2).reshape(3, -1).sum(-1) for p in stacked)
    assert (per_agent.sqrt() <= 1e-5 * 1.001).all()


def test_rewards_are_standardised_in_the_batch_only():
    norm = RewardNormalizer(3)
    stored = _batch(seed=5)["next", "agent", "reward"]
    norm.update(stored)
    up = _updater(reward_norm=norm)
    batch = _batch(seed=5)
    up.step(batch)
    r = batch["next", "agent", "reward"]
    torch.testing.assert_close(r.mean(0), torch.zeros(3, 1), atol=1e-5, rtol=0)
    torch.testing.assert_close(r.std(0, unbiased=False), torch.ones(3, 1), atol=1e-4, rtol=0)
    assert norm.count == 64  # stepping does not add to the statistics


def test_state_dict_round_trip():
    up = _updater()
    up.step(_batch())
    fresh = _updater()
    fresh.load_state_dict(up.state_dict())
    for name in ("critic_optim", "actor_optim", "alpha_optim"):
        a, b = up.state_dict()[name]["state"], fresh.state_dict()[name]["state"]
        assert a.keys() == b.keys()
        for k in a:
            for field, v in a[k].items():
                assert torch.equal(v, b[k][field]), (name, k, field)


@pytest.mark.parametrize(("kwargs", "error", "message"), [
    ({"lr_actor": 0.0}, ValueError, "lr_actor must be a finite number > 0, got 0.0"),
    ({"lr_critic": "1e-3"}, TypeError, "lr_critic must be a number"),
    ({"critic_weight_decay": -1.0}, ValueError, "critic_weight_decay must be a finite number >= 0"),
    ({"critic_grad_clip": float("inf")}, ValueError, "critic_grad_clip must be a finite number > 0"),
    ({"precision": "float16"}, ValueError, "precision must be one of float32, bfloat16"),
    ({"n_agents": 0}, ValueError, "n_agents must be an int >= 1, got 0"),
    ({"reward_norm": "yes"}, TypeError, "reward_norm must be a RewardNormalizer"),
])
def test_bad_arguments_are_named(kwargs, error, message):
    torch.manual_seed(0)
    _, _, _, loss, target = build_components(TrainConfig(**CFG))
    with pytest.raises(error, match=re.escape(message)):
        MAACUpdater(loss, target, **{"n_agents": 3, **kwargs})


def test_wrong_loss_batch_or_target_updater_is_named():
    with pytest.raises(TypeError, match="loss must be a SAC-family TorchRL loss"):
        MAACUpdater(torch.nn.Linear(2, 2), None, n_agents=3)
    up = _updater()
    with pytest.raises(TypeError, match="target_updater must have a step"):
        MAACUpdater(up.loss, object(), n_agents=3)
    with pytest.raises(TypeError, match="batch must be a TensorDict, got dict"):
        up.step({"agent": 1})


def test_tensorboard_logger_bad_purge_step(tmp_path):
    with pytest.raises(ValueError, match="purge_step must be an int >= 0, got -1"):
        TensorboardLogger(exp_name="tb", log_dir=str(tmp_path), purge_step=-1)
    assert not any(tmp_path.iterdir())


def test_fused_soft_update_is_bit_identical_to_torchrl_soft_update():
    """FusedSoftUpdate (the Trainer's) moves the target parameters exactly as TorchRL's SoftUpdate."""
    from torchrl.objectives import SoftUpdate

    from torchrl_actor_attn.training import TrainConfig
    from torchrl_actor_attn.training.components import FusedSoftUpdate, build_components

    config = TrainConfig(hidden=8, n_heads=2, tau=0.05)
    (_, _, _, fused_loss, fused), (_, _, _, ref_loss, ref) = (build_components(config) for _ in range(2))
    assert isinstance(fused, FusedSoftUpdate) and type(ref) is FusedSoftUpdate
    ref = SoftUpdate(ref_loss, tau=0.05)  # re-initialised: targets = sources again
    ref_loss.load_state_dict(fused_loss.state_dict())
    torch.manual_seed(0)
    for step in range(3):
        for loss in (fused_loss, ref_loss):  # the same perturbation of the online parameters
            torch.manual_seed(step)
            with torch.no_grad():
                for p in loss.qvalue_network_params.values(True, True):
                    p.add_(torch.randn_like(p))
        fused.step()
        ref.step()
    targets = {k: v for k, v in fused_loss.state_dict().items() if k.startswith("target_qvalue_network_params")}
    assert targets and all(torch.equal(v, ref_loss.state_dict()[k]) for k, v in targets.items())
    assert any(not torch.equal(v, fused_loss.state_dict()[k.removeprefix("target_")]) for k, v in targets.items())
    fused_loss.load_state_dict(ref_loss.state_dict())  # in place: the cached lists still point at the parameters
    fused.step()
    ref.step()
    assert all(torch.equal(fused_loss.state_dict()[k], ref_loss.state_dict()[k]) for k in targets)


def _bfloat16_updater(monkeypatch, capability):
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    return _updater(precision="bfloat16")


@pytest.mark.parametrize(("capability", "in_float32"), [("AVX2", True), ("DEFAULT", True), ("AVX512", False)])
def test_the_updater_computes_bfloat16_products_in_float32_only_without_bfloat16_hardware(
    monkeypatch, recwarn, capability, in_float32
):
    # Seen on an AVX2-only AMD EPYC: bfloat16 autocast's fallback products made training 0.13x float32's speed.
    updater = _bfloat16_updater(monkeypatch, capability)
    assert has_fast_bfloat16("cpu") is not in_float32
    assert updater.bfloat16_gemms_in_float32 is in_float32
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]  # nothing to warn about on a CPU
    seen = []

    def spy():
        seen.append(True)
        return bfloat16_gemms_in_float32()

    monkeypatch.setattr(components, "bfloat16_gemms_in_float32", spy)
    updater.step(_batch())
    assert seen == ([True] if in_float32 else [])
    assert not bfloat16_gemms_in_float32_active()


def test_an_update_with_float32_products_matches_the_native_bfloat16_update(monkeypatch):
    """Same weights, same batch, same sampled actions: the losses and the updated weights agree to
    bfloat16 noise (the products differ only by accumulation order)."""
    native = _bfloat16_updater(monkeypatch, "AVX512")
    emulated = _bfloat16_updater(monkeypatch, "AVX2")
    assert (native.bfloat16_gemms_in_float32, emulated.bfloat16_gemms_in_float32) == (False, True)
    emulated.loss.load_state_dict(native.loss.state_dict())
    outs = []
    for updater in (native, emulated):
        torch.manual_seed(5)
        outs.append(updater.step(_batch(seed=3)))
    for key in ("loss_qvalue", "loss_actor", "critic_grad_norm", "actor_grad_norm"):
        torch.testing.assert_close(outs[1][key], outs[0][key], rtol=2e-2, atol=1e-3, msg=key)
    for (name, p), q in zip(native.loss.named_parameters(), emulated.loss.parameters()):
        torch.testing.assert_close(q, p, rtol=0, atol=5e-5, msg=name)  # after one Adam step of lr 1e-3


def test_every_bfloat16_product_of_an_update_is_one_the_float32_products_replace(monkeypatch):
    """Forward and backward of a native bfloat16 update: each matrix-product op with bfloat16
    operands is in _KERNELS (an op outside it would still run the slow fallback kernel)."""
    updater = _bfloat16_updater(monkeypatch, "AVX512")
    families = {"mm", "bmm", "addmm", "baddbmm", "addbmm", "mv", "addmv", "dot", "vdot", "matmul",
                "_addmm_activation", "linear", "convolution", "_int_mm"}
    seen = set()

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            name = func.__name__.split(".")[0]
            if name in families and any(isinstance(a, torch.Tensor) and a.dtype == torch.bfloat16 for a in args):
                seen.add(name)
            return func(*args, **(kwargs or {}))

    with Record():
        updater.step(_batch())
    assert {"bmm", "baddbmm", "addmm", "mm"} <= seen  # the record sees the products at all
    assert seen <= set(_KERNELS)
