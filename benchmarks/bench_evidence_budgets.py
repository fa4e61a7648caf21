"""What the evidence runs beyond simple_spread N=3 cost per episode, against the paper's run.

The issues beyond the paper ask for training runs on other scenarios (collect_treasure, simple_tag,
Rover-Tower, simple_spread with N=6) and of the decentralised actor (ac-local), with budgets
"measured first". Each contender here is a short real :class:`~torchrl_actor_attn.training.Trainer`
run with the committed sweep's settings (12 envs, bfloat16, batch 256, the
paper's schedule of 4 updates per 100 joint steps; no evaluation, no checkpoints, one thread), and
its cost per episode is the training loop's ``collect_s + update_s`` over its episodes. The baseline
is the paper's task, simple_spread N=3 with ``ac-head`` (the committed 100k-episode runs), measured
in the same run; each contender's ratio to it, and the projected minutes of a run of each budget on
one core, follow. Contenders run one after another, ``--rounds`` times in alternating order
(medians).

Usage::

    python benchmarks/bench_evidence_budgets.py --out results/bench_evidence_budgets.json
    python benchmarks/bench_evidence_budgets.py --episodes 24 --rounds 1 --contenders spread3_ac-head rover_ac-head
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

import _common as C

#: name -> (scenario, variant, scenario kwargs (simple_spread: n_agents too)).
CONTENDERS = {
    "spread3_ac-head": ("simple_spread", "ac-head", {}),
    "spread3_ac-local": ("simple_spread", "ac-local", {}),
    "spread6_ac-head": ("simple_spread", "ac-head", {"n_agents": 6}),
    "spread6_no-head": ("simple_spread", "no-head", {"n_agents": 6}),
    "spread6_ac-local_k2": ("simple_spread", "ac-local", {"n_agents": 6, "num_agent_neighbors": 2}),
    "treasure_c-head": ("collect_treasure", "c-head", {}),
    "treasure_no-head": ("collect_treasure", "no-head", {}),
    "treasure_ac-head": ("collect_treasure", "ac-head", {}),
    "tag_ac-head": ("simple_tag", "ac-head", {}),
    "rover_ac-head": ("rover_tower", "ac-head", {}),
    "rover_c-head": ("rover_tower", "c-head", {}),
    "rover_ac-uniform": ("rover_tower", "ac-uniform", {}),
}
BUDGETS = (20_000, 30_000, 100_000)


def run_once(name: str, episodes: int, seed: int) -> dict:
    """One short Trainer run of contender ``name``; its cost per episode."""
    from torchrl_actor_attn.training import TrainConfig, Trainer

    scenario, variant, kwargs = CONTENDERS[name]
    kwargs = dict(kwargs)
    n_agents = kwargs.pop("n_agents", 3)
    cfg = TrainConfig(scenario=scenario, scenario_kwargs=kwargs, variant=variant, n_agents=n_agents,
                      episodes=episodes, num_envs=12, precision="bfloat16", batch_size=256, threads=1, seed=seed,
                      eval_every=0, checkpoint_every=10**9, progress=False,
                      run_dir=tempfile.mkdtemp(prefix="bench_budgets_"))
    summary = Trainer(cfg).run()
    split = summary["time_split"]
    loop_s = split["collect_s"] + split["update_s"]
    return {"episodes": summary["episodes"], "updates": summary["updates"], "time_split": split,
            "s_per_episode": loop_s / summary["episodes"],
            "collect_s_per_episode": split["collect_s"] / summary["episodes"],
            "update_s_per_episode": split["update_s"] / summary["episodes"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--contenders", nargs="+", default=list(CONTENDERS), choices=list(CONTENDERS),
                   help="the first is the baseline")
    p.add_argument("--episodes", type=int, default=240, help="episodes per run")
    p.add_argument("--rounds", type=int, default=2, help="runs per contender, in alternating order")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--note", default=None, help="how it was measured (e.g. what else ran)")
    args = p.parse_args(argv)
    if args.episodes < 24 or args.rounds < 1:
        p.error("--episodes must be >= 24 (two rounds of 12 envs) and --rounds >= 1")
    import torch

    torch.set_num_threads(1)
    machine = C.machine_info(1, __file__, argv)
    runs: dict[str, list[dict]] = {name: [] for name in args.contenders}
    for r in range(args.rounds):
        for name in args.contenders if r % 2 == 0 else args.contenders[::-1]:
            out = run_once(name, args.episodes, args.seed)
            runs[name].append(out)
            print(f"round {r + 1} {name}: {out['s_per_episode']:.3f} s/episode "
                  f"(collect {out['collect_s_per_episode']:.3f}, update {out['update_s_per_episode']:.3f})")
    base = statistics.median(run["s_per_episode"] for run in runs[args.contenders[0]])
    results = {}
    for name, rs in runs.items():
        cost = statistics.median(run["s_per_episode"] for run in rs)
        scenario, variant, kwargs = CONTENDERS[name]
        results[name] = {"scenario": scenario, "variant": variant, "kwargs": kwargs, "s_per_episode": cost,
                         "collect_s_per_episode": statistics.median(run["collect_s_per_episode"] for run in rs),
                         "update_s_per_episode": statistics.median(run["update_s_per_episode"] for run in rs),
                         "over_baseline": cost / base,
                         "projected_min_per_core": {str(b): b * cost / 60 for b in BUDGETS}, "runs": rs}
    rows = [[n, f"{r['s_per_episode']:.3f}", f"{r['over_baseline']:.2f}x",
             *(f"{r['projected_min_per_core'][str(b)]:.0f}" for b in BUDGETS)] for n, r in results.items()]
    print(C.fmt_table(rows, ["contender", "s/episode", "vs baseline", *(f"{b // 1000}k min" for b in BUDGETS)]))
    data = {"benchmark": "bench_evidence_budgets", "machine": machine,
            "config": {"episodes": args.episodes, "rounds": args.rounds, "seed": args.seed, "num_envs": 12,
                       "batch_size": 256, "precision": "bfloat16", "threads": 1, "baseline": args.contenders[0],
                       "budgets": list(BUDGETS)},
            "results": results, "note": args.note}
    if args.out is not None:
        print(f"written: {C.write_result(args.out, data)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
