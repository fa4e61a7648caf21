"""The ``actor-attn`` command: train, evaluate and explain the actor-attention policy on simple_spread.

subcommands:
  train         train a variant (--variant) with MAAC's schedule; one --flag per setting;
                TensorBoard logs and checkpoints (last.pt, best.pt) in the run folder (--run-dir);
                --resume RUN_DIR continues a run from its last.pt
  eval          evaluate a checkpoint on seeded episodes (paper mean reward, returns, collisions,
                coverage); JSON beside the checkpoint or to --out
  explain       Fig. 4 of one seeded episode: the actor-attention grid (PNG), a GIF and the
                attention over time, into the --out folder
  scenes        find cooperative scenes (the Table III criterion) in seeded episodes and draw the
                best --top ones, with a scenes.json report, into the --out folder
  faithfulness  does masking the most-attended agent change the policy more than masking the
                least-attended one? does the attention rank the others as their leave-one-out
                effect does (top-1, Kendall tau)? deletion curves (JSON + PNG), against a
                re-initialised actor and random attention
  sweep         train a grid of variants x seeds into sweeps/NAME (one run folder each), --jobs at a
                time locally or as Ray tasks; rerunning it resumes, skips finished runs
  report        evaluate a sweep's best.pt/last.pt checkpoints; report.json, report.md, bar charts
                with t confidence intervals over seeds, paired differences, learning curves
  cooperate     Tables III/IV: a target agent among "go to the nearest landmark" agents on spaced
                landmarks: cooperative actions, conflicts, cedes (with a CI), collisions; JSON and
                a markdown table. CHECKPOINT, or --scripted NAME for the reference controllers

eval, explain, scenes, faithfulness and cooperate take the policy from CHECKPOINT (a run's best.pt or
last.pt) or, with no training at all, from --pretrained NAME: a trained policy shipped with the
package (ac-head, c-head; its provenance in torchrl_actor_attn/pretrained/NAME.json). Default
output files of a pretrained policy go to the working directory.

Bad arguments and unusable files exit with status 2 and one "actor-attn <command>: error:" line
naming the problem, before any work is done or anything is written.

example:
  actor-attn explain --pretrained ac-head --seed 3 --out explain
  actor-attn train --variant ac-head --episodes 20000 --run-dir runs/ac
  actor-attn eval runs/ac/best.pt --episodes 100
  actor-attn explain runs/ac/best.pt --seed 3 --out explain
  actor-attn sweep --name t1 --variants ac-head c-head a-head no-head --seeds 0 1 2 --jobs 2
  actor-attn report sweeps/t1
  actor-attn cooperate runs/ac/best.pt --targets 0 1 2 --episodes 100 --out coop.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import sys
import types
import typing
from pathlib import Path

# Only torch-free modules at import time: ``actor-attn --help`` and a bad flag answer in a fraction
# of a second; each subcommand imports torch, TorchRL and the package's modules when it runs.
from ._checks import (
    MAX_EPISODES,
    check_int,
    check_output_dir,
    check_output_file,
    check_positive,
    check_seed,
)
from .pretrained import available_pretrained, check_pretrained_name
from .training.config import TrainConfig


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true/false, got {text!r}")


def _optional_float(text: str) -> float | None:
    return None if text.lower() == "none" else float(text)


def _add_config_arguments(parser: argparse.ArgumentParser, skip: tuple[str, ...] = ()) -> None:
    """One ``--flag`` per :class:`TrainConfig` field (but ``skip``), documented by the field's help text."""
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        if f.name in skip:
            continue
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
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
                 if getattr(args, f.name) is not None}
    # Argument checks first: every bad setting at once, then the folder, before torch is imported.
    if not args.resume:
        TrainConfig(**overrides).validate()
    if args.run_dir is not None:
        check_output_dir(args.run_dir, "--run-dir")
    elif args.resume is not None:
        if Path(args.resume).is_dir():  # a missing folder is reported below (not a run folder)
            check_output_dir(args.resume, "--resume")
    else:
        check_output_dir("runs", "the default run folder (see --run-dir)")

    from .checkpoint import CheckpointError
    from .training import Trainer
    from .training.trainer import TrainingDiverged

    if args.resume:
        run_dir = Path(args.resume)
        config_file = run_dir / "config.json"
        if not config_file.is_file():
            raise CheckpointError(f"{str(run_dir)!r} is not a run folder (no config.json)")
        saved = json.loads(config_file.read_text())
        # A resumed run keeps its model and schedule; only the budget and runtime knobs may change.
        changeable = {"episodes", "threads", "progress", "eval_every", "checkpoint_every", "checkpoint_minutes", "device",
                      "log_every"}
        if args.overwrite:
            raise ValueError("--resume and --overwrite exclude each other: continue the run or replace it")
        refused = sorted(k for k, v in overrides.items() if k not in changeable and saved.get(k) != v)
        if refused:
            raise ValueError(f"cannot change {refused} when resuming; only {sorted(changeable)} may change")
        config = TrainConfig(**{**saved, **overrides, "run_dir": str(run_dir)})
        trainer = Trainer(config, resume=True)
    else:
        trainer = Trainer(TrainConfig(**overrides), overwrite=args.overwrite)
    print(f"run folder: {trainer.run_dir}")
    try:
        summary = trainer.run(command=_command(args))
    except TrainingDiverged as err:
        print(f"actor-attn train: error: {err}", file=sys.stderr)
        return 3
    if summary.get("already_finished"):
        print(f"already finished at {summary['episodes']} episodes (budget {summary['budget']}); nothing "
              f"changed. Pass --episodes above {summary['episodes']} to continue it.")
        return 0
    print(json.dumps(summary, indent=2))
    return 0


# -- the policy of eval/explain/scenes/faithfulness: CHECKPOINT or --pretrained NAME ----------


def add_policy_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the policy source of a subcommand: positional CHECKPOINT or ``--pretrained NAME`` (exactly one)."""
    names = ", ".join(available_pretrained())
    parser.add_argument("checkpoint", nargs="?", default=None,
                        help="a training checkpoint (RUN_DIR/best.pt or last.pt); or use --pretrained")
    parser.add_argument("--pretrained", metavar="NAME", default=None,
                        help=f"a trained policy shipped with the package instead of CHECKPOINT ({names}); "
                             "default outputs go to the working directory")


def check_policy_source(args: argparse.Namespace) -> None:
    """Exactly one of CHECKPOINT and ``--pretrained NAME``, NAME a shipped model (torch-free, before any work)."""
    if args.checkpoint is None and args.pretrained is None:
        raise ValueError("the following arguments are required: checkpoint (or --pretrained NAME, one of "
                         f"{', '.join(available_pretrained())})")
    if args.checkpoint is not None and args.pretrained is not None:
        raise ValueError(f"give CHECKPOINT or --pretrained NAME, not both (got {args.checkpoint!r} and "
                         f"--pretrained {args.pretrained!r})")
    if args.pretrained is not None:
        check_pretrained_name(args.pretrained)


def default_policy_output(args: argparse.Namespace, suffix: str) -> Path:
    """A default output file: beside CHECKPOINT, or ``NAME<suffix>`` in the working directory for a
    pretrained policy (never inside the installed package).

    Example:
        >>> ns = argparse.Namespace
        >>> default_policy_output(ns(checkpoint="runs/a/best.pt", pretrained=None), ".eval.json").as_posix()
        'runs/a/best.eval.json'
        >>> default_policy_output(ns(checkpoint=None, pretrained="ac-head"), ".eval.json").as_posix()
        'ac-head.eval.json'
    """
    if args.pretrained is not None:
        return Path(f"{args.pretrained}{suffix}")
    return Path(args.checkpoint).with_suffix(suffix)


def load_policy_from_args(args: argparse.Namespace):
    """The policy a subcommand runs: ``(policy, env, config, source)`` from CHECKPOINT or ``--pretrained``.

    ``source`` is what the reports record: ``{"checkpoint": PATH}`` or
    ``{"checkpoint": None, "pretrained": NAME}``. Wire a new subcommand with
    :func:`add_policy_arguments` and this function.
    """
    check_policy_source(args)
    if args.pretrained is not None:
        from .pretrained import load_pretrained

        policy, env, config = load_pretrained(args.pretrained)
        return policy, env, config, {"checkpoint": None, "pretrained": args.pretrained}
    from .checkpoint import CheckpointError, load_policy

    if not Path(args.checkpoint).exists() and args.checkpoint in available_pretrained():
        raise CheckpointError(f"checkpoint {args.checkpoint!r} does not exist; for the shipped model of that "
                              f"name use --pretrained {args.checkpoint}")
    policy, env, config = load_policy(args.checkpoint)
    return policy, env, config, {"checkpoint": str(args.checkpoint)}


def load_critic_from_args(args: argparse.Namespace, env):
    """The trained critic of CHECKPOINT (``None`` without a critic head); ``None`` for ``--pretrained``,
    whose exports hold no critic."""
    if args.pretrained is not None:
        return None
    from .checkpoint import load_critic

    return load_critic(args.checkpoint, env)


def _no_critic_note(args: argparse.Namespace) -> None:
    if args.pretrained is not None:
        print(f"note: pretrained {args.pretrained!r} ships no critic; the critic's attention is not recorded")


def _eval(args: argparse.Namespace) -> int:
    check_policy_source(args)
    episodes = check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    seed = check_seed(args.seed, "--seed")
    out = check_output_file(args.out or default_policy_output(args, ".eval.json"), "--out")

    from .checkpoint import atomic_write_text
    from .evaluation import evaluate

    policy, env, config, source = load_policy_from_args(args)
    result = evaluate(policy, env=env, episodes=episodes, seed=seed, deterministic=not args.sample)
    report = {**source, "variant": config.variant,
              "command": _command(args), **result.to_dict()}
    atomic_write_text(out, json.dumps(report, indent=2))
    print(f"{config.variant}: paper_mean_reward {result.paper_mean_reward:.3f} "
          f"(± {result.paper_mean_reward_std:.3f} over {result.episodes} episodes), "
          f"team return {result.team_return:.2f}, collision episodes {result.collision_episodes}, "
          f"spawn overlaps {result.spawn_overlap_episodes}, final coverage {result.final_coverage:.2f}")
    print(f"written: {out}")
    return 0


def _portable_arg(arg: str, root: str | Path | None = None) -> str:
    """``arg`` with an absolute path inside ``root`` (default: the working directory) made relative.

    Recorded commands end up in committed results; a path under the repository is kept in the
    form that works from its root (``runs/x``), not as this machine's absolute path. Handles
    ``--opt=PATH`` too; anything else (paths outside ``root`` included) is returned unchanged.

    Examples:
        >>> _portable_arg("/repo/runs/a/best.pt", root="/repo"), _portable_arg("--out=/repo/r.json", root="/repo")
        ('runs/a/best.pt', '--out=r.json')
        >>> _portable_arg("/elsewhere/x", root="/repo"), _portable_arg("--episodes", root="/repo")
        ('/elsewhere/x', '--episodes')
    """
    import os

    prefix, sep, value = arg.partition("=") if arg.startswith("--") else ("", "", arg)
    if not os.path.isabs(value):
        return arg
    base = os.path.abspath(os.getcwd() if root is None else root)
    path = os.path.abspath(value)
    if os.path.commonpath([base, path]) != base:
        return arg
    return prefix + sep + Path(os.path.relpath(path, base)).as_posix()


def _command(args: argparse.Namespace) -> str:
    """The command line as run, for reports and ``command.txt``, with repository-relative paths."""
    return shlex.join(["actor-attn", *(_portable_arg(a) for a in getattr(args, "argv", sys.argv[1:]))])


def _explain(args: argparse.Namespace) -> int:
    check_policy_source(args)
    seed = check_seed(args.seed, "--seed")
    out = check_output_dir(args.out, "--out")

    from .explain import explain_episode, parse_steps, write_explanation

    steps = parse_steps(args.steps)
    policy, env, config, source = load_policy_from_args(args)
    critic = None if args.no_critic else load_critic_from_args(args, env)
    episode = explain_episode(policy, env, seed, steps, critic=critic)
    meta = {**source, "variant": config.variant, "command": _command(args)}
    files = write_explanation(episode, out, f"seed{seed}", gif=not args.no_gif, meta=meta,
                              title=f"{config.variant}, seed {seed}: actor-attention")
    for kind, path in files.items():
        print(f"{kind}: {path}")
    if not args.no_critic:
        _no_critic_note(args)
    return 0


def _scenes(args: argparse.Namespace) -> int:
    check_policy_source(args)
    check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    check_seed(args.seed, "--seed")
    check_int(args.top, "--top", 1)
    check_positive(args.at_radius, "--at-radius")
    out = check_output_dir(args.out, "--out")

    from .checkpoint import atomic_write_text
    from .explain import (
        explain_episode,
        find_cooperative_scenes,
        parse_steps,
        write_explanation,
    )

    steps = parse_steps(args.steps)
    policy, env, config, source = load_policy_from_args(args)
    critic = load_critic_from_args(args, env)
    every = find_cooperative_scenes(policy, env, args.episodes, args.seed, at_radius=args.at_radius,
                                    one_per_episode=False)
    best: dict[int, object] = {}
    for scene in every:  # sorted by score: the first scene of an episode is its best
        best.setdefault(scene.seed, scene)
    ranked = sorted(best.values(), key=lambda s: s.score)[: args.top]
    report = {
        **source, "variant": config.variant, "command": _command(args),
        "episodes": args.episodes, "seed": args.seed, "at_radius": args.at_radius,
        "criterion": "target ends within at_radius of a landmark other than its nearest at the start; "
                     "another agent ends within at_radius of that nearest one (deterministic policy, all agents learned)",
        "episodes_with_scene": len(best),
        "cooperative_actions_per_agent": [sum(s.target == i for s in every) for i in range(env.n_agents)],
        "scenes": [],
    }
    for rank, scene in enumerate(ranked, 1):
        episode = explain_episode(policy, env, scene.seed, steps, critic=critic)
        files = write_explanation(episode, out, f"scene{rank}_seed{scene.seed}_agent{scene.target}",
                                  title=f"scene {rank}, {scene.describe()}",
                                  meta={"scene": scene.to_dict(), "command": report["command"]})
        report["scenes"].append({"rank": rank, **scene.to_dict(), "files": files})
        print(f"scene {rank} (score {scene.score:.3f}): {scene.describe()} -> {files['grid']}")
    atomic_write_text(out / "scenes.json", json.dumps(report, indent=2))
    print(f"{len(best)} of {args.episodes} episodes have a cooperative scene; written: {out / 'scenes.json'}")
    _no_critic_note(args)
    return 0


def _faithfulness(args: argparse.Namespace) -> int:
    check_policy_source(args)
    check_int(args.states, "--states", 1)
    check_seed(args.seed, "--seed")
    check_seed(args.random_seed, "--random-seed")
    check_int(args.draws, "--draws", 1)
    out = check_output_file(args.out or default_policy_output(args, ".faithfulness.json"), "--out")
    if out.suffix.lower() == ".png":
        raise ValueError(f"--out {str(out)!r}: the deletion-curve plot goes to the same name with .png; "
                         "give the JSON file another suffix")
    plot = check_output_file(out.with_suffix(".png"), "--out (its .png plot)")

    from .checkpoint import atomic_write_text
    from .envs.utils import env_max_cycles
    from .explain import (
        deletion_curve,
        faithfulness,
        plot_deletion_curves,
        rank_agreement,
        reinitialized_actor,
        sample_states,
    )

    policy, env, config, source = load_policy_from_args(args)
    states = sample_states(policy, env, args.states, args.seed)
    fresh = reinitialized_actor(policy, args.random_seed)
    # States come episode by episode: the CIs resample whole episodes (correlated steps).
    common = {"states": states, "baseline": args.baseline}
    extra = {"draws": args.draws, "random_seed": args.random_seed, "block": env_max_cycles(env) or 1}
    trained = faithfulness(policy, **common)
    random = faithfulness(fresh, **common)
    ranks = {"trained": rank_agreement(policy, **common, **extra),
             "random_actor": rank_agreement(fresh, **common, **extra)}
    deletion = {"trained": deletion_curve(policy, **common, **extra),
                "random_actor": deletion_curve(fresh, **common, **extra)}
    plot_deletion_curves({f"trained ({config.variant})": deletion["trained"],
                          "re-initialised actor": deletion["random_actor"]}, plot)
    report = {
        **source, "variant": config.variant, "command": _command(args),
        "states": args.states, "seed": args.seed, "baseline": args.baseline, "random_seed": args.random_seed,
        "draws": args.draws,
        "method": "per (state, agent i): KL(pi_i(.|s) || pi_i(.|s with s_j replaced by the baseline in agent i's "
                  "attention input only)) for j = most- and least-attended other agent; states from "
                  "deterministic episodes of the trained policy (seeds seed, seed+1, ...)",
        "trained": trained,
        "random_actor": random,
        "rank_agreement_method": "per (state, agent i): importance of each other agent j = the KL above with j alone "
                                 "masked (leave-one-out); top-1 agreement (most-attended j is the most important; "
                                 "1/k on k-way ties) and Kendall's tau-b between attention and importance over j != i; "
                                 "mean over agents, then states, 95% bootstrap CI over episodes; random_attention: "
                                 "the same importances against Dirichlet(1) attention rows (draws per pair)",
        "rank_agreement": ranks,
        "deletion_method": "per (state, agent i): the other agents masked cumulatively in agent i's attention input, "
                           "most-attended first vs random orders (draws per pair); mean KL after each deletion; "
                           "area between the curves over the deleted fraction, divided by the KL with all masked",
        "deletion": {**deletion, "plot": plot.name},
    }
    atomic_write_text(out, json.dumps(report, indent=2))
    for name, r in (("trained", trained), ("random actor", random)):
        print(f"{name}: masking the most-attended agent changes the policy more in "
              f"{r['fraction_most_greater']:.3f} of {r['pairs']} (state, agent) pairs; mean KL most "
              f"{r['mean_kl_most']:.4g}, least {r['mean_kl_least']:.4g} (ratio {r['ratio_of_means']:.3g}, "
              f"median per-pair ratio {r['median_ratio']:.3g})")
    for name, key in (("trained", "trained"), ("random actor", "random_actor")):
        r, dc = ranks[key], deletion[key]
        lo, hi = r["top1"]["ci95"]
        print(f"{name}: top-1 agreement of attention with leave-one-out importance {r['top1']['mean']:.3f} "
              f"[{lo:.3f}, {hi:.3f}] (chance {r['chance_top1']:.3f}; random attention "
              f"{r['random_attention']['top1']['mean']:.3f}), Kendall tau {r['kendall_tau']['mean']:.3f}; "
              f"deletion area between curves {dc['area_between']:.3f}")
    print(f"written: {out}, {plot}")
    return 0


def _sweep_plan(sweep, adopt, restore) -> int:
    """``sweep --dry-run``: every run's status and progress, in training order; nothing written."""
    from .sweep import plan

    rows = plan(sweep, adopt, restore)
    if any(status == "partial" for _, status in rows):
        from .checkpoint import load_checkpoint
    budget = TrainConfig(**sweep.shared).episodes
    print(f"sweep {sweep.name} in {sweep.folder}: {len(rows)} runs of {budget} episodes, in training order")
    for run, status in rows:
        done = ""
        if status == "partial" and (run.run_dir / "last.pt").is_file():
            done = f"  ({load_checkpoint(run.run_dir / 'last.pt')['counters']['episodes']} episodes done)"
        print(f"  {run.name:24s} {status}{done}")
    return 0


def _sweep(args: argparse.Namespace) -> int:
    from .sweep import PER_RUN, Sweep, launch

    shared = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)
              if f.name not in PER_RUN and getattr(args, f.name, None) is not None}
    sweep = Sweep(args.name, args.variants, args.seeds, shared, root=Path(args.root))
    if args.dry_run:
        return _sweep_plan(sweep, args.adopt, args.restore)
    result = launch(sweep, jobs=args.jobs, launcher=args.launcher, ray_address=args.ray_address,
                    progress=args.progress_bar, command=_command(args), adopt=args.adopt,
                    restore=args.restore, max_runs=args.max_runs)
    counts = {s: sum(result.before[n] == s for n in result.trained) for s in ("partial", "missing")}
    finished = sum(v == "finished" for v in result.before.values())
    left = len(result.before) - finished - len(result.trained)
    print(f"sweep {sweep.name}: {len(result.before)} runs ({finished} already finished, "
          f"{counts['partial']} resumed, {counts['missing']} started"
          f"{f', {left} left for a later launch (--max-runs)' if left else ''}), {result.jobs} at a time with "
          f"{result.threads} thread(s) each, in {result.folder}")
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


def _report(args: argparse.Namespace) -> int:
    episodes = check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    seed = check_seed(args.seed, "--seed")
    sweep_dir = Path(args.sweep_dir)
    if not (sweep_dir / "sweep.json").is_file():
        raise ValueError(f"{str(sweep_dir)!r} is not a sweep folder (no sweep.json)")
    out = check_output_dir(args.out or sweep_dir, "--out")

    from .report import build_report, write_report, write_run_evidence

    report = build_report(sweep_dir, episodes=episodes, seed=seed, command=_command(args),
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


#: Scripted controllers ``actor-attn cooperate --scripted NAME`` accepts as the target policy.
SCRIPTED_TARGETS = ("nearest", "second-nearest", "assignment", "random", "noop")
# Defaults of cooperation.LANDMARK_SPACING / AT_RADIUS, repeated so that --help needs no torch
# (tests/test_cooperation.py checks that they agree).
COOPERATE_SPACING = 0.6
COOPERATE_AT_RADIUS = 0.15


def _target_policy(args: argparse.Namespace):
    """The policy under test named on the command line: ``(policy, env, description)``.

    The one place that turns a command's policy arguments into a policy, so that another source
    (a pretrained name, say) is one more branch here. ``description`` goes into the report.
    """
    scripted = getattr(args, "scripted", None)  # only commands that offer --scripted have it
    if scripted is not None:
        from .envs import make_simple_spread_env
        from .scripted import (
            AssignmentPolicy,
            NearestLandmarkPolicy,
            NoOpPolicy,
            RandomPolicy,
            RankedLandmarkPolicy,
        )

        env = make_simple_spread_env()
        layout = env.observation_layout
        policy = {
            "nearest": lambda: NearestLandmarkPolicy(layout=layout),
            "second-nearest": lambda: RankedLandmarkPolicy(rank=1, layout=layout),
            "assignment": lambda: AssignmentPolicy(layout=layout),
            # No private generator: torch's RNG, seeded with each episode's seed by play_episode.
            "random": lambda: RandomPolicy(),
            "noop": lambda: NoOpPolicy(),
        }[scripted]()
        return policy, env, {"label": f"scripted {scripted}", "scripted": scripted}
    policy, env, config, source = load_policy_from_args(args)
    checkpoint = None if source["checkpoint"] is None else str(source["checkpoint"])
    return policy, env, {**source, "label": config.variant, "checkpoint": checkpoint, "variant": config.variant,
                         "n_agents": config.n_agents}


def _json_one_record_per_line(report: dict) -> str:
    """``report`` as indented JSON, except that every per-episode record takes one line (a file a
    third the size, and a diff shows which episodes changed).

    Example:
        >>> print(_json_one_record_per_line({"results": [{"seed": 0, "records": [{"a": [1, 2]}]}]}))
        {
          "results": [
            {
              "seed": 0,
              "records": [
                {"a": [1, 2]}
              ]
            }
          ]
        }
    """
    records = {}
    results = []
    for result in report.get("results", []):
        result = dict(result)
        tokens = []
        for rec in result.get("records", []):
            tokens.append(f"@record{len(records)}@")
            records[tokens[-1]] = json.dumps(rec)
        result["records"] = tokens
        results.append(result)
    text = json.dumps({**report, "results": results}, indent=2)
    for token, line in records.items():
        text = text.replace(f'"{token}"', line, 1)
    return text


def _cooperate(args: argparse.Namespace) -> int:
    if sum(x is not None for x in (args.checkpoint, args.pretrained, args.scripted)) != 1:
        raise ValueError("give either a CHECKPOINT, --pretrained NAME or --scripted NAME (one policy under test)")
    if args.pretrained is not None:
        check_pretrained_name(args.pretrained)
    episodes = check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    seeds = [check_seed(s, "--seeds") for s in args.seeds]
    for s in seeds:
        check_seed(s + episodes - 1, f"--seeds {s} with --episodes {episodes}: the last episode's seed")
    starts = sorted(seeds)
    for a, b in zip(starts, starts[1:]):
        if b < a + episodes:
            raise ValueError(f"--seeds {a} and {b} overlap with --episodes {episodes}: the episodes with "
                             f"seeds {b}..{a + episodes - 1} would be counted twice")
    targets = None if args.targets is None else [check_int(t, "--targets", 0) for t in args.targets]
    if targets is not None and len(set(targets)) != len(targets):
        raise ValueError(f"--targets lists an agent twice: {targets}")
    spacing = check_positive(args.landmark_spacing, "--landmark-spacing")
    at_radius = check_positive(args.at_radius, "--at-radius")
    default = (Path(f"cooperate_{args.scripted}.json") if args.scripted is not None
               else default_policy_output(args, ".cooperate.json"))
    out = check_output_file(args.out or default, "--out")
    table_out = out.with_suffix(".md")
    if table_out == out:
        raise ValueError(f"--out {str(out)!r}: the markdown table goes beside the JSON as .md; give a .json path")
    check_output_file(table_out, "the markdown table beside --out")

    from .checkpoint import atomic_write_text
    from .cooperation import cooperative_behaviour, markdown_table, summary_rows

    policy, env, description = _target_policy(args)
    n_agents = env.n_agents
    targets = list(range(n_agents)) if targets is None else targets
    if max(targets) >= n_agents:
        raise ValueError(f"--targets must be agents of the env, in [0, {n_agents - 1}], got {max(targets)}")
    results = [cooperative_behaviour(policy, target_agent=t, episodes=episodes, seed=s, landmark_spacing=spacing,
                                     env=env, at_radius=at_radius, deterministic=not args.sample)
               for t in targets for s in seeds]
    rows = summary_rows(results)
    table = markdown_table(rows)
    report = {
        "command": _command(args), "policy": description,
        "settings": {"targets": targets, "episodes": episodes, "seeds": seeds, "landmark_spacing": spacing,
                     "at_radius": at_radius, "deterministic": not args.sample, "n_agents": n_agents,
                     "max_cycles": results[0].max_cycles,
                     # Every target plays the same start states: the first target's draws say it all.
                     "layout_acceptance": len(seeds) * episodes
                     / sum(rec["layout_draws"] for r in results[: len(seeds)] for rec in r.records)},
        "rows": rows,
        "results": [r.to_dict() for r in results],
    }
    atomic_write_text(out, _json_one_record_per_line(report))
    atomic_write_text(table_out, f"{description['label']}: `{report['command']}`\n\n{table}\n")
    print(f"{description['label']} as the target among nearest-landmark agents "
          f"(landmarks >= {spacing} apart, at a landmark within {at_radius}):")
    print(table)
    print(f"written: {out}, {table_out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="actor-attn", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="command", required=True)
    train = sub.add_parser("train", help="train a variant on simple_spread (TensorBoard logs in the run folder)")
    _add_config_arguments(train)
    train.add_argument("--resume", metavar="RUN_DIR", default=None,
                       help="continue the run in RUN_DIR from last.pt (exactly; from the start if killed before it)")
    train.add_argument("--overwrite", action="store_true",
                       help="replace the run already in --run-dir (its config, checkpoints, logs, buffer chunks)")
    train.set_defaults(func=_train)
    ev = sub.add_parser("eval", help="evaluate a checkpoint or --pretrained NAME (writes JSON beside it or to --out)")
    add_policy_arguments(ev)
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--sample", action="store_true", help="sample actions instead of the arg-max")
    ev.add_argument("--out", default=None, help="JSON output path (default: beside the checkpoint, or NAME.eval.json)")
    ev.set_defaults(func=_eval)
    ex = sub.add_parser("explain", help="Fig. 4 of one seeded episode: PNG grid, GIF, attention-over-time plot")
    add_policy_arguments(ex)
    ex.add_argument("--seed", type=int, default=0, help="reset seed of the episode")
    ex.add_argument("--steps", default="1-4", help="steps (columns) of the grid, e.g. 1-4 or 1,5,9")
    ex.add_argument("--out", default="explain", help="output folder")
    ex.add_argument("--no-critic", action="store_true", help="do not record the critic's attention")
    ex.add_argument("--no-gif", action="store_true", help="skip the GIF")
    ex.set_defaults(func=_explain)
    sc = sub.add_parser("scenes", help="find and draw cooperative scenes (Table III criterion) in seeded episodes")
    add_policy_arguments(sc)
    sc.add_argument("--episodes", type=int, default=200, help="episodes to scan (seeds seed .. seed+episodes-1)")
    sc.add_argument("--seed", type=int, default=0, help="first reset seed")
    sc.add_argument("--top", type=int, default=3, help="scenes to draw")
    sc.add_argument("--steps", default="1-4", help="steps (columns) of each grid")
    sc.add_argument("--at-radius", type=float, default=0.15, help="distance within which an agent is at a landmark")
    sc.add_argument("--out", default="scenes", help="output folder")
    sc.set_defaults(func=_scenes)
    fa = sub.add_parser("faithfulness", help="does masking the most-attended agent change the policy more? (JSON)")
    add_policy_arguments(fa)
    fa.add_argument("--states", type=int, default=500, help="states sampled from the policy's seeded episodes")
    fa.add_argument("--seed", type=int, default=0, help="first episode seed")
    fa.add_argument("--baseline", choices=["mean", "zeros"], default="mean", help="neutral observation of a masked agent")
    fa.add_argument("--random-seed", type=int, default=0,
                    help="seed of the re-initialised actor (sanity check) and of the random attention rows/orders")
    fa.add_argument("--draws", type=int, default=20,
                    help="random attention rows and random deletion orders per (state, agent)")
    fa.add_argument("--out", default=None,
                    help="JSON output path (default: beside the checkpoint, or NAME.faithfulness.json); "
                         "the deletion-curve PNG goes beside it")
    fa.set_defaults(func=_faithfulness)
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
                         "what fits in a time-limited job; rerun for the rest")
    sw.add_argument("--progress-bar", type=_bool, default=True, help="show the sweep's tqdm bar (runs done / total)")
    sw.add_argument("--dry-run", action="store_true",
                    help="check the command against the sweep folder and print every run's status and progress "
                         "in training order, without writing or training anything")
    _add_config_arguments(sw, skip=("variant", "seed", "run_dir", "progress"))
    sw.set_defaults(func=_sweep)
    rp = sub.add_parser("report", help="evaluate a sweep's checkpoints: report.json, report.md, PNGs")
    rp.add_argument("sweep_dir")
    rp.add_argument("--episodes", type=int, default=100, help="seeded evaluation episodes per checkpoint")
    rp.add_argument("--seed", type=int, default=0, help="first episode seed (0: the reference controllers' episodes)")
    rp.add_argument("--cooperation", type=_bool, default=True,
                    help="also play Tables III-IV with every ac-head and c-head seed (cached beside best.pt)")
    rp.add_argument("--out", default=None,
                    help="output folder (default: the sweep folder); elsewhere, each run's small files and "
                         "kept policies are copied under OUT/runs/")
    rp.add_argument("--progress-bar", type=_bool, default=True, help="show a tqdm bar over checkpoints")
    rp.set_defaults(func=_report)
    co = sub.add_parser("cooperate", help="Tables III/IV: does a target agent cede a contested landmark? (JSON + markdown)")
    add_policy_arguments(co)
    co.add_argument("--scripted", choices=SCRIPTED_TARGETS, default=None,
                    help="a scripted controller as the policy under test instead of a checkpoint (reference rows)")
    co.add_argument("--targets", type=int, nargs="+", default=None,
                    help="target agents, one result each (default: every agent; 0 red, 1 green, 2 blue)")
    co.add_argument("--episodes", type=int, default=100, help="episodes per target and seed")
    co.add_argument("--seeds", type=int, nargs="+", default=[0],
                    help="first reset seed of each block of --episodes episodes (blocks must not overlap)")
    co.add_argument("--landmark-spacing", type=float, default=COOPERATE_SPACING,
                    help="minimum distance between landmarks (default: agent diameter 0.3 + 2 * at-radius)")
    co.add_argument("--at-radius", type=float, default=COOPERATE_AT_RADIUS,
                    help="distance within which an agent is at a landmark (default: an agent's radius)")
    co.add_argument("--sample", action="store_true", help="sample actions instead of the arg-max")
    co.add_argument("--out", default=None,
                    help="JSON output path; the markdown table goes beside it as .md (default: beside the "
                         "checkpoint, or cooperate_NAME.json for --scripted)")
    co.set_defaults(func=_cooperate)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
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
