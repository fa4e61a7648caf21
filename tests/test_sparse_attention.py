"""Sparse actor-attention: sparsemax and 1.5-entmax, exact zeros, and what a zero weight guarantees."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from torchrl_actor_attn import make_policy, make_simple_spread_env
from torchrl_actor_attn.envs.layout import ObservationLayout
from torchrl_actor_attn.modules.actor import ActorAttentionNet, CrossGroupActorAttentionNet
from torchrl_actor_attn.modules.attention_maps import (
    ATTENTION_MAPS,
    attention_weights,
    entmax15,
    sparsemax,
)
from torchrl_actor_attn.modules.local_actor import LocalActorAttentionNet
from torchrl_actor_attn.training import TrainConfig, Trainer
from torchrl_actor_attn.training.config import ACTOR_ATTENTIONS
from torchrl_actor_attn.training.restore import load_policy

ROOT = Path(__file__).resolve().parents[1]
SPARSE = ("sparsemax", "entmax15")


def test_the_config_names_the_modules_mappings():
    assert ACTOR_ATTENTIONS == ATTENTION_MAPS


@pytest.mark.parametrize("name", SPARSE)
def test_the_mappings_match_the_entmax_package_values_and_gradients(name):
    entmax = pytest.importorskip("entmax")
    reference = {"sparsemax": entmax.sparsemax, "entmax15": entmax.entmax15}[name]
    ours = {"sparsemax": sparsemax, "entmax15": entmax15}[name]
    torch.manual_seed(0)
    for k in (1, 2, 5, 11):
        z = (torch.randn(200, k) * 3).requires_grad_(True)
        z_ref = z.detach().clone().requires_grad_(True)
        p, p_ref = ours(z), reference(z_ref, dim=-1)
        torch.testing.assert_close(p, p_ref, rtol=0, atol=1e-6)
        assert torch.equal(p == 0, p_ref == 0)  # the same support, exactly
        g = torch.randn(200, k)
        (p * g).sum().backward()
        (p_ref * g).sum().backward()
        torch.testing.assert_close(z.grad, z_ref.grad, rtol=0, atol=1e-5)
    assert (p == 0).any()  # the check above saw zeros


@pytest.mark.parametrize("name", ["sparsemax", "entmax15"])
def test_a_score_exactly_at_the_threshold_gets_weight_zero_and_no_gradient(name):
    # sparsemax([1, 0, -3]): the support is {0} and tau = 0, so the second score sits exactly on the
    # threshold (bfloat16-rounded scores land there often). Its weight is 0, and so must be its gradient.
    z = torch.tensor([1.0, 0.0, -3.0]) if name == "sparsemax" else torch.tensor([2.0, 0.0, -3.0])
    mapping = {"sparsemax": sparsemax, "entmax15": entmax15}[name]
    p = mapping(z)
    assert p.tolist() == [1.0, 0.0, 0.0]
    jacobian = torch.autograd.functional.jacobian(mapping, z)
    assert torch.equal(jacobian, torch.zeros(3, 3))


@pytest.mark.parametrize("name", SPARSE)
def test_the_mappings_run_under_vmap_and_func_grad(name):
    fn = {"sparsemax": sparsemax, "entmax15": entmax15}[name]
    z = torch.randn(7, 3, 6) * 3
    torch.testing.assert_close(torch.vmap(fn)(z), fn(z))
    grads = torch.func.vmap(torch.func.grad(lambda x: (fn(x) * torch.arange(6.0)).sum()))(z.reshape(-1, 6))
    z_ = z.reshape(-1, 6).clone().requires_grad_(True)
    (fn(z_) * torch.arange(6.0)).sum().backward()
    torch.testing.assert_close(grads, z_.grad)


@pytest.mark.parametrize("name", ATTENTION_MAPS)
def test_masked_keys_get_exact_zeros_and_rows_sum_to_one(name):
    torch.manual_seed(1)
    scores = torch.randn(50, 6) * 2
    mask = torch.rand(50, 6) < 0.3
    mask[0] = True  # a row with nothing to attend
    att = attention_weights(scores, name, mask=mask)
    assert torch.equal(att[mask], torch.zeros(int(mask.sum())))
    assert torch.equal(att[0], torch.zeros(6))
    torch.testing.assert_close(att[1:].sum(-1), torch.ones(49))
    assert (att >= 0).all() and att.isfinite().all()


def _sharpen(net) -> None:
    """Scale the query up so that random weights give sparse rows (small scores keep every key)."""
    with torch.no_grad():
        net.query.weight.mul_(30.0)


def _grad_of_logits(net, inputs: torch.Tensor, forward) -> torch.Tensor:
    """``d logits[b, i, a] / d inputs``, summed over the batch (samples are independent), per (i, a)."""
    inputs = inputs.clone().requires_grad_(True)
    logits, attention = forward(net, inputs)
    grads = []
    for i in range(logits.shape[-2]):
        row = []
        for a in range(logits.shape[-1]):
            (g,) = torch.autograd.grad(logits[..., i, a].sum(), inputs, retain_graph=True)
            row.append(g)
        grads.append(torch.stack(row))
    return torch.stack(grads), attention.detach()  # [N(i), A, *inputs.shape]


def _check_ac_head_zero_weight_keys_have_no_influence(net, obs: torch.Tensor) -> int:
    """For ac-head: d logits_i / d (what i's head sees of j) is exactly 0 where att_ij == 0."""
    n = obs.shape[-2]
    others = obs.unsqueeze(-3).expand(*obs.shape[:-2], n, n, obs.shape[-1]).contiguous()
    grads, att = _grad_of_logits(net, others, lambda m, x: m(obs, x))  # grads [N(i), A, B, N(i'), N(j), F]
    zeros = 0
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            ignored = att[:, i, j] == 0  # [B]
            zeros += int(ignored.sum())
            g = grads[i, :, :, i, j, :]  # [A, B, F]: agent i's logits wrt what i sees of j
            assert torch.equal(g[:, ignored], torch.zeros_like(g[:, ignored])), (i, j)
            assert (g[:, ~ignored] != 0).any() or not (~ignored).any()  # attended keys do move the logits
    return zeros


def _check_ac_local_zero_weight_slots_have_no_influence(net: LocalActorAttentionNet, obs: torch.Tensor) -> int:
    """For ac-local: d logits_i / d (agent i's own features of slot k) is exactly 0 where att_ik == 0."""
    grads, att = _grad_of_logits(net, obs, lambda m, x: m(x))  # grads [N(i), A, B, N, F]
    zeros = 0
    for i in range(obs.shape[-2]):
        for k, token in enumerate(net.layout.entities):
            ignored = att[:, i, k] == 0
            zeros += int(ignored.sum())
            g = grads[i][:, :, i][..., list(token.index)]  # [A, B, w_k]
            assert torch.equal(g[:, ignored], torch.zeros_like(g[:, ignored])), (i, k)
    return zeros


@pytest.mark.parametrize("name", SPARSE)
@pytest.mark.parametrize("n", [3, 5])
def test_ac_head_a_zero_weight_agent_has_no_local_influence(name, n):
    torch.manual_seed(n)
    obs_dim = ObservationLayout(n).obs_dim
    net = ActorAttentionNet(n, obs_dim, 5, hidden=16, attention=name)
    _sharpen(net)
    zeros = _check_ac_head_zero_weight_keys_have_no_influence(net, torch.randn(32, n, obs_dim))
    assert zeros > 0  # the property was tested on real zeros


@pytest.mark.parametrize("name", SPARSE)
@pytest.mark.parametrize("n", [3, 6])
def test_ac_local_a_zero_weight_slot_has_no_local_influence(name, n):
    torch.manual_seed(n)
    net = LocalActorAttentionNet(ObservationLayout(n), 5, hidden=16, attention=name)
    _sharpen(net)
    zeros = _check_ac_local_zero_weight_slots_have_no_influence(net, torch.randn(32, n, ObservationLayout(n).obs_dim))
    assert zeros > 0


def test_softmax_weights_are_never_exactly_zero_so_every_key_moves_the_logits():
    torch.manual_seed(0)
    net = ActorAttentionNet(3, 18, 5, hidden=16)
    _sharpen(net)
    _, att = net(torch.randn(32, 3, 18))
    off_diagonal = att[:, ~torch.eye(3, dtype=torch.bool)]
    assert (off_diagonal > 0).all()  # the control: only a sparse mapping makes "ignored" exact


@pytest.mark.parametrize("variant", ["ac-head", "ac-local"])
def test_a_briefly_trained_sparse_model_keeps_the_guarantee_under_bfloat16(variant, tmp_path):
    cfg = TrainConfig(variant=variant, actor_attention="sparsemax", episodes=24, batch_size=64, hidden=16,
                      n_heads=2, eval_every=0, progress=False, device="cpu", precision="bfloat16",
                      num_envs=4, run_dir=str(tmp_path / "run"))
    Trainer(cfg).run()
    assert json.loads((tmp_path / "run" / "config.json").read_text())["actor_attention"] == "sparsemax"
    policy, env, config = load_policy(tmp_path / "run" / "last.pt")
    assert config.actor_attention == "sparsemax"
    net = next(m for m in policy.modules() if isinstance(m, (ActorAttentionNet, LocalActorAttentionNet)))
    assert net.attention == "sparsemax"
    _sharpen(net)  # 24 episodes leave the scores small; the guarantee must hold at any weights
    env.set_seed(0)
    # A random rollout's states and scaled copies of them, so that some weights are exactly 0 whatever the run.
    obs = torch.cat([env.rollout(8)["agent", "observation"] * scale for scale in (1.0, 3.0, 10.0)])
    with torch.autocast("cpu", dtype=torch.bfloat16):
        if variant == "ac-head":
            zeros = _check_ac_head_zero_weight_keys_have_no_influence(net, obs)
        else:
            zeros = _check_ac_local_zero_weight_slots_have_no_influence(net, obs)
    assert zeros > 0


def _committed_sparse_policies() -> list[Path]:
    found = []
    for config in sorted(ROOT.glob("results/**/config.json")):
        if json.loads(config.read_text()).get("actor_attention", "softmax") != "softmax":
            found += [p for p in (config.parent / "policy.pt",) if p.exists()]
    return found


@pytest.mark.parametrize("path", _committed_sparse_policies(), ids=lambda p: str(p.parent.relative_to(ROOT)))
def test_committed_sparse_models_keep_the_guarantee(path):
    policy, env, config = load_policy(path)
    net = next(m for m in policy.modules() if isinstance(m, (ActorAttentionNet, LocalActorAttentionNet)))
    td = env.rollout(10, policy)
    cross = next((m for m in policy.modules() if isinstance(m, CrossGroupActorAttentionNet)), None)
    # Across groups (Rover-Tower) the head reads every group's observations padded into one block.
    states = cross.groups.block([td[g, "observation"] for g in cross.groups.names]) if cross is not None \
        else td[next(iter(env.group_map)), "observation"]
    # The rollout's states and scaled copies of them: a model trained to 20k episodes keeps almost every
    # key at its own states (docs/variants.md), and the guarantee must hold wherever a weight is 0.
    obs = torch.cat([states * scale for scale in (1.0, 3.0, 10.0)])
    if isinstance(net, LocalActorAttentionNet):
        zeros = _check_ac_local_zero_weight_slots_have_no_influence(net, obs)
    else:
        zeros = _check_ac_head_zero_weight_keys_have_no_influence(net, obs)
    assert zeros > 0


def test_sparse_attention_needs_a_learned_actor_head():
    env = make_simple_spread_env(seed=0)
    with pytest.raises(ValueError, match="needs a learned actor head; variant 'c-head' has none"):
        make_policy(env, "c-head", actor_attention="sparsemax")
    with pytest.raises(ValueError, match="uniform attention"):
        TrainConfig(variant="ac-uniform", actor_attention="entmax15").validate()
    with pytest.raises(ValueError, match="actor_attention must be one of softmax, sparsemax, entmax15"):
        TrainConfig(actor_attention="sparse").validate()
    with pytest.raises(ValueError, match="attention must be one of"):
        ActorAttentionNet(3, 18, 5, attention="relu")


@pytest.mark.parametrize("name", SPARSE)
def test_a_sparse_policy_writes_sparse_rows_in_an_env(name):
    env = make_simple_spread_env(seed=0)
    policy = make_policy(env, "ac-head", hidden=16, actor_attention=name)
    _sharpen(next(m for m in policy.modules() if isinstance(m, ActorAttentionNet)))
    td = env.rollout(20, policy)
    att = td["agent", "actor_attention"]
    torch.testing.assert_close(att.sum(-1), torch.ones(att.shape[:-1]))
    assert torch.equal(att.diagonal(dim1=-2, dim2=-1), torch.zeros(att.shape[:-1]))
    assert (att[..., ~torch.eye(3, dtype=torch.bool)] == 0).any()


def test_todays_ac_local_checkpoints_give_the_same_logits():
    """The one-product ac-local forward against logits that the forward of 9b1e7c1 gave on its checkpoints."""
    reference = torch.load(Path(__file__).parent / "data" / "ac_local_reference.pt")
    for name, ref in reference.items():
        policy, _, _ = load_policy(ROOT / ref["checkpoint"])
        net = next(m for m in policy.modules() if isinstance(m, LocalActorAttentionNet))
        with torch.no_grad():
            logits, attention = net(ref["observation"])
        torch.testing.assert_close(logits, ref["logits"], rtol=0, atol=1e-5, msg=name)
        torch.testing.assert_close(attention, ref["entity_attention"], rtol=0, atol=1e-6, msg=name)


@pytest.mark.parametrize("variant", ["ac-head", "ac-local"])
def test_sparsity_counts_exact_zeros_among_attendable_keys_only(variant):
    from torchrl_actor_attn.envs import make_env
    from torchrl_actor_attn.explain.sparsity import attention_sparsity

    # Partial observability pads slots: they are never attendable, so softmax's share stays 0.
    env = make_env("simple_spread", N=4, num_agent_neighbors=2, max_cycles=4) if variant == "ac-local" \
        else make_simple_spread_env(max_cycles=4)
    soft = attention_sparsity(make_policy(env, variant, hidden=8), env, episodes=2)
    assert soft["exact_zero_share"] == 0.0 and soft["mean_keys_kept"] == soft["mean_attendable_keys"]
    sparse_policy = make_policy(env, variant, hidden=8, actor_attention="sparsemax")
    _sharpen(next(m for m in sparse_policy.modules() if isinstance(m, (ActorAttentionNet, LocalActorAttentionNet))))
    sparse = attention_sparsity(sparse_policy, env, episodes=2)
    assert sparse["rows"] == soft["rows"] and sparse["keys"] == soft["keys"]
    assert 0 < sparse["exact_zero_share"] < 1 and 1 <= sparse["mean_keys_kept"] < sparse["mean_attendable_keys"]
    assert sum(sparse["kept_histogram"]) == sparse["rows"] and sparse["kept_histogram"][0] == 0


def test_sparsity_of_a_policy_across_groups_skips_each_agents_own_column():
    from torchrl_actor_attn.envs import make_env
    from torchrl_actor_attn.explain.sparsity import attention_sparsity

    env = make_env("simple_tag", max_cycles=3)
    s = attention_sparsity(make_policy(env, hidden=8), env, episodes=1)
    assert s["rows"] == 4 * 3 and s["mean_attendable_keys"] == 3 and s["exact_zero_share"] == 0.0
    # each group's rows: 3 adversaries and 1 agent, 3 steps each
    assert {g: v["rows"] for g, v in s["groups"].items()} == {"adversary": 9, "agent": 3}
    assert sum(v["keys"] for v in s["groups"].values()) == s["keys"]
    with pytest.raises(ValueError, match="no actor attention head"):
        attention_sparsity(make_policy(env, "c-head", hidden=8), env, episodes=1)
