"""``actor-attn report``: t-intervals over seeds, paired differences, cached evaluations, files, README tables."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_actor_attn.experiments.report import (
    build_report,
    evaluate_checkpoint,
    markdown_tables,
    mean_ci,
    ordering_lines,
    verdict,
    write_report,
)
from torchrl_actor_attn.experiments.sweep import Sweep, write_manifest

REPO = Path(__file__).resolve().parents[1]
TINY = {"episodes": 4, "batch_size": 32, "num_envs": 1, "buffer_size": 1000, "hidden": 8, "n_heads": 2, "steps_per_update": 25,
        "eval_every": 2, "eval_episodes": 1, "image_every": 0, "progress": False}


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> Path:
    """A sweep of 2 variants x 2 seeds, trained for real (tiny), plus one run that never finished."""
    from torchrl_actor_attn.training import TrainConfig, Trainer

    root = tmp_path_factory.mktemp("report")
    s = Sweep("rep", ["ac-head", "c-head", "a-head"], [0, 1], {k: v for k, v in TINY.items() if k != "progress"},
              root=root).validate()
    s.folder.mkdir(parents=True)
    write_manifest(s, None, {"command": "actor-attn sweep ..."})
    for run in s.runs():
        if run.variant == "a-head" and run.seed == 1:
            continue  # never started
        Trainer(TrainConfig(**TINY, variant=run.variant, seed=run.seed, run_dir=str(run.run_dir))).run()
    return s.folder


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_report_evaluates_finished_runs_with_cached_results(sweep_dir, monkeypatch):
    report = build_report(sweep_dir, episodes=2, seed=0, command="actor-attn report x")
    assert report["finished"] == 5 and report["pending"] == ["a-head__s1"]
    assert set(report["variants"]) == {"ac-head", "c-head", "a-head"}
    ac = report["variants"]["ac-head"]
    assert ac["seeds"] == [0, 1] and ac["paper"] == {"table_i": -1.66, "table_ii": -1.66}
    assert report["paper_setting"] and "not the paper's" not in markdown_tables(report)
    # The per-seed values are evaluate()'s on the same seeded episodes: recomputed here directly.
    from torchrl_actor_attn.evaluation.evaluator import evaluate
    from torchrl_actor_attn.training.restore import load_policy

    policy, env, _ = load_policy(sweep_dir / "ac-head__s1" / "best.pt")
    direct = evaluate(policy, env=env, episodes=2, seed=0)
    assert ac["best"]["paper_mean_reward"]["per_seed"]["1"] == direct.paper_mean_reward
    assert ac["best"]["collision_episodes"]["per_seed"]["1"] == direct.collision_episodes
    values = list(ac["best"]["paper_mean_reward"]["per_seed"].values())
    assert ac["best"]["paper_mean_reward"]["ci95"] == pytest.approx(mean_ci(values)["ci95"])
    assert report["variants"]["a-head"]["best"]["paper_mean_reward"]["ci95"] is None  # one seed
    diffs = {(d["a"], d["b"]): d for d in report["differences"]}
    assert set(diffs) == {("ac-head", "c-head"), ("ac-head", "a-head")}  # no-head, share variants absent
    d = diffs[("ac-head", "c-head")]
    c = report["variants"]["c-head"]["best"]["paper_mean_reward"]["per_seed"]
    assert d["per_seed"] == pytest.approx({s: ac["best"]["paper_mean_reward"]["per_seed"][s] - c[s] for s in c})
    assert d["paper"] == pytest.approx(-1.66 + 1.59)
    assert d["verdict"] == verdict(d, d["paper"]) and diffs[("ac-head", "a-head")]["verdict"] == "one seed"
    assert diffs[("ac-head", "a-head")]["seeds"] == [0]
    # Tables III-IV over seeds: every finished ac-head and c-head seed, as cooperate_checkpoint plays it.
    coop = report["cooperation"]
    assert set(coop["variants"]) == {"ac-head", "c-head"} and coop["episodes_per_target"] == 2
    from torchrl_actor_attn.evaluation.cooperation import cooperative_behaviour, summary_rows

    rows = summary_rows([cooperative_behaviour(policy, target_agent=t, episodes=2, seed=0, env=env) for t in range(3)])
    assert coop["variants"]["ac-head"]["cedes"]["per_seed"]["1"] == rows[-1]["cedes"]
    assert coop["variants"]["ac-head"]["cooperative_actions"]["per_seed"]["1"] == rows[-1]["cooperative_actions"]
    cd = coop["difference"]["collision_episodes"]
    ca, cc = (coop["variants"][v]["collision_episodes"]["per_seed"] for v in ("ac-head", "c-head"))
    assert cd["per_seed"] == pytest.approx({s: ca[s] - cc[s] for s in cc})
    assert cd["paper"] == (19 + 23 + 19) - (27 + 24 + 22) and cd["verdict"] == verdict(cd, cd["paper"])
    assert coop["difference"]["cedes"]["paper"] is None and coop["difference"]["cedes"]["verdict"] == "-"
    assert (sweep_dir / "c-head__s0" / "best.cooperate.json").is_file()
    assert not (sweep_dir / "a-head__s0" / "best.cooperate.json").exists()
    assert "**Tables III-IV over seeds**" in markdown_tables(report) and "| ac-head - c-head | 2 |" in markdown_tables(report)
    assert build_report(sweep_dir, episodes=2, seed=0, cooperation=False)["cooperation"] == {}
    assert [len(h) for h in report["curves"]["ac-head"].values()] == [2, 2]  # evaluations at episodes 2 and 4
    summary = json.loads((sweep_dir / "ac-head__s1" / "summary.json").read_text())
    assert ac["training_minutes"]["per_seed"]["1"] == pytest.approx(summary["total_wall_clock_s"] / 60)
    assert f"({summary['total_wall_clock_s'] / 60:.0f} min)" in markdown_tables(report)
    # Cached beside each checkpoint; a second report evaluates nothing.
    cache = sweep_dir / "ac-head__s0" / "best.eval.json"
    assert json.loads(cache.read_text())["episodes"] == 2
    import torchrl_actor_attn.evaluation.evaluator as evaluation

    def no_evaluation(*args, **kwargs):
        raise AssertionError("evaluated again despite a matching cache")

    monkeypatch.setattr(evaluation, "evaluate", no_evaluation)
    import torchrl_actor_attn.evaluation.cooperation as cooperation

    monkeypatch.setattr(cooperation, "cooperative_behaviour", no_evaluation)
    again = build_report(sweep_dir, episodes=2, seed=0)
    assert again["variants"] == report["variants"] and again["cooperation"] == report["cooperation"]
    # Another episode count does not match the cache: evaluated again.
    with pytest.raises(AssertionError, match="evaluated again"):
        evaluate_checkpoint(sweep_dir / "ac-head__s0" / "best.pt", episodes=3, seed=0)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_sweep_of_another_setting_shows_no_paper_values(tmp_path):
    """The paper's Tables I-IV are N=3's: a sweep at N=4 is judged against nothing, and says so."""
    from torchrl_actor_attn.training import TrainConfig, Trainer

    config = {k: v for k, v in TINY.items() if k != "progress"} | {"n_agents": 4}
    s = Sweep("n4", ["ac-head", "c-head"], [0], config, root=tmp_path).validate()
    s.folder.mkdir(parents=True)
    write_manifest(s, None, {"command": "actor-attn sweep ..."})
    for run in s.runs():
        Trainer(TrainConfig(**TINY, n_agents=4, variant=run.variant, seed=run.seed, run_dir=str(run.run_dir))).run()
    report = build_report(s.folder, episodes=1, seed=0)
    assert not report["paper_setting"] and report["setting"] == {"n_agents": 4, "max_cycles": 25, "local_ratio": 0.5}
    assert all(entry["paper"] == {} for entry in report["variants"].values())
    assert [(d["paper"], d["verdict"]) for d in report["differences"]] == [(None, "-")]
    coop = report["cooperation"]["difference"]
    assert all(d["paper"] is None and d["verdict"] == "-" for d in coop.values())
    assert "Setting n_agents=4, max_cycles=25, local_ratio=0.5, not the paper's n_agents=3" in markdown_tables(report)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_partial_observability_sweep_reports_without_tables_iii_iv(tmp_path, monkeypatch):
    """mpe2's ``num_agent_neighbors`` is another env (not the paper task): the report evaluates its
    runs but never plays the Tables III-IV counts, which place agents in the full-observation env."""
    import torchrl_actor_attn.experiments.report as report_mod
    from torchrl_actor_attn.training import TrainConfig, Trainer

    partial = {"scenario_kwargs": {"num_agent_neighbors": 1}}
    config = {k: v for k, v in TINY.items() if k != "progress"} | partial
    s = Sweep("po", ["ac-local", "ac-head"], [0], config, root=tmp_path).validate()
    s.folder.mkdir(parents=True)
    write_manifest(s, None, {"command": "actor-attn sweep ..."})
    for run in s.runs():
        Trainer(TrainConfig(**TINY, **partial, variant=run.variant, seed=run.seed, run_dir=str(run.run_dir))).run()
    monkeypatch.setattr(report_mod, "cooperate_checkpoint", lambda *a, **k: pytest.fail("played Tables III-IV"))
    report = build_report(s.folder, episodes=1, seed=0)
    assert report["finished"] == 2 and report["cooperation"] == {}
    assert [(d["a"], d["b"]) for d in report["differences"]] == [("ac-local", "ac-head")]
    assert "Tables III-IV" not in markdown_tables(report)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_report_files_and_readme_block(sweep_dir, tmp_path, monkeypatch):
    from torchrl_actor_attn.cli import main

    stale = tmp_path / "out" / "runs" / "a-head__s9" / "policy.pt"  # a best seed of an earlier report
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"old export")
    assert main(["report", str(sweep_dir), "--episodes", "2", "--out", str(tmp_path / "out"),
                 "--progress-bar", "false"]) == 0
    out = tmp_path / "out"
    report = json.loads((out / "report.json").read_text())
    assert report["command"].startswith("actor-attn report ")
    md = (out / "report.md").read_text()
    assert "**Table I: where the attention heads are**" in md and "| ac-head - c-head |" in md
    assert "Table II" not in md  # no sharing variant in this sweep
    for name in ("report_table_i.png", "report_curves.png", "report_profile.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not (out / "report_table_ii.png").exists()
    # Each finished run's evidence beside the report; policies of every ac-head/c-head seed, best seed otherwise.
    assert json.loads((out / "sweep.json").read_text())["name"] == "rep"
    assert not stale.exists()
    assert sorted(p.name for p in (out / "runs").iterdir() if p.name != "a-head__s9") == [
        "a-head__s0", "ac-head__s0", "ac-head__s1", "c-head__s0", "c-head__s1"]
    run = out / "runs" / "ac-head__s1"
    assert (run / "config.json").read_text() == (sweep_dir / "ac-head__s1" / "config.json").read_text()
    assert json.loads((run / "best.eval.json").read_text())["episodes"] == 2
    assert (run / "curve.csv").read_text().splitlines()[1:] == [
        f"{h['episodes']},{h['paper_mean_reward']!r}" for h in report["curves"]["ac-head"]["1"]]
    assert sorted(p.parent.name for p in (out / "runs").glob("*/policy.pt")) == [
        "a-head__s0", "ac-head__s0", "ac-head__s1", "c-head__s0", "c-head__s1"]
    from torchrl_actor_attn.evaluation.evaluator import evaluate
    from torchrl_actor_attn.training.restore import load_policy

    policy, env, _ = load_policy(run / "policy.pt")  # the export evaluates as the run's best.pt did
    assert evaluate(policy, env=env, episodes=2, seed=0).paper_mean_reward == \
        report["variants"]["ac-head"]["best"]["paper_mean_reward"]["per_seed"]["1"]
    # scripts/readme_tables.py renders the README's Tables I and II from results/sweeps/<NAME>/report.json.
    (tmp_path / "results" / "sweeps" / "rep").mkdir(parents=True)
    (tmp_path / "results" / "sweeps" / "rep" / "report.json").write_text(json.dumps(report))
    readme = tmp_path / "README.md"
    readme.write_text("x\n<!-- results:tables:start -->\nstale\n<!-- results:tables:end -->\n")
    proc = subprocess.run([sys.executable, str(REPO / "scripts" / "readme_tables.py"), "--write", "README.md"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    text = readme.read_text()
    assert markdown_tables(report) in text and "stale" not in text and "results/sweeps/rep/report.json" in text


def test_readme_block_says_not_yet_run_without_a_report(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("<!-- results:tables:start -->\n<!-- results:tables:end -->\n")
    subprocess.run([sys.executable, str(REPO / "scripts" / "readme_tables.py"), "--write", "README.md"], cwd=tmp_path,
                   check=True)
    assert "Not yet run" in readme.read_text()


def test_write_report_without_runs(tmp_path):
    report = {"sweep": "e", "command": None, "statistics": "s", "budget_episodes": 4,
              "evaluation": {"episodes": 2, "seed": 0}, "pending": ["ac-head__s0"], "variants": {},
              "differences": [], "finished": 0, "references": {}, "curves": {}, "grid": {"seeds": [0]}}
    files = write_report(report, tmp_path)
    assert set(files) == {"json", "md"} and "Not finished: ac-head__s0." in files["md"].read_text()


def test_orderings_judge_the_claimed_steps_by_their_paired_differences():
    """Table II's claim is "not sharing is best": each sharing variant against no-share, whatever their
    own order; a step stated the other way round from the difference gets the negated interval."""
    def variant(table_ii, ours):
        return {"paper": {"table_ii": table_ii}, "best": {"paper_mean_reward": {"mean": ours}}}

    report = {"variants": {"ac-head": variant(-1.66, -1.70), "mlp-share": variant(-2.61, -1.80),
                           "head-share": variant(-2.58, -1.60), "mlp-head-share": variant(-2.61, -1.90)},
              "differences": [{"a": "mlp-share", "b": "ac-head", "mean": -0.1, "ci95": [-0.15, -0.05], "verdict": "holds"},
                              {"a": "head-share", "b": "ac-head", "mean": 0.1, "ci95": None, "verdict": "one seed"},
                              {"a": "mlp-head-share", "b": "ac-head", "mean": None, "ci95": None, "verdict": "-"}]}
    lines = ordering_lines(report)
    assert len(lines) == 4 and lines[2].startswith("- Table II — paper: no-share (= ac-head) > head-share > "
                                                   "mlp-share = mlp-head-share; ours: head-share > no-share")
    assert "no-share (= ac-head) > mlp-share: holds (ac-head - mlp-share +0.100 [0.050, 0.150])" in lines[2]
    assert "no-share (= ac-head) > head-share: one seed (ac-head - head-share -0.100)" in lines[2]
    assert "no-share (= ac-head) > mlp-head-share: no paired difference" in lines[2]
    assert "head-share > mlp-share:" not in lines[2]  # not one of the paper's claims
    assert ordering_lines({"variants": {}, "differences": []}) == []


def test_training_minutes_of_runs_before_the_launch_record(tmp_path):
    from torchrl_actor_attn.experiments.report import training_minutes

    run = tmp_path / "run"
    run.mkdir()
    (run / "summary.json").write_text(json.dumps({"wall_clock_s": 600.0, "total_wall_clock_s": 900.0, "launches": 2}))
    assert training_minutes(run) == 15.0
    (run / "summary.json").write_text(json.dumps({"wall_clock_s": 600.0}))  # an older run: launched once?
    (run / "command.txt").write_text("actor-attn train ...\n")
    assert training_minutes(run) == 10.0
    (run / "command.txt").write_text("actor-attn train ...\nactor-attn train --resume ...\n")
    assert training_minutes(run) is None  # resumed: wall_clock_s is the last launch only


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_sweep_restored_from_committed_evidence_reports_the_same(sweep_dir, tmp_path, monkeypatch):
    """A new machine has only the committed evidence (``report --out``), no checkpoints: ``sweep
    --restore`` fills the finished slots from it, trains only the rest, and the report is unchanged."""
    from torchrl_actor_attn import sweep as sweep_mod
    from torchrl_actor_attn.cli import main
    from torchrl_actor_attn.experiments.sweep import launch, plan

    out = tmp_path / "results"
    assert main(["report", str(sweep_dir), "--episodes", "2", "--out", str(out), "--progress-bar", "false"]) == 0
    original = json.loads((out / "report.json").read_text())
    manifest = json.loads((sweep_dir / "sweep.json").read_text())
    s = Sweep("rep", manifest["grid"]["variants"], manifest["grid"]["seeds"],
              {k: v for k, v in TINY.items() if k != "progress"}, root=tmp_path / "fresh")
    assert dict((r.name, st) for r, st in plan(s, restore=out)) == {
        "a-head__s1": "missing", **{n: "restore" for n in (
            "ac-head__s0", "ac-head__s1", "c-head__s0", "c-head__s1", "a-head__s0")}}
    assert not s.folder.exists()  # a plan writes nothing
    todo_seen = []
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: todo_seen.append(todo) or {})
    result = launch(s, progress=False, restore=out)
    assert [r.name for r in todo_seen[0]] == ["a-head__s1"] and result.before["ac-head__s0"] == "finished"
    restored = json.loads((s.folder / "sweep.json").read_text())
    assert restored["created"] == manifest["created"] and len(restored["launches"]) == len(manifest["launches"]) + 1
    assert restored["launches"][-1]["restored"] == ["a-head__s0", "ac-head__s0", "ac-head__s1", "c-head__s0", "c-head__s1"]
    assert {p.name for p in s.folder.glob("*/*.pt")} == {"policy.pt"}  # no checkpoints came with the evidence
    import torchrl_actor_attn.evaluation.evaluator as evaluation

    monkeypatch.setattr(evaluation, "evaluate", lambda *a, **k: pytest.fail("a restored run has nothing to evaluate"))
    again = build_report(s.folder, episodes=2, seed=0)
    for key in ("variants", "differences", "curves", "cooperation", "finished", "pending"):
        assert again[key] == original[key], key
    # A second report of the restored sweep writes the same evidence, policies included (the
    # configs name the folder they are in now: this test restores into another root).
    def evidence():
        files = {p.relative_to(out): p.read_bytes() for p in (out / "runs").rglob("*") if p.is_file()}
        return {k: json.dumps({**json.loads(v), "run_dir": None}) if k.name == "config.json" else v
                for k, v in files.items()}

    before = evidence()
    assert main(["report", str(s.folder), "--episodes", "2", "--out", str(out), "--progress-bar", "false"]) == 0
    assert evidence() == before and len(list(out.glob("runs/*/policy.pt"))) == 5
    # Its records cannot answer another evaluation; another grid is not this sweep's evidence.
    with pytest.raises(ValueError, match="restored without its checkpoints; its best.eval.json holds 2 episodes"):
        build_report(s.folder, episodes=3, seed=0)
    with pytest.raises(ValueError, match=r"evidence of a sweep with other settings: seeds \[0, 1\]"):
        plan(Sweep("rep", manifest["grid"]["variants"], [0, 1, 2], s.shared, root=tmp_path / "other"), restore=out)
    with pytest.raises(ValueError, match="is not a sweep's evidence"):
        plan(s, restore=tmp_path / "nothing")


def _per_seed(values):
    return {str(s): v for s, v in enumerate(values)}


def test_add_statistics_reads_only_per_seed_values_and_judges_power():
    """IQM and bootstrap intervals per variant; per comparison a bootstrap interval, Welch, P(a > b)
    and the power of the paired test, which detects smaller differences with more seeds."""
    from torchrl_actor_attn.experiments.report import add_statistics, robust_lines

    def report(n):  # b spread over seeds; a - b = 0.1 + 0.03 * (-1, 0, 1, -1, 0, 1, ...)
        b = [-1.8 + 0.02 * ((7 * s) % 5 - 2) for s in range(n)]
        a = [y + 0.1 + 0.03 * (s % 3 - 1) for s, y in enumerate(b)]
        variants = {name: {"best": {"paper_mean_reward": {"per_seed": _per_seed(x), "n": n, "mean": sum(x) / n,
                                                          "ci95": None}}} for name, x in (("x", a), ("y", b))}
        diff = {"a": "x", "b": "y", "claim": "c", "paper": -0.07, "n": n, "verdict": "holds",
                "mean": sum(p - q for p, q in zip(a, b)) / n, "ci95": [0.01, 0.2]}
        return add_statistics({"variants": variants, "differences": [diff]})

    small, large = report(3), report(9)
    robust = large["variants"]["x"]["best"]["paper_mean_reward"]["robust"]
    assert robust["n"] == 9 and robust["iqm_ci95"][0] < robust["iqm"] < robust["iqm_ci95"][1]
    d_small, d_large = small["differences"][0], large["differences"][0]
    assert d_large["p_improvement"] > 0.75 and d_large["welch"]["p"] < 0.01
    assert d_large["bootstrap_ci95"][0] > 0  # the 0.1 gap, resolved at 9 seeds
    assert d_large["power"]["mde"] < d_small["power"]["mde"]
    assert d_large["power"]["seeds_for_paper"] > 3  # a 0.07 gap at this spread needs more than 3 seeds
    text = "\n".join(robust_lines(large))
    assert "| x - y | 9 |" in text and "**Verdicts**" in text and "excludes the paper's -0.07" in text
