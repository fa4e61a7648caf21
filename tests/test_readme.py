"""The generated blocks (tags, results, benchmarks) of the README and the manual (docs/) match the
files they come from, and the manual's TorchRL snippet runs and trains."""

import importlib.util
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tables_script():
    spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "scripts" / "readme_tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _files_with_blocks() -> list[str]:
    """README.md and every page of the manual that holds a generated block."""
    pages = [ROOT / "README.md", *sorted(p for p in (ROOT / "docs").rglob("*.md") if "_build" not in p.parts)]
    return [p.relative_to(ROOT).as_posix() for p in pages if re.search(r"<!-- [\w:-]+:start -->", p.read_text())]


def test_generated_blocks_are_current():
    """Every file with a generated block, README.md and docs/ alike, is up to date; the script's
    default file set (no arguments) is exactly those files and more."""
    files = _files_with_blocks()
    assert "README.md" in files and any(f.startswith("docs/") for f in files), files
    proc = subprocess.run([sys.executable, "scripts/readme_tables.py", "--check", *files], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    proc = subprocess.run([sys.executable, "scripts/readme_tables.py", "--check"], cwd=ROOT, capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr


def test_every_generated_block_is_shown_somewhere():
    """A block moved between files is not lost: each generator's block is in the README or the manual."""
    text = "".join((ROOT / f).read_text() for f in _files_with_blocks())
    missing = [name for name in _tables_script().BLOCKS if f"<!-- {name}:start -->" not in text]
    assert not missing, f"generated blocks in no file: {missing}"


def test_tables_script_writes_and_checks_several_files_with_links_relative_to_each(tmp_path, monkeypatch):
    script = _tables_script()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(script.BLOCKS, "x", lambda: "[png](results/a.png) [web](https://x.org/a) [here](#top)\n")
    (tmp_path / "docs" / "sub").mkdir(parents=True)
    block = "<!-- x:start -->\nstale\n<!-- x:end -->\n"
    files = {"README.md": "", "docs/a.md": "../", "docs/sub/b.md": "../../"}
    for name in files:
        (tmp_path / name).write_text("# t\n\n" + block)
    (tmp_path / "docs" / "plain.md").write_text("# no block\n")
    assert script.main(["--check"]) == 1
    assert script.main(["--write"]) == 0
    assert script.main(["--check"]) == 0
    for name, prefix in files.items():
        assert (tmp_path / name).read_text() == (
            f"# t\n\n<!-- x:start -->\n[png]({prefix}results/a.png) [web](https://x.org/a) [here](#top)\n"
            "<!-- x:end -->\n"), name
    assert (tmp_path / "docs" / "plain.md").read_text() == "# no block\n"
    (tmp_path / "docs" / "a.md").write_text("# t\n\n" + block)
    assert script.main(["--check", "README.md"]) == 0  # only the files named
    assert script.main(["--check", "README.md", "docs/a.md"]) == 1


def test_readme_headline_table_is_the_sweep_report():
    import json

    block = (ROOT / "README.md").read_text().split("<!-- results:headline:start -->", 1)[1]
    block = block.split("<!-- results:headline:end -->", 1)[0]
    report = json.loads((ROOT / "results" / "sweeps" / "paper" / "report.json").read_text())
    for name, variant in report["variants"].items():
        stat = variant["best"]["paper_mean_reward"]
        lo, hi = stat["ci95"]
        assert f"**{stat['mean']:.3f}** [{lo:.3f}, {hi:.3f}]" in block, name


def test_results_tables_take_only_the_paper_tasks_reports(tmp_path, monkeypatch):
    import json

    script = _tables_script()
    monkeypatch.setattr(script, "RESULTS", tmp_path)
    for name, report in [("paper", {}), ("seeds", {"paper_setting": True}), ("n6", {"paper_setting": False}),
                         ("tag", {"scenario": "simple_tag"}), ("local", {"variants": {"ac-local": {}, "ac-head": {}}}),
                         ("zeta", {"variants": {"ac-head": {}}})]:
        (tmp_path / "sweeps" / name).mkdir(parents=True)
        (tmp_path / "sweeps" / name / "report.json").write_text(json.dumps(report))
    # a sweep with a variant beyond the paper's tables comes after the paper's own sweeps
    assert [p.parent.name for p in script.paper_reports()] == ["paper", "seeds", "zeta", "local"]


def test_scenario_faithfulness_reports_are_tabled(tmp_path, monkeypatch):
    """A ground-truth report (Rover-Tower) gets its partner table, and a scenario's masking suite joins
    simple_spread's in the faithfulness table, named by its scenario."""
    import json

    from torchrl_actor_attn.envs import make_env
    from torchrl_actor_attn.explain import ground_truth_report
    from torchrl_actor_attn.modules.actor import make_policy

    script = _tables_script()
    env = make_env("rover_tower", n_pairs=2, n_landmarks=2)
    report = ground_truth_report(make_policy(env, hidden=8), env, "rover_tower", fresh_policy=make_policy(env, hidden=8),
                                 episodes=2)
    report = {**report, "command": "actor-attn faithfulness R/best.pt", "variant": "ac-head"}
    rows = script._ground_truth_rows(report)
    assert [r.split(" | ")[:2] for r in rows if r.startswith("| rover") or r.startswith("| tower")] == [
        ["| rover", "actor"], ["| tower", "actor"]]
    assert "uniform attention puts 0.333" in rows[0]

    monkeypatch.setattr(script, "RESULTS", tmp_path)
    suite = {"baseline": "mean", "states": 3}
    (tmp_path / "explain").mkdir()
    (tmp_path / "explain" / "faithfulness.json").write_text(json.dumps({**suite, "checkpoint": "runs/a/best.pt"}))
    (tmp_path / "scenarios" / "rover").mkdir(parents=True)
    (tmp_path / "scenarios" / "rover" / "faithfulness_x.json").write_text(json.dumps(
        {**report, "checkpoint": "sweeps/rover/x/best.pt", "scenario": "rover_tower", "suite": suite}))
    (tmp_path / "scenarios" / "rover" / "faithfulness_y.json").write_text(json.dumps(report))  # no suite (c-head)
    assert [(d["checkpoint"], d.get("scenario")) for d in script._faithfulness_reports()] == [
        ("runs/a/best.pt", None), ("sweeps/rover/x/best.pt", "rover_tower")]


def test_committed_sweep_reports_carry_their_run_evidence():
    """Each finished run a committed report counts has its evidence committed beside it (a clean
    clone sees only what git tracks: an ignore rule that swallows it fails here)."""
    import json

    from torchrl_actor_attn.experiments.report import kept_policies
    from torchrl_actor_attn.experiments.sweep import run_name

    tracked = set(subprocess.run(["git", "ls-files", "results/sweeps"], cwd=ROOT, capture_output=True, text=True,
                                 check=True).stdout.split())
    reports = sorted((ROOT / "results" / "sweeps").glob("*/report.json"))
    assert reports, "no committed sweep report"
    for path in reports:
        report = json.loads(path.read_text())
        folder = path.parent.relative_to(ROOT).as_posix()
        runs = [run_name(v, int(s)) for v, e in report["variants"].items() for s in e["best"]["paper_mean_reward"]["per_seed"]]
        assert len(runs) == report["finished"]
        missing = [f"{folder}/runs/{run}/{name}" for run in runs
                   for name in ("config.json", "summary.json", "command.txt", "best.eval.json", "curve.csv")
                   if f"{folder}/runs/{run}/{name}" not in tracked]
        missing += [f"{folder}/runs/{run}/policy.pt" for run in kept_policies(report)
                    if f"{folder}/runs/{run}/policy.pt" not in tracked]
        assert missing == [], f"not tracked by git: {missing[:5]}"


def test_ci_runs_the_readme_test_command_and_builds_the_manual():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    test = re.search(r"^(\.venv/bin/python -m pytest[^#\n]*?)\s*(#|$)", readme, re.M)
    assert test, "README.md shows no test command"
    assert test.group(1) in ci and "bash scripts/setup.sh" in ci
    assert ".venv/bin/python -m sphinx -W -b html docs docs/_build/html" in ci


def _readme_snippet() -> str:
    """The first python block of the manual's page "In your own TorchRL code" (docs/torchrl.md)."""
    page = (ROOT / "docs" / "torchrl.md").read_text()
    match = re.search(r"```python\n(.*?)```", page, re.S)
    assert match, "no python block in docs/torchrl.md"
    return match.group(1)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_manual_torchrl_snippet_trains():
    import torch

    code, n = re.subn(r"total_frames=[\d_]+", "total_frames=300", _readme_snippet())
    assert n == 1, "the snippet's total_frames=... was not found"
    setup, loop = code.split("\nfor ", 1)
    ns: dict = {}
    exec(compile(setup, "docs/torchrl.md", "exec"), ns)
    loss = ns["loss"]
    before = {k: v.detach().clone() for k, v in loss.named_parameters()}
    assert "log_alpha" in before  # the default loss learns alpha
    outs = []
    loss.register_forward_hook(lambda module, args, out: outs.append(out.detach()))
    exec(compile("for " + loop, "docs/torchrl.md", "exec"), ns)
    assert len(outs) == 3  # one update per collected batch of 100 frames
    for out in outs:
        for key, value in out.items():
            assert torch.isfinite(value).all(), f"{key} = {value}"
    after = dict(loss.named_parameters())
    unchanged = [k for k, v in before.items() if torch.equal(v, after[k].detach())]
    assert not unchanged, f"parameters the snippet did not train: {unchanged}"
    assert len(ns["buffer"]) == 300
