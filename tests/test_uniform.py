"""MAAC's uniform-attention control: variants ``c-uniform`` and ``ac-uniform``."""

from __future__ import annotations

import pytest
import torch

from torchrl_actor_attn import (
    ActorAttentionNet,
    AttentionCriticNet,
    make_critic,
    make_policy,
    make_simple_spread_env,
)
from torchrl_actor_attn.training import TrainConfig, Trainer


@pytest.mark.parametrize("n", [3, 5])
def test_uniform_attention_is_one_over_n_minus_one_and_keeps_the_parameters(n):
    obs, act = torch.randn(7, n, 10), torch.randint(5, (7, n))
    eye = torch.eye(n, dtype=torch.bool)
    for uniform_net, net in (
        (ActorAttentionNet(n, 10, 5, hidden=16, uniform=True), ActorAttentionNet(n, 10, 5, hidden=16)),
        (AttentionCriticNet(n, 10, 5, hidden=16, n_heads=2, uniform=True), AttentionCriticNet(n, 10, 5, hidden=16, n_heads=2)),
    ):
        net.load_state_dict(uniform_net.state_dict())  # the same parameters, name for name
        args = (obs,) if isinstance(net, ActorAttentionNet) else (obs, act)
        out_u, out = uniform_net(*args), net(*args)
        att = out_u[1] if out_u[1].dim() == 3 else out_u[1].movedim(-2, 1)  # critic: [B, N, H, N] -> [B, H, N, N]
        expected = torch.full((n, n), 1.0 / (n - 1)).masked_fill(eye, 0.0)
        assert torch.allclose(att, expected.expand_as(att), atol=1e-7)
        assert not torch.allclose(out_u[1], out[1])  # the trained-attention twin attends differently
        out_u[0].sum().backward()  # the same graph: every parameter gets a gradient (zero for the query)
        assert all(p.grad is not None for p in uniform_net.parameters())


@pytest.mark.parametrize("variant, twin", [("c-uniform", "c-head"), ("ac-uniform", "ac-head")])
def test_uniform_variants_have_the_same_parameters_as_their_twin(variant, twin):
    env = make_simple_spread_env(seed=0)
    for make in (make_policy, make_critic):
        a, b = make(env, variant, hidden=16), make(env, twin, hidden=16)
        assert [(k, v.shape) for k, v in a.state_dict().items()] == [(k, v.shape) for k, v in b.state_dict().items()]


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("variant", ["c-uniform", "ac-uniform"])
def test_uniform_variants_train(variant, tmp_path):
    cfg = TrainConfig(variant=variant, episodes=24, num_envs=2, max_cycles=5, steps_per_update=10, hidden=8, n_heads=2,
                      batch_size=16, eval_every=12, eval_episodes=1, image_every=0, log_every=4, progress=False,
                      run_dir=str(tmp_path / "run"))
    summary = Trainer(cfg).run()
    assert summary["episodes"] == 24 and summary["updates"] > 0
