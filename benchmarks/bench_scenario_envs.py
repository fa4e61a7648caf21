"""Env steps per second on every mpe2 scenario: raw mpe2, TorchRL's stock wrapper, the lean wrapper, and SerialEnv.

For each scenario of ``--scenarios`` (default: every multi-agent one but simple_spread, which has
its own lean and batched envs in ``bench_collection.py``), joint steps per second (process CPU
time, one thread) of:

* ``raw``: mpe2's parallel env driven directly with numpy random actions;
* ``stock``: ``torchrl.envs.PettingZooWrapper`` ``rollout`` with random actions;
* ``lean``: :class:`~torchrl_actor_attn.envs.lean_mpe.LeanMPEWrapper` ``rollout`` (the same outputs);
* ``serial_stock`` / ``serial_lean``: ``torchrl.envs.SerialEnv`` of ``--num-envs`` such envs (the
  training's route for ``num_envs > 1``), joint steps counted per sub-env.

The contenders alternate in every repeat (``--repeats``), so load changes hit them alike; the best
repeat is reported and ``lean / stock`` is the ratio of the two measured in the same run.

Usage (from the repository root; nothing else should run meanwhile)::

    python benchmarks/bench_scenario_envs.py --out results/bench_scenario_envs.json
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _common as C  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _raw(scenario: str, frames: int, seed: int) -> float:
    from torchrl_actor_attn.envs.scenarios import _module

    env = _module(scenario)[1].parallel_env(continuous_actions=False)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    sizes = {a: env.action_space(a).n for a in env.possible_agents}
    start = time.process_time()
    for _ in range(frames):
        env.step({a: int(rng.integers(n)) for a, n in sizes.items()})
        if not env.agents:
            env.reset()
    return frames / (time.process_time() - start)


def _rollout(make, frames: int, per_step: int) -> float:
    env = make()
    env.rollout(10, break_when_any_done=False)  # warm-up
    start = time.process_time()
    env.rollout(frames // per_step, break_when_any_done=False)
    return frames // per_step * per_step / (time.process_time() - start)


def main(argv: list[str] | None = None) -> int:
    from torchrl.envs import SerialEnv

    from torchrl_actor_attn.envs import list_scenarios, make_env

    default = [s for s in list_scenarios() if s not in ("simple", "simple_spread")]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=default)
    parser.add_argument("--frames", type=int, default=1500, help="joint steps per measurement")
    parser.add_argument("--num-envs", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--note", default=None, help="how it was measured (e.g. what else ran)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    machine = C.machine_info(1, "benchmarks/bench_scenario_envs.py", argv)
    results = {}
    for scenario in args.scenarios:
        single = {lean: functools.partial(make_env, scenario, seed=args.seed, lean=lean) for lean in (False, True)}
        contenders = {
            "raw": lambda s=scenario: _raw(s, args.frames, args.seed),
            "stock": lambda m=single[False]: _rollout(m, args.frames, 1),
            "lean": lambda m=single[True]: _rollout(m, args.frames, 1),
            "serial_stock": lambda m=single[False]: _rollout(lambda: SerialEnv(args.num_envs, m), args.frames, args.num_envs),
            "serial_lean": lambda m=single[True]: _rollout(lambda: SerialEnv(args.num_envs, m), args.frames, args.num_envs),
        }
        samples = {name: [] for name in contenders}
        for _ in range(args.repeats):
            for name, run in contenders.items():
                samples[name].append(run())
        best = {name: max(v) for name, v in samples.items()}
        results[scenario] = {"steps_per_s": best, "samples": samples,
                             "lean_over_stock": best["lean"] / best["stock"],
                             "serial_lean_over_serial_stock": best["serial_lean"] / best["serial_stock"]}
        print(f"{scenario}: " + ", ".join(f"{k} {v:.0f}" for k, v in best.items())
              + f" steps/s; lean/stock {results[scenario]['lean_over_stock']:.2f}x, "
              f"serial {results[scenario]['serial_lean_over_serial_stock']:.2f}x")
    data = {"benchmark": "bench_scenario_envs", "machine": machine,
            "config": {"frames": args.frames, "num_envs": args.num_envs, "repeats": args.repeats, "seed": args.seed},
            "results": results, "note": args.note}
    if args.out is not None:
        print(f"written: {C.write_result(args.out, data)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
