"""The README's generated blocks (tags, results, benchmarks) match the files they come from, and its
TorchRL snippet runs and trains."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_readme_generated_blocks_are_current():
    proc = subprocess.run(
        [sys.executable, "scripts/readme_tables.py", "--check", "README.md"], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stderr


def test_committed_sweep_reports_carry_their_run_evidence():
    """Each finished run a committed report counts has its evidence committed beside it (a clean
    clone sees only what git tracks: an ignore rule that swallows it fails here)."""
    import json

    from torchrl_actor_attn.report import kept_policies
    from torchrl_actor_attn.sweep import run_name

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


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    assert ".venv/bin/python -m pytest" in readme
    assert ".venv/bin/python -m pytest" in ci and "scripts/setup.sh" in ci


def _readme_snippet() -> str:
    """The python block under "## In your own TorchRL code"."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## In your own TorchRL code", 1)[1].split("\n## ", 1)[0]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "no python block under '## In your own TorchRL code'"
    return match.group(1)


@pytest.mark.filterwarnings("ignore::UserWarning")
def test_readme_torchrl_snippet_trains():
    import torch

    code, n = re.subn(r"total_frames=[\d_]+", "total_frames=300", _readme_snippet())
    assert n == 1, "the snippet's total_frames=... was not found"
    setup, loop = code.split("\nfor ", 1)
    ns: dict = {}
    exec(compile(setup, "README.md", "exec"), ns)
    loss = ns["loss"]
    before = {k: v.detach().clone() for k, v in loss.named_parameters()}
    assert "log_alpha" in before  # the default loss learns alpha
    outs = []
    loss.register_forward_hook(lambda module, args, out: outs.append(out.detach()))
    exec(compile("for " + loop, "README.md", "exec"), ns)
    assert len(outs) == 3  # one update per collected batch of 100 frames
    for out in outs:
        for key, value in out.items():
            assert torch.isfinite(value).all(), f"{key} = {value}"
    after = dict(loss.named_parameters())
    unchanged = [k for k, v in before.items() if torch.equal(v, after[k].detach())]
    assert not unchanged, f"parameters the snippet did not train: {unchanged}"
    assert len(ns["buffer"]) == 300
