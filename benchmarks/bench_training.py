"""End-to-end training throughput with MAAC's schedule, and the projected cost of a paper-scale run.

Each contender is a real :class:`~torchrl_actor_attn.training.Trainer` run of ``--episodes``
episodes of the ``ac-head`` variant with the paper's schedule (batch 1024, 4 gradient steps per
100 joint env steps, hidden 128, 4 critic heads) and no evaluation. The run's ``time_split``
(``summary.json``) says where the wall-clock goes: ``collect_s`` (env steps, policy, buffer
writes), ``update_s`` (gradient steps) and the rest. From the measured cost per frame and per
update it projects a paper-scale run: 100,000 episodes = 2.5M frames and 100,000 updates.

Contenders (``--configs``, each ``NAME=num_envs:precision[:threads[:batch_size]]``):

* ``e1_fp32`` (the baseline): one env, float32 updates — the Trainer's defaults;
* ``e12_fp32``: 12 envs stepped as one batch (MAAC ran 12 rollout threads), float32;
* ``e12_bf16``: 12 envs and ``precision="bfloat16"`` (CPU autocast for the updates);
* ``e12_bf16_2threads``: the same with 2 torch threads (both cores of this machine);
* ``e12_bf16_b256`` / ``e12_bf16_b256_2threads``: as the two above with batch 256 instead of MAAC's
  1024 (the fastest configuration to a given reward found here; not MAAC's schedule).

Contenders run one after another, ``--rounds`` times in alternating order (one thread unless the
config says otherwise), and every ratio is against the baseline measured in the same run (medians
over rounds).

Usage::

    python benchmarks/bench_training.py                      # writes results/bench_training.json
    python benchmarks/bench_training.py --episodes 200 --rounds 1 --out runs/t.json
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
from pathlib import Path

import _common as C

PAPER_EPISODES = 100_000
DEFAULT_CONFIGS = ["e1_fp32=1:float32", "e12_fp32=12:float32", "e12_bf16=12:bfloat16", "e12_bf16_2threads=12:bfloat16:2",
                   "e12_bf16_b256=12:bfloat16:1:256", "e12_bf16_b256_2threads=12:bfloat16:2:256"]


def parse_config(spec: str) -> tuple[str, int, str, int, int]:
    """``"NAME=num_envs:precision[:threads[:batch_size]]"`` -> ``(name, num_envs, precision, threads, batch_size)``
    (threads default 1, batch size default 1024, MAAC's)."""
    try:
        name, rest = spec.split("=")
        num_envs, precision, *extra = rest.split(":")
        if len(extra) > 2:
            raise ValueError
        threads = int(extra[0]) if extra else 1
        batch_size = int(extra[1]) if len(extra) > 1 else 1024
        return name, int(num_envs), precision, threads, batch_size
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=num_envs:precision[:threads[:batch_size]], got {spec!r}") from None


def run_once(episodes: int, num_envs: int, precision: str, threads: int, batch_size: int, seed: int) -> dict:
    """One Trainer run; returns its summary plus the per-frame and per-update costs."""
    from torchrl_actor_attn.training import TrainConfig, Trainer

    cfg = TrainConfig(episodes=episodes, num_envs=num_envs, precision=precision, threads=threads, seed=seed,
                      batch_size=batch_size,
                      eval_every=0, checkpoint_every=10**9, progress=False,
                      run_dir=tempfile.mkdtemp(prefix="bench_training_"))
    summary = Trainer(cfg).run()
    split = summary["time_split"]
    per_frame = split["collect_s"] / summary["frames"]
    per_update = split["update_s"] / max(summary["updates"], 1)
    rounds_per_episode = cfg.max_cycles / cfg.steps_per_update
    paper_updates = PAPER_EPISODES * rounds_per_episode * cfg.updates_per_round
    return {
        "episodes": summary["episodes"], "frames": summary["frames"], "updates": summary["updates"],
        "wall_clock_s": summary["wall_clock_s"], "frames_per_s": summary["frames_per_s"],
        "updates_per_s": summary["updates_per_s"], "time_split": split,
        "collect_ms_per_frame": 1e3 * per_frame, "update_ms": 1e3 * per_update,
        "projected_paper_scale_min": (PAPER_EPISODES * cfg.max_cycles * per_frame + paper_updates * per_update) / 60,
        "projected_paper_scale_updates_only_min": paper_updates * per_update / 60,
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=600, help="episodes per run (the first ~41 fill the buffer)")
    p.add_argument("--rounds", type=int, default=3, help="runs per contender, in alternating order")
    p.add_argument("--configs", nargs="+", type=parse_config, default=[parse_config(c) for c in DEFAULT_CONFIGS],
                   metavar="NAME=E:PRECISION[:THREADS[:BATCH]]", help="contenders; the first is the baseline")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=C.ROOT / "results" / "bench_training.json")
    args = p.parse_args(argv)
    if args.episodes < 60 or args.rounds < 1:
        p.error("--episodes must be >= 60 (the buffer needs 1024 frames first) and --rounds >= 1")
    info = C.machine_info(max(c[3] for c in args.configs), __file__, argv)

    runs: dict[str, list[dict]] = {name: [] for name, *_ in args.configs}
    for r in range(args.rounds):
        order = args.configs if r % 2 == 0 else args.configs[::-1]
        for name, num_envs, precision, threads, batch_size in order:
            out = run_once(args.episodes, num_envs, precision, threads, batch_size, args.seed)
            runs[name].append(out)
            print(f"round {r + 1} {name}: {out['wall_clock_s']:.1f} s, {out['frames_per_s']:.0f} frames/s, "
                  f"{out['update_ms']:.1f} ms/update, {out['collect_ms_per_frame']:.3f} ms/frame collected, "
                  f"projected 100k episodes: {out['projected_paper_scale_min']:.0f} min")

    med = {name: {k: statistics.median(run[k] for run in rs) for k in
                  ("wall_clock_s", "frames_per_s", "updates_per_s", "collect_ms_per_frame", "update_ms",
                   "projected_paper_scale_min", "projected_paper_scale_updates_only_min")}
           for name, rs in runs.items()}
    base = args.configs[0][0]
    rows, results = [], {}
    for name, num_envs, precision, threads, batch_size in args.configs:
        m = med[name]
        m["speedup_vs_baseline_wall"] = med[base]["wall_clock_s"] / m["wall_clock_s"]
        m["collect_speedup_vs_baseline"] = med[base]["collect_ms_per_frame"] / m["collect_ms_per_frame"]
        m["update_speedup_vs_baseline"] = med[base]["update_ms"] / m["update_ms"]
        results[name] = {"num_envs": num_envs, "precision": precision, "threads": threads, "batch_size": batch_size,
                         "median": m,
                         "runs": runs[name]}
        rows.append([name, num_envs, precision, threads, batch_size, f"{m['wall_clock_s']:.1f}", f"{m['frames_per_s']:.0f}",
                     f"{m['updates_per_s']:.2f}", f"{m['collect_ms_per_frame']:.3f}", f"{m['update_ms']:.1f}",
                     f"{m['speedup_vs_baseline_wall']:.2f}", f"{m['projected_paper_scale_min']:.0f}"])
    print(f"\nac-head, MAAC schedule, {args.episodes} episodes per run, "
          f"medians of {args.rounds} round(s); baseline {base}")
    print(C.fmt_table(rows, ["config", "envs", "precision", "threads", "batch", "wall s", "frames/s", "updates/s", "collect ms/frame",
                             "ms/update", "x baseline", "100k-ep min"]))
    info["load_average_at_end"] = list(os.getloadavg())
    data = {
        "benchmark": "bench_training",
        "config": {"variant": "ac-head", "episodes_per_run": args.episodes, "rounds": args.rounds,
                   "baseline": base, "paper_episodes": PAPER_EPISODES},
        "machine": info,
        "timing_note": "wall clock of whole Trainer runs; projected_paper_scale_min = 2.5M frames x measured "
                       "collect cost per frame + 100k updates x measured cost per update (evaluation excluded)",
        "results": results,
    }
    C.write_json(args.out, data)
    print(f"\nwrote {args.out}")
    return data


if __name__ == "__main__":
    main()
