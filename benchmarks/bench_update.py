"""Throughput of one full MAAC update: this package vs a per-agent-loop port of MAAC vs TorchRL's stock SAC.

One *update* = loss forward (critic target with sampled next actions, critic loss, actor loss with
fresh actions) + one backward + gradient clipping + Adam steps + soft target update, on a synthetic
replay batch (default: batch 1024, N = 3 agents, hidden 128, 4 critic heads, the ``ac-head`` variant).

Contenders, timed interleaved in one process (see ``_common.py``):

* ``package``: :meth:`torchrl_actor_attn.training.Trainer.update` (MAACLoss + Adam + SoftUpdate).
* ``maac_loop``: the same networks and loss written agent by agent in the style of the original MAAC
  code (``_maac_loop_reference.py``), started from the same weights. ``--check`` (on by default)
  first verifies on a small batch that it computes the same logits, Q-values, losses and updated
  parameters as the package when both draw the same actions.
* ``package_bf16`` / ``maac_loop_bf16``: the same two with ``precision="bfloat16"`` (CPU autocast:
  bfloat16 matrix products, float32 weights, losses and optimiser); ``--no-bf16`` skips them.
* ``package_bf16_fallback_kernels``: only on a CPU without bfloat16 hardware, where ``package_bf16``
  computes its products in float32 (``training/bfloat16.py``): the same update with autocast's own
  bfloat16 fallback kernels, the cost that avoids.
* ``package_bf16_torchrl_softupdate``: ``package_bf16`` with TorchRL's
  :class:`~torchrl.objectives.SoftUpdate` instead of the Trainer's ``FusedSoftUpdate`` (the same
  target parameters bit for bit), to price the fused target update.
* ``stock_sac_q2`` / ``stock_sac_q1``: TorchRL's :class:`~torchrl.objectives.DiscreteSACLoss` with
  :class:`~torchrl.modules.MultiAgentMLP` actor and centralised critic (hidden 128, depth 2,
  ``share_params=False``), 2 Q-nets (TorchRL's default) or 1; same optimiser, clipping and target update.

It also counts the FLOPs of one update of each contender (``FlopCounterMode``: matrix products,
forward and backward) and measures, in the same run, single-thread fp32 matmul speed on a
1024x1024 @ 1024x1024 product and on every matrix-product shape the package's update runs.

Usage::

    python benchmarks/bench_update.py                 # writes results/bench_update.json
    python benchmarks/bench_update.py --reps 10 --out runs/u.json
    python benchmarks/bench_update.py --profile 20     # also print the top ops of the package update
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from pathlib import Path

import _common as C
import _maac_loop_reference as loop_ref
import torch
from torch.nn import functional as F

from torchrl_actor_attn.training.bfloat16 import bfloat16_gemms_in_float32

GROUP = "agent"
N_ACTIONS = 5


def obs_dim_for(n_agents: int) -> int:
    """simple_spread's observation width for N agents (and N landmarks): 4 + 2N + 2(N-1) + 2(N-1)."""
    return 4 + 2 * n_agents + 4 * (n_agents - 1)


def make_batch(batch_size: int, n_agents: int, obs_dim: int, n_actions: int = N_ACTIONS, seed: int = 0):
    """A replay-buffer-like transition batch in the PettingZoo wrapper's layout (random values)."""
    from tensordict import TensorDict

    g = torch.Generator().manual_seed(seed)
    b, n = batch_size, n_agents
    zeros = torch.zeros(b, n, 1, dtype=torch.bool)
    return TensorDict(
        {
            GROUP: {
                "observation": torch.randn(b, n, obs_dim, generator=g),
                "action": torch.randint(n_actions, (b, n), generator=g),
            },
            "next": {
                GROUP: {
                    "observation": torch.randn(b, n, obs_dim, generator=g),
                    "reward": torch.randn(b, n, 1, generator=g),
                    "done": zeros.clone(),
                    "terminated": zeros.clone(),
                    "truncated": zeros.clone(),
                },
                "done": torch.zeros(b, 1, dtype=torch.bool),
                "terminated": torch.zeros(b, 1, dtype=torch.bool),
            },
        },
        batch_size=[b],
    )


# -- contenders ------------------------------------------------------------------------------------


def build_package(n_agents: int, hidden: int, n_heads: int, batch_size: int, threads: int, seed: int = 0,
                  precision: str = "float32"):
    """A :class:`Trainer` (its update is the package contender); no env steps are taken.

    It uses MAAC's loss settings (fixed alpha 0.01, sampled actor loss), which the loop reference
    implements, rather than the package's defaults (learned alpha, expectation actor loss).
    """
    from torchrl_actor_attn.training import TrainConfig, Trainer

    cfg = TrainConfig(learn_alpha=False, alpha=0.01, actor_loss_form="sample", n_agents=n_agents, hidden=hidden, n_heads=n_heads, batch_size=batch_size,
                      num_envs=1, threads=threads, seed=seed, progress=False, eval_every=0, precision=precision,
                      run_dir=tempfile.mkdtemp(prefix="bench_update_"))
    return Trainer(cfg)


def package_nets(loss):
    from torchrl_actor_attn import ActorAttentionNet, AttentionCriticNet

    actor = next(m for m in loss.actor_network.modules() if isinstance(m, ActorAttentionNet))
    critic = next(m for m in loss.qvalue_network.modules() if isinstance(m, AttentionCriticNet))
    return actor, critic


def loop_from_package(trainer, *, targets: bool = False) -> loop_ref.LoopMAAC:
    """A :class:`LoopMAAC` holding the package loss's current (or target) weights."""
    loss, cfg = trainer.loss, trainer.config
    ref = loop_ref.LoopMAAC(cfg.n_agents, obs_dim_for(cfg.n_agents), N_ACTIONS, hidden=cfg.hidden,
                            n_heads=cfg.n_heads, lr=cfg.lr_actor, critic_weight_decay=cfg.critic_weight_decay,
                            tau=cfg.tau, gamma=cfg.gamma, alpha=cfg.alpha, actor_clip=cfg.actor_grad_clip)
    actor_params = loss.target_actor_network_params if targets else loss.actor_network_params
    critic_params = (loss.target_qvalue_network_params if targets else loss.qvalue_network_params)[0]
    actor, critic = package_nets(loss)
    with actor_params.to_module(loss.actor_network), critic_params.to_module(loss.qvalue_network):
        loop_ref.load_from_package(ref, actor, critic)
    return ref


def build_stock(n_agents: int, obs_dim: int, hidden: int, num_qvalue_nets: int, cfg):
    """TorchRL's DiscreteSACLoss with MultiAgentMLP actor/critic, and its update function."""
    from tensordict.nn import TensorDictModule
    from torch import nn
    from torchrl.modules import MultiAgentMLP, ProbabilisticActor
    from torchrl.objectives import DiscreteSACLoss, SoftUpdate, ValueEstimators

    def mlp(centralized):
        return MultiAgentMLP(n_agent_inputs=obs_dim, n_agent_outputs=N_ACTIONS, n_agents=n_agents,
                             centralized=centralized, share_params=False, depth=2, num_cells=hidden,
                             activation_class=nn.LeakyReLU)

    actor = ProbabilisticActor(
        TensorDictModule(mlp(False), in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "logits")]),
        in_keys={"logits": (GROUP, "logits")}, out_keys=[(GROUP, "action")],
        distribution_class=torch.distributions.Categorical, return_log_prob=True,
        log_prob_key=(GROUP, "action_log_prob"),
    )
    critic = TensorDictModule(mlp(True), in_keys=[(GROUP, "observation")], out_keys=[(GROUP, "action_value")])
    loss = DiscreteSACLoss(actor, critic, num_actions=N_ACTIONS, action_space="categorical",
                           num_qvalue_nets=num_qvalue_nets, fixed_alpha=True, alpha_init=cfg.alpha)
    loss.set_keys(action=(GROUP, "action"), action_value=(GROUP, "action_value"), reward=(GROUP, "reward"),
                  done=(GROUP, "done"), terminated=(GROUP, "terminated"))
    loss.make_value_estimator(ValueEstimators.TD0, gamma=cfg.gamma)
    updater = SoftUpdate(loss, tau=cfg.tau)
    critic_params = list(loss.qvalue_network_params.values(True, True))
    actor_params = list(loss.actor_network_params.values(True, True))
    critic_optim = torch.optim.Adam(critic_params, lr=cfg.lr_critic, weight_decay=cfg.critic_weight_decay)
    actor_optim = torch.optim.Adam(actor_params, lr=cfg.lr_actor)

    def update(batch):
        out = loss(batch)
        critic_optim.zero_grad(set_to_none=True)
        actor_optim.zero_grad(set_to_none=True)
        (out["loss_qvalue"] + out["loss_actor"]).backward()
        torch.nn.utils.clip_grad_norm_(critic_params, 10.0 * n_agents)
        torch.nn.utils.clip_grad_norm_(actor_params, cfg.actor_grad_clip)
        critic_optim.step()
        actor_optim.step()
        updater.step()
        return out

    return update


# -- same-computation check ----------------------------------------------------------------------


def check_same_computation(n_agents: int, hidden: int, n_heads: int, threads: int, batch_size: int = 64) -> dict:
    """Package vs loop reference from the same weights with the same sampled actions.

    Compares logits, Q-values, both losses and every online and target parameter after one full
    update. Returns the largest absolute differences; raises if any exceeds its tolerance.
    """
    trainer = build_package(n_agents, hidden, n_heads, batch_size, threads, seed=1)
    ref = loop_from_package(trainer)
    batch = make_batch(batch_size, n_agents, obs_dim_for(n_agents), seed=1)
    obs, acs, rews, next_obs, term = loop_ref.split_batch(batch)
    diffs = {}
    actor, critic = package_nets(trainer.loss)
    with torch.no_grad(), trainer.loss.actor_network_params.to_module(trainer.loss.actor_network), \
            trainer.loss.qvalue_network_params[0].to_module(trainer.loss.qvalue_network):
        logits, _ = actor(batch.get((GROUP, "observation")))
        q, _, _ = critic(batch.get((GROUP, "observation")), batch.get((GROUP, "action")))
        ref_logits = torch.stack([pi(i, obs)[0] for i, pi in enumerate(ref.policies)], 1)
        ref_q = torch.stack([r[0] for r in ref.critic(obs, acs)], 1)
    diffs["logits"] = (logits - ref_logits).abs().max().item()
    diffs["q_values"] = (q - ref_q).abs().max().item()

    # Record the package's sampled actions (next actions first, then fresh ones), replay them in the loop.
    recorded, original = [], torch.distributions.Categorical.sample

    def recording(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        recorded.append(out.clone())
        return out

    torch.distributions.Categorical.sample = recording
    try:
        out = trainer.update(batch.clone())
    finally:
        torch.distributions.Categorical.sample = original
    if len(recorded) != 2:
        raise RuntimeError(f"expected the package update to sample twice, got {len(recorded)}")
    queue = [recorded[k][:, i] for k in range(2) for i in range(n_agents)]

    def replay(logits):
        log_probs = F.log_softmax(logits, dim=1)
        action = queue.pop(0)
        return action, log_probs.gather(1, action.unsqueeze(1)), log_probs

    sample, loop_ref._sample = loop_ref._sample, replay
    try:
        q_loss, pol_losses = ref.update(obs, acs, rews, next_obs, term)
    finally:
        loop_ref._sample = sample
    diffs["loss_qvalue"] = abs(out["loss_qvalue"].item() - q_loss.item())
    diffs["loss_actor"] = abs(out["loss_actor"].item() - sum(pol_losses).item())
    for kind, targets in (("online", False), ("target", True)):
        after = loop_from_package(trainer, targets=targets)
        pairs = [(ref.critic, after.critic)] + list(zip(ref.policies, after.policies))
        if targets:
            pairs = [(ref.target_critic, after.critic)] + list(zip(ref.target_policies, after.policies))
        diffs[f"params_after_update_{kind}"] = max(
            (a - b).abs().max().item() for m1, m2 in pairs for a, b in zip(m1.parameters(), m2.parameters())
        )
    tol = {"logits": 1e-5, "q_values": 1e-5, "loss_qvalue": 1e-4, "loss_actor": 1e-5,
           "params_after_update_online": 1e-5, "params_after_update_target": 1e-6}
    bad = {k: v for k, v in diffs.items() if not v <= tol[k]}
    if bad:
        raise AssertionError(f"the loop reference does not compute what the package computes: {bad}")
    return {"batch_size": batch_size, "max_abs_diff": diffs, "tolerance": tol, "passed": True}


# -- main ------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch-size", type=int, default=1024)
    p.add_argument("--n-agents", type=int, default=3)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--n-heads", type=int, default=4)
    p.add_argument("--reps", type=int, default=30, help="timed updates per contender (interleaved)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--no-check", dest="check", action="store_false", help="skip the same-computation check")
    p.add_argument("--no-stock", dest="stock", action="store_false", help="skip TorchRL's stock DiscreteSACLoss")
    p.add_argument("--no-bf16", dest="bf16", action="store_false",
                   help="skip the bfloat16-autocast contenders (package_bf16, maac_loop_bf16)")
    p.add_argument("--profile", type=int, default=0, metavar="K",
                   help="profile K package updates (torch.profiler, record_shapes) and print the top ops")
    p.add_argument("--sweep", nargs="*", default=["3:64", "3:256", "6:256", "6:1024", "10:1024"], metavar="N:B",
                   help="also time package vs maac_loop for these (n_agents:batch) pairs ('--sweep' alone: none)")
    p.add_argument("--out", type=Path, default=C.ROOT / "results" / "bench_update.json")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    info = C.machine_info(args.threads, __file__, argv)
    n, obs_dim = args.n_agents, obs_dim_for(args.n_agents)

    check = check_same_computation(n, args.hidden, args.n_heads, args.threads) if args.check else None
    if check:
        print("same-computation check passed:", {k: f"{v:.1e}" for k, v in check["max_abs_diff"].items()})

    trainer = build_package(n, args.hidden, args.n_heads, args.batch_size, args.threads)
    torch.set_num_threads(args.threads)
    ref = loop_from_package(trainer)
    batch = make_batch(args.batch_size, n, obs_dim)
    ref_batch = loop_ref.split_batch(batch)
    contenders = {
        "package": lambda: trainer.update(batch),
        "maac_loop": lambda: ref.update(*ref_batch),
    }
    if args.bf16:
        # The same two updates with bfloat16 matrix products (CPU autocast; AMX where the CPU has it).
        trainer_bf16 = build_package(n, args.hidden, args.n_heads, args.batch_size, args.threads, precision="bfloat16")
        ref_bf16 = loop_from_package(trainer_bf16)
        # Without bfloat16 hardware the package computes the products in float32 (training/bfloat16.py);
        # the loop gets the same products, and autocast's own fallback kernels are priced beside them.
        in_float32 = trainer_bf16.maac_updater.bfloat16_gemms_in_float32
        products = bfloat16_gemms_in_float32 if in_float32 else contextlib.nullcontext

        def loop_bf16():
            with products(), torch.autocast("cpu", dtype=torch.bfloat16):
                return ref_bf16.update(*ref_batch)

        contenders["package_bf16"] = lambda: trainer_bf16.update(batch)
        contenders["maac_loop_bf16"] = loop_bf16
        if in_float32:
            trainer_fallback = build_package(n, args.hidden, args.n_heads, args.batch_size, args.threads,
                                             precision="bfloat16")
            trainer_fallback.maac_updater.bfloat16_gemms_in_float32 = False
            contenders["package_bf16_fallback_kernels"] = lambda: trainer_fallback.update(batch)
        # The same bf16 update with TorchRL's own SoftUpdate in place of FusedSoftUpdate (bit-identical).
        from torchrl.objectives import SoftUpdate

        trainer_su = build_package(n, args.hidden, args.n_heads, args.batch_size, args.threads, precision="bfloat16")
        trainer_su.maac_updater.target_updater = SoftUpdate(trainer_su.loss, tau=trainer_su.config.tau)
        contenders["package_bf16_torchrl_softupdate"] = lambda: trainer_su.update(batch)
    if args.stock:
        for k in (2, 1):
            update = build_stock(n, obs_dim, args.hidden, k, trainer.config)
            contenders[f"stock_sac_q{k}"] = lambda update=update: update(batch)

    flops = {name: C.count_flops(fn) for name, fn in contenders.items()}
    recorder = C.MatmulRecorder()
    with recorder:
        trainer.update(batch)
    timed = C.time_interleaved(contenders, reps=args.reps, warmup=3)

    # Matmul speed on this machine, same run: 1024^3 and every shape of the package's update.
    shapes = [("mm", (1024, 1024), (1024, 1024))] + sorted(recorder.calls)
    peak = C.matmul_peak(shapes, reps=max(5, args.reps // 2))
    big = peak.pop(f"mm {[1024, 1024]} x {[1024, 1024]}")
    big_bf16 = C.matmul_peak(shapes[:1], reps=max(5, args.reps // 2), dtype=torch.bfloat16)
    big_bf16 = next(iter(big_bf16.values()))
    ideal_s = sum(count * peak[f"{op} {list(a)} x {list(b)}"]["s"] for (op, a, b), count in recorder.calls.items())
    shape_flops = sum(count * C.matmul_flops(a, b) for (_, a, b), count in recorder.calls.items())

    base = timed["package"]
    rows, results = [], {}
    for name, t in timed.items():
        r = {
            **t,
            "gflop_per_update": flops[name] / 1e9,
            "achieved_gflops_cpu": flops[name] / t["cpu_s_median"] / 1e9,
            "time_vs_package_cpu": t["cpu_s_median"] / base["cpu_s_median"],
            "time_vs_package_wall": t["wall_s_median"] / base["wall_s_median"],
        }
        results[name] = r
        rows.append([name, f"{1e3 * t['cpu_s_median']:.1f}", f"{1e3 * t['cpu_s_min']:.1f}",
                     f"{1e3 * t['wall_s_median']:.1f}", f"{r['time_vs_package_cpu']:.2f}",
                     f"{r['time_vs_package_wall']:.2f}", f"{r['gflop_per_update']:.2f}", f"{r['achieved_gflops_cpu']:.1f}"])
    print(f"\nOne full update, batch {args.batch_size}, N={n}, hidden {args.hidden}, {args.n_heads} heads, "
          f"{args.threads} thread(s), {args.reps} interleaved reps (medians)")
    print(C.fmt_table(rows, ["contender", "cpu ms", "cpu min", "wall ms", "x package (cpu)",
                             "x package (wall)", "GFLOP", "GFLOP/s"]))
    pkg_gflops = results["package"]["achieved_gflops_cpu"]
    roofline = {
        "matmul_1024_gflops": big["gflops"],
        "matmul_1024_bf16_gflops": big_bf16["gflops"],
        "package_matmul_shapes": {k: v for k, v in peak.items()},
        "package_matmul_calls": {f"{op} {list(a)} x {list(b)}": c for (op, a, b), c in sorted(recorder.calls.items())},
        "package_matmul_flops_recorded": shape_flops,
        "package_matmul_time_at_isolated_speed_s": ideal_s,
        "package_shape_weighted_peak_gflops": shape_flops / ideal_s / 1e9,
        "package_fraction_of_update_time_that_matmuls_need": ideal_s / base["cpu_s_median"],
        "package_achieved_vs_1024_peak": pkg_gflops / big["gflops"],
    }
    print(f"\nsingle-thread fp32 matmul 1024x1024 @ 1024x1024: {big['gflops']:.1f} GFLOP/s; the package update's "
          f"{sum(recorder.calls.values())} matmuls at their isolated speed: {shape_flops / ideal_s / 1e9:.1f} GFLOP/s, "
          f"{1e3 * ideal_s:.1f} ms = {100 * ideal_s / base['cpu_s_median']:.0f}% of the update's "
          f"{1e3 * base['cpu_s_median']:.1f} ms")
    print(f"single-thread bfloat16 matmul 1024x1024 @ 1024x1024: {big_bf16['gflops']:.1f} GFLOP/s")
    if args.bf16:
        print(f"bfloat16 autocast: package_bf16 is {results['maac_loop']['cpu_s_median'] / results['package_bf16']['cpu_s_median']:.2f}x "
              f"faster than maac_loop (float32) and {results['maac_loop_bf16']['cpu_s_median'] / results['package_bf16']['cpu_s_median']:.2f}x "
              f"faster than maac_loop_bf16 (cpu time)")
    print(f"package update achieves {pkg_gflops:.1f} GFLOP/s = {100 * pkg_gflops / big['gflops']:.0f}% of the 1024^3 "
          f"matmul rate; the package is {results['maac_loop']['time_vs_package_cpu']:.2f}x faster than maac_loop "
          f"(cpu time), {results['maac_loop']['time_vs_package_wall']:.2f}x (wall)")

    sweep = {}
    if args.sweep:
        rows = []
        for spec in args.sweep:
            sn, sb = (int(x) for x in spec.split(":"))
            s_trainer = build_package(sn, args.hidden, args.n_heads, sb, args.threads)
            s_ref = loop_from_package(s_trainer)
            s_batch = make_batch(sb, sn, obs_dim_for(sn), seed=sn)
            s_ref_batch = loop_ref.split_batch(s_batch)
            t = C.time_interleaved({"package": lambda tr=s_trainer, b=s_batch: tr.update(b),
                                    "maac_loop": lambda ref=s_ref, rb=s_ref_batch: ref.update(*rb)},
                                   reps=max(6, args.reps // 2), warmup=2)
            ratio_cpu = t["maac_loop"]["cpu_s_median"] / t["package"]["cpu_s_median"]
            ratio_wall = t["maac_loop"]["wall_s_median"] / t["package"]["wall_s_median"]
            sweep[spec] = {"n_agents": sn, "batch_size": sb, **{k: v for k, v in t.items()},
                           "loop_over_package_cpu": ratio_cpu, "loop_over_package_wall": ratio_wall}
            rows.append([sn, sb, f"{1e3 * t['package']['cpu_s_median']:.1f}", f"{1e3 * t['maac_loop']['cpu_s_median']:.1f}",
                         f"{ratio_cpu:.2f}", f"{ratio_wall:.2f}"])
        print("\npackage vs maac_loop over (N, batch): update CPU-time medians (ms)")
        print(C.fmt_table(rows, ["N", "batch", "package", "maac_loop", "loop/package (cpu)", "loop/package (wall)"]))

    if args.profile:
        from torch.profiler import ProfilerActivity, profile

        with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
            for _ in range(args.profile):
                trainer.update(batch)
        print(prof.key_averages(group_by_input_shape=True).table(
            sort_by="self_cpu_time_total", row_limit=30, max_name_column_width=32, max_shapes_column_width=70))

    data = {
        "benchmark": "bench_update",
        "config": {"batch_size": args.batch_size, "n_agents": n, "obs_dim": obs_dim, "n_actions": N_ACTIONS,
                   "hidden": args.hidden, "n_heads": args.n_heads, "variant": trainer.config.variant,
                   "num_qvalue_nets_package": trainer.config.num_qvalue_nets, "reps": args.reps},
        "machine": info,
        "timing_note": "cpu_s = process CPU time (excludes time other processes hold the core), wall_s = wall "
                       "clock; medians over interleaved repetitions; ratios within this run",
        "check": check,
        "results": results,
        "matmul": roofline,
        "sweep_package_vs_loop": sweep,
    }
    C.write_result(args.out, data)
    print(f"\nwrote {args.out}")
    return data


if __name__ == "__main__":
    main()
