"""examples/train_simple_spread.py run as a user runs it: a subprocess with a tiny budget.

Checks what the script promises: the documented TensorBoard tags, checkpoints that ``load_policy``
reads, and a clear error with exit code 2 for a bad argument.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torchrl_actor_attn.checkpoint import load_checkpoint
from torchrl_actor_attn.training.monitoring import IMAGE_TAGS, SCALAR_TAGS
from torchrl_actor_attn.training.restore import load_policy

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "examples" / "train_simple_spread.py"
# 4 episodes = 100 frames in 2 rounds of 50, 4 gradient steps each; logs and evaluations at 2 and 4.
TINY = ["--episodes", "4", "--num-envs", "1", "--batch-size", "32", "--hidden", "16", "--steps-per-update", "50",
        "--eval-every", "2", "--eval-episodes", "1", "--log-every", "2", "--no-progress"]


def run_example(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, str(SCRIPT), *args], cwd=cwd, env=env, capture_output=True,
                          text=True, timeout=300)


@pytest.fixture(scope="module")
def example_run(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess]:
    cwd = tmp_path_factory.mktemp("example")
    proc = run_example(cwd, *TINY, "--run-dir", "run")
    assert proc.returncode == 0, proc.stderr[-3000:]
    return cwd / "run", proc


def test_example_writes_the_documented_tags(example_run):
    run_dir, _ = example_run
    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0, "images": 0})
    acc.Reload()
    assert set(acc.Tags()["scalars"]) == set(SCALAR_TAGS)  # ac-head at local_ratio 0.5: every tag
    steps = {tag: [e.step for e in acc.Scalars(tag)] for tag in SCALAR_TAGS}
    assert steps["train/episode_return"] == [2, 4]
    assert steps["loss/critic"] == [2, 4]
    assert steps["eval/paper_mean_reward"] == [2, 4]  # the last evaluation is not repeated at the end
    assert set(acc.Tags()["images"]) == set(IMAGE_TAGS)
    # the episode returns come from RewardSum: 25 steps of per-agent rewards in [-3, 0] each
    assert all(-75 <= e.value <= 0 for e in acc.Scalars("train/episode_return"))


def test_example_checkpoint_loads_with_load_policy(example_run):
    run_dir, proc = example_run
    summary = json.loads(proc.stdout[proc.stdout.index("{"):])
    assert summary == json.loads((run_dir / "summary.json").read_text())
    assert summary["episodes"] == 4 and summary["frames"] == 100 and summary["updates"] == 8
    policy, env, config = load_policy(run_dir / "last.pt")
    assert config.variant == "ac-head" and config.hidden == 16 and config.episodes == 4
    # the config holds the package's recipe for the settings that are not flags
    assert config.learn_alpha is True and config.actor_loss_form == "expectation"
    td = policy(env.reset())
    assert td["agent", "action"].shape == (3,) and td["agent", "actor_attention"].shape == (3, 3)
    state = load_checkpoint(run_dir / "last.pt", expect={"variant": "ac-head", "hidden": 16})
    assert state["counters"] == {"episodes": 4, "frames": 100, "updates": 8}
    assert {"loss", "critic_optim", "actor_optim", "alpha_optim", "reward_norm"} <= set(state)
    assert state["reward_norm"]["count"] == 100  # one row of agent rewards per collected frame
    # trained weights, not the initial ones: Adam moved them
    assert any(s["step"] == 8 for s in state["actor_optim"]["state"].values())
    assert (run_dir / "best.pt").is_file()
    assert not list(run_dir.glob(".*.tmp"))


@pytest.mark.parametrize(("args", "message"), [
    (["--episodes", "0"], "episodes must be an int in [1, 1000000000] (more would take decades), got 0"),
    (["--variant", "d-head"], "unknown variant 'd-head'"),
    (["--gamma", "1.5"], "gamma must be in (0, 1]"),
    (["--episodes", "many"], "argument --episodes: invalid int value: 'many'"),
])
def test_example_bad_argument_exits_2_with_a_clear_message(tmp_path, args, message):
    proc = run_example(tmp_path, *args)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not os.listdir(tmp_path)  # nothing written


def test_example_help_lists_trainconfig_docs(tmp_path):
    proc = run_example(tmp_path, "--help")
    assert proc.returncode == 0
    assert "--target-entropy" in proc.stdout and "--no-learn-alpha" in proc.stdout
    assert "target policy entropy" in proc.stdout  # the help text is TrainConfig's


def test_example_defaults_are_the_package_recipe():
    sys.path.insert(0, str(SCRIPT.parent))
    try:
        import train_simple_spread as example
    finally:
        sys.path.remove(str(SCRIPT.parent))
    from torchrl_actor_attn.training import TrainConfig

    defaults = TrainConfig()
    for name, value in vars(example.Args()).items():
        assert value == getattr(defaults, name), name
