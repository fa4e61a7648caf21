"""The command line prints no upstream noise: no warning and no torchrl log line on stderr or stdout."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOISE = ("Warning", "warnings.warn", "[torchrl]", "INFO")


def _run(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONWARNINGS", "RL_LOGGING_LEVEL")}
    env["PYTHONPATH"] = str(ROOT)
    return subprocess.run([sys.executable, "-m", "torchrl_actor_attn.cli", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def _noise(out: subprocess.CompletedProcess) -> list[str]:
    return [line for line in (out.stderr + out.stdout).splitlines() if any(n in line for n in NOISE)]


def test_train_eval_and_explain_print_no_warning(tmp_path):
    run = tmp_path / "run"
    train = _run("train", "--episodes", "8", "--max-cycles", "5", "--batch-size", "16", "--hidden", "8",
                 "--n-heads", "2", "--num-envs", "2", "--eval-every", "4", "--eval-episodes", "1",
                 "--run-dir", str(run), cwd=tmp_path)  # progress bar on: a log line would break into it
    assert train.returncode == 0, train.stderr[-3000:]
    assert _noise(train) == []
    evaluated = _run("eval", str(run / "last.pt"), "--episodes", "2", cwd=tmp_path)
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert _noise(evaluated) == []
    explained = _run("explain", str(run / "last.pt"), "--seed", "0", "--steps", "1,2", "--out", str(tmp_path / "x"),
                     "--no-gif", cwd=tmp_path)
    assert explained.returncode == 0, explained.stderr[-3000:]
    assert _noise(explained) == []


def test_the_library_itself_filters_nothing():
    """Only a command-line process silences upstream: importing the package leaves the warning on."""
    code = ("import warnings; warnings.simplefilter('always'); import torchrl_actor_attn as t; "
            "from torchrl_actor_attn import make_simple_spread_env; "
            "from torchrl_actor_attn.envs import make_env\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always'); make_env('simple_tag')\n"
            "print(any('PettingZoo in TorchRL' in str(x.message) for x in w))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.stdout.strip().endswith("True"), out.stderr[-2000:]
