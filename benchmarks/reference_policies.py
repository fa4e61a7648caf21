"""Reference scores of the rule-based policies on simple_spread (paper metric, collisions, coverage).

Evaluates Random, NoOp, NearestLandmark ("go to the nearest landmark", the Tables III/IV
controller) and Assignment (optimal agent-landmark assignment, the practical ceiling of DESIGN §4)
with :func:`torchrl_actor_attn.evaluation.evaluate`, plus the two goal-seeking rules with naive
full-thrust steering (``braking=False``) to show what the lookahead steering buys, and writes
everything atomically to a JSON file.

Usage::

    python benchmarks/reference_policies.py            # 100 episodes, seed 0, N=3
    python benchmarks/reference_policies.py --episodes 20 --out runs/ref.json
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import torch

torch.set_num_threads(1)

import _common as C  # noqa: E402
import mpe2  # noqa: E402
import torchrl  # noqa: E402

from torchrl_actor_attn.envs import make_simple_spread_env  # noqa: E402
from torchrl_actor_attn.evaluation.evaluator import evaluate  # noqa: E402
from torchrl_actor_attn.modules.scripted import (  # noqa: E402
    AssignmentPolicy,
    NearestLandmarkPolicy,
    NoOpPolicy,
    RandomPolicy,
)

ROOT = Path(__file__).resolve().parents[1]


def policies(seed: int) -> dict:
    """The evaluated policies by name (fresh objects; RandomPolicy seeded with ``seed``)."""
    return {
        "random": RandomPolicy(seed=seed),
        "noop": NoOpPolicy(),
        "nearest_landmark": NearestLandmarkPolicy(),
        "assignment": AssignmentPolicy(),
        "nearest_landmark_naive_steering": NearestLandmarkPolicy(braking=False),
        "assignment_naive_steering": AssignmentPolicy(braking=False),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes per policy")
    parser.add_argument("--seed", type=int, default=0, help="episode k is reset with seed + k")
    parser.add_argument("--n-agents", type=int, default=3, help="agents (and landmarks)")
    parser.add_argument("--max-cycles", type=int, default=25, help="episode length")
    parser.add_argument(
        "--out", type=Path, default=ROOT / "results" / "reference_policies.json", help="JSON output"
    )
    args = parser.parse_args(argv)

    env = make_simple_spread_env(n_agents=args.n_agents, max_cycles=args.max_cycles)
    results = {}
    for name, policy in policies(args.seed).items():
        start = time.perf_counter()
        result = evaluate(policy, env, episodes=args.episodes, seed=args.seed)
        results[name] = {**result.to_dict(), "wall_s": round(time.perf_counter() - start, 2)}

    data = {
        "command": C.command_line(__file__, argv),
        "seed": args.seed,
        "episodes": args.episodes,
        "n_agents": args.n_agents,
        "max_cycles": args.max_cycles,
        "metric": "paper_mean_reward = mean over agents and steps of -D - C_i - 1 "
        "(= 2 * mean mpe2 reward - 1 at local_ratio 0.5); CI95 = t-interval over episodes",
        "versions": {
            "python": platform.python_version(),
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "mpe2": getattr(mpe2, "__version__", "unknown"),
        },
        "results": results,
    }
    C.write_json(args.out, data)

    header = f"{'policy':34s} {'paper':>8s} {'CI95':>17s} {'team ret':>9s} {'coll ep':>7s} {'spawn':>5s} {'cover':>6s} {'final D':>7s}"
    print(header)
    for name, r in results.items():
        lo, hi = r["paper_mean_reward_ci95"]
        print(
            f"{name:34s} {r['paper_mean_reward']:8.3f} [{lo:7.3f},{hi:7.3f}] {r['team_return']:9.2f} "
            f"{r['collision_episodes']:7d} {r['spawn_overlap_episodes']:5d} "
            f"{r['final_coverage']:6.3f} {r['final_distance']:7.3f}"
        )
    print(f"wrote {args.out}")
    return data


if __name__ == "__main__":
    main()
