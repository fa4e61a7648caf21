"""``actor-attn train``: a new run from flags (or ``--preset``), or ``--resume RUN_DIR``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .._checks import check_output_dir
from ..training.config import TrainConfig
from ._common import add_config_arguments, command_line, config_from_args


def add_parser(sub) -> None:
    train = sub.add_parser("train", help="train a variant on a scenario (simple_spread by default; TensorBoard logs in the run folder)")
    add_config_arguments(train)
    train.add_argument("--resume", metavar="RUN_DIR", default=None,
                       help="continue the run in RUN_DIR from last.pt (exactly; from the start if killed before it), "
                            "with its own config.json: only the budget and runtime flags may change")
    train.add_argument("--overwrite", action="store_true",
                       help="replace the run already in --run-dir (its config, checkpoints, logs, buffer chunks)")
    train.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Argument checks first: every bad setting at once, then the folder, before torch is imported.
    if args.resume and args.overwrite:
        raise ValueError("--resume and --overwrite exclude each other: continue the run or replace it")
    if args.resume and args.preset:
        raise ValueError("--resume and --preset exclude each other: a resumed run keeps its own config.json")
    settings = config_from_args(args)
    if not args.resume:
        config = TrainConfig.from_dict(settings).validate()
    if args.run_dir is not None:
        check_output_dir(args.run_dir, "--run-dir")
    elif args.resume is not None:
        if Path(args.resume).is_dir():  # a missing folder is reported below (not a run folder)
            check_output_dir(args.resume, "--resume")
    else:
        check_output_dir("runs", "the default run folder (see --run-dir)")

    from ..training import Trainer
    from ..training.config import resumed_config
    from ..training.preemption import INTERRUPTED_EXIT_CODE, TrainingInterrupted
    from ..training.trainer import TrainingDiverged

    if args.resume:
        trainer = Trainer(resumed_config(args.resume, settings), resume=True)
    else:
        trainer = Trainer(config, overwrite=args.overwrite)
    print(f"run folder: {trainer.run_dir}")
    try:
        summary = trainer.run(command=command_line(args))
    except TrainingDiverged as err:
        print(f"actor-attn train: error: {err}", file=sys.stderr)
        return 3
    except TrainingInterrupted as err:  # checkpointed: a scheduler may requeue it with --resume
        print(f"actor-attn train: {err}", file=sys.stderr)
        return INTERRUPTED_EXIT_CODE
    if summary.get("already_finished"):
        print(f"already finished at {summary['episodes']} episodes (budget {summary['budget']}); nothing "
              f"changed. Pass --episodes above {summary['episodes']} to continue it.")
        return 0
    print(json.dumps(summary, indent=2))
    return 0
