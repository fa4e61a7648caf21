"""The quickstart's train command, timed: ``actor-attn train --variant ac-head --episodes 10000``.

Runs the command as a user would (a subprocess of the installed CLI, its default settings), and
beside it the same command for ``--short`` episodes at the defaults and with ``--preset maac``
(MAAC's schedule, the 0.1 defaults) to give their speed ratio, measured in the same run, in
alternating order. Wall clock of each whole command (start-up, training, final evaluation), and
the episodes per minute of its training loop from its ``summary.json``.

Usage (from the repository root; nothing else should run meanwhile):

    python benchmarks/bench_quickstart.py --out results/bench_quickstart.json
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import ROOT, machine_info  # noqa: E402

QUICKSTART = ["train", "--variant", "ac-head", "--episodes", "10000"]


def timed(args: list[str], run_dir: Path) -> dict:
    shutil.rmtree(run_dir, ignore_errors=True)
    cmd = [sys.executable, "-m", "torchrl_actor_attn.cli", *args, "--run-dir", str(run_dir), "--progress", "false"]
    start = time.perf_counter()
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if out.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({out.returncode}):\n{out.stderr[-3000:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    config = json.loads((run_dir / "config.json").read_text())
    return {"command": "actor-attn " + " ".join(args), "wall_clock_s": wall, "minutes": wall / 60,
            "training_loop_s": summary["wall_clock_s"], "episodes": summary["episodes"],
            "episodes_per_min": summary["episodes"] / summary["wall_clock_s"] * 60,
            "resolved": {k: config[k] for k in ("num_envs", "batch_size", "precision", "threads")},
            "best_eval_paper_mean_reward": summary["best_eval_paper_mean_reward"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--short", type=int, default=600, help="episodes of the ratio's two short runs")
    parser.add_argument("--repeats", type=int, default=2, help="repetitions of the short pair (alternating order)")
    parser.add_argument("--skip-full", action="store_true", help="only the short pair (no 10,000-episode run)")
    parser.add_argument("--out", type=Path, default=Path("runs/bench_quickstart.json"))
    parser.add_argument("--note", default=None, help="how it was measured (e.g. what else ran)")
    args = parser.parse_args()
    scratch = ROOT / "runs" / "bench_quickstart"
    short = {"defaults": ["train", "--variant", "ac-head", "--episodes", str(args.short)],
             "preset maac": ["train", "--variant", "ac-head", "--episodes", str(args.short), "--preset", "maac"]}
    pairs = []
    for i in range(args.repeats):
        order = list(short) if i % 2 == 0 else list(reversed(short))
        pairs.append({name: timed(short[name], scratch / name.replace(" ", "_")) for name in order})
    ratio = [p["preset maac"]["training_loop_s"] / p["defaults"]["training_loop_s"] for p in pairs]
    result = {"machine": machine_info(threads=os.cpu_count()), "short_runs": pairs,
              "preset_maac_over_defaults": {"per_repeat": ratio, "median": sorted(ratio)[len(ratio) // 2]},
              "note": args.note}
    if not args.skip_full:
        result["quickstart"] = timed(QUICKSTART, scratch / "quickstart")
    shutil.rmtree(scratch, ignore_errors=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    q = result.get("quickstart")
    if q:
        print(f"quickstart: {q['minutes']:.1f} min ({q['episodes_per_min']:.0f} episodes/min in the loop)")
    print(f"preset maac / defaults, training-loop time at {args.short} episodes: {ratio}")


if __name__ == "__main__":
    main()
