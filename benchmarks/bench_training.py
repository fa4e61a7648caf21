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

Collection in other processes (``--process-configs``, each
``NAME=procs:n_agents[:num_envs[:batch_size[:precision]]]``): collection is about a quarter of the
wall-clock at batch 256, so these contenders ask whether TorchRL's own multi-process collectors
hide it behind the gradient steps on a 2-core machine. Each is a small training loop of the
Trainer's pieces (``build_components``, ``MAACUpdater`` through ``make_maac_updater``,
``RewardNormalizer``, a ``LazyTensorStorage`` buffer; no evaluation, logging or checkpoints) fed
by ``MultiAsyncCollector`` with ``procs`` worker processes (``procs=0``: the in-process
``Collector``, the same loop's baseline). The policy's weights go to the workers after every
update round with ``collector.update_policy_weights_()``; with async workers the data of a round
may come from a policy one round old (off-policy SAC does not mind). ``collect_wait_s`` is the
time the learner waited for data: the collection that was *not* hidden.

* ``loop_p0`` / ``loop_p1``: 3 agents, 12 envs, batch 256, bfloat16, in process / 1 worker;
* ``n10_p0`` / ``n10_p1`` / ``n10_p2``: the scaling contenders, 10 agents, 0, 1, 2 workers.

``--device cuda`` puts policy, learner and replay storage of every contender on the GPU (the envs
stay on the CPU, see ``Trainer``); it stops with a clear message on a machine without CUDA.
Nothing was measured on a GPU yet.

Contenders run one after another, ``--rounds`` times in alternating order (one thread unless the
config says otherwise), and every ratio is against the baseline measured in the same run (medians
over rounds).

Usage::

    python benchmarks/bench_training.py                      # writes results/bench_training.json
    python benchmarks/bench_training.py --episodes 200 --rounds 1 --out runs/t.json
    python benchmarks/bench_training.py --device cuda --out runs/gpu.json  # on a machine with a GPU
    python benchmarks/bench_training.py --device cuda --episodes 120 --rounds 1 --process-configs \
        --configs e12_bf16_b256=12:bfloat16:1:256 e12_fp32=12:float32 --out runs/gpu_short.json  # minutes
    python benchmarks/bench_training.py --configs e1=1:float32 --process-configs n10_p2=2:10 \
        --episodes 60 --rounds 1 --out runs/smoke.json              # a smoke test
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from functools import partial
from pathlib import Path

import _common as C

PAPER_EPISODES = 100_000
DEFAULT_PROCESS_CONFIGS = ["loop_p0=0:3:12:256", "loop_p1=1:3:12:256", "n10_p0=0:10:12:256", "n10_p1=1:10:12:256",
                           "n10_p2=2:10:12:256"]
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


def parse_process_config(spec: str) -> tuple[str, int, int, int, int, str]:
    """``"NAME=procs:n_agents[:num_envs[:batch_size[:precision]]]"`` -> ``(name, procs, n_agents,
    num_envs, batch_size, precision)`` (defaults: 12 envs, batch 256, bfloat16)."""
    try:
        name, rest = spec.split("=")
        procs, n_agents, *extra = rest.split(":")
        if len(extra) > 3 or int(procs) < 0:
            raise ValueError
        num_envs = int(extra[0]) if extra else 12
        batch_size = int(extra[1]) if len(extra) > 1 else 256
        precision = extra[2] if len(extra) > 2 else "bfloat16"
        return name, int(procs), int(n_agents), num_envs, batch_size, precision
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected NAME=procs:n_agents[:num_envs[:batch_size[:precision]]], got {spec!r}") from None


def run_once(episodes: int, num_envs: int, precision: str, threads: int, batch_size: int, seed: int,
             device: str = "cpu") -> dict:
    """One Trainer run; returns its summary plus the per-frame and per-update costs."""
    from torchrl_actor_attn.training import TrainConfig, Trainer

    cfg = TrainConfig(episodes=episodes, num_envs=num_envs, precision=precision, threads=threads, seed=seed,
                      batch_size=batch_size, device=device,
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


def run_process_loop(episodes: int, procs: int, n_agents: int, num_envs: int, batch_size: int, precision: str,
                     seed: int, device: str = "cpu") -> dict:
    """A training loop of the Trainer's pieces fed by ``procs`` collector processes (0: in process)."""
    import torch
    from torchrl.collectors import Collector, MultiAsyncCollector
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.envs.utils import ExplorationType

    from torchrl_actor_attn.envs import make_simple_spread_env
    from torchrl_actor_attn.training import (
        RewardNormalizer,
        TrainConfig,
        build_components,
        make_maac_updater,
    )

    cfg = TrainConfig(episodes=episodes, n_agents=n_agents, num_envs=num_envs, batch_size=batch_size,
                      precision=precision, seed=seed, device=device, threads=1, eval_every=0, progress=False)
    cfg.validate()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env, policy, _, loss, target = build_components(cfg)
    norm = RewardNormalizer(n_agents)
    updater = make_maac_updater(cfg, loss, target, norm)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=updater.device),
                                    batch_size=batch_size)
    group = env.group
    keys = [(group, "observation"), (group, "action"), ("next", group, "observation"),
            ("next", group, "reward"), ("next", group, "done"), ("next", group, "terminated")]
    # A module-level function bound with partial: picklable for the spawned workers.
    make_env = [partial(make_simple_spread_env, n_agents=n_agents, max_cycles=cfg.max_cycles,
                        local_ratio=cfg.local_ratio, seed=seed + 1000 * k, num_envs=num_envs if num_envs > 1 else None)
                for k in range(max(procs, 1))]
    frames_per_batch = max(1, round(cfg.steps_per_update / num_envs)) * num_envs
    total = -(-episodes * cfg.max_cycles // frames_per_batch) * frames_per_batch
    devices = {} if updater.device == env.device else {
        "policy_device": updater.device, "env_device": env.device, "storing_device": env.device}
    common = dict(frames_per_batch=frames_per_batch, total_frames=total, exploration_type=ExplorationType.RANDOM,
                  **devices)
    start = time.perf_counter()
    if procs == 0:
        collector = Collector(make_env[0], policy, **common)
    else:
        collector = MultiAsyncCollector(make_env, policy, num_threads=1, num_sub_threads=1, **common)
    ready = time.perf_counter()
    frames = updates = 0
    wait_s = update_s = 0.0
    tick = time.perf_counter()
    try:
        for data in collector:
            wait_s += time.perf_counter() - tick
            data = data.reshape(-1)
            buffer.extend(data.select(*keys).clone())
            norm.update(data.get(("next", group, "reward")))
            frames += data.numel()
            tick = time.perf_counter()
            if len(buffer) >= batch_size:
                for _ in range(cfg.updates_per_round):
                    out = updater.step(buffer.sample())
                    updates += 1
                float(out["loss_qvalue"])  # waits for a GPU's queued work: update_s is the updates' time
                collector.update_policy_weights_()
            update_s += time.perf_counter() - tick
            if frames >= total:
                break
            tick = time.perf_counter()
    finally:
        collector.shutdown()
    wall = time.perf_counter() - start
    # Spawning a worker and importing torch there takes seconds: paid once per run, reported apart.
    return {"frames": frames, "updates": updates, "wall_clock_s": wall, "startup_s": ready - start,
            "wall_after_startup_s": wall - (ready - start),
            "frames_per_s": frames / wall, "updates_per_s": updates / wall,
            "collect_wait_s": wait_s, "update_s": update_s, "collect_wait_share": wait_s / wall}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=600, help="episodes per run (the first ~41 fill the buffer)")
    p.add_argument("--rounds", type=int, default=3, help="runs per contender, in alternating order")
    p.add_argument("--configs", nargs="+", type=parse_config, default=[parse_config(c) for c in DEFAULT_CONFIGS],
                   metavar="NAME=E:PRECISION[:THREADS[:BATCH]]", help="contenders; the first is the baseline")
    p.add_argument("--process-configs", nargs="*", type=parse_process_config,
                   default=[parse_process_config(c) for c in DEFAULT_PROCESS_CONFIGS],
                   metavar="NAME=PROCS:N_AGENTS[:E[:BATCH[:PRECISION]]]",
                   help="training loops fed by collector processes (PROCS=0: in process); the flag alone skips them")
    p.add_argument("--device", default="cpu",
                   help="policy, learner and replay storage of every contender: cpu (default), cuda, cuda:K, auto")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=C.ROOT / "results" / "bench_training.json")
    args = p.parse_args(argv)
    if args.episodes < 60 or args.rounds < 1:
        p.error("--episodes must be >= 60 (the buffer needs 1024 frames first) and --rounds >= 1")
    import torch

    from torchrl_actor_attn.training import resolve_device

    if args.device.startswith("cuda") and not torch.cuda.is_available():
        p.error(f"--device {args.device}: CUDA is not available here (torch {torch.__version__}"
                f"{', a CPU-only build' if torch.version.cuda is None else ''}); run it on a machine with a GPU")
    try:
        device = resolve_device(args.device)
    except (TypeError, ValueError) as err:
        p.error(f"--device {args.device}: {err}")
    info = C.machine_info(max(c[3] for c in args.configs), __file__, argv)
    info["device"] = str(device)
    if device.type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)

    runs: dict[str, list[dict]] = {name: [] for name, *_ in args.configs}
    process_runs: dict[str, list[dict]] = {name: [] for name, *_ in args.process_configs}
    contenders = [("trainer", c) for c in args.configs] + [("process", c) for c in args.process_configs]
    for r in range(args.rounds):
        order = contenders if r % 2 == 0 else contenders[::-1]
        for kind, config in order:
            if kind == "process":
                name, procs, n_agents, num_envs, batch_size, precision = config
                out = run_process_loop(args.episodes, procs, n_agents, num_envs, batch_size, precision, args.seed,
                                       str(device))
                process_runs[name].append(out)
                print(f"round {r + 1} {name}: {out['wall_clock_s']:.1f} s, {out['frames_per_s']:.0f} frames/s, "
                      f"{out['updates_per_s']:.1f} updates/s, waited {out['collect_wait_s']:.1f} s for data")
                continue
            name, num_envs, precision, threads, batch_size = config
            out = run_once(args.episodes, num_envs, precision, threads, batch_size, args.seed, str(device))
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
    process_results = _process_results(args.process_configs, process_runs)
    if process_results:
        print("\ntraining loops fed by collector processes (x in-process: against procs=0 of the same n_agents)")
        print(C.fmt_table(
            [[name, r["procs"], r["n_agents"], r["num_envs"], r["batch_size"], f"{r['median']['wall_clock_s']:.1f}",
              f"{r['median']['frames_per_s']:.0f}", f"{r['median']['updates_per_s']:.2f}",
              f"{r['median']['startup_s']:.1f}", f"{r['median']['collect_wait_s']:.1f}",
              _fmt(r["median"].get("speedup_vs_in_process")),
              _fmt(r["median"].get("speedup_after_startup_vs_in_process"))]
             for name, r in process_results.items()],
            ["config", "procs", "agents", "envs", "batch", "wall s", "frames/s", "updates/s", "startup s",
             "waited for data s", "x in-process", "x in-process after startup"]))
    data = {
        "benchmark": "bench_training",
        "config": {"variant": "ac-head", "episodes_per_run": args.episodes, "rounds": args.rounds,
                   "baseline": base, "paper_episodes": PAPER_EPISODES},
        "machine": info,
        "timing_note": "wall clock of whole Trainer runs; projected_paper_scale_min = 2.5M frames x measured "
                       "collect cost per frame + 100k updates x measured cost per update (evaluation excluded)",
        "results": results,
        "process_results": process_results,
        "process_note": "training loops of build_components + MAACUpdater fed by TorchRL collectors: procs=0 the "
                        "in-process Collector, procs>=1 MultiAsyncCollector workers; weights synced with "
                        "update_policy_weights_() after every update round; no evaluation or checkpoints",
    }
    C.write_result(args.out, data)
    print(f"\nwrote {args.out}")
    return data


def _process_results(configs, runs: dict[str, list[dict]]) -> dict:
    """Medians per process contender and the wall-clock ratio against procs=0 of the same agent count."""
    out = {}
    for name, procs, n_agents, num_envs, batch_size, precision in configs:
        med = {k: statistics.median(run[k] for run in runs[name]) for k in
               ("wall_clock_s", "startup_s", "wall_after_startup_s", "frames_per_s", "updates_per_s", "collect_wait_s", "update_s")}
        out[name] = {"procs": procs, "n_agents": n_agents, "num_envs": num_envs, "batch_size": batch_size,
                     "precision": precision, "median": med, "runs": runs[name]}
    for r in out.values():
        base = next((b for b in out.values() if b["procs"] == 0 and b["n_agents"] == r["n_agents"]
                     and b["num_envs"] == r["num_envs"] and b["batch_size"] == r["batch_size"]), None)
        if base is not None:
            r["median"]["speedup_vs_in_process"] = base["median"]["wall_clock_s"] / r["median"]["wall_clock_s"]
            r["median"]["speedup_after_startup_vs_in_process"] = (base["median"]["wall_after_startup_s"]
                                                                  / r["median"]["wall_after_startup_s"])
    return out


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.2f}"


if __name__ == "__main__":
    main()
