"""The ``actor-attn`` command: train, evaluate and explain the actor-attention policy on any mpe2 scenario.

train, eval, explain, view, sweep and report work on every scenario (train --scenario:
simple_spread, the paper's task, by default; simple_tag, rover_tower, collect_treasure, ... with
all their agent groups) and every variant (--variant: the paper's, the uniform controls, ac-local).
On simple_spread eval and report give the paper's metric and tables, on other scenarios every
group's return. faithfulness works on simple_spread, on Rover-Tower (scored against each rover's
true tower) and on scenarios with several groups; scenes and cooperate are simple_spread's (the
paper's Table III/IV protocol).

subcommands:
  train         train a variant (--variant) with MAAC's schedule; one --flag per setting;
                TensorBoard logs and checkpoints (last.pt, best.pt) in the run folder (--run-dir);
                --resume RUN_DIR continues a run from its last.pt
  eval          evaluate a checkpoint on seeded episodes (paper mean reward, returns, collisions,
                coverage); JSON beside the checkpoint or to --out
  explain       Fig. 4 of one seeded episode: the actor-attention grid (PNG), a GIF and the
                attention over time, the Shapley importance beside the attention, into the --out
                folder; --html adds the browser viewer
  view          an episode file (the .json that explain and scenes write) as one self-contained
                HTML page: playback, attention arrows, sources, timeline; no server, no network
  scenes        find cooperative scenes (the Table III criterion) in seeded episodes and draw the
                best --top ones, with a scenes.json report, into the --out folder
  faithfulness  does masking the most-attended agent change the policy more than masking the
                least-attended one? does the attention rank its keys as their Shapley importance
                does (Captum; top-1, Kendall tau)? deletion curves and the sanity checks (cascading
                randomisation, sufficiency/comprehensiveness, adversarial attention; JSON + PNG),
                against a re-initialised actor and random attention
  sweep         train a grid of variants x seeds into sweeps/NAME (one run folder each), --jobs at a
                time locally or as Ray tasks; rerunning it resumes, skips finished runs
  report        evaluate a sweep's best.pt/last.pt checkpoints; report.json, report.md, interval plots
                with t confidence intervals over seeds, paired differences, learning curves
  cooperate     Tables III/IV: a target agent among "go to the nearest landmark" agents on spaced
                landmarks: cooperative actions, conflicts, cedes (with a CI), collisions; JSON and
                a markdown table. CHECKPOINT, or --scripted NAME for the reference controllers

eval, explain, scenes, faithfulness and cooperate take the policy from CHECKPOINT (a run's best.pt or
last.pt) or, with no training at all, from --pretrained NAME: a trained policy shipped with the
package (ac-head, c-head; its provenance in torchrl_actor_attn/pretrained/NAME.json). Default
output files of a pretrained policy go to the working directory.

Bad arguments and unusable files exit with status 2 and one "actor-attn <command>: error:" line
naming the problem, before any work is done or anything is written. train exits with 3 when the
run diverged (non-finite loss), and with 75 after SIGTERM, SIGINT or SIGUSR1: it wrote last.pt at
the next episode boundary, and --resume continues it exactly. A run folder is locked while it
trains: a second train of the same folder is refused, naming the process that holds it.

example:
  actor-attn explain --pretrained ac-head --seed 3 --out explain
  actor-attn train --variant ac-head --episodes 20000 --run-dir runs/ac
  actor-attn eval runs/ac/best.pt --episodes 100
  actor-attn explain runs/ac/best.pt --seed 3 --out explain --html
  actor-attn view explain/seed3.json
  actor-attn sweep --name t1 --variants ac-head c-head a-head no-head --seeds 0 1 2 --jobs 2
  actor-attn report sweeps/t1
  actor-attn cooperate runs/ac/best.pt --targets 0 1 2 --episodes 100 --out coop.json
"""

from __future__ import annotations

import argparse
import sys

# Only torch-free modules at import time: ``actor-attn --help`` and a bad flag answer in a fraction
# of a second; each subcommand imports torch, TorchRL and the package's modules when it runs.
from .._console import quiet_upstream
from . import evaluate, experiments, explain, train


def build_parser() -> argparse.ArgumentParser:
    """The ``actor-attn`` parser: one subcommand per command module's ``add_parser(s)``."""
    parser = argparse.ArgumentParser(
        prog="actor-attn", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    train.add_parser(sub)
    evaluate.add_parsers(sub)
    explain.add_parsers(sub)
    experiments.add_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    quiet_upstream()
    args = build_parser().parse_args(argv)
    args.argv = argv  # the command as given, for the reports (not sys.argv: main may be called from code)
    try:
        return args.func(args)
    except ValueError as err:
        # The package's own errors for bad input (CheckpointError and ArgumentTypeError are
        # ValueErrors): one clear line. Anything else is a bug and keeps its traceback.
        return _error(args, err)
    except OSError as err:
        if err.filename is None:  # not about a path the user gave: let it show where it came from
            raise
        return _error(args, err)


def _error(args: argparse.Namespace, err: Exception) -> int:
    print(f"actor-attn {args.command}: error: {err}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
