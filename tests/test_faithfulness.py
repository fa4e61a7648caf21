"""Rank agreement and deletion curves of the actor-attention, on hand-built actors whose truth is known.

Three kinds of actor, for N = 3, 4 and 5:

* *faithful*: an :class:`ActorAttentionNet` with hand-set weights whose attention ranks the other
  agents by fixed, well-separated scores and whose action depends only on ``x_i = sum_j att_ij
  v_j`` (the attention output) -> top-1 = 1, tau = 1, deletion in attention order beats random;
* *ignoring*: the same net with ``x_i`` disconnected from the logits -> every importance is 0,
  top-1 = chance, tau = 0 (undefined), no area between the deletion curves;
* *contrary*: a small :class:`ActorAttentionNet` subclass whose action depends only on the
  *least*-attended agent -> top-1 = 0, tau < 0, negative area.
"""

from __future__ import annotations

import importlib
import math

import pytest
import torch
from PIL import Image

from torchrl_actor_attn import ActorAttentionNet
from torchrl_actor_attn import explain as E


def _order(n: int, seed: int = 0) -> torch.Tensor:
    """``order[i]``: agent i's other agents from most to least attended (a seeded permutation)."""
    g = torch.Generator().manual_seed(seed)
    rows = []
    for i in range(n):
        others = torch.tensor([j for j in range(n) if j != i])
        rows.append(others[torch.randperm(n - 1, generator=g)])
    return torch.stack(rows)


def _scores(n: int, order: torch.Tensor, gap: float = 2.0) -> torch.Tensor:
    """Attention logits ``[N(i), N(j)]``: ``gap * (N - 2 - r)`` for the r-th most-attended agent."""
    s = torch.zeros(n, n)
    for i in range(n):
        for r, j in enumerate(order[i].tolist()):
            s[i, j] = gap * (n - 2 - r)
    return s


def _hand_net(n: int, order: torch.Tensor, x_matters: bool = True) -> ActorAttentionNet:
    """Observations ``[one-hot identity (N), signal]``; keys from the identity, values from the signal.

    ``q_i . k_j / sqrt(d)`` is the score of ``j`` in ``i``'s order, so the attention is fixed per
    (i, j) and a masked agent (identity kept by the baseline, signal set to 0) keeps its attention:
    masking ``j`` lowers ``x_i`` by ``att_ij * signal_j`` with ``signal in [1, 1.5]`` while
    consecutive attention weights differ by ``e^2``: importance order = attention order.
    """
    d, h, a = n + 1, n + 2, 5
    net = ActorAttentionNet(n, d, a, hidden=h, attend_dim=h)
    scores = _scores(n, order) * math.sqrt(h)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        for k in range(d):
            net.encoder.weight[:, k, k] = 1.0  # e = [identity, signal, 0]
        for i in range(n):
            net.query.weight[i, i, :n] = scores[i]  # q_i . identity_j = score_ij * sqrt(d)
        for k in range(n):
            net.key.weight[:, k, k] = 1.0
        net.value.weight[:, n, 0] = 1.0  # v_j = [signal_j, 0, ...]
        first, last = net.policy.layers
        if x_matters:
            first.weight[:, h, 0] = 1.0  # hidden unit = x_i[0]
        last.weight[:, 0, 0], last.weight[:, 0, 1] = 2.0, -2.0
    return net


def _states(n: int, s: int = 64, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    obs = torch.zeros(s, n, n + 1)
    obs[:, :, :n] = torch.eye(n)
    obs[:, :, n] = 1.0 + 0.5 * torch.rand(s, n, generator=g)
    return obs


def _baseline(n: int) -> torch.Tensor:
    base = torch.zeros(n, n + 1)
    base[:, :n] = torch.eye(n)  # keep the identity (hence the attention), zero the signal
    return base


class _ContraryNet(ActorAttentionNet):
    """Attention fixed by ``scores``; the action reads only the signal of i's *least*-attended agent."""

    def __init__(self, n: int, order: torch.Tensor):
        super().__init__(n, 2, 5, hidden=4)
        self.register_buffer("scores", _scores(n, order).masked_fill(torch.eye(n, dtype=torch.bool), -math.inf))
        self.register_buffer("least", order[:, -1])

    def _compute(self, observation, others):
        n = self.n_agents
        seen = observation.unsqueeze(-3).expand(*observation.shape[:-2], n, n, observation.shape[-1]) \
            if others is None else others  # seen[..., i, j, :]: what i's head sees of j
        att = torch.softmax(self.scores, -1).expand(*observation.shape[:-2], n, n)
        x = seen[..., torch.arange(n), self.least, 0]  # [*B, N]
        zero = torch.zeros_like(x)
        return torch.stack([2 * x, -2 * x, zero, zero, zero], -1), att


def _contrary_states(n: int, s: int = 64) -> torch.Tensor:
    g = torch.Generator().manual_seed(1)
    return torch.cat([1.0 + 0.5 * torch.rand(s, n, 1, generator=g), torch.zeros(s, n, 1)], -1)


# -- rank agreement --------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 4, 5])
def test_hand_built_net_attends_as_designed(n):
    order = _order(n)
    net, obs = _hand_net(n, order), _states(n)
    with torch.no_grad():
        att = net(obs)[1]
    ranked = att.argsort(-1, descending=True)[..., : n - 1]
    assert torch.equal(ranked, order.expand_as(ranked))  # every state, every target
    assert float(att.gather(-1, order[:, :1].expand(len(obs), n, 1)).min()) > 0.85


@pytest.mark.parametrize("n", [3, 4, 5])
def test_rank_agreement_of_an_actor_whose_attention_drives_the_policy(n):
    order = _order(n)
    r = E.rank_agreement(_hand_net(n, order), states=_states(n), baseline=_baseline(n), draws=50)
    assert r["top1"]["mean"] == 1.0 and r["top1"]["ci95"] == [1.0, 1.0]
    assert r["kendall_tau"]["mean"] == pytest.approx(1.0)
    assert r["undefined_tau"] == 0 and r["pairs"] == 64 * n and r["n_agents"] == n
    assert r["chance_top1"] == pytest.approx(1 / (n - 1))
    # The random-attention control on the same importances sits at chance.
    assert r["random_attention"]["top1"]["mean"] == pytest.approx(1 / (n - 1), abs=0.06)
    assert r["random_attention"]["kendall_tau"]["mean"] == pytest.approx(0.0, abs=0.08)
    by_rank = r["mean_importance_by_attention_rank"]
    assert len(by_rank) == n - 1 and all(a > b for a, b in zip(by_rank, by_rank[1:], strict=False))


@pytest.mark.parametrize("n", [3, 4, 5])
def test_rank_agreement_of_an_actor_that_ignores_its_attention(n):
    net = _hand_net(n, _order(n), x_matters=False)
    for method in ("shapley", "ablation", "integrated_gradients"):
        imp = E.key_importance(net, _states(n), method=method, baseline=_baseline(n), n_samples=4)
        assert float(imp.abs().max()) == 0.0, method
    r = E.rank_agreement(net, states=_states(n), baseline=_baseline(n))
    assert r["top1"]["mean"] == pytest.approx(1 / (n - 1))  # exactly chance: all tie for the top
    assert r["kendall_tau"]["mean"] == 0.0 and r["undefined_tau"] == r["pairs"]


def test_top1_splits_ties_of_the_attention_as_of_the_importance():
    """Uniform attention (ac-uniform) ties every key: its top-1 is chance, not whether the first key
    happens to be the most important."""
    from torchrl_actor_attn.explain.faithfulness import _top1

    n = 5
    valid = ~torch.eye(n, dtype=torch.bool)
    uniform = valid.double() / (n - 1)
    importance = torch.arange(n * n, dtype=torch.double).reshape(n, n)  # distinct: one most important key
    assert torch.allclose(_top1(uniform, importance, 0.0, valid), torch.full((n,), 1 / (n - 1), dtype=torch.double))
    peaked = torch.where(importance == importance.masked_fill(~valid, -1).amax(-1, keepdim=True), 0.9, 0.02) * valid
    assert torch.equal(_top1(peaked, importance, 0.0, valid), torch.ones(n, dtype=torch.double))


def test_the_erasure_and_deletion_order_breaks_exact_ties_at_random():
    """Uniform attention ranks no key above another: its "most-attended" key (decision flips) and
    its deletion order are drawn at random, not key 0 first; distinct attention keeps its order."""
    from torchrl_actor_attn.explain.faithfulness import _attention_order

    n, rows = 5, 4000
    valid = ~torch.eye(n, dtype=torch.bool)
    g = torch.Generator().manual_seed(0)
    order = _attention_order((valid.double() / (n - 1)).expand(rows, n, n), valid, g)  # [rows, N, K]
    assert (order[..., -1] == torch.arange(n)).all()  # the agent itself (invalid) is last
    first = torch.nn.functional.one_hot(order[..., 0], n).double().mean(0)  # [N, K]: how often key k leads
    assert torch.allclose(first, valid.double() / (n - 1), atol=0.03)
    att = torch.softmax(torch.randn(rows, n, n, generator=g), -1).masked_fill(~valid, 0.0)
    plain = att.masked_fill(~valid, -1.0).argsort(-1, descending=True)
    assert torch.equal(_attention_order(att, valid, g), plain)
    half = att.clone()
    half[..., 1:3] = 2.0  # a partial tie above every other weight: agent 0 leads with key 1 or 2, equally often
    lead = _attention_order(half, valid, g)[..., 0]
    share = (lead[:, 0] == 1).double().mean()
    assert torch.isin(lead[:, 0], torch.tensor([1, 2])).all() and 0.45 < float(share) < 0.55


@pytest.mark.parametrize("n", [3, 4, 5])
def test_erasing_the_most_attended_agent_flips_the_decision_and_every_captum_method_ranks_as_attention(n):
    order = _order(n)
    net = _hand_net(n, order)
    with torch.no_grad():  # action 1 wins once x_i falls below 0.5: only losing the most-attended agent does that
        net.policy.layers[-1].bias[:, 1] = 2.0
    r = E.rank_agreement(net, states=_states(n), baseline=_baseline(n), draws=50)
    flips = r["decision_flip"]
    assert flips["most_attended"]["mean"] == 1.0
    assert flips["random_key"]["mean"] == pytest.approx(1 / (n - 1), abs=0.08)  # a random agent: the top one by chance
    # x_i = sum_j att_ij signal_j: ablation and integrated gradients rank the agents as the attention does.
    for method in ("ablation", "integrated_gradients"):
        assert r[method]["top1"]["mean"] == 1.0, method
        assert r[method]["kendall_tau_with_shapley"]["mean"] == pytest.approx(1.0), method
    ignoring = E.rank_agreement(_hand_net(n, order, x_matters=False), states=_states(n), baseline=_baseline(n))
    assert ignoring["decision_flip"]["most_attended"]["mean"] == 0.0 == ignoring["decision_flip"]["random_key"]["mean"]
    assert ignoring["integrated_gradients"]["kendall_tau"]["mean"] == 0.0  # every attribution is zero: all ties


def test_the_suite_ranks_ac_locals_entity_slots():
    from torchrl_actor_attn import make_policy, make_simple_spread_env
    from torchrl_actor_attn.modules.local_actor import LocalActorAttentionNet

    torch.manual_seed(0)
    env = make_simple_spread_env(max_cycles=5)
    policy = make_policy(env, "ac-local", hidden=16)
    r = E.rank_agreement(policy, env, states=20, draws=4)
    assert (r["keys"], r["chance_top1"], r["pairs"]) == (5, 0.2, 60)  # 3 landmarks + 2 other agents
    d = E.deletion_curve(policy, env, states=20, draws=2)
    assert d["deleted"] == [0, 1, 2, 3, 4, 5] and d["kl_attention_order"][0] == 0.0
    net = E.actor_net(policy)
    with torch.no_grad():  # cut the head's output: no slot matters, so every importance is zero
        net.value.weight.zero_()
        net.value.bias.fill_(-1.0)
    states = E.sample_states(policy, env, 10)
    imp = E.key_importance(policy, states, n_samples=4)
    assert imp.shape == (10, 3, 5) and float(imp.abs().max()) < 1e-5  # sum_k att_k * c: rounding only
    assert E.rank_agreement(net, states=states, tie_tol=1e-6)["top1"]["mean"] == pytest.approx(0.2)
    assert isinstance(E.reinitialized_actor(policy), LocalActorAttentionNet)
    report = E.faithfulness_report(policy, env, states=10, draws=2, n_samples=2, adversarial_steps=5)
    assert report["rank_agreement"]["random_actor"]["keys"] == 5 and report["baseline"] == "resample"
    assert report["sanity"]["sufficiency"]["trained"]["k"] == [1, 2, 3, 4]


@pytest.mark.parametrize("n", [3, 4, 5])
def test_rank_agreement_of_an_actor_that_acts_on_its_least_attended_agent(n):
    order = _order(n, seed=2)
    r = E.rank_agreement(_ContraryNet(n, order), states=_contrary_states(n), baseline="zeros")
    assert r["top1"]["mean"] == 0.0
    # Only the least-attended agent matters: every untied pair is discordant.
    untied = n - 2  # pairs (least, other) among the N-1 others
    expected = -untied / math.sqrt(math.comb(n - 1, 2) * untied)
    assert r["kendall_tau"]["mean"] == pytest.approx(expected)
    assert r["mean_importance_by_attention_rank"][-1] > 0 and max(r["mean_importance_by_attention_rank"][:-1]) == 0


def test_with_three_agents_tau_follows_top1():
    net, obs = ActorAttentionNet(3, 6, 5, hidden=8), torch.randn(40, 3, 6)
    r = E.rank_agreement(net, states=obs, baseline="zeros", n_samples=4)
    assert r["kendall_tau"]["mean"] == pytest.approx(2 * r["top1"]["mean"] - 1, abs=1e-6)


def test_ablation_is_the_faithfulness_masking():
    """Captum's single-key ablation of key k = log pi(a) - log pi(a | k at the baseline), the masking
    that faithfulness and the deletion curves use, for every baseline."""
    from torchrl_actor_attn.explain.importance import KeyInputs

    net, obs = ActorAttentionNet(4, 6, 5, hidden=8), torch.randn(30, 4, 6)
    valid = ~torch.eye(4, dtype=torch.bool)
    for baseline in ("resample", "mean", "zeros"):
        keys = KeyInputs(net, obs, baseline)
        imp = E.key_importance(net, keys, method="ablation")
        masks = torch.eye(4, dtype=torch.bool)[:, None, None, :].expand(4, 30, 4, 4)  # mask m: key m out
        logp = keys.masked_logits(masks).log_softmax(-1).gather(-1, keys.actions.view(1, 30, 4, 1).expand(4, 30, 4, 1))
        own = keys.logits.log_softmax(-1).gather(-1, keys.actions.view(30, 4, 1))
        expected = (own.squeeze(-1).unsqueeze(0) - logp.squeeze(-1)).permute(1, 2, 0).masked_fill(~valid, 0.0)
        torch.testing.assert_close(imp, expected, atol=1e-5, rtol=1e-4)


def test_confidence_interval_resamples_episode_blocks():
    net, obs = ActorAttentionNet(3, 6, 5, hidden=8), torch.randn(40, 3, 6)
    per_state = E.rank_agreement(net, states=obs, block=1)
    per_block = E.rank_agreement(net, states=obs, block=10)
    one = E.rank_agreement(net, states=obs, block=40)
    assert per_state["top1"]["mean"] == per_block["top1"]["mean"] == one["top1"]["mean"]
    assert per_state["top1"]["blocks"] == 40 and per_block["top1"]["blocks"] == 4
    lo, hi = per_state["top1"]["ci95"]
    assert lo <= per_state["top1"]["mean"] <= hi and lo < hi
    assert one["top1"]["ci95"] == [one["top1"]["mean"]] * 2


def test_random_controls_are_seeded():
    net, obs = ActorAttentionNet(4, 6, 5, hidden=8), torch.randn(20, 4, 6)
    a, b = (E.rank_agreement(net, states=obs, random_seed=3, baseline="zeros") for _ in range(2))
    c = E.rank_agreement(net, states=obs, random_seed=4, baseline="zeros")
    assert a == b and a["random_attention"] != c["random_attention"]
    assert a["ablation"] == c["ablation"]  # a deterministic method on a fixed baseline does not depend on the seed


# -- deletion curves -------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [3, 4, 5])
def test_deletion_curve_of_an_actor_whose_attention_drives_the_policy(n):
    r = E.deletion_curve(_hand_net(n, _order(n)), states=_states(n), baseline=_baseline(n), draws=10)
    att, rnd = r["kl_attention_order"], r["kl_random_order"]
    assert r["deleted"] == list(range(n)) and att[0] == rnd[0] == 0.0
    assert att[-1] == pytest.approx(rnd[-1], rel=1e-5) and r["kl_all_masked"] == pytest.approx(att[-1], rel=1e-5)
    assert all(a > b for a, b in zip(att[1:-1], rnd[1:-1], strict=True))  # attention order destroys faster
    assert all(b > a for a, b in zip(att, att[1:], strict=False))  # monotone: every deletion lowers x_i
    assert r["area_between"] > 0.1 and r["area_ci95"][0] > 0


@pytest.mark.parametrize("n", [3, 5])
def test_deletion_curve_of_actors_that_ignore_or_contradict_their_attention(n):
    flat = E.deletion_curve(_hand_net(n, _order(n), x_matters=False), states=_states(n), baseline=_baseline(n))
    assert flat["kl_attention_order"] == [0.0] * n and flat["area_between"] == 0.0
    contrary = E.deletion_curve(_ContraryNet(n, _order(n)), states=_contrary_states(n), baseline="zeros")
    # The agent that matters is deleted last in attention order: that curve stays at 0 until the end.
    assert contrary["kl_attention_order"][1:-1] == [0.0] * (n - 2)
    assert contrary["area_between"] < -0.1


def test_deletion_plot(tmp_path):
    n = 4
    good = E.deletion_curve(_hand_net(n, _order(n)), states=_states(n), baseline=_baseline(n), draws=3)
    bad = E.deletion_curve(_ContraryNet(n, _order(n)), states=_contrary_states(n), baseline="zeros", draws=3)
    path = E.plot_deletion_curves({"faithful": good, "contrary": bad}, tmp_path / "d.png", dpi=50)
    with Image.open(path) as im:
        assert im.format == "PNG" and im.size[0] > im.size[1]  # two panels side by side
    assert not list(tmp_path.glob("*.tmp*"))


def test_rank_and_deletion_bad_input():
    net = ActorAttentionNet(4, 6, 5, hidden=8)
    obs = torch.randn(5, 4, 6)
    with pytest.raises(ValueError, match=">= 3 agents"):
        E.rank_agreement(ActorAttentionNet(2, 6, 5, hidden=8), states=torch.randn(3, 2, 6))
    with pytest.raises(ValueError, match="draws must be an int >= 1"):
        E.rank_agreement(net, states=obs, draws=0)
    with pytest.raises(ValueError, match="block must be an int >= 1"):
        E.deletion_curve(net, states=obs, block=0)
    with pytest.raises(ValueError, match="baseline"):
        E.deletion_curve(net, states=obs, baseline="median")
    with pytest.raises(ValueError, match="non-empty dict"):
        E.plot_deletion_curves({}, "x.png")


def test_the_suite_runs_across_groups_on_the_block_observations():
    from torchrl_actor_attn import make_policy
    from torchrl_actor_attn.envs import make_env
    F = importlib.import_module("torchrl_actor_attn.explain.faithfulness")  # the package exports a function of that name
    from torchrl_actor_attn.modules.actor import CrossGroupActorAttentionNet

    torch.manual_seed(0)
    env = make_env("simple_world_comm", max_cycles=4)  # leadadversary 1 x 20 actions, adversary 3 x 5, agent 2 x 5
    policy = make_policy(env, "ac-head", hidden=16)
    groups = policy.groups
    states = E.sample_states(policy, env, 8)
    assert states.shape == (8, 6, groups.block_width)
    keys = F._prepare(policy, None, states, 0, "mean", "test")
    obs, logits = keys.obs, keys.logits
    net = next(m for m in policy.modules() if isinstance(m, CrossGroupActorAttentionNet))
    offsets = [sum(groups.obs_dims[:k]) for k in range(len(groups))]
    per_group = [part[..., o:o + d] for part, o, d in zip(groups.split(obs, -2), offsets, groups.obs_dims)]
    with torch.no_grad():
        expected = net(*per_group)
    for rows, n_actions, want in zip(groups.split(logits, -2), groups.n_actions, expected):
        torch.testing.assert_close(rows[..., :n_actions], want)  # the policy's own logits
        assert (rows[..., n_actions:] == -1e4).all()  # actions the group lacks never count
    r = E.rank_agreement(policy, states=states, draws=2)
    assert (r["keys"], r["n_agents"]) == (5, 6)
    assert getattr(E.reinitialized_actor(policy), "groups", None) is groups


# ------------------------------------------------------------------------------------ the critic's attention


def test_critic_rank_agreement_ranks_the_critics_keys_and_a_uniform_critic_scores_chance():
    from torchrl_actor_attn import make_critic, make_policy, make_simple_spread_env
    from torchrl_actor_attn.explain import critic_net, critic_rank_agreement, sample_state_actions

    env = make_simple_spread_env(max_cycles=4)
    policy = make_policy(env, "c-head", hidden=8)
    obs, actions = sample_state_actions(policy, env, states=8)
    assert obs.shape == (8, 3, 18) and actions.shape == (8, 3) and actions.dtype == torch.long
    critic = make_critic(env, "c-head", hidden=8, n_heads=2)
    r = critic_rank_agreement(critic, policy, env, states=8, draws=2, n_samples=4)
    assert set(r) == {"target", "trained", "random_critic"}
    assert r["trained"]["keys"] == 2 and r["trained"]["chance_top1"] == 0.5 and r["trained"]["pairs"] == 24
    assert "Q-value" in r["trained"]["importance_method"]
    # A uniform critic ties every key: its most-attended key is chance, whatever the importance.
    uniform = make_critic(env, "ac-uniform", hidden=8, n_heads=2)
    assert critic_net(uniform).uniform
    u = critic_rank_agreement(uniform, policy, env, states=8, draws=2, n_samples=4)["trained"]
    assert u["top1"]["mean"] == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(TypeError, match="AttentionCriticNet"):
        critic_net(policy)


def test_faithfulness_cli_ranks_c_heads_critic_and_says_when_it_cannot(tmp_path, capsys):
    import json

    from torchrl_actor_attn.cli import main

    run = tmp_path / "run"
    assert main(["train", "--variant", "c-head", "--episodes", "4", "--num-envs", "1", "--batch-size", "32",
                 "--hidden", "8", "--n-heads", "2", "--eval-every", "0", "--progress", "false",
                 "--run-dir", str(run)]) == 0
    out = tmp_path / "f.json"
    assert main(["faithfulness", str(run / "last.pt"), "--states", "8", "--draws", "2", "--n-samples", "2",
                 "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["variant"] == "c-head" and report["critic"]["trained"]["keys"] == 2
    assert "top-1 agreement of the critic's attention" in capsys.readouterr().out
    assert main(["faithfulness", str(run / "last.pt"), "--no-critic", "--out", str(tmp_path / "g.json")]) == 2
    assert "no actor-attention; its critic's attention is ranked instead" in capsys.readouterr().err
    assert not (tmp_path / "g.json").exists()
