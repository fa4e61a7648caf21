"""The ``actor-attn`` command: ``train`` (or ``--resume``) a variant, ``eval`` a checkpoint."""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import types
import typing
from pathlib import Path

from .checkpoint import CheckpointError, atomic_write_text
from .training import TrainConfig


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def _optional_float(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def _add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """One ``--flag`` per :class:`TrainConfig` field, documented by the field's help text."""
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        hint = hints[f.name]
        if hint is bool:
            kind = _bool
        elif typing.get_origin(hint) in (typing.Union, types.UnionType):
            kind = _optional_float if float in typing.get_args(hint) else str
        else:
            kind = hint
        parser.add_argument(
            "--" + f.name.replace("_", "-"), dest=f.name, type=kind, default=None,
            help=f"{f.metadata['help']} (default: {f.default})",
        )


def _train(args: argparse.Namespace) -> int:
    from .training import Trainer

    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                 if getattr(args, f.name) is not None}
    if args.resume:
        run_dir = Path(args.resume)
        config_file = run_dir / "config.json"
        if not config_file.is_file():
            raise CheckpointError(f"{str(run_dir)!r} is not a run folder (no config.json)")
        saved = json.loads(config_file.read_text())
        # A resumed run keeps its model and schedule; only the budget and runtime knobs may change.
        changeable = {"episodes", "threads", "progress", "eval_every", "checkpoint_every", "log_every"}
        refused = sorted(k for k, v in overrides.items() if k not in changeable and saved.get(k) != v)
        if refused:
            raise ValueError(f"cannot change {refused} when resuming; only {sorted(changeable)} may change")
        config = TrainConfig(**{**saved, **overrides, "run_dir": str(run_dir)})
        trainer = Trainer(config, resume=True)
    else:
        trainer = Trainer(TrainConfig(**overrides))
    print(f"run folder: {trainer.run_dir}")
    summary = trainer.run()
    print(json.dumps(summary, indent=2))
    return 0


def _eval(args: argparse.Namespace) -> int:
    from .evaluation import evaluate
    from .training import load_policy

    policy, env, config = load_policy(args.checkpoint)
    result = evaluate(policy, env=env, episodes=args.episodes, seed=args.seed, deterministic=not args.sample)
    report = {"checkpoint": str(args.checkpoint), "variant": config.variant,
              "command": shlex.join(["actor-attn", *args.argv]), **result.to_dict()}
    out = Path(args.out) if args.out else Path(args.checkpoint).with_suffix(".eval.json")
    atomic_write_text(out, json.dumps(report, indent=2))
    print(f"{config.variant}: paper_mean_reward {result.paper_mean_reward:.3f} "
          f"(± {result.paper_mean_reward_std:.3f} over {result.episodes} episodes), "
          f"team return {result.team_return:.2f}, collision episodes {result.collision_episodes}, "
          f"spawn overlaps {result.spawn_overlap_episodes}, final coverage {result.final_coverage:.2f}")
    print(f"written: {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="actor-attn", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train a variant on simple_spread (TensorBoard logs in the run folder)")
    _add_config_arguments(train)
    train.add_argument("--resume", metavar="RUN_DIR", default=None, help="continue the run in RUN_DIR from last.pt")
    train.set_defaults(func=_train)
    ev = sub.add_parser("eval", help="evaluate a checkpoint (writes JSON beside it or to --out)")
    ev.add_argument("checkpoint")
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--sample", action="store_true", help="sample actions instead of the arg-max")
    ev.add_argument("--out", default=None, help="JSON output path")
    ev.set_defaults(func=_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv  # the command as given, for the reports (not sys.argv: main may be called from code)
    try:
        return args.func(args)
    except (ValueError, TypeError) as err:  # includes CheckpointError: a clear message, no trace
        print(f"actor-attn {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
