"""``actor-attn report`` of a sweep on another scenario: every group's return, references, restore."""

import json

import pytest

from torchrl_actor_attn.cli import main

SWEEP = ["--name", "rt", "--scenario", "rover_tower", "--scenario-kwargs", '{"n_pairs": 2}', "--variants", "ac-head",
         "c-uniform", "--seeds", "0", "--episodes", "4", "--num-envs", "2", "--max-cycles", "5", "--batch-size", "16",
         "--hidden", "16", "--n-heads", "2", "--eval-every", "2", "--jobs", "1", "--progress-bar", "false"]


def _without_command(path):
    report = json.loads(path.read_text())
    report.pop("command")
    return report


def test_a_scenario_sweep_reports_each_groups_return_and_restores_from_its_copy(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["sweep", *SWEEP]) == 0
    assert main(["report", "sweeps/rt", "--episodes", "3", "--out", "out", "--progress-bar", "false"]) == 0
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert (report["scenario"], report["groups"], report["finished"]) == ("rover_tower", ["rover", "tower"], 2)
    best = report["variants"]["ac-head"]["best"]
    assert set(best) == {"mean_return", "rover", "tower"} and best["rover"]["n"] == 1
    evaluation = json.loads((tmp_path / "sweeps/rt/ac-head__s0/best.eval.json").read_text())
    assert best["tower"]["mean"] == pytest.approx(evaluation["group_return"]["tower"])
    # Rover-Tower's references: random and no-op play, its oracle and the oracle on the wrong tower
    assert list(report["references"]) == ["random", "no-op", "oracle", "oracle, wrong tower"]
    assert {(d["a"], d["b"]) for d in report["differences"]} == {("ac-head", "c-uniform")}
    for name in ("report.md", "report_curves.png", "runs/ac-head__s0/policy.pt", "runs/c-uniform__s0/curve.csv"):
        assert (tmp_path / "out" / name).is_file()
    assert "oracle, wrong tower (reference)" in (tmp_path / "out" / "report.md").read_text()
    assert "rover_tower: 2 of 2 runs evaluated" in capsys.readouterr().out
    # The committed copy stands in for the run folders: restored elsewhere, the same report.
    other = tmp_path / "other"
    other.mkdir()
    monkeypatch.chdir(other)
    assert main(["sweep", *SWEEP, "--restore", str(tmp_path / "out")]) == 0
    assert main(["report", "sweeps/rt", "--episodes", "3", "--out", "out", "--progress-bar", "false"]) == 0
    assert _without_command(other / "out" / "report.json") == _without_command(tmp_path / "out" / "report.json")
