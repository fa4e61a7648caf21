"""MAACLoss: values against the MAAC formulas, vmap on/off, gradients, target updates, keys."""

from __future__ import annotations

import pytest
import torch
from torchrl.objectives import SoftUpdate

from torchrl_actor_attn import (
    VARIANTS,
    AttentionCritic,
    MAACLoss,
    MLPCritic,
    make_critic,
    make_policy,
)

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater")

N, OBS, A = 3, 18, 5


def _build(make_actor, *, critic="attention", group="agent", actor_kwargs=None, **loss_kwargs):
    actor = make_actor(N, OBS, A, group=group, hidden=16, **(actor_kwargs or {}))
    if critic == "attention":
        q = AttentionCritic(N, OBS, A, group=group, hidden=16, n_heads=2)
    else:
        q = MLPCritic(N, OBS, A, group=group, hidden=16)
    return MAACLoss(actor, q, **loss_kwargs)


def _total(out):
    return out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]


LOSS_KEYS = ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy", "td_error", "q_value")


@pytest.mark.parametrize("num_qvalue_nets", [1, 2])
@pytest.mark.parametrize("actor_loss_form", ["sample", "expectation"])
@pytest.mark.parametrize("critic", ["attention", "mlp"])
def test_vmap_and_deactivated_vmap_give_the_same_values(
    make_actor, make_batch, num_qvalue_nets, actor_loss_form, critic
):
    kw = dict(num_qvalue_nets=num_qvalue_nets, actor_loss_form=actor_loss_form, critic=critic)
    loss_vmap = _build(make_actor, **kw)
    loss_loop = _build(make_actor, deactivate_vmap=True, **kw)
    loss_loop.load_state_dict(loss_vmap.state_dict())
    data = make_batch((6,))
    torch.manual_seed(3)
    out_vmap = loss_vmap(data.clone())
    torch.manual_seed(3)
    out_loop = loss_loop(data.clone())
    for key in LOSS_KEYS:
        assert torch.isfinite(out_vmap[key]), key
        torch.testing.assert_close(out_vmap[key], out_loop[key], msg=key)
    if num_qvalue_nets == 2:
        # The two Q-nets are initialised independently (clipped double Q is not a no-op).
        for q in loss_vmap.qvalue_network_params.values(True, True):
            if q.requires_grad:
                assert q.shape[0] == 2 and not torch.allclose(q[0], q[1])


def _grad_norms(params):
    return {k: (None if v.grad is None else v.grad.abs().sum().item()) for k, v in params.items(True, True)}


@pytest.mark.parametrize("actor_loss_form", ["sample", "expectation"])
@pytest.mark.parametrize("num_qvalue_nets", [1, 2])
def test_gradients_reach_every_online_parameter_and_no_target(make_actor, make_batch, actor_loss_form, num_qvalue_nets):
    loss = _build(make_actor, actor_loss_form=actor_loss_form, num_qvalue_nets=num_qvalue_nets)
    out = loss(make_batch((16,)))
    _total(out).backward()
    for group in ("actor_network_params", "qvalue_network_params"):
        norms = _grad_norms(getattr(loss, group))
        missing = [k for k, g in norms.items() if not g]
        assert not missing, f"{group}: no gradient for {missing}"
    if num_qvalue_nets == 2:
        for k, v in loss.qvalue_network_params.items(True, True):
            assert (v.grad.flatten(1).abs().sum(1) > 0).all(), f"one of the Q-nets gets no gradient at {k}"
    for group in ("target_actor_network_params", "target_qvalue_network_params"):
        for k, v in getattr(loss, group).items(True, True):
            assert not v.requires_grad and v.grad is None, f"{group} {k} has a gradient"


def test_actor_and_critic_losses_are_separated(make_actor, make_batch):
    """loss_actor must not train the critic, loss_qvalue must not train the actor."""
    loss = _build(make_actor)
    out = loss(make_batch((16,)))
    out["loss_actor"].backward(retain_graph=True)
    assert all(v.grad is None for v in loss.qvalue_network_params.values(True, True))
    assert all(v.grad is not None for v in loss.actor_network_params.values(True, True))
    loss.zero_grad(set_to_none=True)
    out["loss_qvalue"].backward()
    assert all(v.grad is None for v in loss.actor_network_params.values(True, True))


def test_fixed_alpha_is_a_buffer_and_learned_alpha_gets_a_gradient(make_actor, make_batch):
    fixed = _build(make_actor, alpha_init=0.01, fixed_alpha=True)
    out = fixed(make_batch((8,)))
    torch.testing.assert_close(out["alpha"], torch.tensor(0.01))
    assert not out["loss_alpha"].requires_grad
    assert "log_alpha" not in dict(fixed.named_parameters())

    learned = _build(make_actor, alpha_init=0.5, fixed_alpha=False, target_entropy=0.1)
    out = learned(make_batch((8,)))
    torch.testing.assert_close(out["alpha"], torch.tensor(0.5))
    out["loss_alpha"].backward()
    assert learned.log_alpha.grad is not None and learned.log_alpha.grad.abs() > 0
    # loss_alpha = -log_alpha * (sum_a pi log pi + target_entropy): alpha falls when entropy > target.
    assert out["entropy"] > 0.1 and learned.log_alpha.grad > 0


def test_soft_update_moves_targets_towards_online(make_actor, make_batch):
    loss = _build(make_actor, num_qvalue_nets=2)
    updater = SoftUpdate(loss, tau=0.1)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-2)
    q_target_before = loss.target_qvalue_network_params.clone()
    a_target_before = loss.target_actor_network_params.clone()
    _total(loss(make_batch((16,)))).backward()
    opt.step()
    updater.step()
    for online, before, after in (
        (loss.qvalue_network_params, q_target_before, loss.target_qvalue_network_params),
        (loss.actor_network_params, a_target_before, loss.target_actor_network_params),
    ):
        online = online.detach()
        for k, v in after.items(True, True):
            assert not torch.equal(online[k], before[k])  # the optimiser moved the online params
            torch.testing.assert_close(v, 0.9 * before[k] + 0.1 * online[k], msg=str(k))
            assert (v - online[k]).abs().sum() < (before[k] - online[k]).abs().sum()


def test_set_keys_rejects_unknown_keys(make_actor):
    loss = _build(make_actor)
    with pytest.raises(ValueError, match="not_a_key"):
        loss.set_keys(not_a_key="x")


def _rename_group(td, old, new):
    td = td.clone()
    td.rename_key_(old, new)
    td["next"].rename_key_(old, new)
    return td


def test_loss_runs_under_another_group_with_same_values(make_actor, make_batch):
    loss = _build(make_actor)
    robots = _build(make_actor, group="robots")
    robots.load_state_dict(loss.state_dict())
    assert robots.tensor_keys.reward == ("robots", "reward")
    assert robots.tensor_keys.action_value == ("robots", "action_value")
    data = make_batch((6,))
    torch.manual_seed(5)
    out = loss(data.clone())
    torch.manual_seed(5)
    out_robots = robots(_rename_group(data, "agent", "robots"))
    for key in LOSS_KEYS:
        torch.testing.assert_close(out_robots[key], out[key], msg=key)


def test_set_keys_overrides_reward_and_terminated(make_actor, make_batch):
    loss = _build(make_actor)
    custom = _build(make_actor)
    custom.load_state_dict(loss.state_dict())
    custom.set_keys(reward=("agent", "team_reward"), terminated=("agent", "ended"))
    data = make_batch((6,))
    renamed = data.clone()
    renamed["next", "agent"].rename_key_("reward", "team_reward")
    renamed["next", "agent"].rename_key_("terminated", "ended")
    torch.manual_seed(5)
    expected = loss._compute_target(data)
    torch.manual_seed(5)
    torch.testing.assert_close(custom._compute_target(renamed), expected)
    with pytest.raises(ValueError, match="team_reward"):  # the stock names are no longer read
        custom._compute_target(data)


def _manual_target(loss, data, gamma=0.99):
    """y_i = r_i + gamma (1 - terminated_i) [Qbar_i(o', a') - alpha log pi_i(a'_i | o')], seed-matched."""
    next_td = data["next"].clone()
    with torch.no_grad():
        with loss.target_actor_network_params.to_module(loss.actor_network):
            dist = loss.actor_network.get_dist(next_td)
        a_next = dist.sample()
        log_pi = torch.log_softmax(dist.logits, -1).gather(-1, a_next.unsqueeze(-1)).squeeze(-1)
        next_td["agent", "action"] = a_next
        with loss.target_qvalue_network_params[0].to_module(loss.qvalue_network):
            q_next = loss.qvalue_network(next_td)["agent", "action_value"]
        q_next = q_next.gather(-1, a_next.unsqueeze(-1)).squeeze(-1)
    reward = data["next", "agent", "reward"].squeeze(-1)
    not_term = 1.0 - data["next", "agent", "terminated"].squeeze(-1).float()
    return (reward + gamma * not_term * (q_next - loss._alpha * log_pi)).unsqueeze(-1)


def test_target_matches_maac_formula_with_sampled_next_actions(make_actor, make_batch):
    loss = _build(make_actor, alpha_init=0.3)
    with torch.no_grad():  # make the target nets differ from the online ones
        for p in loss.target_qvalue_network_params.values(True, True):
            p.add_(0.1 * torch.randn_like(p))
    data = make_batch((12,))
    torch.manual_seed(11)
    target = loss._compute_target(data)
    torch.manual_seed(11)
    torch.testing.assert_close(target, _manual_target(loss, data))
    assert target.shape == (12, N, 1)


def test_terminated_stops_bootstrapping_truncated_does_not(make_actor, make_batch):
    loss = _build(make_actor)
    terminated = torch.zeros(4, N, 1, dtype=torch.bool)
    terminated[1] = True  # sample 1 terminated
    data = make_batch((4,), terminated=terminated)
    # Sample 2 only truncated (done, not terminated): simple_spread's episode ends.
    data["next", "agent", "truncated"][2] = True
    data["next", "agent", "done"][2] = True
    torch.manual_seed(0)
    target = loss._compute_target(data)
    reward = data["next", "agent", "reward"]
    torch.testing.assert_close(target[1], reward[1], rtol=0, atol=0)
    for b in (0, 2, 3):
        assert not torch.allclose(target[b], reward[b])
    # The truncated sample bootstraps exactly as a mid-episode one.
    plain = data.clone()
    plain["next", "agent", "truncated"][2] = False
    plain["next", "agent", "done"][2] = False
    torch.manual_seed(0)
    torch.testing.assert_close(loss._compute_target(plain)[2], target[2])


def test_qvalue_loss_is_mse_summed_over_agents(make_actor, make_batch):
    loss = _build(make_actor, attention_reg=0.0, num_qvalue_nets=2)
    data = make_batch((10,))
    torch.manual_seed(1)
    target = loss._compute_target(data).squeeze(-1)
    torch.manual_seed(1)
    value, meta = loss.qvalue_loss(data)
    chosen = []
    for k in range(2):
        with loss.qvalue_network_params[k].to_module(loss.qvalue_network):
            q = loss.qvalue_network(data.clone())["agent", "action_value"]
        chosen.append(q.gather(-1, data["agent", "action"].unsqueeze(-1)).squeeze(-1))
    expected = sum(((c - target) ** 2).sum(-1).mean() for c in chosen)
    torch.testing.assert_close(value, expected)
    assert meta["critic_attention_reg"] == 0


def test_attention_regulariser_is_added_to_qvalue_loss(make_actor, make_batch):
    data = make_batch((10,))
    with_reg = _build(make_actor, attention_reg=1e-3)
    without = _build(make_actor, attention_reg=0.0)
    without.load_state_dict(with_reg.state_dict())
    torch.manual_seed(1)
    value, meta = with_reg.qvalue_loss(data)
    torch.manual_seed(1)
    value0, _ = without.qvalue_loss(data)
    # TorchRL's loss holds its own (re-sampled, expanded) critic parameters: run the critic with them.
    with with_reg.qvalue_network_params[0].to_module(with_reg.qvalue_network):
        logits = with_reg.qvalue_network(data.clone())["agent", "critic_attention_logits"]  # [B, N, H, N]
    # 1e-3 * mean over batch and the N-1 other agents of logit**2, summed over heads and agents.
    expected = 1e-3 * ((logits**2).sum(-1) / (N - 1)).mean(0).sum()
    torch.testing.assert_close(meta["critic_attention_reg"], expected.detach())
    torch.testing.assert_close(value - value0, expected.detach())


@pytest.mark.parametrize("form", ["sample", "expectation"])
def test_actor_loss_matches_maac_formula(make_actor, make_batch, form):
    loss = _build(make_actor, actor_loss_form=form, alpha_init=0.2, logits_reg=0.0)
    data = make_batch((10,))
    torch.manual_seed(2)
    value, _ = loss.actor_loss(data)
    torch.manual_seed(2)
    td = data.clone()
    with loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(td)
    actions = dist.sample()
    log_probs = torch.log_softmax(dist.logits, -1)
    td["agent", "action"] = actions
    with torch.no_grad(), loss.qvalue_network_params[0].to_module(loss.qvalue_network):
        q = loss.qvalue_network(td)["agent", "action_value"]  # Q_i(o, ., a_-i) for every own action
    probs = log_probs.exp()
    if form == "sample":
        log_pi = log_probs.gather(-1, actions.unsqueeze(-1)).squeeze(-1)
        advantage = q.gather(-1, actions.unsqueeze(-1)).squeeze(-1) - (probs * q).sum(-1)
        per_agent = log_pi * (0.2 * log_pi - advantage).detach()
    else:
        per_agent = (probs * (0.2 * log_probs - q)).sum(-1)
    torch.testing.assert_close(value, per_agent.sum(-1).mean())


def test_logits_regulariser(make_actor, make_batch):
    data = make_batch((10,))
    with_reg = _build(make_actor, logits_reg=1e-3)
    without = _build(make_actor, logits_reg=0.0)
    without.load_state_dict(with_reg.state_dict())
    torch.manual_seed(4)
    value, meta = with_reg.actor_loss(data)
    torch.manual_seed(4)
    value0, _ = without.actor_loss(data)
    logits = with_reg.actor_network(data.clone())["agent", "logits"]
    expected = 1e-3 * (logits**2).mean(0).mean(-1).sum()
    torch.testing.assert_close(meta["actor_logits_reg"], expected.detach())
    torch.testing.assert_close(value - value0, expected.detach())


def test_loss_without_head_actor_and_delay_actor_off(make_actor, make_batch):
    loss = _build(make_actor, actor_kwargs={"head": False}, critic="mlp", delay_actor=False)
    assert "target_actor_network_params" not in loss._modules  # next actions from the current actor
    out = loss(make_batch((4, 2)))  # a [T, B] batch
    assert "actor_attention_entropy" not in out.keys() and "critic_attention_entropy" not in out.keys()
    _total(out).backward()
    assert all(torch.isfinite(out[k]) for k in LOSS_KEYS)


def test_loss_writes_priority_and_diagnostics(make_actor, make_batch):
    loss = _build(make_actor)
    data = make_batch((8,))
    out = loss(data)
    assert data["td_error"].shape == (8, N, 1) and bool((data["td_error"] >= 0).all())
    for key in ("actor_attention_entropy", "critic_attention_entropy", "critic_attention_reg", "actor_logits_reg"):
        assert not out[key].requires_grad
    # Row entropies are at most log(N - 1) (rows spread over the other agents only).
    assert 0 <= out["actor_attention_entropy"] <= torch.log(torch.tensor(N - 1.0)) + 1e-6


@pytest.mark.parametrize("kwargs, match", [
    ({"actor_loss_form": "mean"}, "actor_loss_form"),
    ({"num_qvalue_nets": 3}, "num_qvalue_nets"),
    ({"alpha_init": 0.0}, "alpha_init"),
    ({"attention_reg": -1.0}, "attention_reg"),
    ({"reduction": "avg"}, "reduction"),
    ({"reduction": "none", "scalar_output_mode": "non_tensor"}, "scalar_output_mode"),
])
def test_invalid_loss_arguments(make_actor, kwargs, match):
    with pytest.raises(ValueError, match=match):
        _build(make_actor, **kwargs)


@pytest.fixture(scope="module")
def env_and_rollout():
    from torchrl_actor_attn import make_simple_spread_env

    env = make_simple_spread_env(seed=0)
    return env, env.rollout(8)


@pytest.mark.parametrize("variant", list(VARIANTS))
def test_every_variant_trains_on_env_data(env_and_rollout, variant):
    env, data = env_and_rollout
    loss = MAACLoss(make_policy(env, variant, hidden=16), make_critic(env, variant, hidden=16, n_heads=2))
    out = loss(data.clone())
    _total(out).backward()
    assert all(torch.isfinite(out[k]) for k in LOSS_KEYS)
    assert all(v.grad is not None for v in loss.actor_network_params.values(True, True))
    assert ("actor_attention_entropy" in out.keys()) == VARIANTS[variant].actor_head
    assert ("critic_attention_entropy" in out.keys()) == VARIANTS[variant].critic_head


# -- defaults: the recipe that learns; MAAC's exact setting one call away ------------------------


def test_defaults_are_the_learning_recipe_that_trainconfig_uses(make_actor, make_batch):
    import inspect

    from torchrl_actor_attn.objectives import maac
    from torchrl_actor_attn.training import TrainConfig, build_components

    defaults = {k: v.default for k, v in inspect.signature(MAACLoss).parameters.items()}
    assert (defaults["alpha_init"], defaults["fixed_alpha"], defaults["target_entropy"], defaults["actor_loss_form"]) == (
        0.1, False, 1.2, "expectation"
    )
    cfg = TrainConfig()
    assert (cfg.alpha, cfg.learn_alpha, cfg.target_entropy, cfg.actor_loss_form) == (
        maac.ALPHA_INIT, not maac.FIXED_ALPHA, maac.TARGET_ENTROPY, maac.ACTOR_LOSS_FORM
    )
    loss = _build(make_actor)
    assert loss.actor_loss_form == "expectation"
    assert loss.log_alpha.requires_grad and "log_alpha" in dict(loss.named_parameters())
    torch.testing.assert_close(loss._alpha, torch.tensor(0.1))
    torch.testing.assert_close(loss.target_entropy, torch.tensor(1.2))
    out = loss(make_batch((8,)))
    out["loss_alpha"].backward()
    assert loss.log_alpha.grad.abs() > 0
    # The trainer's loss (every setting passed explicitly) is the default loss.
    _, _, _, trained, _ = build_components(cfg.__class__(hidden=16, n_heads=2))
    assert trained.actor_loss_form == loss.actor_loss_form and trained.log_alpha.requires_grad
    torch.testing.assert_close(trained.target_entropy, loss.target_entropy)
    torch.testing.assert_close(trained._alpha, loss._alpha)


def test_maac_classmethod_is_maacs_exact_setting(make_actor, make_batch):
    from torchrl_actor_attn.objectives.maac import MAAC_RECIPE

    assert dict(MAAC_RECIPE) == {"alpha_init": 0.01, "fixed_alpha": True, "actor_loss_form": "sample"}
    actor = make_actor(N, OBS, A, hidden=16)
    loss = MAACLoss.maac(actor, AttentionCritic(N, OBS, A, hidden=16, n_heads=2), num_qvalue_nets=2)
    assert loss.actor_loss_form == "sample" and loss.num_qvalue_nets == 2
    assert not loss.log_alpha.requires_grad and "log_alpha" not in dict(loss.named_parameters())
    out = loss(make_batch((8,)))
    torch.testing.assert_close(out["alpha"], torch.tensor(0.01))
    assert not out["loss_alpha"].requires_grad
    with pytest.raises(TypeError, match="alpha_init"):
        MAACLoss.maac(actor, AttentionCritic(N, OBS, A, hidden=16, n_heads=2), alpha_init=0.1)


def test_bench_update_gets_maacs_exact_loss_settings(monkeypatch, tmp_path):
    """The benchmark compares against a MAAC-style loop: its package contender must use MAAC's settings."""
    import tempfile
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    monkeypatch.setattr(tempfile, "mkdtemp", lambda prefix="": str(tmp_path))
    import bench_update

    from torchrl_actor_attn.objectives.maac import MAAC_RECIPE

    trainer = bench_update.build_package(n_agents=3, hidden=16, n_heads=2, batch_size=8, threads=1)
    loss = trainer.loss
    assert loss.actor_loss_form == MAAC_RECIPE["actor_loss_form"]
    assert not loss.log_alpha.requires_grad and trainer.alpha_optim is None
    torch.testing.assert_close(loss._alpha, torch.tensor(MAAC_RECIPE["alpha_init"]))


# -- out_keys and reduction ----------------------------------------------------------------------


@pytest.mark.parametrize("variant", list(VARIANTS))
@pytest.mark.parametrize("reduction", ["mean", "none"])
def test_out_keys_are_exactly_what_forward_writes(env_and_rollout, variant, reduction):
    env, data = env_and_rollout
    loss = MAACLoss(make_policy(env, variant, hidden=16), make_critic(env, variant, hidden=16, n_heads=2),
                    reduction=reduction)
    out = loss(data.clone())
    assert sorted(out.keys()) == sorted(loss.out_keys)
    assert len(set(loss.out_keys)) == len(loss.out_keys)


def test_out_keys_follow_set_keys_and_select_out_keys(make_actor, make_batch):
    loss = _build(make_actor)
    assert {"actor_attention_entropy", "critic_attention_entropy"} <= set(loss.out_keys)
    # The actor does not write this key: no actor-attention entropy, neither listed nor written.
    loss.set_keys(actor_attention=("agent", "elsewhere"))
    assert "actor_attention_entropy" not in loss.out_keys
    assert sorted(loss(make_batch((4,))).keys()) == sorted(loss.out_keys)
    loss.select_out_keys("loss_actor", "loss_qvalue")
    assert sorted(loss(make_batch((4,))).keys()) == ["loss_actor", "loss_qvalue"]


REDUCED = ("loss_qvalue", "loss_actor", "loss_alpha", "critic_attention_reg", "actor_logits_reg")


def test_reduction_applies_to_every_loss_term(make_actor, make_batch):
    losses = {r: _build(make_actor, reduction=r, target_entropy=0.5) for r in ("mean", "sum", "none")}
    for other in ("sum", "none"):
        losses[other].load_state_dict(losses["mean"].state_dict())
    data = make_batch((4, 3))  # a [T, B] batch: "none" keeps both dims
    outs = {}
    for r, loss in losses.items():
        torch.manual_seed(7)
        outs[r] = loss(data.clone())
    for key in REDUCED:
        none = outs["none"][key]
        assert none.shape == (4, 3), key
        assert outs["mean"][key].shape == () and outs["sum"][key].shape == (), key
        torch.testing.assert_close(outs["mean"][key], none.mean(), msg=key)
        torch.testing.assert_close(outs["sum"][key], none.sum(), msg=key)
    # The regularisers are part of their losses under every reduction.
    loss = losses["none"]
    for key in ("loss_qvalue", "loss_actor", "loss_alpha"):
        assert outs["none"][key].requires_grad, key
    # Diagnostics stay scalar.
    for key in set(loss.out_keys) - set(REDUCED):
        assert outs["none"][key].shape == (), key
    outs["none"]["loss_qvalue"].sum().backward()


def test_reduction_none_gives_per_sample_values(make_actor, make_batch):
    """Each sample's own value (not a broadcast mean), against the formulas."""
    loss = _build(make_actor, reduction="none", alpha_init=0.2, target_entropy=0.5)
    data = make_batch((6,))
    # critic: per-sample TD term = sum over agents of (Q_i - y_i)**2; regulariser per sample
    torch.manual_seed(1)
    target = _manual_target(loss, data).squeeze(-1)
    torch.manual_seed(1)
    value, meta = loss.qvalue_loss(data)
    with loss.qvalue_network_params[0].to_module(loss.qvalue_network):
        q_out = loss.qvalue_network(data.clone())
    q = q_out["agent", "action_value"].gather(-1, data["agent", "action"].unsqueeze(-1)).squeeze(-1)
    logits = q_out["agent", "critic_attention_logits"]
    reg = 1e-3 * ((logits**2).sum(-1) / (N - 1)).sum((-1, -2))
    torch.testing.assert_close(meta["critic_attention_reg"], reg.detach())
    torch.testing.assert_close(value, ((q - target) ** 2).sum(-1) + reg)
    # actor: per-sample sum over agents of sum_a pi (alpha log pi - Q); logit regulariser per sample
    torch.manual_seed(2)
    value, meta = loss.actor_loss(data)
    torch.manual_seed(2)
    td = data.clone()
    with loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(td)
    td["agent", "action"] = dist.sample()
    with torch.no_grad(), loss.qvalue_network_params[0].to_module(loss.qvalue_network):
        q_all = loss.qvalue_network(td)["agent", "action_value"]
    log_probs = torch.log_softmax(dist.logits, -1)
    logits_reg = 1e-3 * (td["agent", "logits"] ** 2).mean(-1).sum(-1)
    torch.testing.assert_close(meta["actor_logits_reg"], logits_reg.detach())
    torch.testing.assert_close(value, (log_probs.exp() * (0.2 * log_probs - q_all)).sum((-1, -2)) + logits_reg)
    # alpha: per sample, -log_alpha * (sum_a pi log pi + target entropy), averaged over agents
    out = loss(data.clone())
    neg_entropy = (log_probs.exp() * log_probs).sum(-1).detach()
    torch.testing.assert_close(out["loss_alpha"], -loss.log_alpha * (neg_entropy + 0.5).mean(-1))
