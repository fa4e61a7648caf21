"""Actor, critics and loss across agent groups: heterogeneous widths and action counts, every mpe2 scenario."""

from __future__ import annotations

import hashlib
import tempfile
from pathlib import Path

import pytest
import torch
import torchrl
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import check_env_specs
from torchrl.objectives import SoftUpdate, ValueEstimators

from torchrl_actor_attn import MAACLoss, make_critic, make_policy
from torchrl_actor_attn.envs import list_scenarios, make_env
from torchrl_actor_attn.modules.actor import CrossGroupActorAttentionNet
from torchrl_actor_attn.modules.critic import CrossGroupCriticNet
from torchrl_actor_attn.modules.groups import AgentGroups, AgentGroupSpec, group_specs
from torchrl_actor_attn.training import MAACUpdater, RewardNormalizer

# Two groups with different observation widths and action counts (as simple_speaker_listener).
SPECS = {"a": AgentGroupSpec(3, 6, 5), "b": AgentGroupSpec(2, 4, 3)}
MULTI_GROUP = [s for s in list_scenarios() if len(make_env(s).group_map) > 1]


def _obs(batch=(7,), seed=0):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(*batch, s.n_agents, s.obs_dim, generator=g) for s in SPECS.values()]


def _actions(batch=(7,), seed=1):
    g = torch.Generator().manual_seed(seed)
    return [torch.randint(s.n_actions, (*batch, s.n_agents), generator=g) for s in SPECS.values()]


def test_multi_group_scenarios_are_the_expected_ones():
    assert set(MULTI_GROUP) == {"collect_treasure", "rover_tower", "simple_adversary", "simple_crypto", "simple_push",
                                "simple_speaker_listener", "simple_tag", "simple_world_comm"}


def test_agent_order_and_joining():
    groups = AgentGroups(SPECS)
    assert groups.agents() == [("a", 0), ("a", 1), ("a", 2), ("b", 0), ("b", 1)]
    obs = _obs()
    block = groups.block(obs)
    assert block.shape == (7, 5, 10)
    assert torch.equal(block[:, :3, :6], obs[0]) and not block[:, :3, 6:].any()
    assert torch.equal(block[:, 3:, 6:], obs[1]) and not block[:, 3:, :6].any()
    pad = groups.pad(obs)
    assert pad.shape == (7, 5, 6) and torch.equal(pad[:, 3:, :4], obs[1]) and not pad[:, 3:, 4:].any()
    assert [t.shape[-2] for t in groups.split(pad, -2)] == [3, 2]


@pytest.mark.parametrize("head", [True, False])
def test_actor_outputs_per_group(head):
    net = CrossGroupActorAttentionNet(SPECS, hidden=16, head=head)
    out = net(*_obs())
    if not head:
        assert [t.shape for t in out] == [(7, 3, 5), (7, 2, 3)]
        return
    logits_a, logits_b, att_a, att_b = out
    assert logits_a.shape == (7, 3, 5) and logits_b.shape == (7, 2, 3)
    attention = torch.cat([att_a, att_b], dim=-2)  # [7, N, N] in the agent order
    assert torch.allclose(attention.sum(-1), torch.ones(7, 5))
    assert attention.diagonal(dim1=-2, dim2=-1).abs().max() == 0


def test_headless_actor_reads_only_its_own_observation():
    net = CrossGroupActorAttentionNet(SPECS, hidden=16, head=False)
    obs = _obs()
    before = torch.cat([t[..., :3] for t in net(*obs)], dim=-2)
    obs[1] = obs[1].clone()
    obs[1][:, 0] += 1.0  # agent ("b", 0), index 3 of the joint order
    after = torch.cat([t[..., :3] for t in net(*obs)], dim=-2)
    changed = (before != after).any(-1).any(0)
    assert changed.tolist() == [False, False, False, True, False]


def test_each_agents_parameters_touch_only_its_own_logits():
    net = CrossGroupActorAttentionNet(SPECS, hidden=16)
    obs = _obs()
    before = net(*obs)[:2]
    with torch.no_grad():
        net.net.policy.layers[-1].weight[4] += 1.0  # agent ("b", 1)
    after = net(*obs)[:2]
    assert torch.equal(before[0], after[0]) and torch.equal(before[1][:, 0], after[1][:, 0])
    assert not torch.equal(before[1][:, 1], after[1][:, 1])


def test_every_agent_attends_to_every_group():
    net = CrossGroupActorAttentionNet(SPECS, hidden=16)
    obs = _obs()
    *_, att_a, att_b = net(*obs)
    obs[1] = obs[1] + 1.0  # group b moves: group a's attention on b's agents changes
    *_, att_a2, _ = net(*obs)
    assert not torch.allclose(att_a[..., 3:], att_a2[..., 3:])


@pytest.mark.parametrize("attention", [True, False])
def test_critic_q_ignores_the_agents_own_action(attention):
    net = CrossGroupCriticNet(SPECS, attention=attention, hidden=16, **({"n_heads": 2} if attention else {}))
    obs, actions = _obs(), _actions()
    q_before = torch.cat([q[..., :3] for q in net(*obs, *actions)[:2]], dim=-2)
    actions[1] = actions[1].clone()
    actions[1][:, 0] = (actions[1][:, 0] + 1) % 3  # agent ("b", 0), index 3
    q_after = torch.cat([q[..., :3] for q in net(*obs, *actions)[:2]], dim=-2)
    changed = (q_before != q_after).any(-1).any(0)
    assert changed.tolist() == [True, True, True, False, True]
    if attention:
        att_a, att_b = net(*obs, *actions)[2:4]
        assert att_a.shape == (7, 3, 2, 5) and att_b.shape == (7, 2, 2, 5)
        assert torch.allclose(torch.cat([att_a, att_b], -3).sum(-1), torch.ones(7, 5, 2))


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="attention needs other agents"):
        AgentGroups({"solo": AgentGroupSpec(1, 4, 5)})
    with pytest.raises(TypeError, match="AgentGroupSpec"):
        AgentGroups({"a": (3, 6, 5)})
    with pytest.raises(ValueError, match="n_actions"):
        AgentGroups({"a": AgentGroupSpec(2, 6, 0)})
    net = CrossGroupActorAttentionNet(SPECS, hidden=16)
    with pytest.raises(ValueError, match="one observation per group"):
        net(_obs()[0])
    with pytest.raises(ValueError, match="group 'b'"):
        net(_obs()[0], torch.zeros(7, 2, 5))
    with pytest.raises(ValueError, match="batch shapes"):
        net(_obs()[0], torch.zeros(6, 2, 4))
    critic = CrossGroupCriticNet(SPECS, hidden=16, n_heads=2)
    with pytest.raises(ValueError, match=r"action of group 'b' holds indices outside \[0, 3\)"):
        critic(*_obs(), _actions()[0], torch.full((7, 2), 4))


def test_loss_refuses_mismatched_modules():
    env = make_env("simple_tag", seed=0)
    critic = make_critic(env, hidden=16)
    with pytest.raises(ValueError, match="same groups"):
        MAACLoss(make_policy(env, group="adversary", hidden=16), critic)
    with pytest.raises(ValueError, match="spans the groups"):
        MAACLoss(make_policy(env, hidden=16), critic, group="adversary")
    loss = MAACLoss(make_policy(env, hidden=16), critic)
    with pytest.raises(ValueError, match="leaf name"):
        loss.set_keys(reward=("adversary", "reward"))
    loss.set_keys(reward="reward")  # a leaf name is fine
    assert [k.reward for k in loss.group_keys] == [("adversary", "reward"), ("agent", "reward")]


@pytest.mark.parametrize("scenario", MULTI_GROUP)
def test_every_multi_group_scenario_trains(scenario):
    """make_policy/make_critic on the whole group_map, a collector, a buffer and two MAAC updates."""
    torch.manual_seed(0)
    env = make_env(scenario, seed=0)
    check_env_specs(env)
    policy, critic = make_policy(env, "ac-head", hidden=16), make_critic(env, "ac-head", hidden=16, n_heads=2)
    assert list(policy.groups.names) == list(env.group_map) == list(critic.groups.names)
    loss = MAACLoss(policy, critic)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
    n_agents = critic.groups.n_agents
    norm = RewardNormalizer(n_agents)
    updater = MAACUpdater(loss, SoftUpdate(loss, tau=1e-3), n_agents=n_agents, reward_norm=norm)
    collector = Collector(env, policy, frames_per_batch=20, total_frames=20)
    data = next(iter(collector))
    collector.shutdown()
    for group in env.group_map:
        n, _, n_actions = group_specs(env)[group].n_agents, None, group_specs(env)[group].n_actions
        action = data.get((group, "action"))
        assert action.shape == (20, n) and int(action.max()) < n_actions
        assert data.get((group, "actor_attention")).shape == (20, n, n_agents)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=8)
    buffer.extend(data)
    norm.update(torch.cat([data.get(("next", g, "reward")) for g in env.group_map], dim=-2))
    before = [p.detach().clone() for p in loss.actor_network_params.values(True, True)]
    for _ in range(2):
        out = updater.step(buffer.sample())
    assert all(torch.isfinite(out[k]) for k in ("loss_qvalue", "loss_actor", "critic_grad_norm"))
    assert set(loss.out_keys) <= set(out.keys())
    after = list(loss.actor_network_params.values(True, True))
    assert any(not torch.equal(a, b) for a, b in zip(before, after))


def test_groups_with_different_action_counts_get_their_own_distribution():
    env = make_env("simple_speaker_listener", seed=0)  # speaker: 3 actions, listener: 5
    policy = make_policy(env, hidden=16)
    td = policy(env.reset())
    assert td["speaker", "logits"].shape == (1, 3) and td["listener", "logits"].shape == (1, 5)
    dist = policy.get_dist(env.reset())
    assert {k: d.logits.shape[-1] for k, d in dist.dists.items()} == {("speaker", "action"): 3,
                                                                       ("listener", "action"): 5}


def test_actor_loss_sums_every_groups_terms():
    """Per sample, loss_actor is sum over groups and agents of sum_a pi(a) (alpha log pi(a) - Q(a)), each
    group with its own action count, Q from the critic on actions sampled for every group."""
    env = make_env("simple_speaker_listener", seed=0)
    torch.manual_seed(0)
    policy, critic = make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2)
    loss = MAACLoss(policy, critic, reduction="none", logits_reg=0.0)
    data = env.rollout(5, policy)
    torch.manual_seed(1)
    got = loss.actor_loss(data.clone())[0]
    torch.manual_seed(1)
    td = policy[0](data.clone())
    dists = [torch.distributions.Categorical(logits=td.get((g, "logits"))) for g in env.group_map]
    actions = [d.sample() for d in dists]
    for g, a in zip(env.group_map, actions):
        td.set((g, "action"), a)
    with loss.qvalue_network_params[0].to_module(critic):  # the loss's own (expanded) critic parameters
        critic(td)
    expected = 0
    for g, d in zip(env.group_map, dists):
        log_p = torch.log_softmax(d.logits, -1)
        expected = expected + (log_p.exp() * (loss._alpha * log_p - td.get((g, "action_value")))).sum((-1, -2))
    assert got.shape == (5,)
    torch.testing.assert_close(got, expected)


# The single-group path is unchanged by the cross-group work: a tiny simple_spread training run
# hashes to what it hashed to before (recorded on torch 2.13.0 / torchrl 0.14.1, this CPU kind).
_RECORDED = {
    "versions": ("2.13.0+cpu", "0.14.1"),
    "ac-head/float32": "a257d784cb15cfacee1aa0b7da45ee7ec2fe9f5b12bfb8de0b1ab3bf6b55ff0e",
}


@pytest.mark.skipif((torch.__version__, torchrl.__version__) != _RECORDED["versions"],
                    reason="the hash was recorded with other torch / torchrl versions")
def test_single_group_training_is_bit_identical_to_before():
    from torchrl_actor_attn.cli import main

    run = Path(tempfile.mkdtemp()) / "run"
    assert main(["train", "--episodes", "24", "--variant", "ac-head", "--precision", "float32", "--num-envs", "2",
                 "--batch-size", "64", "--hidden", "16", "--eval-every", "0", "--log-every", "4",
                 "--checkpoint-every", "1000", "--progress", "false", "--seed", "3", "--run-dir", str(run)]) == 0
    state = torch.load(run / "last.pt", map_location="cpu", weights_only=False)["loss"]
    digest = hashlib.sha256()
    for key, value in sorted(state.items()):
        digest.update(key.encode())
        digest.update(value.detach().contiguous().view(-1).view(torch.uint8).numpy().tobytes())
    assert digest.hexdigest() == _RECORDED["ac-head/float32"]
