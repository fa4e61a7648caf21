"""Train an actor-attention variant on PettingZoo's simple_spread (MAAC's recipe, the package's defaults), in one file.

The whole recipe, top to bottom: the env, the policy and critic, ``MAACLoss`` with TD(0) targets,
soft target updates, a TorchRL ``Collector``, a replay buffer, TensorBoard, evaluation and a
checkpoint. Copy this file to change the recipe. ``actor-attn train`` trains with the same library
pieces and adds resume, periodic checkpoints and attention images at every evaluation::

    python examples/train_simple_spread.py --variant ac-head --episodes 10000 --seed 0
    tensorboard --logdir runs

The run folder ``runs/simple_spread__<variant>__<seed>__<time>/`` holds the TensorBoard events
(``tb/``, tags documented in ``torchrl_actor_attn.training.monitoring.SCALAR_TAGS``), ``best.pt``
and ``last.pt`` (``torchrl_actor_attn.load_policy`` and ``actor-attn eval`` read them)
and ``summary.json``.
"""

import argparse
import dataclasses
import json
import math
import random
import time
from functools import partial
from pathlib import Path

import numpy as np
import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import SoftUpdate, ValueEstimators
from tqdm.auto import tqdm

from torchrl_actor_attn import (
    MAACLoss,
    evaluate,
    get_variant,
    make_critic,
    make_policy,
    make_simple_spread_env,
)
from torchrl_actor_attn.checkpoint import atomic_write_text, save_checkpoint
from torchrl_actor_attn.training import (
    MAACUpdater,
    RewardNormalizer,
    TensorboardLogger,
    TrainConfig,
    TrainingMonitor,
    resolve_precision,
)
from torchrl_actor_attn.training.config import default_run_dir

# The package's learning recipe: every default is read from TrainConfig (MAAC's sizes and schedule,
# 12 envs and batch 256; a learned alpha from 0.1 towards entropy 1.2 with the exact-expectation
# actor loss). Settings
# not exposed as flags are used as TrainConfig.<name> below; edit those lines to change them.


@dataclasses.dataclass
class Args:
    """The flags; names and --help texts are TrainConfig's, so the checkpoint's config is one too."""

    variant: str = TrainConfig.variant
    seed: int = TrainConfig.seed
    episodes: int = TrainConfig.episodes
    num_envs: int = TrainConfig.num_envs
    n_agents: int = TrainConfig.n_agents
    max_cycles: int = TrainConfig.max_cycles
    hidden: int = TrainConfig.hidden
    buffer_size: int = TrainConfig.buffer_size
    batch_size: int = TrainConfig.batch_size
    steps_per_update: int = TrainConfig.steps_per_update
    updates_per_round: int = TrainConfig.updates_per_round
    lr_actor: float = TrainConfig.lr_actor
    lr_critic: float = TrainConfig.lr_critic
    gamma: float = TrainConfig.gamma
    tau: float = TrainConfig.tau
    alpha: float = TrainConfig.alpha
    learn_alpha: bool = TrainConfig.learn_alpha
    target_entropy: float = TrainConfig.target_entropy
    actor_loss_form: str = TrainConfig.actor_loss_form
    precision: str = TrainConfig.precision
    eval_every: int = TrainConfig.eval_every
    eval_episodes: int = TrainConfig.eval_episodes
    log_every: int = TrainConfig.log_every
    threads: int = TrainConfig.threads
    progress: bool = TrainConfig.progress
    run_dir: str | None = TrainConfig.run_dir


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(Args):
        doc = TrainConfig.__dataclass_fields__[f.name].metadata["help"]
        flag = "--" + f.name.replace("_", "-")
        if f.type is bool:  # --learn-alpha / --no-learn-alpha
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default, help=doc)
        else:
            kind = f.type if isinstance(f.type, type) else str  # `str | None` -> str
            parser.add_argument(flag, type=kind, default=f.default, help=f"{doc} (default: {f.default})")
    args = Args(**vars(parser.parse_args(argv)))
    try:  # the package's own checks: a bad value gets the message `actor-attn train` gives, exit code 2
        TrainConfig(**dataclasses.asdict(args)).validate()
    except ValueError as err:
        parser.error(str(err))
    return args


def make_env(args: Args, seed: int | None = None):
    """simple_spread behind TorchRL's PettingZooWrapper (``num_envs`` > 1: stepped as one batch).

    A module-level function (picklable), so that a multi-process collector can use it too.
    """
    env = make_simple_spread_env(
        n_agents=args.n_agents, max_cycles=args.max_cycles, local_ratio=TrainConfig.local_ratio, seed=seed,
        num_envs=args.num_envs if args.num_envs > 1 else None,
    )
    # RewardSum keeps each episode's running return, read at the episode's last step for the curves.
    return TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[(env.group, "episode_reward")],
                                         reset_keys=[(env.group, "_reset")]))


def main(args: Args) -> dict:
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    random.seed(args.seed)
    # "auto" means bfloat16 only where the hardware has bfloat16 matrix units; saved resolved.
    args = dataclasses.replace(args, precision=resolve_precision(args.precision))
    config = TrainConfig(**dataclasses.asdict(args))  # the full recipe, saved with every checkpoint
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(config)
    config.run_dir = str(run_dir)

    # -- env and models ----------------------------------------------------------------------------
    env = make_env(args, seed=args.seed)
    group = env.group  # "agent"; every key comes from the env, none is hard-coded
    policy = make_policy(env, args.variant, hidden=args.hidden)  # also writes (group, "actor_attention")
    critic = make_critic(env, args.variant, hidden=args.hidden, n_heads=TrainConfig.n_heads)

    # -- loss, target network, optimisers ----------------------------------------------------------
    loss = MAACLoss(
        policy, critic, num_qvalue_nets=TrainConfig.num_qvalue_nets, alpha_init=args.alpha,
        fixed_alpha=not args.learn_alpha, target_entropy=args.target_entropy, actor_loss_form=args.actor_loss_form,
    )
    # Episodes end by truncation, and TD(0) bootstraps through it (only `terminated` stops it).
    loss.make_value_estimator(ValueEstimators.TD0, gamma=args.gamma)
    target_updater = SoftUpdate(loss, tau=args.tau)  # MAAC: after every gradient step
    # MAAC standardises sampled rewards with the mean/std of every reward stored so far.
    reward_norm = RewardNormalizer(args.n_agents)
    # One gradient step: normalise the batch's rewards, backward, clip (critic 10 * N, actor per
    # agent), Adam steps, soft update. The same piece `actor-attn train` uses.
    updater = MAACUpdater(
        loss, target_updater, n_agents=args.n_agents, lr_actor=args.lr_actor, lr_critic=args.lr_critic,
        critic_weight_decay=TrainConfig.critic_weight_decay,
        lr_alpha=TrainConfig.lr_alpha if args.learn_alpha else None,  # None: alpha stays fixed
        actor_grad_clip=TrainConfig.actor_grad_clip, critic_grad_clip=TrainConfig.critic_grad_clip,
        reward_norm=reward_norm if TrainConfig.normalize_rewards else None, precision=args.precision,
    )

    # -- data: collector and replay buffer ---------------------------------------------------------
    # E envs in lockstep end E episodes together: the budget rounds up to a multiple of E, and a
    # round collects steps_per_update joint steps rounded to a multiple of E.
    budget = -(-args.episodes // args.num_envs) * args.num_envs
    frames_per_batch = max(1, round(args.steps_per_update / args.num_envs)) * args.num_envs
    total_frames = -(-budget * args.max_cycles // frames_per_batch) * frames_per_batch
    collector = Collector(
        partial(make_env, args, args.seed), policy, frames_per_batch=frames_per_batch,
        total_frames=total_frames, exploration_type=ExplorationType.RANDOM,  # sample actions while training
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(args.buffer_size), batch_size=args.batch_size)
    # Store only what the loss reads (the collector's output also holds logits, attention, ...).
    keys = [(group, "observation"), (group, "action"), ("next", group, "observation"),
            ("next", group, "reward"), ("next", group, "done"), ("next", group, "terminated")]

    # -- logging and evaluation --------------------------------------------------------------------
    logger = TensorboardLogger(exp_name="tb", log_dir=str(run_dir))
    logger.log_hparams(config.hparams())
    monitor = TrainingMonitor(logger, group)  # writes the documented tags; steps are training episodes
    eval_env = make_simple_spread_env(
        n_agents=args.n_agents, max_cycles=args.max_cycles, local_ratio=TrainConfig.local_ratio
    )
    best, last_eval, evaluated_at = -math.inf, None, None

    def checkpoint(name: str, counters: dict) -> None:
        # `load_policy` reads "config" and "policy"; the rest is what resuming would need.
        save_checkpoint(run_dir / name, {
            "config": config.to_dict(), "policy": policy.state_dict(), "loss": loss.state_dict(),
            **updater.state_dict(), "reward_norm": reward_norm.state_dict(), "counters": counters,
        })

    def evaluate_and_keep_best(counters: dict):
        nonlocal best, evaluated_at
        evaluated_at = counters["episodes"]
        # deterministic policy on seeded episodes eval_seed, eval_seed + 1, ...
        result = evaluate(policy, env=eval_env, episodes=args.eval_episodes, seed=TrainConfig.eval_seed)
        monitor.log_eval(result, counters["episodes"])
        if result.paper_mean_reward > best:  # the paper keeps the best checkpoint
            best = result.paper_mean_reward
            checkpoint("best.pt", counters)
        return result

    # -- MAAC's schedule: collect steps_per_update steps, then updates_per_round gradient steps ------
    episodes = frames = updates = 0
    losses, finished = None, []
    next_log, next_eval = args.log_every, args.eval_every or math.inf
    start = time.perf_counter()
    bar = tqdm(total=budget, unit="ep", disable=not args.progress, dynamic_ncols=True)
    for data in collector:
        buffer.extend(data.reshape(-1).select(*keys))
        reward_norm.update(data["next", group, "reward"])
        done = data["next", "done"].squeeze(-1)
        finished.append(data["next", group, "episode_reward"][done][..., 0])  # [episodes, agents]
        frames += data.numel()
        episodes += int(done.sum())
        bar.update(int(done.sum()))

        if len(buffer) >= args.batch_size:
            for _ in range(args.updates_per_round):
                losses = updater.step(buffer.sample())
                updates += 1
            collector.update_policy_weights_()  # shared weights here; worker processes need the push

        counters = {"episodes": episodes, "frames": frames, "updates": updates}
        if episodes >= next_log and losses is not None:
            returns, elapsed = torch.cat(finished), time.perf_counter() - start
            finished.clear()
            monitor.log_losses(losses, episodes)
            monitor.log_train(returns, args.max_cycles, TrainConfig.local_ratio, episodes,
                              frames_per_s=frames / elapsed, updates_per_s=updates / elapsed)
            bar.set_postfix(episode_return=f"{returns.mean().item():.2f}")
            next_log = (episodes // args.log_every + 1) * args.log_every
        if episodes >= next_eval:
            last_eval = evaluate_and_keep_best(counters)
            next_eval = (episodes // args.eval_every + 1) * args.eval_every
        if episodes >= budget:
            break
    collector.shutdown()
    bar.close()

    # -- final evaluation, attention picture, checkpoint -------------------------------------------
    if args.eval_every and evaluated_at != episodes:
        last_eval = evaluate_and_keep_best(counters)
    if get_variant(args.variant).actor_head:  # whom each agent looks at: explain/actor_attention, explain/scene
        monitor.log_attention_image(policy, eval_env, TrainConfig.eval_seed, episodes)
    checkpoint("last.pt", counters)
    logger.experiment.close()
    summary = {"run_dir": str(run_dir), **counters, "wall_clock_s": time.perf_counter() - start,
               "best_eval_paper_mean_reward": best if last_eval else None,
               "last_eval_paper_mean_reward": last_eval.paper_mean_reward if last_eval else None}
    atomic_write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


if __name__ == "__main__":  # a multi-process collector spawns workers that re-import this file
    print(json.dumps(main(parse_args()), indent=2))
