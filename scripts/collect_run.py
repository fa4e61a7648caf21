"""Turn a finished training run into committed evidence under results/learning/<name>/.

Usage::

    python scripts/collect_run.py RUN_DIR --name ac-head__s0 [--episodes 100] [--seed 0]

Writes ``config.json`` (the run's resolved config), ``summary.json`` (the trainer's),
``eval_best.json`` (``actor-attn eval RUN_DIR/best.pt`` over ``--episodes`` seeded episodes),
``curve.csv`` and ``curve.png`` (paper_mean_reward against episodes, training and evaluation, read
from the run's TensorBoard events, with the reference controllers from
results/reference_policies.json), ``time_to_quality.json`` (wall-clock until the evaluations
during training first reached -2.0, -1.9 and -1.8) and ``command.txt`` (how the run was started
and collected). Paths in the committed files are relative to the repository root: a run folder
outside it is shown as ``runs/<its name>`` (with a note in ``command.txt``).
"""

from __future__ import annotations

import argparse
import glob
import json
import shlex
import sys
from pathlib import Path

from torchrl_actor_attn.checkpoint import atomic_write_text


def read_scalars(run_dir: Path, tags: list[str]) -> dict[str, list[tuple[int, float]]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out: dict[str, dict[int, float]] = {t: {} for t in tags}
    for path in sorted(glob.glob(str(run_dir / "tb" / "**" / "events.*"), recursive=True)):
        acc = EventAccumulator(path, size_guidance={"scalars": 0})
        acc.Reload()
        for tag in tags:
            if tag in acc.Tags()["scalars"]:
                out[tag].update({e.step: e.value for e in acc.Scalars(tag)})  # later files win (resume)
    return {t: sorted(v.items()) for t, v in out.items()}


def time_to_quality(run_dir: Path, thresholds: list[float], tag: str = "eval/paper_mean_reward") -> dict:
    """Wall-clock from the run's first TensorBoard event to the first evaluation reaching each threshold."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    start, points = None, {}
    for path in sorted(glob.glob(str(run_dir / "tb" / "**" / "events.*"), recursive=True)):
        acc = EventAccumulator(path, size_guidance={"scalars": 0})
        acc.Reload()
        for t in acc.Tags()["scalars"]:
            first = min(e.wall_time for e in acc.Scalars(t))
            start = first if start is None else min(start, first)
        if tag in acc.Tags()["scalars"]:
            points.update({e.step: (e.wall_time, e.value) for e in acc.Scalars(tag)})
    command = (run_dir / "command.txt").read_text() if (run_dir / "command.txt").is_file() else ""
    reached = {}
    for threshold in thresholds:
        hit = next(((step, w, v) for step, (w, v) in sorted(points.items()) if v >= threshold), None)
        reached[f"{threshold:.3f}"] = None if hit is None or start is None else {
            "episode": hit[0], "wall_clock_min": (hit[1] - start) / 60, "eval_paper_mean_reward": hit[2]}
    return {
        "tag": tag, "thresholds": reached,
        "resumed": "--resume" in command,
        "note": "first 20-episode evaluation during training at or above the threshold; wall-clock from the run's "
                "first TensorBoard event (a resumed run's figure includes the time it was stopped)",
    }


def plot(curves: dict[str, list[tuple[int, float]]], references: dict[str, float], title: str, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for tag, style in (("train/paper_mean_reward", dict(alpha=0.5, lw=1)), ("eval/paper_mean_reward", dict(marker="o", ms=3))):
        if curves.get(tag):
            x, y = zip(*curves[tag])
            ax.plot(x, y, label=tag, **style)
    for (name, value), color in zip(references.items(), ("k", "tab:red", "tab:green", "tab:purple")):
        ax.axhline(value, ls="--", lw=0.8, color=color, label=f"{name} ({value:.2f})")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("paper_mean_reward")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def shown_run_dir(run_dir: Path) -> tuple[str, str | None]:
    """How the run folder appears in the committed evidence, and a note when that is not its path.

    Under the working directory (the repository root): its relative path. Elsewhere (a copy in a
    temporary folder, say): ``runs/<its name>``, where ``actor-attn train`` puts runs, with a note
    saying so; committed files carry no absolute machine paths.
    """
    from torchrl_actor_attn._paths import portable_arg

    shown = portable_arg(str(run_dir.resolve()))
    if not Path(shown).is_absolute():
        return shown, None
    shown = f"runs/{run_dir.resolve().name}"
    return shown, f"the run folder was outside the repository; it is shown as {shown}"


def portable_text(text: str, run_dir: Path, shown: str) -> str:
    """``text`` with the run folder's absolute path (as given and resolved) replaced by ``shown``."""
    for form in {str(run_dir.resolve()), str(run_dir.absolute())}:
        text = text.replace(form, shown)
    return text


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--name", required=True)
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("results/learning"))
    parser.add_argument("--stock-masac", action="store_true",
                        help="a run of benchmarks/stock_masac.py: its modules evaluate best.pt (actor-attn eval cannot "
                             "rebuild them)")
    args = parser.parse_args(argv)
    from torchrl_actor_attn.cli import main as cli

    out = args.out / args.name
    out.mkdir(parents=True, exist_ok=True)
    shown, note = shown_run_dir(args.run_dir)
    for name in ("config.json", "summary.json"):  # they record run_dir
        atomic_write_text(out / name, portable_text((args.run_dir / name).read_text(), args.run_dir, shown))
    eval_file = out / "eval_best.json"
    if args.stock_masac:
        sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
        from stock_masac import evaluate_checkpoint

        command = shlex.join(["python", "benchmarks/stock_masac.py", "--eval", str(args.run_dir / "best.pt"),
                              "--episodes", str(args.episodes), "--seed-eval", str(args.seed)])
        report = evaluate_checkpoint(str(args.run_dir / "best.pt"), args.episodes, args.seed, command)
        atomic_write_text(eval_file, json.dumps(report, indent=2))
    elif cli(["eval", str(args.run_dir / "best.pt"), "--episodes", str(args.episodes),
              "--seed", str(args.seed), "--out", str(eval_file)]) != 0:
        return 1
    atomic_write_text(eval_file, portable_text(eval_file.read_text(), args.run_dir, shown))
    tags = ["train/paper_mean_reward", "eval/paper_mean_reward"]
    curves = read_scalars(args.run_dir, tags)
    rows = ["tag,episode,value"] + [f"{t},{s},{v}" for t in tags for s, v in curves[t]]
    atomic_write_text(out / "curve.csv", "\n".join(rows) + "\n")
    ttq = time_to_quality(args.run_dir, [-2.0, -1.9, -1.8])
    atomic_write_text(out / "time_to_quality.json", json.dumps(ttq, indent=2) + "\n")
    refs = {}
    ref_file = Path("results/reference_policies.json")
    if ref_file.is_file():
        ref = json.loads(ref_file.read_text())["results"]
        refs = {k.replace("_", " "): ref[k]["paper_mean_reward"] for k in ("random", "nearest_landmark", "assignment") if k in ref}
    config = json.loads((args.run_dir / "config.json").read_text())
    plot(curves, refs, f"{config['variant']} seed {config['seed']} on simple_spread (N={config['n_agents']})", out / "curve.png")
    train_file = args.run_dir / "command.txt"
    commands = [
        "# training (see config.json for every setting)",
        train_file.read_text().strip() if train_file.is_file() else "(see config.json)",
        "# collection" + (f" ({note})" if note else ""),
        shlex.join(["python", "scripts/collect_run.py", *(sys.argv[1:] if argv is None else argv)]),
    ]
    atomic_write_text(out / "command.txt", portable_text("\n".join(commands) + "\n", args.run_dir, shown))
    print(f"written {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
