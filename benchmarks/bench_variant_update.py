"""Cost of one full training update per variant, measured side by side in one process.

One *update* is :meth:`torchrl_actor_attn.training.Trainer.update` on a synthetic replay batch
(loss forward, backward, clipping, Adam, soft target update) with the trainer's own settings
(default: batch 256, bfloat16 autocast where the CPU has bfloat16 units, 1 thread). The variants
of one agent count are timed interleaved (``_common.time_interleaved``), so machine noise hits
them alike; the figure that matters is each variant's ratio to ``--baseline`` (ac-head) in the
same run. The question it answers: does ``ac-local`` (attention over the entity slots of each
agent's own observation) cost more per update than ``ac-head`` (issue #40's goal: at most 1.25x)?

Usage::

    python benchmarks/bench_variant_update.py                # writes results/bench_variant_update.json
    python benchmarks/bench_variant_update.py --n-agents 3 --variants ac-head ac-local --reps 20
    python benchmarks/bench_variant_update.py --actor-attention sparsemax --out runs/v.json
    python benchmarks/bench_variant_update.py --allocator glibc --out results/bench_variant_update_glibc.json
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import _common as C
import torch
from bench_update import make_batch, obs_dim_for


def build(variant: str, n_agents: int, batch_size: int, precision: str, threads: int, actor_attention: str):
    from torchrl_actor_attn.training import TrainConfig, Trainer

    extra = {"actor_attention": actor_attention} if actor_attention != "softmax" and variant in ("ac-head", "ac-local") else {}
    cfg = TrainConfig(variant=variant, n_agents=n_agents, batch_size=batch_size, precision=precision, **extra,
                      num_envs=1, threads=threads, seed=0, progress=False, eval_every=0,
                      run_dir=tempfile.mkdtemp(prefix="bench_variant_update_"))
    return Trainer(cfg)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-agents", type=int, nargs="+", default=[3, 6])
    p.add_argument("--variants", nargs="+", default=["ac-head", "ac-local", "c-head", "no-head"])
    p.add_argument("--baseline", default="ac-head", help="the variant every ratio is taken against")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--precision", default="auto", help="'auto' (the trainer's default), 'float32' or 'bfloat16'")
    p.add_argument("--actor-attention", default="softmax", help="the actor heads' mapping (ac-head, ac-local)")
    p.add_argument("--reps", type=int, default=40, help="timed updates per variant (interleaved)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--allocator", choices=["trainer", "glibc"], default="trainer",
                   help="'trainer': the Trainer's allocator settings (training/allocator.py); 'glibc': glibc's defaults")
    p.add_argument("--note", default=None, help="what else ran on the machine (written into the JSON)")
    p.add_argument("--out", type=Path, default=C.ROOT / "results" / "bench_variant_update.json")
    args = p.parse_args(argv)
    if args.baseline not in args.variants:
        p.error(f"--baseline {args.baseline!r} must be one of --variants")
    if args.allocator == "glibc":  # before any Trainer sets the thresholds (they are process-wide)
        import torchrl_actor_attn.training.trainer as trainer_module

        trainer_module.keep_freed_memory = lambda: False
    torch.set_num_threads(args.threads)
    info = C.machine_info(args.threads, __file__, argv)
    results, rows = {}, []
    for n in args.n_agents:
        trainers = {v: build(v, n, args.batch_size, args.precision, args.threads, args.actor_attention)
                    for v in args.variants}
        torch.set_num_threads(args.threads)  # the Trainer sets its own thread count
        batch = make_batch(args.batch_size, n, obs_dim_for(n), seed=n)
        timed = C.time_interleaved({v: (lambda t=t, b=batch: t.update(b)) for v, t in trainers.items()},
                                   reps=args.reps, warmup=3)
        base = timed[args.baseline]["cpu_s_median"]
        precision = trainers[args.baseline].config.precision
        for v, t in timed.items():
            t["ratio_to_baseline_cpu"] = t["cpu_s_median"] / base
            t["ratio_to_baseline_wall"] = t["wall_s_median"] / timed[args.baseline]["wall_s_median"]
            rows.append([n, v, f"{1e3 * t['cpu_s_median']:.1f}", f"{1e3 * t['wall_s_median']:.1f}",
                         f"{t['ratio_to_baseline_cpu']:.2f}"])
        results[str(n)] = {"precision": precision,
                           "bfloat16_gemms_in_float32": trainers[args.baseline].maac_updater.bfloat16_gemms_in_float32,
                           "variants": timed}
    print(f"One full update, batch {args.batch_size}, {args.threads} thread(s), {args.reps} interleaved reps "
          f"(medians), actor attention {args.actor_attention}")
    print(C.fmt_table(rows, ["N", "variant", "cpu ms", "wall ms", f"x {args.baseline} (cpu)"]))
    data = {
        "benchmark": "bench_variant_update",
        "config": {"batch_size": args.batch_size, "precision": args.precision, "actor_attention": args.actor_attention,
                   "allocator": args.allocator,
                   "baseline": args.baseline, "reps": args.reps, "variants": args.variants},
        "machine": info,
        "timing_note": "cpu_s = process CPU time, wall_s = wall clock; medians over interleaved repetitions; "
                       "ratios within this run",
        "results": results,
        "note": args.note,
    }
    C.write_result(args.out, data)
    print(f"wrote {args.out}")
    return data


if __name__ == "__main__":
    main()
