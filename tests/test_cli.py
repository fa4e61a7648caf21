"""The ``actor-attn`` command: eval, bad settings, kill -9 and resume, and the README tags table."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchrl_actor_attn.checkpoint import load_checkpoint
from torchrl_actor_attn.cli import build_parser, main
from torchrl_actor_attn.evaluation.evaluator import evaluate
from torchrl_actor_attn.training import TrainConfig, load_policy
from torchrl_actor_attn.training.monitoring import IMAGE_TAGS, SCALAR_TAGS, SCENARIO_TAGS
from torchrl_actor_attn.variants import VARIANTS

REPO = Path(__file__).resolve().parents[1]
SMALL = ["--num-envs", "1", "--batch-size", "64", "--hidden", "16", "--eval-episodes", "1", "--progress", "false"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("cli") / "run"
    assert main(["train", "--episodes", "8", "--eval-every", "4", *SMALL, "--run-dir", str(run_dir)]) == 0
    return run_dir


def _numbers(report: dict) -> dict:
    return {k: v for k, v in report.items() if k not in ("command", "checkpoint")}


# -- eval --------------------------------------------------------------------------------------


def test_eval_writes_json_with_command(run_dir, tmp_path, capsys):
    ckpt, out = run_dir / "last.pt", tmp_path / "X.json"
    argv = ["eval", str(ckpt), "--episodes", "3", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads(out.read_text())
    assert report["command"] == shlex.join(["actor-attn", *argv])
    assert report["checkpoint"] == str(ckpt)
    assert report["variant"] == "ac-head"
    assert report["episodes"] == 3 and report["deterministic"] is True
    assert isinstance(report["paper_mean_reward"], float) and report["paper_mean_reward"] < -1
    assert len(report["episode_paper_mean_reward"]) == 3
    printed = capsys.readouterr().out
    assert f"{report['paper_mean_reward']:.3f}" in printed and str(out) in printed


def test_eval_is_reproducible_and_matches_evaluate(run_dir, tmp_path):
    ckpt = run_dir / "best.pt"
    outs = [tmp_path / "a.json", tmp_path / "b.json"]
    for out in outs:
        assert main(["eval", str(ckpt), "--episodes", "3", "--seed", "7", "--out", str(out)]) == 0
    a, b = (json.loads(p.read_text()) for p in outs)
    assert _numbers(a) == _numbers(b)
    policy, env, _ = load_policy(ckpt)
    direct = evaluate(policy, env=env, episodes=3, seed=7).to_dict()
    assert _numbers(a) == {"variant": "ac-head", **json.loads(json.dumps(direct))}


def test_eval_default_output_beside_checkpoint(run_dir):
    out = run_dir / "last.eval.json"
    assert main(["eval", str(run_dir / "last.pt"), "--episodes", "1", "--sample"]) == 0
    report = json.loads(out.read_text())
    assert report["deterministic"] is False and report["episodes"] == 1
    out.unlink()


def test_eval_refuses_bad_checkpoint_and_episodes(run_dir, tmp_path, capsys):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(os.urandom(256))
    assert main(["eval", str(junk), "--episodes", "1"]) == 2
    err = capsys.readouterr().err
    assert "actor-attn eval: error:" in err and str(junk) in err and "Traceback" not in err
    assert not (tmp_path / "junk.eval.json").exists()
    assert main(["eval", str(tmp_path / "missing.pt")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["eval", str(run_dir / "last.pt"), "--episodes", "0", "--out", str(tmp_path / "o.json")]) == 2
    assert "episodes" in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()


# -- train: settings -----------------------------------------------------------------------------


def test_help_documents_every_setting(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for name in TrainConfig.__dataclass_fields__:
        assert "--" + name.replace("_", "-") in text, name
    assert "--resume" in text
    args = build_parser().parse_args(["train", "--critic-grad-clip", "none", "--learn-alpha", "yes"])
    assert args.critic_grad_clip is None and args.learn_alpha is True


BAD_FLAGS = [
    (["--num-envs", "1", "--batch-size", "2000", "--buffer-size", "1000"], "batch_size"),
    (["--lr-actor", "0"], "lr_actor"),
    (["--lr-critic", "-0.1"], "lr_critic"),
    (["--episodes", "0"], "episodes"),
    (["--variant", "d-head"], "variant"),
    (["--n-agents", "1"], "n_agents"),
    (["--n-agents", "11"], "n_agents"),
    (["--gamma", "0"], "gamma"),
    (["--gamma", "1.5"], "gamma"),
    (["--tau", "0"], "tau"),
]


@pytest.mark.parametrize("flags,word", BAD_FLAGS, ids=[" ".join(f) for f, _ in BAD_FLAGS])
def test_bad_settings_exit_2_without_writing(tmp_path, capsys, flags, word):
    run_dir = tmp_path / "run"
    argv = ["train", "--episodes", "100", "--progress", "false", "--run-dir", str(run_dir), *flags]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("actor-attn train: error:") and word in captured.err
    assert "Traceback" not in captured.err and captured.out == ""
    assert not run_dir.exists()


def test_unparsable_flag_is_an_argparse_error(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "--episodes", "many"])
    assert exc.value.code == 2
    assert "--episodes" in capsys.readouterr().err


# -- kill -9 and resume --------------------------------------------------------------------------


def _command() -> list[str]:
    script = Path(sys.executable).with_name("actor-attn")
    return [str(script)] if script.exists() else [sys.executable, "-m", "torchrl_actor_attn.cli"]


def _wait(predicate, proc, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        if proc.poll() is not None:
            pytest.fail(f"training exited (rc {proc.returncode}) before {what}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")


def test_kill_9_then_resume(tmp_path):
    every = 8
    run_dir, log = tmp_path / "run", tmp_path / "stderr.txt"
    argv = ["train", "--episodes", "400", "--num-envs", "1", "--batch-size", "64", "--hidden", "16", "--checkpoint-every", str(every),
            "--log-every", "4", "--eval-every", "0", "--progress", "true", "--run-dir", str(run_dir)]
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
    with open(log, "wb") as err:
        proc = subprocess.Popen([*_command(), *argv], stdout=subprocess.DEVNULL, stderr=err, env=env)
    last = run_dir / "last.pt"
    try:
        first = _wait(lambda: last.exists() and last.stat().st_ino, proc, 120, "the first last.pt")
        _wait(lambda: last.exists() and last.stat().st_ino != first, proc, 120, "last.pt to be rewritten")
        time.sleep(0.3)  # land somewhere inside the next checkpoint interval
        assert proc.poll() is None, "training finished before the kill"
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    shown = [int(m) for m in re.findall(rb"(\d+)/400", log.read_bytes())]
    state = load_checkpoint(last, expect={"variant": "ac-head", "hidden": 16})
    saved = state["counters"]["episodes"]
    assert saved > 0 and saved % every == 0 and saved >= 2 * every
    assert state["counters"]["frames"] == saved * 25
    assert shown, "no progress shown before the kill"
    assert 0 <= max(shown) - saved <= every  # at most one checkpoint interval lost
    steps_before = _tb_steps(run_dir)  # may hold points logged after the last checkpoint

    target = saved + 8
    assert main(["train", "--resume", str(run_dir), "--episodes", str(target), "--progress", "false"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["episodes"] == target and summary["frames"] == target * 25
    assert summary["updates"] > state["counters"]["updates"]
    assert load_checkpoint(last)["counters"]["episodes"] == target
    # TensorBoard: the points the killed process logged after its last checkpoint are superseded
    # by the resumed run (purged on read), so every curve has one point per step, in order.
    steps = _tb_steps(run_dir)
    for tag, s in steps.items():
        assert s == sorted(set(s)), tag
    assert steps["train/episode_return"][-1] == target
    assert [s for s in steps["train/episode_return"] if s <= saved] == [
        s for s in steps_before["train/episode_return"] if s <= saved]


def _tb_steps(run_dir: Path) -> dict[str, list[int]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.step for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


# -- the tags table (docs/tensorboard.md) ---------------------------------------------------------


def _tags_script():
    spec = importlib.util.spec_from_file_location("tags_table", REPO / "scripts" / "tags_table.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_tags_table_lists_every_tag(capsys):
    script = _tags_script()
    assert script.main([]) == 0
    table = capsys.readouterr().out
    lines = table.strip().splitlines()
    assert lines[0] == "| tag | meaning |" and lines[1] == "| --- | --- |"
    tags = [re.match(r"\| `([^`]+)` \|", line).group(1) for line in lines[2:]]
    assert tags == [*SCALAR_TAGS, *IMAGE_TAGS, *SCENARIO_TAGS]
    for line in lines[2:]:
        assert line.count(" | ") == 1 and line.endswith(" |")  # two cells: no unescaped pipes
    assert table == script.tags_table()


def test_tags_table_check_and_write(tmp_path, capsys):
    script = _tags_script()
    table = script.tags_table()
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\nintro\n\n<!-- tags:start -->\n{table}<!-- tags:end -->\n\nmore\n")
    assert script.main(["--check", str(readme)]) == 0
    stale = readme.read_text().replace("| `loss/actor` |", "| `loss/actr` |")
    readme.write_text(stale)
    assert script.main(["--check", str(readme)]) == 1
    assert "out of date" in capsys.readouterr().err
    assert script.main(["--write", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("# x\n\nintro\n\n<!-- tags:start -->\n") and text.endswith("<!-- tags:end -->\n\nmore\n")
    assert script.main(["--check", str(readme)]) == 0
    no_block = tmp_path / "plain.md"
    no_block.write_text("# nothing here\n")
    assert script.main(["--check", str(no_block)]) == 1
    assert "tags:start" in capsys.readouterr().err
    assert script.main(["--check", str(tmp_path / "missing.md")]) == 1


def test_tags_table_check_as_a_command(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("<!-- tags:start -->\n| tag | meaning |\n<!-- tags:end -->\n")
    cmd = [sys.executable, str(REPO / "scripts" / "tags_table.py"), "--check", str(readme)]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1 and "out of date" in result.stderr


def test_docs_tags_tables_are_current():
    pages = [p for p in [REPO / "README.md", *(REPO / "docs").rglob("*.md")]
             if p.is_file() and "_build" not in p.parts and "<!-- tags:start -->" in p.read_text()]
    assert pages, "no README.md or docs/ page shows the tags table"
    for page in pages:
        assert _tags_script().main(["--check", str(page)]) == 0, page


# -- fast answers, clean errors, checks before work ------------------------------------------------


def _run_python(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env, cwd=REPO)


def test_importing_the_cli_does_not_import_torch():
    result = _run_python(
        "import sys, torchrl_actor_attn.cli\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'torchrl', 'tensordict')))"
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_bad_train_settings_are_reported_without_importing_torch():
    result = _run_python(
        "import sys\nfrom torchrl_actor_attn.cli import main\n"
        "rc = main(['train', '--episodes', '0', '--run-dir', '/proc/nope'])\n"
        "print(rc, 'torch' in sys.modules)"
    )
    assert result.stdout.split() == ["2", "False"], result.stderr
    assert "episodes must be an int in [1, 1000000000]" in result.stderr


def test_help_describes_every_subcommand(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    parser = build_parser()
    names = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert set(names) == {"train", "eval", "explain", "scenes", "faithfulness", "cooperate", "sweep", "report",
                          "view"}
    for name in names:  # one described line per subcommand in the description (not only argparse's list)
        assert re.search(rf"^  {name} {{2,}}\S", text, re.M), name


def test_variant_help_lists_every_variant(capsys):
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    text = re.sub(r"-\s+", "-", " ".join(capsys.readouterr().out.split()))  # undo argparse's line wrap
    assert f"model variant: {', '.join(VARIANTS)} (default: ac-head)" in text


def test_real_bugs_keep_their_traceback(monkeypatch, tmp_path, capsys):
    import torchrl_actor_attn.cli as cli

    def bug(args):
        raise TypeError("unsupported operand")  # a bug, not bad input

    monkeypatch.setattr(cli.evaluate, "run_eval", bug)
    with pytest.raises(TypeError, match="unsupported operand"):
        main(["eval", "x.pt"])

    def no_filename(args):
        raise OSError("device not ready")

    monkeypatch.setattr(cli.evaluate, "run_eval", no_filename)
    with pytest.raises(OSError, match="device not ready"):
        main(["eval", "x.pt"])

    def unreadable(args):
        open(tmp_path / "missing" / "file.txt")  # an OSError about a path: a clean message

    monkeypatch.setattr(cli.evaluate, "run_eval", unreadable)
    assert main(["eval", "x.pt"]) == 2
    assert "actor-attn eval: error:" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["eval", "CK", "--out", "/proc/x.json"],
    ["eval", "CK", "--seed", "-1"],
    ["explain", "CK", "--out", "/proc/explain"],
    ["scenes", "CK", "--out", "/proc/scenes"],
    ["faithfulness", "CK", "--out", "/proc/f.json"],
    ["faithfulness", "CK", "--random-seed", "-1"],
])
def test_arguments_and_output_paths_are_checked_before_any_work(run_dir, monkeypatch, capsys, argv):
    import torchrl_actor_attn.evaluation.evaluator as evaluation
    import torchrl_actor_attn.training.restore as restore

    def must_not_run(*args, **kwargs):
        raise AssertionError("work started before the arguments were checked")

    monkeypatch.setattr(restore, "load_policy", must_not_run)
    monkeypatch.setattr(evaluation, "evaluate", must_not_run)
    argv = [str(run_dir / "last.pt") if a == "CK" else a for a in argv]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "Traceback" not in captured.err
    assert re.search(r"error: --(out|seed|random-seed) ", captured.err), captured.err


@pytest.mark.parametrize("make_run_dir, message", [
    (lambda tmp: "/proc/nope", "--run-dir '/proc/nope': cannot create it: '/proc' is not writable"),
    (lambda tmp: (tmp / "AFILE").write_text("x") and tmp / "AFILE", "is a file; expected a folder"),
])
def test_unusable_run_dir_is_refused_before_training(tmp_path, monkeypatch, capsys, make_run_dir, message):
    import torchrl_actor_attn.training.trainer as trainer

    monkeypatch.setattr(trainer.Trainer, "__init__", lambda *a, **k: pytest.fail("Trainer built"))
    run = make_run_dir(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    assert main(["train", "--episodes", "8", "--num-envs", "1", "--batch-size", "64", "--run-dir", str(run)]) == 2
    assert message in capsys.readouterr().err
    assert sorted(tmp_path.rglob("*")) == before


def test_every_config_problem_is_reported_at_once(capsys):
    argv = ["train", "--episodes", "40", "--n-heads", "3", "--precision", "float16", "--local-ratio", "2",
            "--batch-size", "1024"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.splitlines() == [
        "actor-attn train: error: 4 invalid settings:",
        "  - local_ratio must be in [0, 1], got 2.0",
        "  - precision must be one of auto, float32, bfloat16, got 'float16'",
        "  - hidden=128 must be divisible by n_heads=3",
        "  - batch_size=1024 exceeds the whole budget of 1000 joint steps: no update would ever run",
    ]


@pytest.mark.parametrize("flags, message", [
    (["--episodes", "99999999999999999999"], "episodes must be an int in [1, 1000000000]"),
    (["--seed", str(2**70)], "seed must be an int in [0, 4294967295] (numpy's seed range)"),
    (["--eval-seed", "-1"], "eval_seed must be an int in [0, 4294967295]"),
])
def test_out_of_range_budget_and_seeds(tmp_path, capsys, flags, message):
    assert main(["train", "--run-dir", str(tmp_path / "run"), *flags]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_largest_seed_is_usable(run_dir, tmp_path):
    out = tmp_path / "e.json"
    assert main(["eval", str(run_dir / "last.pt"), "--episodes", "1", "--seed", str(2**32 - 1), "--out", str(out)]) == 0
    assert json.loads(out.read_text())["seed"] == 2**32 - 1
