"""How the package's cost grows with the number of agents N: forward, loss and full MAAC update, env steps.

For N in ``--n-agents`` (default 3, 6, 12, 24), on synthetic batches of ``--batch-size`` (1024)
joint samples, hidden 128, 4 critic heads, observation width 6 N (simple_spread's), the
``ac-head`` networks:

* ``actor_fwd`` / ``critic_fwd``: :class:`ActorAttentionNet` / :class:`AttentionCriticNet` forward
  (no grad) on the batch;
* ``loss_fwd``: :class:`MAACLoss` forward (target with sampled next actions, critic and actor losses);
* ``update``: one full update as ``Trainer.update`` does it (loss, one backward, clipping, Adam
  steps, soft target update), built from the components so that N may exceed the env's 10.

Each is timed (CPU time of this process and wall clock, medians over interleaved repetitions, see
``_common.py``) and its FLOPs counted with ``FlopCounterMode`` (matrix products, forward and
backward). The claim to check: growth comes from the arithmetic (the actor's N^2 agent pairs, the
6N-wide observations), not from Python, so *time per GFLOP* should stay flat or fall with N, the
number of dispatched ops per update should not depend on N (no loop over agents), and the cost of
the same update on a tiny batch (``--overhead-batch``, 1: mostly framework overhead) should stay
nearly flat.

It also measures simple_spread env steps per second (``make_simple_spread_env(n_agents=N)``,
``env.rollout`` with random actions through episode ends) for ``--env-agents`` (3, 6, 10).

Usage::

    python benchmarks/bench_scaling.py                    # writes results/bench_scaling.json
    python benchmarks/bench_scaling.py --n-agents 3 6 --reps 3 --out runs/s.json
"""

from __future__ import annotations

import argparse
import resource
import time
from pathlib import Path

import _common as C
import torch
from bench_update import N_ACTIONS, make_batch, obs_dim_for
from torch.utils._python_dispatch import TorchDispatchMode

GROUP = "agent"


def build(n_agents: int, hidden: int = 128, n_heads: int = 4, seed: int = 0, variant: str = "ac-head"):
    """``(actor_net, critic_net, loss, update)`` of ``variant`` for N agents, with ``TrainConfig``'s defaults."""
    from torchrl.modules import ProbabilisticActor
    from torchrl.objectives import SoftUpdate, ValueEstimators

    from torchrl_actor_attn import ActorAttention, AttentionCritic, MAACLoss, MLPCritic, get_variant
    from torchrl_actor_attn.training import TrainConfig, clip_grad_norm_per_agent

    v = get_variant(variant)
    torch.manual_seed(seed)
    cfg = TrainConfig()
    obs_dim = obs_dim_for(n_agents)
    actor = ProbabilisticActor(
        ActorAttention(n_agents, obs_dim, N_ACTIONS, group=GROUP, hidden=hidden, head=v.actor_head),
        in_keys={"logits": (GROUP, "logits")}, out_keys=[(GROUP, "action")],
        distribution_class=torch.distributions.Categorical, return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )
    critic = (AttentionCritic(n_agents, obs_dim, N_ACTIONS, group=GROUP, hidden=hidden, n_heads=n_heads)
              if v.critic_head else MLPCritic(n_agents, obs_dim, N_ACTIONS, group=GROUP, hidden=hidden))
    loss = MAACLoss(actor, critic, num_qvalue_nets=cfg.num_qvalue_nets, alpha_init=cfg.alpha,
                    actor_loss_form=cfg.actor_loss_form)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    updater = SoftUpdate(loss, tau=cfg.tau)
    critic_params = list(loss.qvalue_network_params.values(True, True))
    actor_params = list(loss.actor_network_params.values(True, True))
    critic_optim = torch.optim.Adam(critic_params, lr=cfg.lr_critic, weight_decay=cfg.critic_weight_decay)
    actor_optim = torch.optim.Adam(actor_params, lr=cfg.lr_actor)
    critic_clip = 10.0 * n_agents

    def update(batch):  # Trainer.update without reward normalisation (identity on a fresh buffer)
        out = loss(batch)
        critic_optim.zero_grad(set_to_none=True)
        actor_optim.zero_grad(set_to_none=True)
        (out["loss_qvalue"] + out["loss_actor"]).backward()
        torch.nn.utils.clip_grad_norm_(critic_params, critic_clip)
        clip_grad_norm_per_agent(actor_params, cfg.actor_grad_clip, n_agents)
        critic_optim.step()
        actor_optim.step()
        updater.step()
        return out

    return actor.module[0].net, critic.net, loss, update


class OpCounter(TorchDispatchMode):
    """Counts dispatched aten ops (a Python loop over agents would make this grow with N)."""

    def __init__(self) -> None:
        super().__init__()
        self.count = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.count += 1
        return func(*args, **(kwargs or {}))


def env_steps(n_agents: int, frames: int, seed: int = 0) -> dict:
    from torchrl_actor_attn.envs import make_simple_spread_env

    env = make_simple_spread_env(n_agents=n_agents, seed=seed)
    env.rollout(50, break_when_any_done=False)  # warm-up
    c0, w0 = time.process_time(), time.perf_counter()
    env.rollout(frames, break_when_any_done=False)
    w1, c1 = time.perf_counter(), time.process_time()
    env.close()
    return {"cpu_s": c1 - c0, "wall_s": w1 - w0}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-agents", type=int, nargs="+", default=[3, 6, 12, 24])
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--overhead-batch", type=int, default=1, help="tiny batch: the update's framework overhead")
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--n-heads", type=int, default=4)
    p.add_argument("--reps", type=int, default=5, help="timed calls per (kind, N), interleaved over N")
    p.add_argument("--env-agents", type=int, nargs="*", default=[3, 6, 10])
    p.add_argument("--env-frames", type=int, default=1000, help="joint env steps per measurement")
    p.add_argument("--env-repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--out", type=Path, default=C.ROOT / "results" / "bench_scaling.json")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    info = C.machine_info(args.threads, __file__, argv)

    built, batches, small = {}, {}, {}
    for n in args.n_agents:
        built[n] = build(n, args.hidden, args.n_heads)
        batches[n] = make_batch(args.batch_size, n, obs_dim_for(n), seed=n)
        small[n] = make_batch(args.overhead_batch, n, obs_dim_for(n), seed=n)

    def kinds(n, batch):
        actor, critic, loss, update = built[n]
        obs, act = batch.get((GROUP, "observation")), batch.get((GROUP, "action"))

        def actor_fwd():
            with torch.no_grad():
                actor(obs)

        def critic_fwd():
            with torch.no_grad():
                critic(obs, act)

        return {"actor_fwd": actor_fwd, "critic_fwd": critic_fwd,
                "loss_fwd": lambda: loss(batch), "update": lambda: update(batch)}

    results = {str(n): {} for n in args.n_agents}
    for kind in ("actor_fwd", "critic_fwd", "loss_fwd", "update"):
        fns = {n: kinds(n, batches[n])[kind] for n in args.n_agents}
        for n, fn in fns.items():
            r = results[str(n)].setdefault(kind, {})
            r["gflop"] = C.count_flops(fn) / 1e9
            if kind == "update":
                ops = OpCounter()
                with ops:
                    fn()
                results[str(n)]["ops_per_update"] = ops.count
        timed = C.time_interleaved({n: fns[n] for n in args.n_agents}, reps=args.reps, warmup=1)
        for n in args.n_agents:
            r = results[str(n)][kind]
            r.update(timed[n])
            r["ms_per_gflop_cpu"] = 1e3 * r["cpu_s_median"] / r["gflop"]
            r["gflops_cpu"] = r["gflop"] / r["cpu_s_median"]
        print(f"timed {kind}")
    for n in args.n_agents:  # kernel time spent in page faults of fresh (mmap'd) allocations
        fn, before = kinds(n, batches[n])["update"], resource.getrusage(resource.RUSAGE_SELF)
        fn()
        fn()
        after = resource.getrusage(resource.RUSAGE_SELF)
        results[str(n)]["update"]["minor_page_faults"] = (after.ru_minflt - before.ru_minflt) / 2
        results[str(n)]["update"]["sys_s"] = (after.ru_stime - before.ru_stime) / 2
    tiny = {n: kinds(n, small[n])["update"] for n in args.n_agents}
    overhead = C.time_interleaved(tiny, reps=max(10, 3 * args.reps), warmup=2)
    for n in args.n_agents:
        results[str(n)]["update_tiny_batch"] = {"batch_size": args.overhead_batch,
                                                "gflop": C.count_flops(tiny[n]) / 1e9, **overhead[n]}

    env = {}
    for r in range(args.env_repeats):
        for n in (args.env_agents if r % 2 == 0 else args.env_agents[::-1]):
            s = env_steps(n, args.env_frames, seed=r)
            env.setdefault(str(n), {"cpu_s": [], "wall_s": []})
            env[str(n)]["cpu_s"].append(s["cpu_s"])
            env[str(n)]["wall_s"].append(s["wall_s"])
    env_out = {}
    for n, s in env.items():
        summ = C.summarize(s)
        env_out[n] = {**summ, "frames": args.env_frames,
                      "steps_per_s_cpu": args.env_frames / summ["cpu_s_median"],
                      "steps_per_s_wall": args.env_frames / summ["wall_s_median"],
                      "agent_steps_per_s_cpu": int(n) * args.env_frames / summ["cpu_s_median"]}

    # -- tables ----------------------------------------------------------------------------------
    n0 = str(args.n_agents[0])
    rows = []
    for n in args.n_agents:
        r = results[str(n)]
        rows.append([n, obs_dim_for(n)] + [
            f"{1e3 * r[k]['cpu_s_median']:.1f}" for k in ("actor_fwd", "critic_fwd", "loss_fwd", "update")
        ] + [f"{r['update']['gflop']:.2f}", f"{r['update']['ms_per_gflop_cpu']:.1f}",
             f"{r['update']['gflops_cpu']:.1f}",
             f"{r['update']['cpu_s_median'] / results[n0]['update']['cpu_s_median']:.1f}",
             f"{r['update']['gflop'] / results[n0]['update']['gflop']:.1f}",
             r["ops_per_update"], f"{1e3 * r['update_tiny_batch']['cpu_s_median']:.1f}",
             f"{100 * r['update']['sys_s'] / r['update']['cpu_s_median']:.0f}%"])
    print(f"\nbatch {args.batch_size}, hidden {args.hidden}, {args.n_heads} heads, {args.threads} thread(s), "
          f"CPU-time medians of {args.reps} interleaved reps (ms)")
    print(C.fmt_table(rows, ["N", "obs", "actor fwd", "critic fwd", "loss fwd", "update", "GFLOP/upd",
                             "ms/GFLOP", "GFLOP/s", f"time x N={n0}", f"FLOP x N={n0}", "ops/upd",
                             f"upd@B={args.overhead_batch}", "sys"]))
    env_rows = [[n, f"{e['steps_per_s_cpu']:.0f}", f"{e['steps_per_s_wall']:.0f}", f"{e['agent_steps_per_s_cpu']:.0f}"]
                for n, e in env_out.items()]
    if env_rows:
        print(f"\nsimple_spread env.rollout with random actions, {args.env_frames} joint steps, "
              f"median of {args.env_repeats}")
        print(C.fmt_table(env_rows, ["N", "joint steps/s (cpu)", "joint steps/s (wall)", "agent steps/s (cpu)"]))

    data = {
        "benchmark": "bench_scaling",
        "config": {"n_agents": args.n_agents, "batch_size": args.batch_size, "hidden": args.hidden,
                   "n_heads": args.n_heads, "obs_dim": {str(n): obs_dim_for(n) for n in args.n_agents},
                   "reps": args.reps, "overhead_batch": args.overhead_batch, "variant": "ac-head",
                   "num_qvalue_nets": 1},
        "machine": info,
        "timing_note": "cpu_s = process CPU time, wall_s = wall clock; medians over repetitions interleaved "
                       "across N; gflop from FlopCounterMode (matrix products, forward + backward)",
        "results": results,
        "env_steps": env_out,
    }
    C.write_result(args.out, data)
    print(f"\nwrote {args.out}")
    return data


if __name__ == "__main__":
    main()
