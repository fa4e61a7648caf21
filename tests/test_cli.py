"""The ``actor-attn`` command: eval, bad settings, kill -9 and resume, and the README tags table."""

from __future__ import annotations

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
from torchrl_actor_attn.evaluation import evaluate
from torchrl_actor_attn.training import TrainConfig, load_policy
from torchrl_actor_attn.training.monitoring import IMAGE_TAGS, SCALAR_TAGS

REPO = Path(__file__).resolve().parents[1]
SMALL = ["--batch-size", "64", "--hidden", "16", "--eval-episodes", "1", "--progress", "false"]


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
    (["--batch-size", "2000", "--buffer-size", "1000"], "batch_size"),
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
    argv = ["train", "--episodes", "400", "--batch-size", "64", "--hidden", "16", "--checkpoint-every", str(every),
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


# -- README tags table ---------------------------------------------------------------------------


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
    assert tags == [*SCALAR_TAGS, *IMAGE_TAGS]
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


def test_readme_tags_table_is_current():
    readme = REPO / "README.md"
    if not readme.is_file() or "<!-- tags:start -->" not in readme.read_text():
        return  # README has no tags block (yet): the generator is covered by the tests above
    assert _tags_script().main(["--check", str(readme)]) == 0
