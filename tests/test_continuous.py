"""Continuous actions: TanhNormal policies, the critics' Q(o, a), TorchRL's stock SACLoss, the CLI path."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, ValueEstimators

from torchrl_actor_attn import VARIANTS, make_critic, make_policy
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.envs import make_env
from torchrl_actor_attn.objectives import continuous_sac_loss
from torchrl_actor_attn.training import TrainConfig
from torchrl_actor_attn.training.components import build_components, make_maac_updater

SPREAD = dict(scenario="simple_spread", continuous_actions=True)


def _env(scenario="simple_spread", **kwargs):
    return make_env(scenario, seed=0, max_cycles=8, continuous_actions=True, **kwargs)


def _rollout(env, policy, steps=8):
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        return env.rollout(steps, policy, break_when_any_done=False)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_variant_samples_bounded_actions_and_writes_its_attention(variant):
    env = _env()
    td = _rollout(env, make_policy(env, variant, hidden=16))
    action = td["agent", "action"]
    assert action.shape == (8, 3, 5) and action.dtype == torch.float32
    assert float(action.min()) >= 0.0 and float(action.max()) <= 1.0  # the box of mpe2's continuous actions
    assert td["agent", "action_log_prob"].shape == (8, 3)
    assert td["agent", "loc"].shape == td["agent", "scale"].shape == (8, 3, 5) and bool((td["agent", "scale"] > 0).all())
    v = VARIANTS[variant]
    if v.local_actor:
        assert td["agent", "entity_attention"].shape[:2] == (8, 3)
    elif v.actor_head:
        att = td["agent", "actor_attention"]
        torch.testing.assert_close(att.sum(-1), torch.ones(8, 3))
        assert float(att.diagonal(dim1=-2, dim2=-1).abs().max()) == 0.0
    else:
        assert ("agent", "actor_attention") not in td.keys(True)


def test_the_deterministic_action_is_the_squashed_mean():
    env = _env()
    policy = make_policy(env, "ac-head", hidden=16)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.clone())
        again = policy(td.clone())
    torch.testing.assert_close(out["agent", "action"], (torch.tanh(out["agent", "loc"]) + 1) / 2)
    assert torch.equal(out["agent", "action"], again["agent", "action"])


def test_perturbing_agent_0_moves_only_what_reads_it():
    env = _env()
    obs = env.reset()["agent", "observation"].expand(4, 3, 18).clone()
    moved = obs.clone()
    moved[:, 0] += 1.0
    # MAAC's MLP actor reads its own observation only: agent 0's output moves, the others' do not.
    mlp = make_policy(env, "c-head", hidden=16)
    a, b = (mlp(TensorDict({("agent", "observation"): x}, [4]))["agent", "loc"] for x in (obs, moved))
    assert not torch.allclose(a[:, 0], b[:, 0]) and torch.equal(a[:, 1:], b[:, 1:])
    # The critic: changing agent 0's action moves Q_0 (its own encoders read it) and, through the
    # attention over (o_0, a_0), the other agents' Q; uniform attention too, but MAAC's heads only.
    critic = make_critic(env, "ac-head", hidden=16, n_heads=2)
    act = torch.rand(4, 3, 5)
    act2 = act.clone()
    act2[:, 0] = 1 - act2[:, 0]
    q = [critic(TensorDict({("agent", "observation"): obs, ("agent", "action"): x}, [4]))["agent", "state_action_value"]
         for x in (act, act2)]
    assert q[0].shape == (4, 3, 1) and not torch.allclose(q[0], q[1])
    assert (q[0] - q[1]).abs().amax(dim=(0, 2)).gt(0).all()


@pytest.mark.parametrize("variant", ["ac-head", "c-uniform", "no-head"])
def test_the_critic_is_q_of_state_and_action_with_proper_attention(variant):
    env = _env()
    critic = make_critic(env, variant, hidden=16, n_heads=2)
    td = critic(_rollout(env, make_policy(env, "c-head", hidden=16)))
    assert td["agent", "state_action_value"].shape == (8, 3, 1)
    if VARIANTS[variant].critic_head:
        att = td["agent", "critic_attention"]  # [T, N, heads, N]
        torch.testing.assert_close(att.sum(-1), torch.ones(8, 3, 2))
        assert float(att.diagonal(dim1=1, dim2=3).abs().max()) == 0.0
        if VARIANTS[variant].uniform_critic:
            torch.testing.assert_close(att.sum(-2) / 2 + torch.eye(3) / 2, torch.full((8, 3, 3), 0.5))


def test_bad_continuous_actions_are_named():
    env = _env()
    critic = make_critic(env, hidden=16, n_heads=2)
    obs = torch.zeros(2, 3, 18)
    with pytest.raises(ValueError, match=r"action must have shape \[\*batch, n_agents=3, 5\]"):
        critic(TensorDict({("agent", "observation"): obs, ("agent", "action"): torch.zeros(2, 3)}, [2]))
    with pytest.raises(TypeError, match="action must be a floating-point tensor"):
        critic(TensorDict({("agent", "observation"): obs, ("agent", "action"): torch.zeros(2, 3, 5, dtype=torch.long)}, [2]))
    nan = torch.zeros(2, 3, 5)
    nan[1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="action of agent 2 is not finite"):
        critic(TensorDict({("agent", "observation"): obs, ("agent", "action"): nan}, [2]))
    td = env.reset()
    td["agent", "action"] = torch.full((3, 5), float("nan"))
    with pytest.raises(ValueError, match="are not finite"):
        env.step(td)


def test_an_action_outside_the_box_is_clipped_like_mpe2_does():
    lean, stock = (make_env("simple_spread", seed=0, continuous_actions=True, lean=flag) for flag in (True, False))
    action = torch.tensor([[2.0, -1.0, 0.5, 0.5, 3.0]]).expand(3, 5)
    outs = []
    for env in (lean, stock):
        td = env.reset()
        td["agent", "action"] = action.clone()
        outs.append(env.step(td)["next", "agent", "observation"])
    assert torch.equal(*outs)


def _sac(env, policy, critic, group="agent"):
    loss = SACLoss(policy, critic, num_qvalue_nets=2, target_entropy=-5.0)
    loss.set_keys(action=(group, "action"), state_action_value=(group, "state_action_value"), reward=(group, "reward"),
                  done=(group, "done"), terminated=(group, "terminated"), log_prob=(group, "action_log_prob"))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    return loss


def _train(loss, batch, steps=30):
    optim = torch.optim.Adam(loss.parameters(), lr=3e-3)
    first = None
    for _ in range(steps):
        out = loss(batch.clone())
        total = out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]
        optim.zero_grad()
        total.backward()
        optim.step()
        first = float(out["loss_qvalue"]) if first is None else first
    return first, float(loss(batch.clone())["loss_qvalue"])


@pytest.mark.parametrize("variant", ["ac-head", "c-head", "ac-local"])
def test_the_stock_sac_loss_trains_the_modules(variant):
    """TorchRL's SACLoss, keys set as its multi-agent SAC sets them, fits the critic on a fixed batch
    (its TD loss falls) and moves the actor; the critic runs under the loss's torch.vmap."""
    torch.manual_seed(0)
    env = _env()
    policy, critic = make_policy(env, variant, hidden=16), make_critic(env, variant, hidden=16, n_heads=2)
    loss = _sac(env, policy, critic)
    batch = _rollout(env, policy, 16)
    before = [p.detach().clone() for p in policy.parameters()]
    first, last = _train(loss, batch)
    assert last < 0.5 * first
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters()))


def test_the_package_builder_is_the_stock_loss_with_its_keys():
    env = _env()
    loss = continuous_sac_loss(env, make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2))
    assert type(loss) is SACLoss and float(loss.target_entropy) == -5.0
    assert loss.tensor_keys.log_prob == ("agent", "action_log_prob") and loss.tensor_keys.done == ("agent", "done")
    _, _, _, built, _ = build_components(TrainConfig(hidden=16, n_heads=2, num_qvalue_nets=2,
                                                     scenario_kwargs={"continuous_actions": True}))
    assert type(built) is SACLoss


def test_across_groups_the_modules_build_with_every_agent_attending_over_all():
    env = _env("simple_tag")
    policy, critic = make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2)
    batch = _rollout(env, policy, 6)
    assert batch["agent", "actor_attention"].shape == (6, 1, 4) and batch["adversary", "action"].shape == (6, 3, 5)
    assert float(batch["agent", "actor_attention"][..., 3].abs().max()) == 0.0  # the prey attends over the others
    td = critic(batch.clone())
    assert td["agent", "state_action_value"].shape == (6, 1, 1) and td["adversary", "critic_attention"].shape == (6, 3, 2, 4)


def test_a_stock_sac_loss_per_group_trains_a_multi_group_scenario():
    """Rover-Tower, each group with its own actor and critic (group=): one stock SACLoss per group.
    (The modules across groups need every group's next action in the target, which one stock SACLoss,
    reading one group's keys, does not sample: docs/continuous.md.)"""
    torch.manual_seed(0)
    env = _env("rover_tower")
    modules = {g: (make_policy(env, "ac-head", hidden=16, group=g), make_critic(env, "ac-head", hidden=16, n_heads=2, group=g))
               for g in env.group_map}
    from tensordict.nn import TensorDictSequential

    batch = _rollout(env, TensorDictSequential(*(p for p, _ in modules.values())), 16)
    for g, (policy, critic) in modules.items():
        first, last = _train(_sac(env, policy, critic, g), batch)
        assert last < 0.5 * first, g


def test_a_loss_of_the_trainer_runs_under_vmap_over_samples():
    """Per-sample losses by torch.vmap over the batch: the critic's checks skip batched tensors."""
    env = _env()
    policy, critic = make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2)
    batch = _rollout(env, policy, 4)
    net = critic.net

    def q(obs, act):
        return net(obs, act)[0].sum()

    per_sample = torch.vmap(q)(batch["agent", "observation"], batch["agent", "action"])
    expected = torch.stack([q(o, a) for o, a in zip(batch["agent", "observation"], batch["agent", "action"])])
    torch.testing.assert_close(per_sample, expected)


def test_the_cli_trains_evaluates_and_explains_a_continuous_run(tmp_path):
    run = tmp_path / "run"
    tiny = ["--episodes", "6", "--num-envs", "2", "--max-cycles", "8", "--batch-size", "16", "--hidden", "16",
            "--n-heads", "2", "--eval-every", "6", "--eval-episodes", "1", "--progress", "false",
            "--num-qvalue-nets", "2"]
    assert main(["train", "--scenario-kwargs", '{"continuous_actions": true}', *tiny, "--run-dir", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["updates"] > 0 and summary["best_eval_paper_mean_reward"] is not None
    assert json.loads((run / "config.json").read_text())["scenario_kwargs"] == {"continuous_actions": True}
    assert main(["eval", str(run / "best.pt"), "--episodes", "2", "--out", str(tmp_path / "e.json")]) == 0
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 2
    from torchrl_actor_attn.training.restore import load_policy

    policy, env, _ = load_policy(run / "best.pt")
    assert policy(env.reset())["agent", "action"].shape == (3, 5)
    out = tmp_path / "explain"
    assert main(["explain", str(run / "best.pt"), "--steps", "1-2", "--no-gif", "--n-samples", "2", "--html",
                 "--out", str(out)]) == 0
    episode = json.loads((out / "seed0.json").read_text())["episode"]
    assert len(episode["actions"][0][0]) == 5 and len(episode["actor_attention"][0]) == 3  # action vectors
    assert (out / "seed0.png").is_file() and "action" in (out / "seed0.html").read_text()
    faith = tmp_path / "faith.json"
    assert main(["faithfulness", str(run / "best.pt"), "--states", "16", "--n-samples", "2", "--draws", "2",
                 "--adversarial-states", "4", "--adversarial-steps", "2", "--episodes", "1", "--out", str(faith)]) == 0
    report = json.loads(faith.read_text())
    assert "log-density" in json.dumps(report) and report["critic"]["trained"]["keys"] == 2


def test_key_importance_of_a_continuous_policy_is_the_log_density_of_its_mean_action():
    from torchrl_actor_attn.explain.importance import KeyInputs, key_importance
    from torchrl_actor_attn.modules.actor import ActorAttentionNet

    torch.manual_seed(0)
    net = ActorAttentionNet(3, 6, 10, hidden=8)  # 2 * action_dim outputs: loc and scale of 5 actions
    keys = KeyInputs(net, torch.randn(8, 3, 6), "zeros", continuous=True)
    assert keys.actions.shape == (24, 5)  # the mean before the squash, not an arg-max
    f = lambda x: keys.log_prob(x, *keys.forward_args)  # noqa: E731
    total = key_importance(None, keys, n_samples=4).sum(-1).flatten()
    torch.testing.assert_close(total, f(keys.x) - f(keys.baseline), atol=1e-4, rtol=1e-4)  # Shapley efficiency
    assert float(keys.divergence(keys.logits, keys.logits).abs().max()) == 0.0
    moved = keys.logits.clone()
    moved[..., 0] += 1.0  # one coordinate's mean moves: KL = 1 / (2 scale^2) > 0, and the action moves
    assert bool((keys.divergence(keys.logits, moved) > 0).all()) and bool(keys.changed(moved, keys.logits).all())


def test_the_updater_steps_a_continuous_loss():
    cfg = TrainConfig(hidden=16, n_heads=2, num_qvalue_nets=2, scenario_kwargs={"continuous_actions": True})
    env, policy, critic, loss, target = build_components(cfg)
    out = make_maac_updater(cfg, loss, target, n_agents=3).step(_rollout(env, policy, 8).reshape(-1))
    assert float(out["critic_grad_norm"]) > 0 and float(out["actor_grad_norm"]) > 0


def test_the_continuous_snippet_of_the_manual_runs():
    import re
    from pathlib import Path

    page = (Path(__file__).resolve().parents[1] / "docs" / "torchrl.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", page, re.S)
    snippet = next(b for b in blocks if "continuous_actions=True" in b)
    ns: dict = {}
    exec(compile(snippet, "docs/torchrl.md", "exec"), ns)
    assert float(ns["out"]["loss_qvalue"]) > 0 and ns["batch"]["agent", "action"].shape == (25, 3, 5)


def test_a_run_across_groups_trains_evaluates_explains_and_ranks(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--scenario", "simple_tag", "--scenario-kwargs", '{"continuous_actions": true}',
                 "--episodes", "8", "--num-envs", "2", "--max-cycles", "10", "--batch-size", "16", "--hidden", "16",
                 "--n-heads", "2", "--eval-every", "4", "--eval-episodes", "1", "--progress", "false",
                 "--num-qvalue-nets", "2", "--run-dir", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["updates"] > 0 and summary["best_eval_mean_return"] is not None
    assert main(["eval", str(run / "best.pt"), "--episodes", "1", "--out", str(tmp_path / "e.json")]) == 0
    assert set(json.loads((tmp_path / "e.json").read_text())["group_return"]) == {"adversary", "agent"}
    assert main(["explain", str(run / "best.pt"), "--steps", "1-2", "--no-gif", "--n-samples", "2",
                 "--out", str(tmp_path / "explain")]) == 0
    episode = json.loads((tmp_path / "explain" / "seed0.json").read_text())["episode"]
    assert len(episode["actions"][0]) == 4 and len(episode["actions"][0][0]) == 5


def test_the_loss_across_groups_fits_the_critic_and_refuses_modules_of_one_group():
    from torchrl_actor_attn.objectives import CrossGroupSACLoss

    torch.manual_seed(0)
    env = _env("simple_tag")
    policy, critic = make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2)
    loss = continuous_sac_loss(env, policy, critic, num_qvalue_nets=2)
    assert type(loss) is CrossGroupSACLoss and loss.agent_target_entropy.tolist() == [-5.0] * 4
    assert [k.reward for k in loss.group_keys] == [("adversary", "reward"), ("agent", "reward")]
    batch = _rollout(env, policy, 16)
    before = [p.detach().clone() for p in policy.parameters()]
    first, last = _train(loss, batch, steps=80)  # simple_tag's rewards of 10 on contact: slower than spread's
    assert last < 0.5 * first
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters()))
    with pytest.raises(ValueError, match="the critic must span them"):
        continuous_sac_loss(env, policy, make_critic(env, hidden=16, n_heads=2, group="adversary"))


@pytest.mark.parametrize("scenario", [s for s in __import__("torchrl_actor_attn.envs", fromlist=["x"]).list_scenarios()
                                      if s != "simple"])
def test_every_scenario_builds_continuous_modules_across_its_groups(scenario):
    env = _env(scenario)
    policy, critic = make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2)
    td = critic(_rollout(env, policy, 3))
    n = sum(len(a) for a in env.group_map.values())
    for g, agents in env.group_map.items():
        box = env.full_action_spec[g, "action"]
        action = td[g, "action"]
        assert action.shape == (3, *box.shape) and bool((action >= box.space.low).all() & (action <= box.space.high).all())
        assert td[g, "state_action_value"].shape == (3, len(agents), 1)
        assert td[g, "actor_attention"].shape == (3, len(agents), n)


@pytest.mark.parametrize("scenario", ["simple_reference", "simple_line"])
def test_other_single_group_scenarios_train_and_evaluate_continuous(tmp_path, scenario):
    run = tmp_path / "run"
    assert main(["train", "--scenario", scenario, "--scenario-kwargs", '{"continuous_actions": true}',
                 "--episodes", "4", "--num-envs", "2", "--max-cycles", "8", "--batch-size", "16", "--hidden", "16",
                 "--n-heads", "2", "--eval-every", "4", "--eval-episodes", "1", "--progress", "false",
                 "--run-dir", str(run)]) == 0
    assert json.loads((run / "summary.json").read_text())["best_eval_mean_return"] is not None
    assert main(["eval", str(run / "best.pt"), "--episodes", "1", "--out", str(tmp_path / "e.json")]) == 0


def test_a_checkpoint_round_trips_the_continuous_policy_and_critic(tmp_path):
    from torchrl_actor_attn.training import Trainer
    from torchrl_actor_attn.training.restore import load_critic, load_policy

    cfg = TrainConfig(episodes=4, num_envs=2, max_cycles=8, batch_size=16, hidden=16, n_heads=2, eval_every=0,
                      progress=False, num_qvalue_nets=2, scenario_kwargs={"continuous_actions": True},
                      run_dir=str(tmp_path / "run"))
    trainer = Trainer(cfg)
    trainer.run()
    policy, env, config = load_policy(tmp_path / "run" / "last.pt")
    assert config.continuous
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        mine, theirs = trainer.policy(td.clone()), policy(td.clone())
    for key in (("agent", "loc"), ("agent", "scale"), ("agent", "action"), ("agent", "actor_attention")):
        assert torch.equal(mine[key], theirs[key]), key
    critic = load_critic(tmp_path / "run" / "last.pt", env)
    batch = mine.select(("agent", "observation"), ("agent", "action"))
    with torch.no_grad(), trainer.loss.qvalue_network_params[0].to_module(trainer.critic):  # the trained Q-net 0
        q_trained = trainer.critic(batch.clone())["agent", "state_action_value"]
    with torch.no_grad():
        q = critic(batch.clone())["agent", "state_action_value"]
    assert q.shape == (3, 1)
    torch.testing.assert_close(q, q_trained)
