"""``actor-attn sweep`` (a grid of variants x seeds, resumable) and ``actor-attn report`` (its
evaluation, tables and figures): the paper's experiments, shells over :mod:`~torchrl_actor_attn.experiments`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .._checks import MAX_EPISODES, check_int, check_output_dir, check_seed
from ..training.config import TrainConfig
from ._common import add_config_arguments, command_line, config_from_args, parse_bool


def add_parsers(sub) -> None:
    sw = sub.add_parser("sweep", help="train variants x seeds into sweeps/NAME; rerun to resume (skips finished runs)")
    sw.add_argument("--name", required=True, help="the sweep's folder under --root")
    sw.add_argument("--variants", nargs="+", required=True, metavar="VARIANT", help="variants of the grid")
    sw.add_argument("--seeds", nargs="+", type=int, required=True, metavar="SEED", help="training seeds of the grid")
    sw.add_argument("--jobs", type=int, default=None,
                    help="runs at a time (default: cores / --threads); each run gets cores / jobs threads")
    sw.add_argument("--launcher", choices=["local", "ray"], default="local",
                    help="local worker processes, or one Ray task per run (pip install 'torchrl-actor-attn[ray]')")
    sw.add_argument("--ray-address", default=None,
                    help="a running Ray cluster (host:port, auto); default: start a local one")
    sw.add_argument("--root", default="sweeps", help="folder holding the sweeps")
    sw.add_argument("--adopt", nargs="+", default=[], metavar="RUN_DIR",
                    help="finished runs trained outside the sweep with its settings (all but threads/progress), "
                         "copied into their (variant, seed) slots instead of training them")
    sw.add_argument("--restore", default=None, metavar="EVIDENCE_DIR",
                    help="the committed evidence of this sweep's earlier sittings (actor-attn report --out, e.g. "
                         "results/sweeps/NAME): its finished runs fill their empty slots, so the sweep goes on "
                         "where their folders are gone")
    sw.add_argument("--max-runs", type=int, default=None, metavar="N",
                    help="train at most N unfinished runs in this launch (the first N in training order), e.g. "
                         "what fits in a time-limited job; rerun for the rest. 0: only adopt/restore, train nothing")
    sw.add_argument("--progress-bar", type=parse_bool, default=True, help="show the sweep's tqdm bar (runs done / total)")
    sw.add_argument("--dry-run", action="store_true",
                    help="check the command against the sweep folder and print every run's status and progress "
                         "in training order, without writing or training anything")
    add_config_arguments(sw, skip=("variant", "seed", "run_dir", "progress"))
    sw.set_defaults(func=run_sweep)
    rp = sub.add_parser("report", help="evaluate a sweep's checkpoints: report.json, report.md, PNGs")
    rp.add_argument("sweep_dir")
    rp.add_argument("--episodes", type=int, default=100, help="seeded evaluation episodes per checkpoint")
    rp.add_argument("--seed", type=int, default=0, help="first episode seed (0: the reference controllers' episodes)")
    rp.add_argument("--cooperation", type=parse_bool, default=True,
                    help="also play Tables III-IV with every ac-head and c-head seed (cached beside best.pt)")
    rp.add_argument("--out", default=None,
                    help="output folder (default: the sweep folder); elsewhere, each run's small files and "
                         "kept policies are copied under OUT/runs/")
    rp.add_argument("--progress-bar", type=parse_bool, default=True, help="show a tqdm bar over checkpoints")
    rp.set_defaults(func=run_report)


def _dry_run(sweep, adopt, restore) -> int:
    """``sweep --dry-run``: every run's status and progress, in training order; nothing written."""
    from ..experiments.sweep import plan

    rows = plan(sweep, adopt, restore)
    if any(status in ("partial", "running") for _, status in rows):
        from ..checkpoint import load_checkpoint
    budget = TrainConfig.from_dict(sweep.settings).episodes
    print(f"sweep {sweep.name} in {sweep.folder}: {len(rows)} runs of {budget} episodes, in training order")
    for run, status in rows:
        done = ""
        if status in ("partial", "running") and (run.run_dir / "last.pt").is_file():
            done = f"  ({load_checkpoint(run.run_dir / 'last.pt')['counters']['episodes']} episodes done)"
        print(f"  {run.name:24s} {status}{done}")
    return 0


def run_sweep(args: argparse.Namespace) -> int:
    from ..experiments.sweep import PER_RUN, Sweep, launch

    shared = config_from_args(args, skip=PER_RUN)
    sweep = Sweep(args.name, args.variants, args.seeds, shared, root=Path(args.root))
    if args.dry_run:
        return _dry_run(sweep, args.adopt, args.restore)
    result = launch(sweep, jobs=args.jobs, launcher=args.launcher, ray_address=args.ray_address,
                    progress=args.progress_bar, command=command_line(args), adopt=args.adopt,
                    restore=args.restore, max_runs=args.max_runs)
    counts = {s: sum(result.before[n] == s for n in result.trained) for s in ("partial", "missing")}
    finished, running = (sum(v == s for v in result.before.values()) for s in ("finished", "running"))
    left = len(result.before) - finished - running - len(result.trained)
    print(f"sweep {sweep.name}: {len(result.before)} runs ({finished} already finished, "
          f"{counts['partial']} resumed, {counts['missing']} started"
          f"{f', {running} running in another process (skipped)' if running else ''}"
          f"{f', {left} left for a later launch (--max-runs)' if left else ''}), {result.jobs} at a time with "
          f"{result.threads} thread(s) each, in {result.folder}")
    if result.requeued:
        print("preempted by a signal and resumed: " + ", ".join(f"{n} ({k}x)" for n, k in result.requeued.items()))
    if result.interrupted:
        from ..training.preemption import INTERRUPTED_EXIT_CODE

        print(f"actor-attn sweep: {result.interrupted} received: the running workers checkpointed and stopped; "
              "the same command resumes them", file=sys.stderr)
        return INTERRUPTED_EXIT_CODE
    for name, code in result.failed.items():
        print(f"actor-attn sweep: error: run {name} failed (exit {code}); see {result.folder / name / 'train.log'}",
              file=sys.stderr)
    if result.failed:
        return 1
    if left:
        print(f"{left} runs left; the same command goes on with them (actor-attn report {result.folder} "
              "reports the finished ones now)")
    else:
        print(f"all runs finished; next: actor-attn report {result.folder}")
    return 0


def run_report(args: argparse.Namespace) -> int:
    episodes = check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    seed = check_seed(args.seed, "--seed")
    sweep_dir = Path(args.sweep_dir)
    if not (sweep_dir / "sweep.json").is_file():
        raise ValueError(f"{str(sweep_dir)!r} is not a sweep folder (no sweep.json)")
    out = check_output_dir(args.out or sweep_dir, "--out")

    if json.loads((sweep_dir / "sweep.json").read_text())["config"].get("scenario", "simple_spread") != "simple_spread":
        return _scenario_report(args, sweep_dir, out, episodes, seed)
    from ..experiments.report import build_report, write_report, write_run_evidence

    report = build_report(sweep_dir, episodes=episodes, seed=seed, command=command_line(args),
                          progress=args.progress_bar, cooperation=args.cooperation)
    files = write_report(report, out)
    if out.resolve() != sweep_dir.resolve():  # a copy to commit: each run's small files beside the report
        files["runs"] = out / "runs"
        write_run_evidence(sweep_dir, report, out)
    pending = report["pending"]
    print(f"{report['finished']} of {report['finished'] + len(pending)} runs evaluated"
          + (f"; not finished: {', '.join(pending)}" if pending else ""))
    for kind, path in files.items():
        print(f"{kind}: {path}")
    return 0


def _scenario_report(args, sweep_dir: Path, out: Path, episodes: int, seed: int) -> int:
    """``report`` of a sweep on another scenario: every group's return (experiments/scenario_report.py)."""
    from ..experiments.scenario_report import build_scenario_report, write_scenario_report

    report = build_scenario_report(sweep_dir, episodes=episodes, seed=seed, command=command_line(args),
                                   progress=args.progress_bar)
    elsewhere = out.resolve() != sweep_dir.resolve()
    files = write_scenario_report(report, out, sweep_dir if elsewhere else None)
    pending = report["pending"]
    print(f"{report['scenario']}: {report['finished']} of {report['finished'] + len(pending)} runs evaluated"
          + (f"; not finished: {', '.join(pending)}" if pending else ""))
    for variant, entry in report["variants"].items():
        parts = ", ".join(f"{m} {entry['best'][m]['mean']:.3f}" for m in ["mean_return", *report["groups"]])
        print(f"  {variant} ({len(entry['seeds'])} seeds, best.pt): {parts}")
    for kind, path in files.items():
        print(f"{kind}: {path}")
    return 0
