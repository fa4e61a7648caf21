"""Collection throughput on simple_spread: raw mpe2, TorchRL's wrapper, the lean SimpleSpreadEnv.

Measured in one run, for each number of agents N (joint steps of all agents per second):

(a) ``raw``: the mpe2 parallel env driven directly, random actions drawn with numpy;
(b) ``stock_rollout``: ``torchrl.envs.PettingZooWrapper`` ``rollout`` with random actions;
(c) ``lean_rollout``: :class:`~torchrl_actor_attn.SimpleSpreadEnv` ``rollout``, random actions;
(d) ``collector_<policy>_lean``: ``torchrl.collectors.Collector`` with the lean env and a policy;
(e) ``collector_<policy>_stock``: the same collector with the stock wrapper;
(f) ``collector_<policy>_batched_E<E>``: the same collector with
    ``make_simple_spread_env(num_envs=E)`` (a :class:`~torchrl_actor_attn.envs.BatchedSimpleSpreadEnv`,
    batch size ``[E]``): one policy call and one collector step per ``E`` joint steps. Joint
    steps are counted per sub-env (``E`` per collector step), as for the other rows;
(g) ``collector_<policy>_serial_E<E>``: the same collector, policy and frames with TorchRL's own
    batching of the same ``E`` lean envs, ``torchrl.envs.SerialEnv(E,
    functools.partial(make_simple_spread_env, ...))`` (one process, sub-envs stepped one after
    the other through TorchRL's generic batched-env code): what the dedicated
    :class:`~torchrl_actor_attn.envs.BatchedSimpleSpreadEnv` buys over the stock route
    (``--no-serial`` skips it).

Policies: ``mlp`` (a small MLP, 2 x 64, in a TorchRL ``ProbabilisticActor`` sampling a
categorical action, the usual TorchRL pipeline), ``attention`` (the ActorAttention policy,
``make_policy(env, "ac-head")``) and ``noop`` (constant action 0 in a bare ``TensorDictModule``:
no compute, so it shows what the collector machinery alone allows). ``policy_*_forward`` times
the policy alone on one step's tensordict. Every measurement is repeated ``--repeats`` times, the
configurations interleaved so that load changes on a shared machine hit all of them alike; the
best repeat (the least disturbed one) is reported, all samples are kept in the JSON.

Usage::

    python benchmarks/bench_collection.py                     # N = 3, 6, 10
    python benchmarks/bench_collection.py --n-agents 3 --frames 1000 --repeats 1
    python benchmarks/bench_collection.py --n-agents 3 --num-envs 8 16 --policies noop
    python benchmarks/bench_collection.py --n-agents 3 --num-envs 12 --policies attention \\
        --batched-policies attention --out runs/serial.json   # batched vs SerialEnv at E = 12
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import sys
import time
from pathlib import Path

import _common as C
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------- measurements
class Timed:
    """Wall-clock and CPU (process) time of a block; ``rates(n)`` gives ``n`` per second of each.

    On a shared machine the wall clock also counts time spent waiting for a core; the process
    CPU time does not, so its rates are the steadier ones there (everything here is
    single-process and, with ``--threads 1``, single-threaded).
    """

    def __enter__(self):
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu

    def rates(self, n: float) -> dict[str, float]:
        return {"wall": n / self.wall, "cpu": n / self.cpu}


def bench_raw(n_agents: int, frames: int, seed: int) -> dict[str, float]:
    """(a) mpe2's parallel API with numpy random actions; resets when the episode ends."""
    from mpe2 import simple_spread_v3

    env = simple_spread_v3.parallel_env(N=n_agents, max_cycles=25, continuous_actions=False)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    agents = env.possible_agents

    def run(steps):
        for _ in range(steps):
            actions = rng.integers(0, 5, size=n_agents)
            env.step({agent: actions[i] for i, agent in enumerate(agents)})
            if not env.agents:
                env.reset()

    run(min(frames, 100))  # warm-up
    with Timed() as t:
        run(frames)
    return t.rates(frames)


def _make_env(n_agents: int, lean: bool, seed: int):
    from mpe2 import simple_spread_v3
    from torchrl.envs import PettingZooWrapper

    from torchrl_actor_attn.envs import make_simple_spread_env

    if lean:
        return make_simple_spread_env(n_agents=n_agents, seed=seed)
    env = PettingZooWrapper(
        simple_spread_v3.parallel_env(N=n_agents, max_cycles=25, continuous_actions=False),
        use_mask=False,
        categorical_actions=True,
        device="cpu",
    )
    env.set_seed(seed)
    return env


def bench_rollout(n_agents: int, frames: int, seed: int, lean: bool) -> dict[str, float]:
    """(b)/(c) ``env.rollout`` with the env's random actions, through episode ends."""
    env = _make_env(n_agents, lean, seed)
    env.rollout(min(frames, 100), break_when_any_done=False)  # warm-up
    with Timed() as t:
        env.rollout(frames, break_when_any_done=False)
    env.close()
    return t.rates(frames)


def mlp_policy(env):
    """A small MLP (2 x 64, tanh) shared by all agents, categorical sampling, log-prob."""
    from tensordict.nn import TensorDictModule
    from torchrl.modules import MLP, ProbabilisticActor

    group = next(iter(env.group_map))
    net = MLP(
        in_features=env.observation_spec[group, "observation"].shape[-1],
        out_features=env.full_action_spec[group, "action"].space.n,
        num_cells=[64, 64],
        activation_class=torch.nn.Tanh,
    )
    module = TensorDictModule(net, in_keys=[(group, "observation")], out_keys=[(group, "logits")])
    return ProbabilisticActor(
        module,
        in_keys={"logits": (group, "logits")},
        out_keys=[(group, "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=(group, "action_log_prob"),
        spec=env.full_action_spec[group, "action"],
    )


def attention_policy(env):
    from torchrl_actor_attn.modules.actor import make_policy

    return make_policy(env, variant="ac-head")


class _NoOp(torch.nn.Module):
    def forward(self, observation):
        return torch.zeros(observation.shape[:-1], dtype=torch.int64)


def noop_policy(env):
    """Always action 0 through a bare TensorDictModule: the collector's own ceiling."""
    from tensordict.nn import TensorDictModule

    group = next(iter(env.group_map))
    return TensorDictModule(_NoOp(), in_keys=[(group, "observation")], out_keys=[(group, "action")])


POLICIES = {"mlp": mlp_policy, "attention": attention_policy, "noop": noop_policy}


def bench_collector(
    n_agents: int,
    frames: int,
    seed: int,
    lean: bool,
    policy: str,
    num_envs: int | None = None,
    serial: bool = False,
) -> dict[str, float]:
    """(d)/(e)/(f)/(g) ``Collector`` batches of up to 1000 frames (after one warm-up batch).

    With ``num_envs=E`` the env is ``make_simple_spread_env(num_envs=E)`` (or, with
    ``serial=True``, ``SerialEnv(E, partial(make_simple_spread_env, ...))``) and a batch holds a
    multiple of ``E`` frames (joint steps of one sub-env).
    """
    from torchrl.collectors import Collector

    from torchrl_actor_attn.envs import make_simple_spread_env

    if serial and num_envs is None:
        raise ValueError("serial=True needs num_envs")
    torch.manual_seed(seed)
    if num_envs is None:
        env = _make_env(n_agents, lean, seed)
        policy_env = env
        batch = min(frames, 1000)
    else:
        if serial:
            from torchrl.envs import SerialEnv

            # Sub-env k seeded with seed + k, as the batched env seeds it (SerialEnv.set_seed
            # would chain seeds through torchrl's seed_generator instead): the same episodes.
            env = SerialEnv(
                num_envs,
                [
                    functools.partial(make_simple_spread_env, n_agents=n_agents, seed=seed + k)
                    for k in range(num_envs)
                ],
            )
            # The policy builders read per-agent sizes from unbatched specs.
            policy_env = make_simple_spread_env(n_agents=n_agents)
        else:
            env = make_simple_spread_env(n_agents=n_agents, seed=seed, num_envs=num_envs)
            policy_env = env.envs[0]
        batch = num_envs * max(1, min(frames, 1000) // num_envs)
    # Same weights for every contender of a policy (env construction may draw from torch's RNG).
    torch.manual_seed(seed)
    n_batches = max(1, frames // batch)
    # device= pins policy, env and storage devices: without it the collector casts its carrier
    # tensordict to the env's device at every step (a full tensordict copy).
    collector = Collector(
        env,
        POLICIES[policy](policy_env),
        frames_per_batch=batch,
        total_frames=-1,
        device=env.device,
    )
    it = iter(collector)
    next(it)  # warm-up
    with Timed() as t:
        for _ in range(n_batches):
            next(it)
    collector.shutdown()  # closes the env too
    return t.rates(n_batches * batch)


def policy_forward(n_agents: int, seed: int, policy: str, calls: int = 300) -> dict[str, float]:
    """Diagnostic: policy calls per second on one step's tensordict (no env, no collector).

    Sampling (``ExplorationType.RANDOM``), as in the collector.
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    torch.manual_seed(seed)
    env = _make_env(n_agents, True, seed)
    module = POLICIES[policy](env)
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        for _ in range(20):
            module(td)
        with Timed() as t:
            for _ in range(calls):
                module(td)
    return t.rates(calls)


# ---------------------------------------------------------------------------------- reporting
def machine_info(threads: int) -> dict:
    import mpe2
    import pettingzoo
    import tensordict
    import torchrl

    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return {
        "platform": platform.platform(),
        "cpu": cpu,
        "cpu_count": os.cpu_count(),
        "torch_threads": threads,
        "python": platform.python_version(),
        "versions": {
            "torch": torch.__version__,
            "torchrl": torchrl.__version__,
            "tensordict": tensordict.__version__,
            "pettingzoo": pettingzoo.__version__,
            "mpe2": getattr(mpe2, "__version__", "unknown"),
            "numpy": np.__version__,
        },
    }


def load_average() -> list[float] | None:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return None


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n-agents", type=int, nargs="+", default=[3, 6, 10], help="values of N")
    parser.add_argument(
        "--frames", type=int, default=3000, help="timed joint steps per measurement"
    )
    parser.add_argument("--repeats", type=int, default=3, help="repeats (the best one is reported)")
    parser.add_argument("--threads", type=int, default=1, help="torch.set_num_threads")
    parser.add_argument(
        "--policies",
        nargs="+",
        default=list(POLICIES),
        choices=list(POLICIES),
        help="collector policies",
    )
    parser.add_argument(
        "--num-envs",
        type=int,
        nargs="*",
        default=[1, 4, 8, 16],
        help="E values of the batched env (make_simple_spread_env(num_envs=E)); none to skip",
    )
    parser.add_argument(
        "--batched-policies",
        nargs="*",
        default=["mlp", "attention"],
        choices=list(POLICIES),
        help="policies of the batched-env collectors",
    )
    parser.add_argument(
        "--serial",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also time SerialEnv(E, make_simple_spread_env) for every --num-envs E (policies: "
        "--batched-policies)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--out", type=Path, default=ROOT / "results" / "bench_collection.json", help="JSON output"
    )
    args = parser.parse_args(argv)
    for name in ("frames", "repeats", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be >= 1, got {getattr(args, name)}")
    if any(e < 1 for e in args.num_envs):
        parser.error(f"--num-envs values must be >= 1, got {args.num_envs}")
    if any(n < 2 or n > 10 for n in args.n_agents):
        parser.error(f"--n-agents values must be in [2, 10], got {args.n_agents}")
    torch.set_num_threads(args.threads)

    configs = {
        "raw": lambda n: bench_raw(n, args.frames, args.seed),
        "stock_rollout": lambda n: bench_rollout(n, args.frames, args.seed, lean=False),
        "lean_rollout": lambda n: bench_rollout(n, args.frames, args.seed, lean=True),
    }
    for policy in args.policies:
        for lean in (True, False):
            name = f"collector_{policy}_{'lean' if lean else 'stock'}"
            configs[name] = lambda n, p=policy, lean=lean: bench_collector(
                n, args.frames, args.seed, lean, p
            )

    for policy in args.batched_policies:
        for e in args.num_envs:
            configs[f"collector_{policy}_batched_E{e}"] = lambda n, p=policy, e=e: bench_collector(
                n, args.frames, args.seed, True, p, num_envs=e
            )
            if args.serial:
                configs[f"collector_{policy}_serial_E{e}"] = lambda n, p=policy, e=e: (
                    bench_collector(n, args.frames, args.seed, True, p, num_envs=e, serial=True)
                )

    for policy in args.policies:  # diagnostics: the policy's forward alone
        configs[f"policy_{policy}_forward"] = lambda n, p=policy: policy_forward(n, args.seed, p)

    load_start = load_average()
    started = time.time()
    samples = {n: {c: {"wall": [], "cpu": []} for c in configs} for n in args.n_agents}
    for n in args.n_agents:
        for rep in range(args.repeats):
            for name, fn in configs.items():
                for clock, rate in fn(n).items():
                    samples[n][name][clock].append(rate)
            print(f"N={n} repeat {rep + 1}/{args.repeats} done", file=sys.stderr, flush=True)

    results = {}
    header = (
        f"{'N':>3}  {'configuration':<34} {'steps/s':>8} {'x raw':>6}   "
        f"{'steps/cpu-s':>11} {'x raw':>6}"
    )
    lines = [header, "-" * len(header)]
    for n in args.n_agents:
        # The best repeat: the one least slowed down by other load.
        best = {
            clock: {name: max(samples[n][name][clock]) for name in configs}
            for clock in ("wall", "cpu")
        }
        entry = {}
        for name in configs:
            entry[name] = {}
            for clock, key in (("wall", "steps_per_s"), ("cpu", "steps_per_cpu_s")):
                entry[name][key] = round(best[clock][name], 1)
                entry[name][f"ratio_to_raw_{clock}"] = round(
                    best[clock][name] / best[clock]["raw"], 3
                )
                entry[name][f"samples_{clock}"] = [round(v, 1) for v in samples[n][name][clock]]
            b = {clock: best[clock][name] for clock in best}
            r = {clock: b[clock] / best[clock]["raw"] for clock in best}
            if name.startswith("policy_"):
                us = {clock: 1e6 / b[clock] for clock in b}
                lines.append(
                    f"{n:>3}  {name:<34} {us['wall']:>6.0f}us {'':>6}   {us['cpu']:>9.0f}us"
                )
            else:
                lines.append(
                    f"{n:>3}  {name:<34} {b['wall']:>8.0f} {r['wall']:>6.2f}   "
                    f"{b['cpu']:>11.0f} {r['cpu']:>6.2f}"
                )
        entry["lean_over_stock"] = {
            clock: {
                "rollout": round(best[clock]["lean_rollout"] / best[clock]["stock_rollout"], 3),
                **{
                    f"collector_{p}": round(
                        best[clock][f"collector_{p}_lean"] / best[clock][f"collector_{p}_stock"],
                        3,
                    )
                    for p in args.policies
                },
            }
            for clock in ("wall", "cpu")
        }
        # Where a collector step goes (CPU clock): raw mpe2 step, lean env step (with random
        # action and rollout bookkeeping), the policy's forward alone, and the collector step.
        entry["per_step_cpu_us"] = {
            name: round(1e6 / best["cpu"][name], 1)
            for name in configs
            if name in ("raw", "lean_rollout") or name.startswith(("policy_", "collector_"))
        }
        # Batched env: ratio to raw per E, and the smallest E reaching 0.75x raw (per clock).
        if args.num_envs:
            entry["batched_ratio_to_raw"] = {
                p: {
                    clock: {
                        str(e): round(
                            best[clock][f"collector_{p}_batched_E{e}"] / best[clock]["raw"], 3
                        )
                        for e in args.num_envs
                    }
                    for clock in ("wall", "cpu")
                }
                for p in args.batched_policies
            }
            entry["batched_min_E_at_0.75x_raw"] = {
                p: {
                    clock: min(
                        (int(e) for e, r in ratios.items() if r >= 0.75),
                        default=None,
                    )
                    for clock, ratios in entry["batched_ratio_to_raw"][p].items()
                }
                for p in args.batched_policies
            }
            if args.serial:
                # Same E, policy and frames through TorchRL's SerialEnv: ratio to raw, and how
                # much faster the dedicated batched env is (> 1: BatchedSimpleSpreadEnv wins).
                entry["serial_ratio_to_raw"] = {
                    p: {
                        clock: {
                            str(e): round(
                                best[clock][f"collector_{p}_serial_E{e}"] / best[clock]["raw"], 3
                            )
                            for e in args.num_envs
                        }
                        for clock in ("wall", "cpu")
                    }
                    for p in args.batched_policies
                }
                entry["batched_over_serial"] = {
                    p: {
                        clock: {
                            str(e): round(
                                best[clock][f"collector_{p}_batched_E{e}"]
                                / best[clock][f"collector_{p}_serial_E{e}"],
                                3,
                            )
                            for e in args.num_envs
                        }
                        for clock in ("wall", "cpu")
                    }
                    for p in args.batched_policies
                }
        results[str(n)] = entry
    print("\n".join(lines))

    report = {
        "command": C.command_line(__file__, argv),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started)),
        "wall_s": round(time.time() - started, 1),
        "unit": (
            "joint steps (all agents act once) per second of wall clock (steps_per_s) and of "
            "process CPU time (steps_per_cpu_s); best of the repeats; policy_*_forward entries "
            "are policy calls per second"
        ),
        "frames": args.frames,
        "repeats": args.repeats,
        "seed": args.seed,
        "collector": "Collector(env, policy, frames_per_batch=min(frames, 1000), "
        "device=env.device); batched_E<E>: env = make_simple_spread_env(num_envs=E), "
        "frames_per_batch = E * (min(frames, 1000) // E), steps counted per sub-env; serial_E<E>: "
        "env = SerialEnv(E, partial(make_simple_spread_env, n_agents=N)), same batches",
        "num_envs": args.num_envs,
        "policies": {
            "mlp": "ProbabilisticActor(TensorDictModule(MLP 2x64 tanh)), Categorical, log-prob",
            "attention": "make_policy(env, 'ac-head') (ActorAttention, hidden 128)",
            "noop": "TensorDictModule returning action 0 (no compute): the collector's ceiling",
        },
        "machine": machine_info(args.threads),
        "load_average": {"start": load_start, "end": load_average()},
        "results": results,
    }
    C.write_json(args.out, report)
    print(f"wrote {args.out}", file=sys.stderr)
    return report


if __name__ == "__main__":
    main()
