"""``actor-attn eval`` (paper mean reward and the other metrics of seeded episodes) and
``actor-attn cooperate`` (Tables III-IV)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .._checks import MAX_EPISODES, check_int, check_output_file, check_positive, check_seed
from ..pretrained import check_pretrained_name
from ._common import (
    add_policy_arguments,
    check_policy_source,
    command_line,
    default_policy_output,
    load_policy_from_args,
)

#: Scripted controllers ``actor-attn cooperate --scripted NAME`` accepts as the target policy.
SCRIPTED_TARGETS = ("nearest", "second-nearest", "assignment", "random", "noop")
# Defaults of cooperation.LANDMARK_SPACING / AT_RADIUS, repeated so that --help needs no torch
# (tests/test_cooperation.py checks that they agree).
COOPERATE_SPACING = 0.6
COOPERATE_AT_RADIUS = 0.15


def add_parsers(sub) -> None:
    ev = sub.add_parser("eval", help="evaluate a checkpoint or --pretrained NAME (writes JSON beside it or to --out)")
    add_policy_arguments(ev)
    ev.add_argument("--episodes", type=int, default=100)
    ev.add_argument("--seed", type=int, default=0)
    ev.add_argument("--sample", action="store_true", help="sample actions instead of the arg-max")
    ev.add_argument("--out", default=None, help="JSON output path (default: beside the checkpoint, or NAME.eval.json)")
    ev.set_defaults(func=run_eval)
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
    co.set_defaults(func=run_cooperate)


def run_eval(args: argparse.Namespace) -> int:
    check_policy_source(args)
    episodes = check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    seed = check_seed(args.seed, "--seed")
    out = check_output_file(args.out or default_policy_output(args, ".eval.json"), "--out")

    from ..checkpoint import atomic_write_text
    from ..evaluation.evaluator import evaluate
    from ..evaluation.returns import evaluate_returns

    policy, env, config, source = load_policy_from_args(args)
    # A sparse actor-attention's exact zeros, over the same episodes (softmax has none by construction).
    sparsity = {}
    if config.actor_attention != "softmax" and not args.sample:
        from ..explain.sparsity import attention_sparsity

        sparsity = {"actor_attention": config.actor_attention,
                    "sparsity": attention_sparsity(policy, env, episodes=episodes, seed=seed)}
    if config.scenario != "simple_spread":  # no paper metric: every group's return
        result = evaluate_returns(policy, env, episodes=episodes, seed=seed, deterministic=not args.sample)
        report = {**source, "variant": config.variant, "scenario": config.scenario,
                  "scenario_kwargs": config.scenario_kwargs, "command": command_line(args), **result.to_dict(),
                  **sparsity}
        atomic_write_text(out, json.dumps(report, indent=2))
        groups = ", ".join(f"{g} {r:.3f}" for g, r in result.group_return.items())
        print(f"{config.variant} on {config.scenario}: mean return {result.mean_return:.3f} "
              f"(± {result.mean_return_std:.3f} over {result.episodes} episodes); per group: {groups}")
        print(f"written: {out}")
        return 0
    result = evaluate(policy, env=env, episodes=episodes, seed=seed, deterministic=not args.sample)
    report = {**source, "variant": config.variant,
              "command": command_line(args), **result.to_dict(), **sparsity}
    atomic_write_text(out, json.dumps(report, indent=2))
    print(f"{config.variant}: paper_mean_reward {result.paper_mean_reward:.3f} "
          f"(± {result.paper_mean_reward_std:.3f} over {result.episodes} episodes), "
          f"team return {result.team_return:.2f}, collision episodes {result.collision_episodes}, "
          f"spawn overlaps {result.spawn_overlap_episodes}, final coverage {result.final_coverage:.2f}")
    if sparsity:
        s = sparsity["sparsity"]
        print(f"{config.actor_attention} actor-attention: {s['exact_zero_share']:.3f} of attendable weights exactly 0, "
              f"{s['mean_keys_kept']:.2f} of {s['mean_attendable_keys']:.2f} keys kept per row")
    print(f"written: {out}")
    return 0


def _target_policy(args: argparse.Namespace):
    """The policy under test named on the command line: ``(policy, env, description)``.

    The one place that turns a command's policy arguments into a policy, so that another source
    (a pretrained name, say) is one more branch here. ``description`` goes into the report.
    """
    scripted = getattr(args, "scripted", None)  # only commands that offer --scripted have it
    if scripted is not None:
        from ..envs import make_simple_spread_env
        from ..modules.scripted import (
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
    policy, env, config, source = load_policy_from_args(args, simple_spread_only="cooperate")
    checkpoint = None if source["checkpoint"] is None else str(source["checkpoint"])
    return policy, env, {**source, "label": config.variant, "checkpoint": checkpoint, "variant": config.variant,
                         "n_agents": config.n_agents}


def run_cooperate(args: argparse.Namespace) -> int:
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

    from ..checkpoint import atomic_write_text
    from ..evaluation.cooperation import cooperation_report, markdown_table, report_json

    policy, env, description = _target_policy(args)
    report = cooperation_report(policy, env, targets=targets, episodes=episodes, seeds=seeds,
                                landmark_spacing=spacing, at_radius=at_radius, deterministic=not args.sample,
                                description=description, command=command_line(args))
    table = markdown_table(report["rows"])
    atomic_write_text(out, report_json(report))
    atomic_write_text(table_out, f"{description['label']}: `{report['command']}`\n\n{table}\n")
    print(f"{description['label']} as the target among nearest-landmark agents "
          f"(landmarks >= {spacing} apart, at a landmark within {at_radius}):")
    print(table)
    print(f"written: {out}, {table_out}")
    return 0
