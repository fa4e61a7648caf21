"""Attention scored against Rover-Tower's true partners: exact for a hand-built attention, and through the CLI."""

from __future__ import annotations

import json

import pytest
import torch

from torchrl_actor_attn import make_policy
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.envs import make_env
from torchrl_actor_attn.envs.rover_tower import true_partners
from torchrl_actor_attn.envs.utils import env_world
from torchrl_actor_attn.explain import partner_attention
from torchrl_actor_attn.modules.scripted import RoverTowerOracle


class _KnownAttention:
    """The oracle's actions, with an actor-attention of 1 on each agent's true partner (or on another agent)."""

    def __init__(self, env, wrong: bool = False, uniform: bool = False):
        self.env, self.wrong, self.uniform, self.oracle = env, wrong, uniform, RoverTowerOracle()
        self.names = [n for g in env.group_map for n in env.group_map[g]]

    def __call__(self, td):
        td = self.oracle(td)
        partners = true_partners(env_world(self.env))
        n = len(self.names)
        att = torch.zeros(n, n)
        for i, name in enumerate(self.names):
            j = self.names.index(partners[name])
            if self.wrong:  # the agent after the partner, skipping itself
                j = (j + 1) % n if (j + 1) % n != i else (j + 2) % n
            att[i, j] = 1.0
        if self.uniform:  # every weight tied: 1 / (N - 1) off the diagonal
            att = (1 - torch.eye(n)) / (n - 1)
        td.set(("rover", "actor_attention"), att[:4])
        td.set(("tower", "actor_attention"), att[4:])
        return td


@pytest.mark.parametrize(("wrong", "expected"), [(False, 1.0), (True, 0.0)])
def test_a_known_attention_scores_exactly(wrong, expected):
    env = make_env("rover_tower", max_cycles=5)
    r = partner_attention(_KnownAttention(env, wrong), env, "rover_tower", episodes=3)
    for group in ("rover", "tower"):
        assert r["actor"][group]["mean_attention"]["mean"] == pytest.approx(expected)
        assert r["actor"][group]["top1"]["mean"] == pytest.approx(expected)
        elsewhere = sum(v["mean"] for v in r["actor"][group]["elsewhere"].values())
        assert elsewhere == pytest.approx(1 - expected)  # what the partner does not get goes to someone else
        assert r["actor"][group]["per_agent"] == pytest.approx([expected] * 4)
    assert r["critic"] is None and r["uniform"] == pytest.approx(1 / 7)


def test_a_uniform_attention_splits_its_ties():
    """Uniform rows tie every other agent for the largest weight: top-1 is 1 / (N - 1), as by chance,
    not the first index's hit."""
    env = make_env("rover_tower", max_cycles=4)
    r = partner_attention(_KnownAttention(env, uniform=True), env, "rover_tower", episodes=2)
    for group in ("rover", "tower"):
        assert r["actor"][group]["top1"]["mean"] == pytest.approx(1 / 7)
        assert r["actor"][group]["mean_attention"]["mean"] == pytest.approx(1 / 7)
        # the other 6: 3 of each group (4 rovers and 4 towers, the agent itself and its partner left out)
        assert {h: v["mean"] for h, v in r["actor"][group]["elsewhere"].items()} == pytest.approx(
            {"rover": 3 / 7, "tower": 3 / 7})


def test_an_untrained_attention_sits_near_uniform_and_other_scenarios_are_refused():
    env = make_env("rover_tower", max_cycles=5)
    torch.manual_seed(0)
    r = partner_attention(make_policy(env, hidden=16), env, "rover_tower", episodes=3)
    assert abs(r["actor"]["rover"]["mean_attention"]["mean"] - 1 / 7) < 0.02
    with pytest.raises(ValueError, match="'simple_tag' declares no ground truth"):
        partner_attention(make_policy(make_env("simple_tag"), hidden=8), make_env("simple_tag"), "simple_tag")


def _tiny_run_faithfulness(scenario: str, run, out, variant: str = "ac-head") -> dict:
    """Train a few episodes of ``scenario`` into ``run``, then ``actor-attn faithfulness`` it into ``out``."""
    assert main(["train", "--scenario", scenario, "--variant", variant, "--episodes", "4", "--num-envs", "2", "--max-cycles", "6",
                 "--batch-size", "16", "--hidden", "16", "--n-heads", "2", "--eval-every", "0", "--progress", "false",
                 "--run-dir", str(run)]) == 0
    assert main(["faithfulness", str(run / "last.pt"), "--episodes", "2", "--states", "12", "--draws", "2",
                 "--n-samples", "4", "--adversarial-states", "4", "--adversarial-steps", "10", "--out", str(out)]) == 0
    return json.loads(out.read_text())


def test_faithfulness_and_explain_report_the_true_partner_on_rover_tower(tmp_path, capsys):
    run, out = tmp_path / "run", tmp_path / "gt.json"
    report = _tiny_run_faithfulness("rover_tower", run, out)
    assert set(report) >= {"trained", "reinitialized", "uniform", "scenario", "suite"}
    suite = report["suite"]["rank_agreement"]["trained"]  # the masking suite too, over the 7 other agents
    assert (suite["keys"], suite["states"]) == (7, 12) and out.with_suffix(".png").is_file()
    assert set(report["trained"]["actor"]) == set(report["trained"]["critic"]) == {"rover", "tower"}
    assert len(report["trained"]["critic"]["rover"]["heads"]) == 2
    assert "on their true partner" in capsys.readouterr().out
    assert main(["explain", str(run / "last.pt"), "--steps", "1-2", "--no-gif", "--out", str(tmp_path / "ex")]) == 0
    assert "rover agents on their true partner" in capsys.readouterr().out
    assert "ground_truth" in json.loads((tmp_path / "ex" / "seed0.json").read_text())
    # One rover under two pairings, one row each (its actor-attention and the critic's).
    assert main(["explain", str(run / "last.pt"), "--compare-seeds", "0", "3", "--agent", "rover_1", "--steps", "1-2",
                 "--out", str(tmp_path / "cmp")]) == 0
    assert {p.name for p in (tmp_path / "cmp").iterdir()} == {"agent_rover_1_seeds_0_3.png",
                                                              "agent_rover_1_seeds_0_3_critic.png"}
    capsys.readouterr()
    assert main(["explain", str(run / "last.pt"), "--compare-seeds", "0", "--agent", "rover_9", "--out", str(tmp_path)]) == 2
    assert "--agent 'rover_9' is not an agent of the env: rover_0" in capsys.readouterr().err


def test_no_suite_scores_the_true_partner_alone_and_is_refused_on_simple_spread(tmp_path, capsys):
    """``--no-suite``: the partner scores of the full report, without the (long) masking and Shapley suite."""
    run, full = tmp_path / "run", tmp_path / "full.json"
    report = _tiny_run_faithfulness("rover_tower", run, full)
    quick = tmp_path / "quick.json"
    assert main(["faithfulness", str(run / "last.pt"), "--episodes", "2", "--no-suite", "--out", str(quick)]) == 0
    partner = json.loads(quick.read_text())
    assert "suite" not in partner and not quick.with_suffix(".png").exists()
    assert partner["trained"] == report["trained"] and partner["reinitialized"] == report["reinitialized"]
    assert "--no-suite" in partner["command"] and "on their true partner" in capsys.readouterr().out
    spread = tmp_path / "spread"
    assert main(["train", "--variant", "ac-head", "--episodes", "2", "--num-envs", "1", "--max-cycles", "4",
                 "--batch-size", "8", "--hidden", "8", "--eval-every", "0", "--progress", "false",
                 "--run-dir", str(spread)]) == 0
    capsys.readouterr()
    assert main(["faithfulness", str(spread / "last.pt"), "--no-suite", "--out", str(tmp_path / "s.json")]) == 2
    assert "--no-suite leaves out the masking and Shapley suite" in capsys.readouterr().err


def test_faithfulness_of_an_mlp_actor_scores_the_critic_alone(tmp_path, capsys):
    """c-head (MAAC: an MLP actor) has no actor-attention: its report scores the critic's attention only."""
    report = _tiny_run_faithfulness("rover_tower", tmp_path / "run", tmp_path / "c.json", variant="c-head")
    assert report["trained"]["actor"] is None and report["reinitialized"]["actor"] is None
    assert set(report["trained"]["critic"]) == {"rover", "tower"} and "suite" not in report
    assert "trained critic attention of the rover agents" in capsys.readouterr().out


def test_faithfulness_of_a_policy_only_file_needs_no_critic(tmp_path, capsys):
    """``report --out`` keeps a run's policy without its critic: ``faithfulness`` says to pass
    ``--no-critic``, and with it scores the actor-attention alone."""
    from torchrl_actor_attn.pretrained import export_policy

    run = tmp_path / "run"
    _tiny_run_faithfulness("rover_tower", run, tmp_path / "full.json")
    export_policy(run / "last.pt", tmp_path / "policy.pt", "ac-head__s0")
    capsys.readouterr()
    args = ["faithfulness", str(tmp_path / "policy.pt"), "--episodes", "2", "--states", "12", "--draws", "2",
            "--n-samples", "4", "--adversarial-states", "4", "--adversarial-steps", "10", "--out", str(tmp_path / "policy.json")]
    assert main(args) == 2 and "pass --no-critic to leave the critic's attention out" in capsys.readouterr().err
    assert main([*args, "--no-critic"]) == 0
    report = json.loads((tmp_path / "policy.json").read_text())
    full = json.loads((tmp_path / "full.json").read_text())
    assert report["trained"]["critic"] is None and report["trained"]["actor"] == full["trained"]["actor"]


def test_attention_per_group_sums_to_one_and_faithfulness_reports_it_on_simple_tag(tmp_path, capsys):
    from torchrl_actor_attn.explain import group_attention

    env = make_env("simple_tag", max_cycles=4)
    r = group_attention(make_policy(env, hidden=8), env, episodes=3)
    adversary = r["actor"]["adversary"]
    total = adversary["adversary"]["mass"]["mean"] + adversary["agent"]["mass"]["mean"]
    assert total == pytest.approx(1.0, abs=1e-5)
    assert (adversary["adversary"]["uniform_mass"], adversary["agent"]["uniform_mass"]) == (2 / 3, 1 / 3)
    assert set(r["actor"]["agent"]) == {"adversary"}  # the one prey has no other prey to look at
    with pytest.raises(ValueError, match="compares agent groups"):
        group_attention(make_policy(make_env("simple_spread"), hidden=8), make_env("simple_spread"), episodes=1)
    run, out = tmp_path / "run", tmp_path / "tag.json"
    report = _tiny_run_faithfulness("simple_tag", run, out)
    assert set(report["trained"]["actor"]) == {"adversary", "agent"} and report["trained"]["critic"] is not None
    assert report["suite"]["rank_agreement"]["trained"]["keys"] == 3
    assert "actor-attention of the adversary agents on: adversary" in capsys.readouterr().out


def test_ac_local_attention_per_group_covers_the_landmarks_and_its_suite_runs_per_group(tmp_path, capsys):
    from torchrl_actor_attn.explain import group_attention

    env = make_env("simple_tag", max_cycles=4)
    r = group_attention(make_policy(env, "ac-local", hidden=8), env, episodes=2)
    for targets in r["actor"].values():  # every agent's slots: the 2 landmarks and the 3 others
        assert sum(t["mass"]["mean"] for t in targets.values()) == pytest.approx(1.0, abs=1e-5)
        assert sum(t["uniform_mass"] for t in targets.values()) == pytest.approx(1.0)
        assert targets["landmarks"]["uniform_mass"] == pytest.approx(2 / 5)
    assert r["actor"]["adversary"]["agent"]["uniform_mass"] == pytest.approx(1 / 5)
    crypto = make_env("simple_crypto", max_cycles=3)
    r = group_attention(make_policy(crypto, "ac-local", hidden=8), crypto, episodes=1)
    assert set(r["actor"]["eve"]) == {"alice"} and r["actor"]["eve"]["alice"]["uniform_mass"] == 1.0  # eve never sees bob
    assert {h: t["uniform_mass"] for h, t in r["actor"]["bob"].items()} == {"alice": 0.5, "landmarks": 0.5}  # its message, the key
    report = _tiny_run_faithfulness("simple_tag", tmp_path / "run", tmp_path / "tag.json", variant="ac-local")
    ranks = report["suite"]["rank_agreement"]
    assert set(ranks) == {"adversary", "agent"}  # one decentralised net per group, each on its own observations
    assert [ranks[g]["trained"]["keys"] for g in ("adversary", "agent")] == [5, 5]
    assert "actor-attention of the agent agents on: adversary" in capsys.readouterr().out
