"""Captum importance and the sanity checks pinned by their method, not by numbers: hand-built
actors whose one important key is known, Shapley efficiency, the resampling baseline's draws and the
adversarial search's freedom and bound."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_actor_attn import ActorAttentionNet
from torchrl_actor_attn import explain as E
from torchrl_actor_attn.envs.layout import ObservationLayout
from torchrl_actor_attn.explain.importance import KeyInputs
from torchrl_actor_attn.modules.local_actor import LocalActorAttentionNet

METHODS = ("shapley", "ablation", "integrated_gradients")


class _OneKeyNet(ActorAttentionNet):
    """Agent ``i``'s action reads only the signal of agent ``target[i]``; its attention is fixed by
    ``scores`` (peaked on ``attend[i]``)."""

    def __init__(self, n: int, target: torch.Tensor, attend: torch.Tensor):
        super().__init__(n, 2, 5, hidden=4)
        scores = torch.zeros(n, n)
        scores[torch.arange(n), attend] = 4.0
        self.register_buffer("scores", scores.masked_fill(torch.eye(n, dtype=torch.bool), -math.inf))
        self.register_buffer("target", target)

    def _compute(self, observation, others):
        n = self.n_agents
        seen = observation.unsqueeze(-3).expand(*observation.shape[:-2], n, n, observation.shape[-1]) \
            if others is None else others
        att = torch.softmax(self.scores, -1).expand(*observation.shape[:-2], n, n)
        x = seen[..., torch.arange(n), self.target, 0]
        zero = torch.zeros_like(x)
        return torch.stack([2 * x, -2 * x, zero, zero, zero], -1), att


def _targets(n: int) -> torch.Tensor:
    return (torch.arange(n) + 1 + torch.arange(n) % max(1, n - 1)) % n  # some j != i per agent


def _signal_states(n: int, s: int = 32) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    return torch.cat([0.5 + torch.rand(s, n, 1, generator=g), torch.randn(s, n, 1, generator=g)], -1)


@pytest.mark.parametrize("n", [3, 5])
@pytest.mark.parametrize("baseline", ["resample", "mean", "zeros"])
def test_every_method_names_the_one_key_the_action_reads_and_a_head_attending_there_agrees(n, baseline):
    target = _targets(n)
    assert not bool((target == torch.arange(n)).any())
    obs = _signal_states(n)
    net = _OneKeyNet(n, target, attend=target)
    for method in METHODS:
        imp = E.key_importance(net, obs, method=method, baseline=baseline, n_samples=4)
        top = imp.abs().argmax(-1)  # [S, N]
        moved = imp.abs().amax(-1) > 0  # a resampled signal can equal the state's own only with probability 0
        assert bool(moved.all()) and torch.equal(top, target.expand_as(top)), method
        others = imp.masked_fill(torch.nn.functional.one_hot(target, n).bool(), 0.0)
        assert float(others.abs().max()) < 1e-6, method  # no other key matters at all
    r = E.rank_agreement(net, states=obs, baseline=baseline, n_samples=4)
    assert r["top1"]["mean"] == 1.0 and r["ablation"]["top1"]["mean"] == 1.0
    assert r["integrated_gradients"]["top1"]["mean"] == 1.0
    away = (target + 1) % n
    away = torch.where(away == torch.arange(n), (away + 1) % n, away)
    wrong = E.rank_agreement(_OneKeyNet(n, target, attend=away), states=obs, baseline=baseline, n_samples=4)
    assert wrong["top1"]["mean"] == 0.0  # a head attending elsewhere is told apart


def test_the_local_actor_scores_its_entity_slots_with_contiguous_inputs_and_efficiency():
    """ac-local: the keys are the 5 entity slots of each agent's own observation (3 landmarks, 2 agents);
    Captum's inputs are contiguous and the Shapley values add up."""
    net = LocalActorAttentionNet(ObservationLayout(3), 5, hidden=8, attend_dim=4)
    obs = torch.randn(16, 3, 18)
    keys = KeyInputs(net, obs)
    assert keys.n_keys == 5 and keys.x.shape == (48, keys.feature_mask.shape[1])
    assert keys.feature_mask.is_contiguous() and keys.baseline.is_contiguous()
    total = E.key_importance(net, keys).sum(-1).flatten()
    f = lambda x: keys.log_prob(x, *keys.forward_args)  # noqa: E731
    torch.testing.assert_close(total, f(keys.x) - f(keys.baseline), atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("baseline", ["resample", "mean", "zeros"])
def test_shapley_values_sum_to_f_of_x_minus_f_of_the_baseline(baseline):
    net, obs = ActorAttentionNet(5, 6, 5, hidden=8), torch.randn(12, 5, 6)
    keys = KeyInputs(net, obs, baseline, seed=3)
    total = E.key_importance(net, keys, n_samples=3).sum(-1).flatten()
    f = lambda x: keys.log_prob(x, *keys.forward_args)  # noqa: E731
    torch.testing.assert_close(total, f(keys.x) - f(keys.baseline), atol=1e-5, rtol=1e-4)


def test_the_resampling_baseline_draws_each_key_only_from_other_states():
    s, n, d = 40, 4, 3
    obs = torch.arange(s, dtype=torch.float32).view(s, 1, 1).expand(s, n, d) * 10 + torch.arange(n).view(1, n, 1)
    net = ActorAttentionNet(n, d, 5, hidden=8)
    keys = KeyInputs(net, obs, "resample", seed=1)
    assert (keys.source != torch.arange(s).view(s, 1, 1)).all()  # never the state itself
    assert len(keys.source.unique()) > s // 2  # and spread over the other states
    base = keys.baseline.view(s, n, n - 1, d)
    state_of = torch.div(base[..., 0], 10, rounding_mode="floor")  # the state a baseline value comes from
    agent_of = base[..., 0] % 10  # and the agent: the same key (agent j) as in x
    assert torch.equal(state_of.long(), keys.source)
    assert torch.equal(agent_of.long(), keys.key_index.expand(s, n, n - 1))
    assert (base == base[..., :1]).all()  # one state per key: its entries are not mixed
    local = KeyInputs(LocalActorAttentionNet(ObservationLayout(3), 5, hidden=8), torch.randn(6, 3, 18), seed=2)
    assert (local.source != torch.arange(6).view(6, 1, 1)).all()
    with pytest.raises(ValueError, match="needs >= 2 states"):
        KeyInputs(net, obs[:1], "resample")
    with pytest.raises(ValueError, match="baseline must be one of"):
        KeyInputs(net, obs, "median")


def test_the_adversarial_search_moves_an_ignored_attention_freely_and_keeps_its_kl_bound():
    n = 4
    net, obs = ActorAttentionNet(n, 6, 5, hidden=8), torch.randn(10, n, 6)
    with torch.no_grad():
        net.value.weight.mul_(20.0)  # the attention output weighs heavily on the action
    r = E.adversarial_attention(net, obs, steps=60, kl_bound=0.01)
    assert r["max_kl"] <= 0.01 and r["pairs"] == 40
    free = r["ignoring_model"]["divergence"]
    # The model that ignores its attention can be moved almost to the farthest row (a one-hot on the
    # least-attended key); the model that reads it cannot go as far.
    assert free["median"] > 0.8 * r["max_divergence"]["median"]
    assert r["divergence"]["median"] < free["median"]
    assert r["uniform"]["within_bound"] <= 1.0 and r["uniform"]["divergence"]["median"] > 0


def test_logits_given_the_models_own_attention_are_its_logits():
    obs = torch.randn(5, 3, 18)
    for net in (ActorAttentionNet(3, 18, 5, hidden=8), ActorAttentionNet(3, 18, 5, hidden=8, share_head=True),
                LocalActorAttentionNet(ObservationLayout(3), 5, hidden=8)):
        logits, att = net(obs)
        torch.testing.assert_close(E.logits_given_attention(net, obs, att), logits, atol=1e-5, rtol=1e-5)


def test_cascading_randomization_leaves_the_attention_until_its_layers_and_moves_the_importance():
    net, obs = ActorAttentionNet(4, 6, 5, hidden=16), torch.randn(20, 4, 6)
    r = E.cascading_randomization(net, obs, n_samples=4, baseline="zeros")
    layers = r["layers"]
    assert layers[0].startswith("policy") and layers[-1] == "encoder"  # top first, then downward
    head = layers.index("value")
    assert all(rho == 1.0 for rho in r["attention"][: head + 1])  # the policy net, MLP and values come after it
    assert r["attention"][-1] < 0.9 and r["importance"][0] < 0.99
    assert len(r["attention"]) == len(r["importance"]) == len(layers)


def test_sufficiency_and_comprehensiveness_of_a_head_attending_to_the_key_the_action_reads():
    n = 5
    target = _targets(n)
    obs = _signal_states(n, 24)
    good = E.sufficiency_comprehensiveness(KeyInputs(_OneKeyNet(n, target, attend=target), obs, "zeros"), draws=4)
    assert good["k"] == [1, 2, 3]
    # Keeping the attended key keeps the action's probability; removing it drops it, more than random keys.
    assert good["sufficiency"]["attention"][0] == pytest.approx(good["original"], rel=1e-6)
    assert good["sufficiency"]["attention"][0] > good["sufficiency"]["random"][0]
    assert good["comprehensiveness"]["attention"][0] > good["comprehensiveness"]["random"][0] > 0


# -- the check in every picture --------------------------------------------------------------------


def _episode(**extra):
    from torchrl_actor_attn.explain import ExplanationEpisode

    return ExplanationEpisode(
        agent_pos=[[[-1, 0], [0, 1], [1, 0]]] * 2, landmark_pos=[[0, 0], [0, -1], [1, 1]],
        actor_attention=[[[0, 0.8, 0.2], [0.0, 0, 1.0], [0.1, 0.9, 0]]], **extra)


def test_the_grid_draws_importance_beside_attention_marks_mismatches_and_ignored_keys(tmp_path):
    import json

    import numpy as np

    from torchrl_actor_attn.explain import (
        draw_attention_grid,
        plot_attention_over_time,
        write_explanation,
    )

    importance = [[[0, 0.1, -0.3], [0.2, 0, 0.6], [0, 0.5, 0]]]  # agent 0: key 2 matters more than key 1
    ep = _episode(importance=importance, importance_baseline="resample")
    assert ep.importance_mismatch().tolist() == [[True, False, False]]
    fig = draw_attention_grid(ep, [1])
    first, second = fig.panel(0, 1), fig.panel(1, 1)
    assert first.mismatch and not second.mismatch
    assert first.importance == pytest.approx({1: 0.25, 2: 0.75})
    plain = draw_attention_grid(_episode(), [1])
    assert plain.panel(0, 1).importance == {} and not np.array_equal(plain.image, fig.image)
    # Agent 1's attention to agent 0 is exactly zero: drawn as "ignored", not as a missing arrow.
    zero = draw_attention_grid(ep, [1], targets=[1])
    assert zero.panel(1, 1).attention[0] == 0.0
    assert plot_attention_over_time(ep, dpi=40).shape[1] > plot_attention_over_time(_episode(), dpi=40).shape[1]
    files = write_explanation(ep, tmp_path, "e", gif=False)
    saved = json.loads((tmp_path / "e.json").read_text())["episode"]
    assert np.asarray(saved["importance"]).shape == np.asarray(saved["actor_attention"]).shape
    assert saved["importance_baseline"] == "resample" and saved["importance_mismatch"] == [[True, False, False]]
    assert set(files) == {"grid", "over_time", "episode"}
    with pytest.raises(ValueError, match="importance must have the shape of actor_attention"):
        _episode(importance=np.zeros((1, 3, 2)))


def test_explain_episode_records_the_importance_of_every_step_in_the_attentions_shape():
    from torchrl_actor_attn import make_policy, make_simple_spread_env
    from torchrl_actor_attn.explain import explain_episode

    env = make_simple_spread_env(max_cycles=5)
    torch.manual_seed(0)
    policy = make_policy(env, hidden=8)
    head = explain_episode(policy, env, seed=1, importance=True, n_samples=3)
    assert head.importance.shape == head.actor_attention.shape == (5, 3, 3)
    assert (head.importance.diagonal(axis1=-2, axis2=-1) == 0).all() and head.landmark_importance is None
    # The same importances as key_importance on the episode's own observations (resampled from its other steps).
    expected = E.key_importance(policy, torch.as_tensor(head.observations, dtype=torch.float32), n_samples=3)
    assert torch.allclose(torch.as_tensor(head.importance, dtype=torch.float32), expected, atol=1e-6)
    local = explain_episode(make_policy(env, "ac-local", hidden=8), env, seed=1, importance=True, n_samples=3)
    assert local.importance.shape == (5, 3, 3) and local.landmark_importance.shape == (5, 3, 3)
    assert local.importance_mismatch().shape == (5, 3)
    assert explain_episode(make_policy(env, hidden=8), env, seed=1).importance is None


def test_the_evidence_table_has_a_row_per_committed_model_measured_or_with_its_command(tmp_path, monkeypatch):
    import importlib.util
    import json
    from pathlib import Path

    from torchrl_actor_attn import make_policy, make_simple_spread_env

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location("evidence_table", root / "scripts" / "evidence_table.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    monkeypatch.setattr(script, "EVIDENCE", tmp_path)
    env = make_simple_spread_env(max_cycles=5)
    torch.manual_seed(0)
    report = E.faithfulness_report(make_policy(env, hidden=8), env, states=10, draws=2, n_samples=2,
                                   adversarial_states=4, adversarial_steps=3)
    (tmp_path / "pretrained_ac-head.json").write_text(json.dumps({**report, "command": "actor-attn faithfulness X"}))
    table = script.evidence_table().splitlines()
    assert len(table) == 2 + len(script.models()) + 2
    measured = next(line for line in table if line.startswith("| pretrained_ac-head |"))
    assert "| 3 / 2 | resample | 10 |" in measured and "`actor-attn faithfulness X`" in measured
    missing = next(line for line in table if line.startswith("| rover_ac-head__s0 |"))
    assert "not run yet" in missing and "results/scenarios/rover/runs/ac-head__s0/policy.pt" in missing
    assert str(tmp_path / "rover_ac-head__s0.json") in missing


def test_the_local_actors_ablation_is_its_slot_set_to_the_baseline_in_its_own_observation():
    """Key k of ac-local's agent i is entity slot k of i's own observation: ablating it equals editing
    those entries of the observation by hand (the attention's column k, the layout's slot k)."""
    layout = ObservationLayout(3)
    net = LocalActorAttentionNet(layout, 5, hidden=8)
    obs = torch.randn(6, 3, 18)
    keys = KeyInputs(net, obs, "zeros")
    imp = E.key_importance(net, keys, method="ablation")
    entities = net.layout.entities
    with torch.no_grad():
        own = net(obs)[0].log_softmax(-1).gather(-1, keys.actions.view(6, 3, 1)).squeeze(-1)
        for k, token in enumerate(entities):
            for i in range(3):
                edited = obs.clone()
                edited[:, i, torch.as_tensor(token.index).reshape(-1)] = 0.0
                logp = net(edited)[0][:, i].log_softmax(-1).gather(-1, keys.actions.view(6, 3)[:, i:i + 1]).squeeze(-1)
                torch.testing.assert_close(imp[:, i, k], own[:, i] - logp, atol=1e-5, rtol=1e-4)


# -- critics ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 5])  # 3: the critic's broadcast path, 5: its matmul path
def test_critic_importance_removes_a_key_from_one_agents_attention_and_adds_up(n):
    from torchrl_actor_attn.explain.importance import CriticKeyInputs, q_given_one_hot
    from torchrl_actor_attn.modules.critic import AttentionCriticNet, one_hot

    net = AttentionCriticNet(n, 4, 5, hidden=16, n_heads=2)
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(10, n, 4, generator=g), torch.randint(5, (10, n), generator=g)
    with torch.no_grad():
        q = net(obs, act)[0]
        torch.testing.assert_close(q_given_one_hot(net, obs, one_hot(act, 5, obs.dtype)), q, atol=1e-5, rtol=1e-5)
    keys = CriticKeyInputs(net, obs, act, "resample", seed=1)
    ablation = E.key_importance(None, keys, method="ablation")  # [S, N, N]
    # By hand: agent j's observation and action taken from the resampled state, everywhere; read Q_i.
    with torch.no_grad():
        for s in range(0, 10, 3):
            for i in range(n):
                for k, j in enumerate(keys.key_index[i].tolist()):
                    src = int(keys.source[s, i, k])
                    o, a = obs[s].clone(), act[s].clone()
                    o[j], a[j] = obs[src, j], act[src, j]
                    moved = net(o.unsqueeze(0), a.unsqueeze(0))[0][0, i, act[s, i]]
                    assert float(ablation[s, i, j]) == pytest.approx(float(q[s, i, act[s, i]] - moved), abs=1e-5)
    total = E.key_importance(None, keys, n_samples=3).sum(-1).flatten()  # efficiency
    f = lambda x: keys.log_prob(x, *keys.forward_args)  # noqa: E731
    torch.testing.assert_close(total, f(keys.x) - f(keys.baseline), atol=1e-5, rtol=1e-4)
    assert keys.attention.shape == (10, n, n) and torch.allclose(keys.attention.sum(-1), torch.ones(10, n))
    with pytest.raises(TypeError, match="AttentionCriticNet"):
        CriticKeyInputs(ActorAttentionNet(n, 4, 5, hidden=8), obs, act)


@pytest.mark.parametrize("variant", ["ac-head", "ac-local"])
def test_explain_records_importance_across_groups(variant):
    """simple_tag: ac-head attends over every agent of both groups (the block of observations),
    ac-local over each group's own entity slots; the importance has the attention's shape."""
    from torchrl_actor_attn import make_policy
    from torchrl_actor_attn.envs import make_env
    from torchrl_actor_attn.explain import explain_episode

    env = make_env("simple_tag", max_cycles=4)
    torch.manual_seed(0)
    ep = explain_episode(make_policy(env, variant, hidden=8), env, seed=2, steps=(1,), importance=True, n_samples=2)
    assert ep.importance.shape == ep.actor_attention.shape == (4, 4, 4)
    assert (ep.landmark_importance is None) == (variant == "ac-head")
    assert ep.to_dict()["importance_baseline"] == "resample"
