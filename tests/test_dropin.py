"""Drop-in proof: the modules train inside a stock TorchRL pipeline (collector, buffer, loss, updater)."""

from __future__ import annotations

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import MultiAgentMLP
from torchrl.objectives import DiscreteSACLoss, SoftUpdate

from torchrl_actor_attn import MAACLoss, make_critic, make_policy, make_simple_spread_env

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

FRAMES_PER_BATCH, TOTAL_FRAMES, UPDATES_PER_BATCH, BATCH = 100, 500, 2, 64


def _train(env, policy, loss) -> list[dict[str, float]]:
    """Collect with a TorchRL Collector, store in a replay buffer, step the loss and SoftUpdate."""
    updater = SoftUpdate(loss, tau=0.05)
    optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(TOTAL_FRAMES), batch_size=BATCH)
    collector = Collector(env, policy, frames_per_batch=FRAMES_PER_BATCH, total_frames=TOTAL_FRAMES)
    logs = []
    try:
        for data in collector:
            assert data.numel() == FRAMES_PER_BATCH
            att = data[env.group, "actor_attention"]  # the explanation comes with every step
            torch.testing.assert_close(att.sum(-1), torch.ones(att.shape[:-1]))
            buffer.extend(data.reshape(-1))
            for _ in range(UPDATES_PER_BATCH):
                out = loss(buffer.sample())
                total = out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]
                optim.zero_grad()
                total.backward()
                optim.step()
                updater.step()
                logs.append({k: float(v) for k, v in out.items() if k.startswith("loss_")})
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert len(buffer) == TOTAL_FRAMES
    return logs


def _snapshot(loss):
    snap = {
        "actor": loss.actor_network_params.detach().clone(),
        "critic": loss.qvalue_network_params.detach().clone(),
        "target_critic": loss.target_qvalue_network_params.detach().clone(),
    }
    if "target_actor_network_params" in loss._modules:  # MAACLoss(delay_actor=True)
        snap["target_actor"] = loss.target_actor_network_params.detach().clone()
    return snap


def _assert_trained(logs, before, loss):
    assert len(logs) == (TOTAL_FRAMES // FRAMES_PER_BATCH) * UPDATES_PER_BATCH
    for log in logs:
        for key, value in log.items():
            assert torch.isfinite(torch.tensor(value)), f"{key} = {value}"
    after = _snapshot(loss)
    for name in before:
        changed = [
            k for k, v in before[name].items(True, True)
            if v.is_floating_point() and not torch.equal(v, after[name][k])
        ]
        assert changed, f"no {name} parameter changed"
    # The ActorAttention parameters (encoder, attention head, policy net) all trained.
    for key, value in before["actor"].items(True, True):
        assert not torch.equal(value, after["actor"][key]), f"actor parameter {key} did not change"


def test_actor_attention_with_stock_discrete_sac_and_multiagent_mlp_critic():
    env = make_simple_spread_env(seed=0)
    group = env.group
    policy = make_policy(env, "ac-head", hidden=32)
    n_agents = env.n_agents
    obs_dim = env.observation_spec[group, "observation"].shape[-1]
    critic = TensorDictModule(
        MultiAgentMLP(
            n_agent_inputs=obs_dim, n_agent_outputs=5, n_agents=n_agents, centralized=True,
            share_params=False, depth=2, num_cells=32,
        ),
        in_keys=[(group, "observation")],
        out_keys=[(group, "action_value")],
    )
    loss = DiscreteSACLoss(policy, critic, action_space="categorical", num_actions=5)
    loss.set_keys(
        action=(group, "action"), action_value=(group, "action_value"), reward=(group, "reward"),
        done=(group, "done"), terminated=(group, "terminated"),
    )
    before = _snapshot(loss)
    policy_before = [p.detach().clone() for p in policy.parameters()]
    logs = _train(env, policy, loss)
    _assert_trained(logs, before, loss)
    # The loss trains the policy module in place, so the collector acts with the trained policy.
    assert all(not torch.equal(a, b) for a, b in zip(policy_before, policy.parameters()))


def test_actor_attention_with_attention_critic_and_maac_loss():
    env = make_simple_spread_env(seed=0)
    policy = make_policy(env, "ac-head", hidden=32)
    critic = make_critic(env, "ac-head", hidden=32, n_heads=4)
    loss = MAACLoss(policy, critic)
    before = _snapshot(loss)
    assert "target_actor" in before
    logs = _train(env, policy, loss)
    _assert_trained(logs, before, loss)
