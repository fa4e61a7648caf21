"""The attention critic against the MLP critic as N grows: update time, peak memory, and collection.

Part 1, the update: for N in ``--n-agents`` (3, 6, 12, 24) and batch sizes ``--batch-sizes``
(256, 1024), one full MAAC update (``bench_scaling.build``: loss, backward, clipping, Adam, soft
target update) of ``c-head`` (MAAC: the attention critic) and of ``no-head`` (the same MLP actor
with a centralised MLP critic), on synthetic batches of simple_spread's widths. Each (variant, N,
batch) runs in a fresh process, which reports the median CPU time of ``--reps`` updates and its
peak resident memory (``VmHWM``) above what it held before the first update; the two variants
alternate at every (N, batch). A power law ``time ~ N^k`` is fitted per variant and batch (least squares in
log-log), and a log-log figure is written beside the JSON.

Part 2, collection: joint env steps per second of TorchRL's own collectors with the ``ac-head``
policy on simple_spread for N in ``--env-agents`` (3, 6, 10: mpe2's simple_spread allows at most
10 here), with 0 collector worker processes (``Collector`` in this process) and with 1 and 2
(``MultiSyncCollector``), over ``--frames`` frames after one warm-up batch.

Usage (from the repository root; nothing else should run meanwhile)::

    python benchmarks/bench_critic_scaling.py --out results/bench_critic_scaling.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

VARIANTS = {"c-head": "attention critic", "no-head": "MLP critic"}


def _rss_peak_kb() -> tuple[int, int]:
    status = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line)
    return int(status["VmRSS"].split()[0]), int(status["VmHWM"].split()[0])


def child(variant: str, n: int, batch_size: int, reps: int) -> dict:
    """One (variant, N, batch): median update CPU time and the peak memory the updates added."""
    import torch
    from bench_scaling import build
    from bench_update import make_batch, obs_dim_for

    torch.set_num_threads(1)
    _, _, _, update = build(n, variant=variant)
    batch = make_batch(batch_size, n, obs_dim_for(n), seed=n)
    rss_before, _ = _rss_peak_kb()
    update(batch)  # warm-up: allocator pools, lazy init
    times = []
    for _ in range(reps):
        c0 = time.process_time()
        update(batch)
        times.append(time.process_time() - c0)
    _, peak = _rss_peak_kb()
    return {"update_ms": 1e3 * statistics.median(times), "update_ms_min": 1e3 * min(times),
            "peak_mb_above_start": (peak - rss_before) / 1024, "reps": reps}


def collection(n: int, workers: int, frames: int) -> float:
    """Joint env steps per second of TorchRL's collector with ``workers`` worker processes (0: in-process)."""
    from functools import partial

    from torchrl.collectors import Collector, MultiSyncCollector

    from torchrl_actor_attn import make_policy, make_simple_spread_env

    make = partial(make_simple_spread_env, n_agents=n, seed=0)
    policy = make_policy(make())
    per_batch = 250
    if workers == 0:
        collector = Collector(make, policy, frames_per_batch=per_batch, total_frames=frames + per_batch)
    else:
        collector = MultiSyncCollector([make] * workers, policy, frames_per_batch=per_batch,
                                       total_frames=frames + per_batch)
    it = iter(collector)
    next(it)  # warm-up (process start, first reset)
    t0, got = time.perf_counter(), 0
    for data in it:
        got += data.numel()
    elapsed = time.perf_counter() - t0
    collector.shutdown()
    return got / elapsed


def fit_exponent(ns: list[int], ys: list[float]) -> float:
    """k of ``y ~ N^k`` by least squares on logs.

    >>> round(fit_exponent([3, 6, 12], [9.0, 36.0, 144.0]), 3)
    2.0
    """
    import numpy as np

    return float(np.polyfit(np.log(ns), np.log(ys), 1)[0])


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    colors = {"c-head": "tab:orange", "no-head": "tab:red"}  # the report's colours of these variants
    for key, r in result["update"].items():
        variant, batch = key.split("@")
        ns = sorted(int(n) for n in r["per_n"])
        ax.loglog(ns, [r["per_n"][str(n)]["update_ms"] for n in ns], "o-" if batch == "1024" else "s--",
                  color=colors[variant], label=f"{VARIANTS[variant]}, batch {batch} (k = {r['exponent']:.2f})")
    from matplotlib.ticker import NullFormatter

    ns = sorted({int(n) for r in result["update"].values() for n in r["per_n"]})
    ax.set_xticks(ns, [str(n) for n in ns])
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("agents N")
    ax.set_ylabel("ms per update (CPU time, 1 thread)")
    ax.set_title("MAAC update cost against N: time ~ N^k", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-agents", type=int, nargs="+", default=[3, 6, 12, 24])
    p.add_argument("--batch-sizes", type=int, nargs="+", default=[256, 1024])
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--env-agents", type=int, nargs="+", default=[3, 6, 10])
    p.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--frames", type=int, default=3000)
    p.add_argument("--out", type=Path, default=Path("runs/bench_critic_scaling.json"))
    p.add_argument("--plot-only", type=Path, default=None, help="redraw the figure of a JSON written before")
    p.add_argument("--child", nargs=4, metavar=("VARIANT", "N", "BATCH", "REPS"), help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.plot_only:
        plot(json.loads(args.plot_only.read_text()), args.plot_only.with_suffix(".png"))
        return
    if args.child:
        variant, n, batch, reps = args.child
        print(json.dumps(child(variant, int(n), int(batch), int(reps))))
        return
    import torch

    torch.set_num_threads(1)  # as each update's process: the collectors' policy runs on one thread too
    info = C.machine_info(1, __file__, sys.argv[1:])
    configs = [(v, n, b) for b in args.batch_sizes for n in args.n_agents for v in VARIANTS]
    update = {}
    for variant, n, batch in configs:
        out = subprocess.run([sys.executable, __file__, "--child", variant, str(n), str(batch), str(args.reps)],
                             capture_output=True, text=True, check=True)
        r = json.loads(out.stdout.strip().splitlines()[-1])
        update.setdefault(f"{variant}@{batch}", {"per_n": {}})["per_n"][str(n)] = r
        print(f"{variant} N={n} batch {batch}: {r['update_ms']:.1f} ms, +{r['peak_mb_above_start']:.0f} MB", flush=True)
    for r in update.values():
        ns = sorted(int(n) for n in r["per_n"])
        r["exponent"] = fit_exponent(ns, [r["per_n"][str(n)]["update_ms"] for n in ns])
    collect = {}
    for rep in range(2):  # alternating order over the worker counts
        for workers in (args.workers if rep == 0 else args.workers[::-1]):
            for n in args.env_agents:
                sps = collection(n, workers, args.frames)
                collect.setdefault(str(workers), {}).setdefault(str(n), []).append(sps)
                print(f"collect N={n} workers={workers}: {sps:.0f} steps/s", flush=True)
    collect = {w: {n: {"steps_per_s": statistics.median(v), "runs": v}
                   for n, v in per.items()} for w, per in collect.items()}
    result = {"benchmark": "bench_critic_scaling", "machine": info,
              "config": {"n_agents": args.n_agents, "batch_sizes": args.batch_sizes, "reps": args.reps,
                         "env_agents": args.env_agents, "workers": args.workers, "frames": args.frames,
                         "variants": VARIANTS, "hidden": 128, "n_heads": 4, "threads": 1},
              "update": update, "collection": collect}
    C.write_result(args.out, result)
    plot(result, args.out.with_suffix(".png"))
    print(f"wrote {args.out} and {args.out.with_suffix('.png')}")


if __name__ == "__main__":
    main()
