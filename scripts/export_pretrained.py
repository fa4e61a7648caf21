"""Ship a committed run's best policy as package data: ``torchrl_actor_attn/pretrained/NAME.pt`` + ``NAME.json``.

Usage (from the repository root)::

    python scripts/export_pretrained.py results/learning/RUN/best.pt NAME [--note TEXT]

CHECKPOINT must sit in a collected run folder (``scripts/collect_run.py``: ``command.txt``,
``config.json``, ``eval_best.json`` beside it) and be committed, unchanged: the provenance names
the commit that last changed it. The export keeps the policy's weights (float32) and the run's
config, nothing else (no critic, optimisers, replay buffer); it is written to a temporary file
first, loaded back with ``torch.load(weights_only=True)`` and must reproduce the first
``--check-episodes`` per-episode ``paper_mean_reward`` values of ``eval_best.json`` exactly before
it replaces the shipped files. Paths in the provenance are relative to the repository root.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DATA = ROOT / "torchrl_actor_attn" / "pretrained"
_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


def _git(args: list[str], cwd: Path) -> str:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError) as err:
        raise ValueError(f"git {' '.join(args)} failed in {str(cwd)!r}: "
                         f"{getattr(err, 'stderr', '') or err}".strip()) from err
    return out.stdout.strip()


def source_commit(checkpoint: Path) -> dict:
    """The repository-relative path of ``checkpoint`` and the commit that last changed it."""
    folder = checkpoint.resolve().parent
    top = Path(_git(["rev-parse", "--show-toplevel"], folder))
    rel = checkpoint.resolve().relative_to(top.resolve()).as_posix()
    line = _git(["log", "-1", "--format=%H%x00%s%x00%cI", "--", rel], top)
    if not line:
        raise ValueError(f"{rel!r} is not committed: commit the run folder first, so that the provenance "
                         "can name the commit that holds it")
    if _git(["status", "--porcelain", "--", rel], top):
        raise ValueError(f"{rel!r} differs from its last commit: commit it first (or restore it)")
    commit, subject, date = line.split("\0")
    return {"checkpoint": rel, "run": Path(rel).parent.as_posix(), "commit": commit, "commit_subject": subject,
            "commit_date": date}


def build_provenance(name: str, checkpoint: Path, note: str | None, export: dict, command: str) -> dict:
    """The provenance record: source commit, training commands and facts, evaluation, export facts."""
    import torch

    import torchrl_actor_attn.checkpoint as ck

    run = checkpoint.parent
    missing = [n for n in ("command.txt", "config.json", "eval_best.json") if not (run / n).is_file()]
    if missing:
        raise ValueError(f"{str(run)!r} is not a collected run folder (missing {', '.join(missing)}; "
                         "see scripts/collect_run.py)")
    config = json.loads((run / "config.json").read_text())
    evaluation = json.loads((run / "eval_best.json").read_text())
    if "episode_paper_mean_reward" not in evaluation:
        raise ValueError(f"{str(run / 'eval_best.json')!r} has no per-episode values (episode_paper_mean_reward)")
    state = ck.load_checkpoint(checkpoint)
    command_txt = (run / "command.txt").read_text()
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
    training = {
        "commands": [ln for ln in command_txt.splitlines() if ln.startswith("actor-attn train")],
        "command_txt": command_txt,
        "episodes": summary.get("episodes", config.get("episodes")),
        "wall_clock_min": round(summary["wall_clock_s"] / 60, 1) if summary.get("wall_clock_s") else None,
        "best_checkpoint_at_episode": state.get("counters", {}).get("episodes"),
        "best_eval_during_training": state.get("best_eval"),
        "eval_during_training": f"{config.get('eval_episodes')} episodes from seed {config.get('eval_seed')}",
        "config": config,
    }
    return {
        "name": name,
        "variant": config["variant"],
        "note": note,
        "source": source_commit(checkpoint),
        "training": training,
        "evaluation": evaluation,
        "export": {**export, "command": command, "torch": torch.__version__,
                   "contents": "policy weights (float32) and the run's config; no critic, optimisers, "
                               "replay buffer or RNG states"},
        "critic": "not shipped: explain/scenes with --pretrained record no critic attention",
    }


def verify(path: Path, sha256: str, evaluation: dict, episodes: int) -> list[float]:
    """Load the export back and replay its first ``episodes`` evaluation episodes; they must match exactly."""
    from torchrl_actor_attn.evaluation.evaluator import evaluate
    from torchrl_actor_attn.pretrained import load_export

    policy, env, _ = load_export(path, sha256=sha256)
    got = evaluate(policy, env=env, episodes=episodes, seed=evaluation["seed"],
                   deterministic=evaluation.get("deterministic", True)).episode_paper_mean_reward
    want = evaluation["episode_paper_mean_reward"][:episodes]
    if got != want:
        raise ValueError(f"the export does not reproduce its recorded evaluation: first {episodes} episodes "
                         f"give {got}, eval_best.json records {want}")
    return got


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("checkpoint", type=Path, help="best.pt of a committed, collected run folder")
    parser.add_argument("name", help="the model's name (e.g. ac-head): files NAME.pt and NAME.json")
    parser.add_argument("--note", default=None, help="a caveat shown with the model (e.g. a short training budget)")
    parser.add_argument("--check-episodes", type=int, default=3,
                        help="evaluation episodes the export must reproduce exactly (default 3)")
    parser.add_argument("--max-bytes", type=int, default=1_000_000, help="refuse a larger export (default 1 MB)")
    parser.add_argument("--out-dir", type=Path, default=PACKAGE_DATA, help="default: the package's data folder")
    args = parser.parse_args(argv)
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        return _export(args, argv)
    except ValueError as err:
        print(f"export_pretrained: error: {err}", file=sys.stderr)
        return 2


def _export(args: argparse.Namespace, argv: list[str]) -> int:
    import torch

    from torchrl_actor_attn._paths import portable_arg
    from torchrl_actor_attn.checkpoint import atomic_write_bytes, atomic_write_text
    from torchrl_actor_attn.pretrained import export_policy

    torch.set_num_threads(1)
    if not _NAME.match(args.name):
        raise ValueError(f"name must be lower-case letters, digits and '-', '_', '.', got {args.name!r}")
    if not 1 <= args.check_episodes <= 100:
        raise ValueError(f"--check-episodes must be an int in [1, 100], got {args.check_episodes}")
    command = shlex.join(["python", "scripts/export_pretrained.py", *(portable_arg(a, ROOT) for a in argv)])
    with tempfile.TemporaryDirectory() as tmp:
        staged = Path(tmp) / f"{args.name}.pt"
        facts = export_policy(args.checkpoint, staged, args.name)
        if facts["bytes"] > args.max_bytes:
            raise ValueError(f"the export is {facts['bytes']} bytes, over --max-bytes {args.max_bytes}")
        provenance = build_provenance(args.name, args.checkpoint, args.note, facts, command)
        verify(staged, facts["sha256"], provenance["evaluation"], args.check_episodes)
        provenance["export"]["verified_episodes"] = args.check_episodes
        data = staged.read_bytes()
    atomic_write_bytes(args.out_dir / f"{args.name}.pt", lambda f: f.write(data))
    atomic_write_text(args.out_dir / f"{args.name}.json", json.dumps(provenance, indent=2) + "\n")
    print(f"{args.name}: {facts['bytes']} bytes, {facts['parameters']} parameters, "
          f"evaluation {provenance['evaluation']['paper_mean_reward']:.3f} reproduced on {args.check_episodes} "
          f"episodes; written: {args.out_dir / (args.name + '.pt')}, {args.out_dir / (args.name + '.json')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
