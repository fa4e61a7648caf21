"""``actor-attn explain`` (Fig. 4 of one episode), ``scenes`` (cooperative scenes found and drawn),
``faithfulness`` (is the actor-attention the policy's reason?) and ``view`` (an episode file as one
HTML page for the browser)."""

from __future__ import annotations

import argparse
import json

from .._checks import (
    MAX_EPISODES,
    check_int,
    check_output_dir,
    check_output_file,
    check_positive,
    check_seed,
)
from ._common import (
    add_policy_arguments,
    check_policy_source,
    command_line,
    default_policy_output,
    load_critic_from_args,
    load_policy_from_args,
    no_critic_note,
)


def _add_no_critic(parser) -> None:
    parser.add_argument("--no-critic", action="store_true",
                        help="leave the critic's attention out (a policy-only file, such as the policy.pt that "
                             "report --out keeps, holds no critic)")


def _add_html(parser) -> None:
    parser.add_argument("--html", action="store_true",
                        help="also write the episode as one self-contained HTML page (<stem>.html, made from the "
                             "JSON; open it in a browser: no server, no network)")


def add_parsers(sub) -> None:
    ex = sub.add_parser("explain", help="Fig. 4 of one seeded episode: PNG grid, GIF, attention-over-time plot")
    add_policy_arguments(ex)
    ex.add_argument("--seed", type=int, default=0, help="reset seed of the episode")
    ex.add_argument("--steps", default="1-4", help="steps (columns) of the grid, e.g. 1-4 or 1,5,9")
    ex.add_argument("--out", default="explain", help="output folder")
    _add_no_critic(ex)
    ex.add_argument("--no-gif", action="store_true", help="skip the GIF")
    _add_html(ex)
    ex.add_argument("--no-importance", action="store_true",
                    help="skip the Shapley importance drawn beside the attention (and stored in the episode JSON)")
    ex.add_argument("--baseline", choices=["resample", "mean", "zeros"], default="resample",
                    help="the importance's baseline: a removed key takes its value from another step of the episode "
                         "(resample), its mean over the episode, or zeros")
    ex.add_argument("--n-samples", type=int, default=25, help="key orders of Shapley value sampling")
    ex.add_argument("--compare-seeds", type=int, nargs="+", default=None, metavar="SEED",
                    help="instead of one episode's grid: --agent's attention in each of these episodes, one row "
                         "each, in one figure (Rover-Tower: a rover under different pairings)")
    ex.add_argument("--agent", default=None,
                    help="the agent of --compare-seeds, by name (e.g. rover_0) or index (default: the first)")
    ex.set_defaults(func=run_explain)
    sc = sub.add_parser("scenes", help="find and draw cooperative scenes (Table III criterion) in seeded episodes")
    add_policy_arguments(sc)
    sc.add_argument("--episodes", type=int, default=200, help="episodes to scan (seeds seed .. seed+episodes-1)")
    sc.add_argument("--seed", type=int, default=0, help="first reset seed")
    sc.add_argument("--top", type=int, default=3, help="scenes to draw")
    sc.add_argument("--steps", default="1-4", help="steps (columns) of each grid")
    sc.add_argument("--at-radius", type=float, default=0.15, help="distance within which an agent is at a landmark")
    sc.add_argument("--out", default="scenes", help="output folder")
    _add_no_critic(sc)
    _add_html(sc)
    sc.set_defaults(func=run_scenes)
    fa = sub.add_parser("faithfulness", help="does masking the most-attended agent change the policy more? (JSON)")
    add_policy_arguments(fa)
    fa.add_argument("--states", type=int, default=500, help="states sampled from the policy's seeded episodes")
    fa.add_argument("--seed", type=int, default=0, help="first episode seed")
    fa.add_argument("--baseline", choices=["resample", "mean", "zeros"], default="resample",
                    help="the value of a removed key: the same key from another sampled state (resample), its mean "
                         "over the states, or zeros")
    fa.add_argument("--n-samples", type=int, default=25, help="key orders of Shapley value sampling")
    fa.add_argument("--no-sanity", action="store_true",
                    help="skip the sanity checks (cascading randomisation, sufficiency/comprehensiveness, "
                         "adversarial attention)")
    fa.add_argument("--adversarial-states", type=int, default=100,
                    help="states (the first of --states) searched for adversarial attention")
    fa.add_argument("--adversarial-steps", type=int, default=100, help="Adam steps of the adversarial search")
    fa.add_argument("--random-seed", type=int, default=0,
                    help="seed of the re-initialised actor (sanity check) and of the random attention rows/orders")
    fa.add_argument("--draws", type=int, default=20,
                    help="random attention rows and random deletion orders per (state, agent)")
    fa.add_argument("--episodes", type=int, default=100,
                    help="episodes scored on a scenario whose attention has a ground truth (rover_tower) or with "
                         "several agent groups (attention per group)")
    fa.add_argument("--no-suite", action="store_true",
                    help="on a scenario with a ground truth (rover_tower) or several groups, score the attention "
                         "per --episodes only, without the masking and Shapley suite (minutes, not most of an hour)")
    _add_no_critic(fa)
    fa.add_argument("--out", default=None,
                    help="JSON output path (default: beside the checkpoint, or NAME.faithfulness.json); "
                         "the deletion-curve PNG goes beside it")
    fa.set_defaults(func=run_faithfulness)
    vi = sub.add_parser("view", help="an episode file (the .json that explain writes) as one self-contained HTML page")
    vi.add_argument("episode", metavar="EPISODE.json", help="an episode file written by actor-attn explain or scenes")
    vi.add_argument("--out", default=None, help="the HTML file (default: EPISODE.html beside the JSON)")
    vi.add_argument("--title", default=None, help="the page's title (default: variant and seed)")
    vi.set_defaults(func=run_view)


def run_explain(args: argparse.Namespace) -> int:
    check_policy_source(args)
    seed = check_seed(args.seed, "--seed")
    out = check_output_dir(args.out, "--out")

    from ..explain import explain_episode, parse_steps, write_explanation

    steps = parse_steps(args.steps)
    from ..envs.scenarios import attention_ground_truth
    from ..explain import partner_attention

    policy, env, config, source = load_policy_from_args(args)
    critic = load_critic_from_args(args, env)
    if args.compare_seeds is not None:
        return _compare_seeds(args, policy, env, config, critic, steps, out)
    elif args.agent is not None:
        raise ValueError("--agent names the agent of --compare-seeds; pass --compare-seeds too")
    truth_of = attention_ground_truth(config.scenario)
    check_int(args.n_samples, "--n-samples", 1)
    episode = explain_episode(policy, env, seed, steps, critic=critic, partners=truth_of,
                              importance=not args.no_importance, baseline=args.baseline,
                              n_samples=args.n_samples)
    meta = {**source, "variant": config.variant, "scenario": config.scenario, "command": command_line(args)}
    if attention_ground_truth(config.scenario) is not None:  # the attention has a right answer: score it
        truth = partner_attention(policy, env, config.scenario, episodes=1, seed=seed, critic=critic)
        meta["ground_truth"] = truth
        for source_name in ("actor", "critic"):
            for group, r in (truth[source_name] or {}).items():
                print(f"{source_name} attention of the {group} agents on their true partner: "
                      f"{r['mean_attention']['mean']:.3f} (top-1 {r['top1']['mean']:.3f}; uniform {truth['uniform']:.3f})")
    files = write_explanation(episode, out, f"seed{seed}", gif=not args.no_gif, meta=meta,
                              title=f"{config.variant}, seed {seed}: actor-attention", html=args.html)
    for kind, path in files.items():
        print(f"{kind}: {path}")
    mismatch = episode.importance_mismatch()
    if mismatch is not None:
        print(f"most-attended key is not the most important (Shapley, baseline {args.baseline}) in "
              f"{int(mismatch.sum())} of {mismatch.size} (step, agent) pairs; marked in the figures")
    if not args.no_critic:
        no_critic_note(args)
    return 0


def _agent_index(name: str | None, names: list[str]) -> int:
    if name is None:
        return 0
    if name in names:
        return names.index(name)
    if name.isdigit() and int(name) < len(names):
        return int(name)
    raise ValueError(f"--agent {name!r} is not an agent of the env: {', '.join(names)} (or an index below {len(names)})")


def _compare_seeds(args, policy, env, config, critic, steps, out) -> int:
    """``explain --compare-seeds``: one agent's attention in several episodes, one row each."""
    from ..envs.scenarios import attention_ground_truth
    from ..envs.utils import env_world
    from ..explain import draw_agent_across_episodes, explain_episode

    seeds = [check_seed(s, "--compare-seeds") for s in args.compare_seeds]
    episodes = [explain_episode(policy, env, s, steps, critic=critic) for s in seeds]
    names = list(episodes[0].agent_names or [f"agent_{i}" for i in range(episodes[0].n_agents)])
    agent = _agent_index(args.agent, names)
    truth = attention_ground_truth(config.scenario)
    titles, marks = [], []
    for s in seeds:
        title, partner = f"{config.variant}, seed {s}: {names[agent]}", None
        if truth is not None:  # the episode's pairing: reset the env to that seed and read it
            env.reset(seed=s)
            partner = truth(env_world(env)).get(names[agent])
            title += f" (true partner: {partner}, dashed ring)" if partner else ""
        titles.append(title)
        marks.append(names.index(partner) if partner else None)
    stem = f"agent_{names[agent]}_seeds_{'_'.join(map(str, seeds))}"
    for source in ("actor", "critic") if critic is not None else ("actor",):
        path = out / (f"{stem}.png" if source == "actor" else f"{stem}_critic.png")
        draw_agent_across_episodes(episodes, agent, steps, titles=titles, marks=marks, source=source, path=path)
        print(f"{source}: {path}")
    return 0


def run_scenes(args: argparse.Namespace) -> int:
    check_policy_source(args)
    check_int(args.episodes, "--episodes", 1, MAX_EPISODES)
    check_seed(args.seed, "--seed")
    check_int(args.top, "--top", 1)
    check_positive(args.at_radius, "--at-radius")
    out = check_output_dir(args.out, "--out")

    from ..checkpoint import atomic_write_text
    from ..explain import (
        explain_episode,
        find_cooperative_scenes,
        parse_steps,
        write_explanation,
    )

    steps = parse_steps(args.steps)
    policy, env, config, source = load_policy_from_args(args, simple_spread_only="scenes")
    critic = load_critic_from_args(args, env)
    every = find_cooperative_scenes(policy, env, args.episodes, args.seed, at_radius=args.at_radius,
                                    one_per_episode=False)
    best: dict[int, object] = {}
    for scene in every:  # sorted by score: the first scene of an episode is its best
        best.setdefault(scene.seed, scene)
    ranked = sorted(best.values(), key=lambda s: s.score)[: args.top]
    report = {
        **source, "variant": config.variant, "command": command_line(args),
        "episodes": args.episodes, "seed": args.seed, "at_radius": args.at_radius,
        "criterion": "target ends within at_radius of a landmark other than its nearest at the start; "
                     "another agent ends within at_radius of that nearest one (deterministic policy, all agents learned)",
        "episodes_with_scene": len(best),
        "cooperative_actions_per_agent": [sum(s.target == i for s in every) for i in range(env.n_agents)],
        "scenes": [],
    }
    for rank, scene in enumerate(ranked, 1):
        episode = explain_episode(policy, env, scene.seed, steps, critic=critic, importance=True)
        files = write_explanation(episode, out, f"scene{rank}_seed{scene.seed}_agent{scene.target}",
                                  title=f"scene {rank}, {scene.describe()}", html=args.html,
                                  meta={**source, "variant": config.variant, "scenario": config.scenario,
                                        "scene": scene.to_dict(), "command": report["command"]})
        report["scenes"].append({"rank": rank, **scene.to_dict(), "files": files})
        print(f"scene {rank} (score {scene.score:.3f}): {scene.describe()} -> {files['grid']}")
    atomic_write_text(out / "scenes.json", json.dumps(report, indent=2))
    print(f"{len(best)} of {args.episodes} episodes have a cooperative scene; written: {out / 'scenes.json'}")
    no_critic_note(args)
    return 0


def run_view(args: argparse.Namespace) -> int:
    from pathlib import Path

    episode = Path(args.episode)
    if not episode.is_file():
        raise ValueError(f"EPISODE {str(episode)!r}: no such file (the .json that actor-attn explain writes)")
    out = check_output_file(args.out if args.out is not None else episode.with_suffix(".html"), "--out")
    if out.resolve() == episode.resolve():
        raise ValueError(f"--out {str(out)!r} is the episode file itself; give the page another name")

    from ..explain.viewer import write_viewer

    print(f"html: {write_viewer(episode, out, title=args.title)}")
    return 0


def run_faithfulness(args: argparse.Namespace) -> int:
    check_policy_source(args)
    check_int(args.states, "--states", 1)
    check_seed(args.seed, "--seed")
    check_seed(args.random_seed, "--random-seed")
    check_int(args.draws, "--draws", 1)
    check_int(args.n_samples, "--n-samples", 1)
    check_int(args.adversarial_states, "--adversarial-states", 1)
    check_int(args.adversarial_steps, "--adversarial-steps", 1)
    out = check_output_file(args.out or default_policy_output(args, ".faithfulness.json"), "--out")
    if out.suffix.lower() == ".png":
        raise ValueError(f"--out {str(out)!r}: the deletion-curve plot goes to the same name with .png; "
                         "give the JSON file another suffix")
    plot = check_output_file(out.with_suffix(".png"), "--out (its .png plot)")

    from ..checkpoint import atomic_write_text
    from ..envs.scenarios import attention_ground_truth
    from ..explain import faithfulness_report

    policy, env, config, source = load_policy_from_args(args)
    if args.no_suite and config.scenario == "simple_spread":
        raise ValueError("--no-suite leaves out the masking and Shapley suite, which is all that faithfulness measures "
                         "on simple_spread; it is for scenarios with a ground truth (rover_tower) or several groups")
    if config.scenario != "simple_spread":
        if attention_ground_truth(config.scenario) is None:
            if len(env.group_map) < 2:
                raise ValueError(f"actor-attn faithfulness works on simple_spread, on scenarios whose attention has a "
                                 f"ground truth (rover_tower) and on scenarios with several agent groups; "
                                 f"{args.checkpoint!r} trained on {config.scenario!r}")
            return _group_faithfulness(args, policy, env, config, source, out, plot)
        return _ground_truth_faithfulness(args, policy, env, config, source, out, plot)
    from ..variants import get_variant

    critic = _critic_of(args, env, config)
    if not get_variant(config.variant).actor_head:  # c-head: the critic's attention is the one to check
        if critic is None:
            raise ValueError(f"{config.variant!r} has no actor-attention; its critic's attention is ranked instead, "
                             f"which needs a checkpoint holding the critic (last.pt or best.pt of a run), "
                             f"without --no-critic")
        report = {**source, "variant": config.variant, "command": command_line(args),
                  "critic": _critic_ranks(args, critic, policy, env)}
        atomic_write_text(out, json.dumps(report, indent=2))
        _print_critic(report["critic"])
        print(f"written: {out}")
        return 0
    suite = faithfulness_report(policy, env, states=args.states, seed=args.seed, baseline=args.baseline,
                                random_seed=args.random_seed, draws=args.draws,
                                label=f"trained ({config.variant})", plot=plot, **_suite_args(args))
    report = {**source, "variant": config.variant, "command": command_line(args), **suite}
    if critic is not None:
        report["critic"] = _critic_ranks(args, critic, policy, env)
    trained, random = report["trained"], report["random_actor"]
    ranks, deletion = report["rank_agreement"], report["deletion"]
    atomic_write_text(out, json.dumps(report, indent=2))
    for name, r in (("trained", trained), ("random actor", random)):
        print(f"{name}: masking the most-attended agent changes the policy more in "
              f"{r['fraction_most_greater']:.3f} of {r['pairs']} (state, agent) pairs; mean KL most "
              f"{r['mean_kl_most']:.4g}, least {r['mean_kl_least']:.4g} (ratio {r['ratio_of_means']:.3g}, "
              f"median per-pair ratio {r['median_ratio']:.3g})")
    for name, key in (("trained", "trained"), ("random actor", "random_actor")):
        r, dc = ranks[key], deletion[key]
        lo, hi = r["top1"]["ci95"]
        print(f"{name}: top-1 agreement of attention with Shapley importance (baseline {r['baseline']}) "
              f"{r['top1']['mean']:.3f} [{lo:.3f}, {hi:.3f}] (chance {r['chance_top1']:.3f}; random attention "
              f"{r['random_attention']['top1']['mean']:.3f}), with ablation {r['ablation']['top1']['mean']:.3f}, "
              f"integrated gradients {r['integrated_gradients']['top1']['mean']:.3f}; Kendall tau "
              f"{r['kendall_tau']['mean']:.3f}; deletion area between curves {dc['area_between']:.3f}")
        flips = r["decision_flip"]
        print(f"{name}: erasing the most-attended key flips the action in {flips['most_attended']['mean']:.3f} of "
              f"the pairs (a random key: {flips['random_key']['mean']:.3f})")
    _print_sanity(report.get("sanity") or {})
    if "critic" in report:
        _print_critic(report["critic"])
    print(f"written: {out}, {plot}")
    return 0


def _suite_args(args) -> dict:
    return {"n_samples": args.n_samples, "sanity": not args.no_sanity, "adversarial_states": args.adversarial_states,
            "adversarial_steps": args.adversarial_steps}


def _print_sanity(sanity: dict) -> None:
    """One line per sanity check of a faithfulness report (simple_spread's layout: one actor)."""
    if "randomization" not in sanity:
        return
    rnd = sanity["randomization"]
    print("cascading randomisation (top layer first), Spearman with the trained model: "
          + ", ".join(f"{layer} att {a:.2f} / imp {i:.2f}"
                      for layer, a, i in zip(rnd["layers"], rnd["attention"], rnd["importance"], strict=True)))
    for label, name in (("trained", "trained"), ("random actor", "random_actor")):
        suf = sanity["sufficiency"][name]
        print(f"{label}: sufficiency at k=1 {suf['sufficiency']['attention'][0]:.3f} (random key "
              f"{suf['sufficiency']['random'][0]:.3f}; original {suf['original']:.3f}); comprehensiveness at k=1 "
              f"{suf['comprehensiveness']['attention'][0]:.3f} (random {suf['comprehensiveness']['random'][0]:.3f})")
        adv = sanity["adversarial"][name]
        print(f"{label}: adversarial attention within KL {adv['kl_bound']}: median JS {adv['divergence']['median']:.3f} "
              f"bits (a model ignoring its attention {adv['ignoring_model']['divergence']['median']:.3f}; uniform "
              f"{adv['uniform']['divergence']['median']:.3f}, within the bound in {adv['uniform']['within_bound']:.2f})")


def _critic_of(args, env, config):
    """The checkpoint's trained attention critic for ``faithfulness``; ``None`` with ``--no-critic``,
    ``--pretrained``, a variant without a critic head, or a policy-only file (a note says so)."""
    from ..checkpoint import CheckpointError
    from ..variants import get_variant

    if not get_variant(config.variant).critic_head:
        return None
    try:
        return load_critic_from_args(args, env)
    except CheckpointError:
        print(f"note: {args.checkpoint!r} holds no critic; the critic's attention is not ranked")
        return None


def _critic_ranks(args, critic, policy, env) -> dict:
    from ..explain import critic_rank_agreement

    return critic_rank_agreement(critic, policy, env, states=args.states, seed=args.seed, baseline=args.baseline,
                                 draws=args.draws, random_seed=args.random_seed, n_samples=args.n_samples)


def _print_critic(ranks: dict) -> None:
    for name in ("trained", "random_critic"):
        r = ranks[name]
        lo, hi = r["top1"]["ci95"]
        print(f"{name.replace('_', ' ')}: top-1 agreement of the critic's attention with the Shapley importance to Q "
              f"(baseline {r['baseline']}) {r['top1']['mean']:.3f} [{lo:.3f}, {hi:.3f}] (chance {r['chance_top1']:.3f}; "
              f"random attention {r['random_attention']['top1']['mean']:.3f}), with ablation "
              f"{r['ablation']['top1']['mean']:.3f}")


def _group_faithfulness(args, policy, env, config, source, out, plot) -> int:
    """``faithfulness`` on a scenario with several groups and no ground truth (simple_tag: do the
    predators look at the prey?): attention per (group, target group) of the trained and a
    re-initialised model over ``--episodes`` episodes, and the masking suite (unless ``--no-suite``)."""
    import torch

    from ..checkpoint import atomic_write_text
    from ..explain import faithfulness_report, group_attention
    from ..modules.actor import make_policy
    from ..variants import get_variant

    episodes = check_int(args.episodes, "--episodes", 1)
    variant = get_variant(config.variant)
    if not variant.actor_head:
        raise ValueError(f"{args.checkpoint!r}: attention per group needs an actor-attention (ac-head, ac-local "
                         f"and the other actor-head variants), not {config.variant!r}")
    critic = load_critic_from_args(args, env)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.random_seed)
        fresh_policy = make_policy(env, config.variant, hidden=config.hidden, actor_attention=config.actor_attention)
    report = {**source, "variant": config.variant, "scenario": config.scenario, "command": command_line(args),
              "trained": group_attention(policy, env, episodes=episodes, seed=args.seed, critic=critic),
              "reinitialized": group_attention(fresh_policy, env, episodes=episodes, seed=args.seed)}
    if not args.no_suite:
        report["suite"] = faithfulness_report(policy, env, states=args.states, seed=args.seed, baseline=args.baseline,
                                              random_seed=args.random_seed, draws=args.draws,
                                              label=f"trained ({config.variant})", plot=plot, **_suite_args(args))
    atomic_write_text(out, json.dumps(report, indent=2))
    for model in ("trained", "reinitialized"):
        for group, targets in report[model]["actor"].items():
            parts = [f"{h} {r['mass']['mean']:.3f} (uniform {r['uniform_mass']:.3f})" for h, r in targets.items()]
            print(f"{model} actor-attention of the {group} agents on: " + ", ".join(parts) + f" ({episodes} episodes)")
    for name, key in (("trained", "trained"), ("random actor", "random_actor")):
        r = report.get("suite", {}).get("rank_agreement", {}).get(key) or {}
        if "top1" in r:
            print(f"{name}: top-1 agreement with Shapley importance (baseline {r['baseline']}) {r['top1']['mean']:.3f} "
                  f"(chance {r['chance_top1']:.3f}), Kendall tau {r['kendall_tau']['mean']:.3f}")
    _print_sanity(report.get("suite", {}).get("sanity") or {})
    print(f"written: {out}" + (f", {plot}" if "suite" in report else ""))
    return 0


def _ground_truth_faithfulness(args, policy, env, config, source, out, plot) -> int:
    """``faithfulness`` on a scenario with a right answer: attention on the true partner (trained,
    re-initialised, uniform), over ``--episodes`` seeded episodes; and, for an actor with attention
    over the other agents, the masking suite of simple_spread (on the block of all agents' observations)
    unless ``--no-suite``."""
    import torch

    from ..checkpoint import atomic_write_text
    from ..explain import ground_truth_report
    from ..modules.actor import make_policy
    from ..modules.critic import make_critic
    from ..variants import get_variant

    episodes = check_int(args.episodes, "--episodes", 1)
    critic = load_critic_from_args(args, env)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(args.random_seed)
        fresh_policy = make_policy(env, config.variant, hidden=config.hidden, actor_attention=config.actor_attention)
        fresh_critic = (make_critic(env, config.variant, hidden=config.hidden, n_heads=config.n_heads)
                        if critic is not None and get_variant(config.variant).critic_head else None)
    report = ground_truth_report(policy, env, config.scenario, fresh_policy=fresh_policy, episodes=episodes,
                                 seed=args.seed, critic=critic, fresh_critic=fresh_critic)
    report = {**source, "variant": config.variant, "scenario": config.scenario, "command": command_line(args), **report}
    if get_variant(config.variant).actor_head and not get_variant(config.variant).local_actor and not args.no_suite:
        from ..explain import faithfulness_report

        report["suite"] = faithfulness_report(policy, env, states=args.states, seed=args.seed, baseline=args.baseline,
                                              random_seed=args.random_seed, draws=args.draws,
                                              label=f"trained ({config.variant})", plot=plot, **_suite_args(args))
    atomic_write_text(out, json.dumps(report, indent=2))
    for model in ("trained", "reinitialized"):
        for attention in ("actor", "critic"):
            for group, r in (report[model][attention] or {}).items():
                lo, hi = r["mean_attention"]["ci95"] or (float("nan"),) * 2
                print(f"{model} {attention} attention of the {group} agents on their true partner: "
                      f"{r['mean_attention']['mean']:.3f} [{lo:.3f}, {hi:.3f}], top-1 {r['top1']['mean']:.3f} "
                      f"(uniform {report['uniform']:.3f}; {episodes} episodes)")
    for name, key in (("trained", "trained"), ("random actor", "random_actor")):
        r = report.get("suite", {}).get("rank_agreement", {}).get(key)
        if r:
            print(f"{name}: top-1 agreement with Shapley importance (baseline {r['baseline']}) {r['top1']['mean']:.3f} (chance "
                  f"{r['chance_top1']:.3f}), Kendall tau {r['kendall_tau']['mean']:.3f}; decision flips "
                  f"{r['decision_flip']['most_attended']['mean']:.3f} (random key "
                  f"{r['decision_flip']['random_key']['mean']:.3f})")
    _print_sanity(report.get("suite", {}).get("sanity") or {})
    print(f"written: {out}" + (f", {plot}" if "suite" in report else ""))
    return 0
