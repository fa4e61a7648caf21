"""The evidence scripts: time-to-quality from a run's TensorBoard events, bench_training's config parser."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "scripts"), str(ROOT / "benchmarks")]

from bench_training import parse_config  # noqa: E402
from collect_run import time_to_quality  # noqa: E402

from torchrl_actor_attn.cli import main  # noqa: E402


def test_time_to_quality_finds_the_first_evaluation_at_the_threshold(tmp_path):
    run = tmp_path / "run"
    assert main(["train", "--episodes", "8", "--num-envs", "1", "--batch-size", "64", "--hidden", "16", "--eval-every", "4",
                 "--eval-episodes", "1", "--progress", "false", "--run-dir", str(run)]) == 0
    out = time_to_quality(run, [-100.0, 100.0])
    first = out["thresholds"]["-100.000"]
    assert first["episode"] == 4 and first["eval_paper_mean_reward"] >= -100
    assert 0 <= first["wall_clock_min"] < 5
    assert out["thresholds"]["100.000"] is None  # never reached
    assert out["resumed"] is False


def test_bench_training_config_parser():
    assert parse_config("fast=12:bfloat16") == ("fast", 12, "bfloat16", 1, 1024)
    assert parse_config("fast=12:bfloat16:2") == ("fast", 12, "bfloat16", 2, 1024)
    assert parse_config("fast=12:bfloat16:2:256") == ("fast", 12, "bfloat16", 2, 256)
    for bad in ("fast", "fast=12", "fast=x:float32", "fast=1:float32:2:256:9"):
        with pytest.raises(argparse.ArgumentTypeError, match="NAME=num_envs:precision"):
            parse_config(bad)
