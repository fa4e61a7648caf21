"""Training on simple_spread with MAAC's schedule: collector, replay buffer, MAAC loss, TensorBoard, checkpoints."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import SoftUpdate, ValueEstimators

from .actor import make_policy
from .checkpoint import CheckpointError, atomic_write_text, load_checkpoint, save_checkpoint
from .critic import make_critic
from .env import make_simple_spread_env
from .loss import MAACLoss
from .variants import VARIANTS, get_variant

TASK = "simple_spread"


_PRECISIONS = {"float32": None, "bfloat16": torch.bfloat16}  # -> autocast dtype (None: no autocast)


def _f(default, help: str):
    """A config field with its one-line documentation (shown by ``actor-attn train --help``)."""
    return field(default=default, metadata={"help": help})


@dataclass
class TrainConfig:
    """Every setting of a training run. One line of doc per field.

    MAAC's schedule and sizes (DESIGN §3), except the entropy settings: MAAC's fixed alpha = 0.01
    with the sampled actor loss collapsed the policy entropy within ~200 episodes and did not
    learn in the first 1,000 (results/learning/early_recipe_check.json); a learned alpha from 0.1
    towards entropy 1.2 with the exact-expectation actor loss did, and is the default.
    ``--learn-alpha false --alpha 0.01 --actor-loss-form sample`` is MAAC's exact setting.
    """

    variant: str = _f("ac-head", "model variant: ac-head, c-head, a-head, no-head, mlp-share, head-share, mlp-head-share")
    seed: int = _f(0, "seed of torch, numpy, python and the envs")
    episodes: int = _f(100_000, "training budget in episodes (the paper: 100,000)")
    n_agents: int = _f(3, "agents (and landmarks) in simple_spread")
    max_cycles: int = _f(25, "steps per episode")
    local_ratio: float = _f(0.5, "weight of the local (collision) reward in mpe2's reward")
    hidden: int = _f(128, "hidden width of actor and critic")
    n_heads: int = _f(4, "critic attention heads")
    buffer_size: int = _f(1_000_000, "replay buffer capacity in joint steps")
    batch_size: int = _f(1024, "transitions per gradient step")
    steps_per_update: int = _f(100, "joint env steps collected between update rounds")
    updates_per_round: int = _f(4, "gradient steps per update round")
    lr_actor: float = _f(1e-3, "Adam learning rate of the actor")
    lr_critic: float = _f(1e-3, "Adam learning rate of the critic")
    critic_weight_decay: float = _f(1e-3, "Adam weight decay of the critic")
    tau: float = _f(1e-3, "soft target update rate, after every gradient step")
    gamma: float = _f(0.99, "discount")
    alpha: float = _f(0.1, "entropy coefficient; the initial value when learned (MAAC: fixed 1 / reward_scale = 0.01)")
    learn_alpha: bool = _f(True, "learn alpha towards target_entropy (MAAC: false, fixed alpha)")
    target_entropy: float = _f(1.2, "target policy entropy (nats) when alpha is learned (log 5 = 1.61 is uniform)")
    lr_alpha: float = _f(1e-3, "Adam learning rate of log(alpha) when learned")
    num_qvalue_nets: int = _f(1, "1 (MAAC) or 2 (clipped double Q)")
    actor_loss_form: str = _f("expectation", "'expectation' (exact discrete-SAC expectation) or 'sample' (MAAC)")
    critic_grad_clip: float | None = _f(None, "critic grad-norm clip (None: MAAC's 10 * n_agents)")
    actor_grad_clip: float = _f(0.5, "actor grad-norm clip, per agent (MAAC)")
    normalize_rewards: bool = _f(True, "standardise rewards by the running mean/std of all stored rewards (MAAC)")
    eval_every: int = _f(1000, "evaluate every this many training episodes (0: never)")
    eval_episodes: int = _f(20, "episodes per evaluation")
    eval_seed: int = _f(1_000_000, "first seed of the evaluation episodes")
    image_every: int = _f(5, "log an actor-attention image every this many evaluations (0: never)")
    checkpoint_every: int = _f(1000, "write last.pt every this many episodes")
    log_every: int = _f(100, "log training scalars every this many episodes")
    threads: int = _f(1, "torch intra-op threads")
    num_envs: int = _f(1, "envs stepped as one batch by the collector (MAAC: 12 rollout threads); the "
                          "episode budget is rounded up to a multiple of it")
    precision: str = _f("float32", "arithmetic of the gradient updates: 'float32', or 'bfloat16' (autocast: "
                                   "bfloat16 matrix products, float32 weights, optimiser and losses)")
    run_dir: str | None = _f(None, "run folder (default runs/<task>__<variant>__<seed>__<time>)")
    progress: bool = _f(True, "show a tqdm progress bar")

    def validate(self) -> TrainConfig:
        """Raise ``ValueError`` on impossible settings; called before anything is written."""
        if self.variant not in VARIANTS:
            raise ValueError(f"unknown variant {self.variant!r}; expected one of {', '.join(VARIANTS)}")
        ints = {
            "episodes": self.episodes, "n_agents": self.n_agents, "max_cycles": self.max_cycles,
            "hidden": self.hidden, "n_heads": self.n_heads, "buffer_size": self.buffer_size,
            "batch_size": self.batch_size, "steps_per_update": self.steps_per_update,
            "updates_per_round": self.updates_per_round, "eval_episodes": self.eval_episodes,
            "checkpoint_every": self.checkpoint_every, "log_every": self.log_every, "threads": self.threads,
            "num_envs": self.num_envs,
        }
        for name, value in ints.items():
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        for name in ("eval_every", "image_every", "seed", "eval_seed"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        if not 2 <= self.n_agents <= 10:
            raise ValueError(f"n_agents must be in [2, 10], got {self.n_agents}")
        if self.batch_size > self.buffer_size:
            raise ValueError(f"batch_size={self.batch_size} is larger than buffer_size={self.buffer_size}")
        if self.batch_size > self.episodes * self.max_cycles:
            raise ValueError(
                f"batch_size={self.batch_size} exceeds the whole budget of {self.episodes * self.max_cycles} "
                "joint steps: no update would ever run"
            )
        for name in ("lr_actor", "lr_critic", "tau", "alpha", "lr_alpha", "actor_grad_clip", "gamma",
                     "local_ratio", "critic_weight_decay", "target_entropy"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
                raise ValueError(f"{name} must be a finite number, got {value!r}")
        for name in ("lr_actor", "lr_critic", "tau", "alpha", "lr_alpha", "actor_grad_clip"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"{name} must be a positive number, got {value!r}")
        if self.tau > 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 <= self.local_ratio <= 1:
            raise ValueError(f"local_ratio must be in [0, 1], got {self.local_ratio}")
        if self.critic_weight_decay < 0:
            raise ValueError(f"critic_weight_decay must be >= 0, got {self.critic_weight_decay}")
        if self.critic_grad_clip is not None and not (
            isinstance(self.critic_grad_clip, (int, float)) and not isinstance(self.critic_grad_clip, bool)
            and math.isfinite(self.critic_grad_clip) and self.critic_grad_clip > 0
        ):
            raise ValueError(f"critic_grad_clip must be > 0 or None, got {self.critic_grad_clip}")
        if self.num_qvalue_nets not in (1, 2):
            raise ValueError(f"num_qvalue_nets must be 1 or 2, got {self.num_qvalue_nets}")
        if self.actor_loss_form not in ("sample", "expectation"):
            raise ValueError(f"actor_loss_form must be 'sample' or 'expectation', got {self.actor_loss_form!r}")
        for name in ("learn_alpha", "normalize_rewards", "progress"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.precision not in _PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(_PRECISIONS)}, got {self.precision!r}")
        if self.hidden % self.n_heads:
            raise ValueError(f"hidden={self.hidden} must be divisible by n_heads={self.n_heads}")
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class RewardNormalizer:
    """Running per-agent mean/std of every reward added to the buffer (MAAC standardises rewards
    with the buffer's statistics); applied to sampled batches, never to stored data."""

    def __init__(self, n_agents: int) -> None:
        self.count = 0
        self.sum = torch.zeros(n_agents, dtype=torch.float64)
        self.sum_sq = torch.zeros(n_agents, dtype=torch.float64)

    def update(self, reward: torch.Tensor) -> None:  # [*, N, 1]
        r = reward.reshape(-1, reward.shape[-2]).double()
        self.count += r.shape[0]
        self.sum += r.sum(0)
        self.sum_sq += (r**2).sum(0)

    def __call__(self, reward: torch.Tensor) -> torch.Tensor:
        if self.count < 2:
            return reward
        mean = self.sum / self.count
        std = (self.sum_sq / self.count - mean**2).clamp_min(1e-12).sqrt()
        return ((reward - mean.float().unsqueeze(-1)) / std.float().clamp_min(1e-6).unsqueeze(-1))

    def state_dict(self) -> dict[str, Any]:
        return {"count": self.count, "sum": self.sum, "sum_sq": self.sum_sq}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.count, self.sum, self.sum_sq = int(state["count"]), state["sum"], state["sum_sq"]


def clip_grad_norm_per_agent(params: list[torch.nn.Parameter], max_norm: float, n_agents: int) -> torch.Tensor:
    """Clip each agent's gradient norm separately (MAAC clips each agent's policy on its own).

    Parameters stacked per agent (``p.per_agent``, leading dim ``n_agents``) are clipped row by
    row; shared ones count towards every agent and are scaled by the smallest agent factor.
    Returns the per-agent norms before clipping.
    """
    sq = torch.zeros(n_agents)
    shared_sq = torch.zeros(())
    for p in params:
        if p.grad is None:
            continue
        if getattr(p, "per_agent", False):
            sq = sq + p.grad.pow(2).reshape(n_agents, -1).sum(-1)
        else:
            shared_sq = shared_sq + p.grad.pow(2).sum()
    norms = (sq + shared_sq).sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        if p.grad is None:
            continue
        if getattr(p, "per_agent", False):
            p.grad.mul_(coef.view(n_agents, *([1] * (p.grad.dim() - 1))))
        else:
            p.grad.mul_(coef.min())
    return norms


def default_run_dir(config: TrainConfig) -> Path:
    return Path("runs") / f"{TASK}__{config.variant}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"


def build_components(config: TrainConfig, env=None):
    """``(env, policy, critic, loss, target_updater)`` for a config; the pieces a user could build by hand."""
    env = env or make_simple_spread_env(
        n_agents=config.n_agents, max_cycles=config.max_cycles, local_ratio=config.local_ratio, seed=config.seed
    )
    policy = make_policy(env, config.variant, hidden=config.hidden)
    critic = make_critic(env, config.variant, hidden=config.hidden, n_heads=config.n_heads)
    loss = MAACLoss(
        policy,
        critic,
        num_qvalue_nets=config.num_qvalue_nets,
        alpha_init=config.alpha,
        fixed_alpha=not config.learn_alpha,
        target_entropy=config.target_entropy,
        actor_loss_form=config.actor_loss_form,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
    updater = SoftUpdate(loss, tau=config.tau)
    return env, policy, critic, loss, updater


class Trainer:
    """Runs (or resumes) one training run; :meth:`run` returns the final summary dict.

    Example:
        >>> import tempfile
        >>> cfg = TrainConfig(episodes=8, batch_size=64, eval_every=4, eval_episodes=1, hidden=16,
        ...                   progress=False, run_dir=tempfile.mkdtemp())
        >>> summary = Trainer(cfg).run()
        >>> summary["episodes"], summary["updates"] > 0
        (8, True)
    """

    def __init__(self, config: TrainConfig, *, resume: bool = False) -> None:
        self.config = config.validate()
        torch.set_num_threads(config.threads)
        self.run_dir = Path(config.run_dir) if config.run_dir else default_run_dir(config)
        self.resume = resume
        self._seed_everything(config.seed)
        self.env, self.policy, self.critic, self.loss, self.updater = build_components(config)
        self.group = self.env.group
        self.variant = get_variant(config.variant)
        critic_params = list(self.loss.qvalue_network_params.values(True, True))
        actor_params = list(self.loss.actor_network_params.values(True, True))
        self.critic_params, self.actor_params = critic_params, actor_params
        # fused: one kernel for all parameters instead of a Python loop of small ops per tensor.
        self.critic_optim = torch.optim.Adam(
            critic_params, lr=config.lr_critic, weight_decay=config.critic_weight_decay, fused=True
        )
        self.actor_optim = torch.optim.Adam(actor_params, lr=config.lr_actor, fused=True)
        self.alpha_optim = torch.optim.Adam([self.loss.log_alpha], lr=config.lr_alpha) if config.learn_alpha else None
        self.critic_clip = config.critic_grad_clip or 10.0 * config.n_agents
        self.reward_norm = RewardNormalizer(config.n_agents)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size), batch_size=config.batch_size
        )
        self.episodes = self.frames = self.updates = self.evals = 0
        self.best_eval = -math.inf
        self.history: list[dict[str, float]] = []
        if resume:
            self._load(self.run_dir / "last.pt")

    # -- state -----------------------------------------------------------------------------------

    @staticmethod
    def _seed_everything(seed: int) -> None:
        torch.manual_seed(seed)
        np.random.seed(seed)
        random.seed(seed)

    def state_dict(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "policy": self.policy.state_dict(),
            "loss": self.loss.state_dict(),  # actor, critic, their targets and log_alpha
            "critic_optim": self.critic_optim.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "alpha_optim": self.alpha_optim.state_dict() if self.alpha_optim else None,
            "reward_norm": self.reward_norm.state_dict(),
            "counters": {"episodes": self.episodes, "frames": self.frames, "updates": self.updates,
                         "evals": self.evals},
            "best_eval": self.best_eval,
            "history": self.history,
            "rng": {"torch": torch.get_rng_state(), "numpy": _numpy_rng_state(), "python": _python_rng_state()},
        }

    def _load(self, path: Path) -> None:
        expect = {k: getattr(self.config, k) for k in ("variant", "n_agents", "hidden", "n_heads", "num_qvalue_nets")}
        state = load_checkpoint(path, expect=expect)
        try:
            self.loss.load_state_dict(state["loss"])
            self.critic_optim.load_state_dict(state["critic_optim"])
            self.actor_optim.load_state_dict(state["actor_optim"])
            if self.alpha_optim is not None and state["alpha_optim"] is not None:
                self.alpha_optim.load_state_dict(state["alpha_optim"])
            self.reward_norm.load_state_dict(state["reward_norm"])
            counters = state["counters"]
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            raise CheckpointError(f"checkpoint {str(path)!r} does not fit this model: {err}") from err
        self.episodes, self.frames = int(counters["episodes"]), int(counters["frames"])
        self.updates, self.evals = int(counters["updates"]), int(counters["evals"])
        self.best_eval = float(state["best_eval"])
        self.history = list(state["history"])
        torch.set_rng_state(state["rng"]["torch"])
        _set_numpy_rng_state(state["rng"]["numpy"])
        _set_python_rng_state(state["rng"]["python"])

    def save(self, name: str) -> Path:
        return save_checkpoint(self.run_dir / name, self.state_dict())

    # -- one update ----------------------------------------------------------------------------

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on critic, actor (and alpha), then the soft target update."""
        if self.config.normalize_rewards:
            key = ("next", self.group, "reward")
            batch.set(key, self.reward_norm(batch.get(key)))
        dtype = _PRECISIONS[self.config.precision]
        # Autocast covers the forward pass only; backward follows the forward's dtypes by itself.
        with torch.autocast(batch.device.type if batch.device else "cpu", dtype=dtype, enabled=dtype is not None):
            out = self.loss(batch)
            total = out["loss_qvalue"] + out["loss_actor"]
            if self.alpha_optim is not None:
                total = total + out["loss_alpha"]
        self.critic_optim.zero_grad(set_to_none=True)
        self.actor_optim.zero_grad(set_to_none=True)
        if self.alpha_optim is not None:
            self.alpha_optim.zero_grad(set_to_none=True)
        total.backward()
        critic_norm = torch.nn.utils.clip_grad_norm_(self.critic_params, self.critic_clip)
        actor_norms = clip_grad_norm_per_agent(self.actor_params, self.config.actor_grad_clip, self.config.n_agents)
        self.critic_optim.step()
        self.actor_optim.step()
        if self.alpha_optim is not None:
            self.alpha_optim.step()
        self.updater.step()
        self.updates += 1
        out = out.detach()
        out.set("critic_grad_norm", critic_norm.detach())
        out.set("actor_grad_norm", actor_norms.mean())
        return out

    # -- main loop -------------------------------------------------------------------------------

    def run(self, command: str | None = None) -> dict[str, Any]:
        """Train to the budget; ``command`` (the CLI line) is appended to ``run_dir/command.txt``."""
        from .evaluation import evaluate
        from .monitoring import TrainingMonitor

        cfg = self.config
        self.run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.run_dir / "config.json", json.dumps(cfg.to_dict(), indent=2))
        if command:
            with open(self.run_dir / "command.txt", "a") as f:
                f.write(command + "\n")
        # On resume, purge the points a killed run logged after its last checkpoint (TensorBoard
        # hides events with step >= purge_step written before the restart); steps are episodes.
        logger = _TensorboardLogger(
            exp_name="tb", log_dir=str(self.run_dir), purge_step=self.episodes + 1 if self.resume else None
        )
        monitor = TrainingMonitor(logger, self.group)
        if not self.resume:
            logger.log_hparams({k: (str(v) if v is None else v) for k, v in cfg.to_dict().items()})
        eval_env = make_simple_spread_env(n_agents=cfg.n_agents, max_cycles=cfg.max_cycles, local_ratio=cfg.local_ratio)
        # The budget is in episodes. A resumed run restarts its envs, so an episode a checkpoint cut
        # in the middle (steps_per_update not a multiple of max_cycles) is dropped and replayed.
        # With E envs in lockstep, E episodes end together: the budget is rounded up to a multiple
        # of E, and a round collects steps_per_update joint steps rounded to a multiple of E.
        n_envs = cfg.num_envs
        remaining = _round_up(max(cfg.episodes - self.episodes, 0), n_envs) * cfg.max_cycles
        total_frames = self.frames + remaining
        if remaining <= 0:
            logger.experiment.close()
            return self._summary(time.perf_counter())
        env_seed = cfg.seed + self.episodes  # a resumed run continues with fresh episodes
        frames_per_batch = max(1, round(cfg.steps_per_update / n_envs)) * n_envs
        collector = Collector(
            lambda: make_simple_spread_env(
                n_agents=cfg.n_agents, max_cycles=cfg.max_cycles, local_ratio=cfg.local_ratio, seed=env_seed,
                num_envs=n_envs if n_envs > 1 else None,
            ),
            self.policy,
            frames_per_batch=frames_per_batch,
            total_frames=_round_up(remaining, frames_per_batch),
            exploration_type=ExplorationType.RANDOM,
        )
        keys = [(self.group, "observation"), (self.group, "action"), ("next", self.group, "observation"),
                ("next", self.group, "reward"), ("next", self.group, "done"), ("next", self.group, "terminated")]
        progress = _progress(cfg, self.episodes)
        episode_return = torch.zeros(n_envs, cfg.n_agents)
        start = round_start = time.perf_counter()
        frames_at_start, updates_at_start = self.frames, self.updates
        # Where the wall-clock goes: env steps + policy + buffer writes (collect), gradient steps, the rest.
        timing = {"collect_s": 0.0, "update_s": 0.0, "eval_and_checkpoint_s": 0.0}
        next_log = (self.episodes // cfg.log_every + 1) * cfg.log_every
        next_eval = (self.episodes // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None
        next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        finished_returns: list[torch.Tensor] = []
        try:
            for data in collector:
                data = data.reshape(n_envs, -1)  # [E, T]: env-major, time last
                steps = min(data.shape[1], math.ceil((total_frames - self.frames) / n_envs))
                data = data[:, :steps]
                self.buffer.extend(data.select(*keys).reshape(-1).clone())
                reward = data.get(("next", self.group, "reward"))[..., 0]  # [E, T, N]
                self.reward_norm.update(reward.reshape(-1, cfg.n_agents, 1))
                done = data.get(("next", "done")).reshape(n_envs, steps)
                new_episodes = 0
                for t in range(steps):  # episode bookkeeping only: cheap, steps_per_update / E rows
                    episode_return += reward[:, t]
                    if done[:, t].any():
                        finished_returns.extend(episode_return[done[:, t]].clone())
                        episode_return[done[:, t]] = 0.0
                        new_episodes += int(done[:, t].sum())
                self.frames += steps * n_envs
                self.episodes += new_episodes
                losses = None
                tick = time.perf_counter()
                timing["collect_s"] += tick - round_start
                if len(self.buffer) >= cfg.batch_size:
                    for _ in range(cfg.updates_per_round):
                        losses = self.update(self.buffer.sample())
                    collector.update_policy_weights_()
                timing["update_s"] += time.perf_counter() - tick
                elapsed = time.perf_counter() - start
                if losses is not None and self.episodes >= next_log:
                    monitor.log_losses(losses, self.episodes)
                if finished_returns and self.episodes >= next_log:
                    returns = torch.stack(finished_returns)
                    monitor.log_train(returns, cfg.max_cycles, cfg.local_ratio, self.episodes,
                                      frames_per_s=(self.frames - frames_at_start) / elapsed,
                                      updates_per_s=(self.updates - updates_at_start) / elapsed)
                    progress.set_postfix(reward=f"{(returns.mean() / cfg.max_cycles * 2 - 1).item():.3f}",
                                         fps=f"{(self.frames - frames_at_start) / elapsed:.0f}")
                    finished_returns.clear()
                    next_log = (self.episodes // cfg.log_every + 1) * cfg.log_every
                progress.update(new_episodes)
                tick = time.perf_counter()
                if next_eval is not None and self.episodes >= next_eval:
                    self._evaluate(evaluate, eval_env, monitor)
                    next_eval = (self.episodes // cfg.eval_every + 1) * cfg.eval_every
                if self.episodes >= next_ckpt:
                    self.save("last.pt")
                    next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                round_start = time.perf_counter()
                timing["eval_and_checkpoint_s"] += round_start - tick
                if self.frames >= total_frames:
                    break
        finally:
            collector.shutdown()
            progress.close()
        if cfg.eval_every and (not self.history or self.history[-1]["episodes"] != self.episodes):
            self._evaluate(evaluate, eval_env, monitor)
        self.save("last.pt")
        logger.experiment.flush()
        summary = {**self._summary(start, frames_at_start, updates_at_start), "time_split": timing}
        atomic_write_text(self.run_dir / "summary.json", json.dumps(summary, indent=2))
        logger.experiment.close()
        return summary

    def _evaluate(self, evaluate, eval_env, monitor) -> None:
        cfg = self.config
        result = evaluate(self.policy, env=eval_env, episodes=cfg.eval_episodes, seed=cfg.eval_seed)
        self.evals += 1
        record = {**{f"eval_{k}": v for k, v in _scalars(result.to_dict()).items()},
                  "episodes": self.episodes, "frames": self.frames}
        self.history.append(record)
        monitor.log_eval(result, self.episodes)
        if cfg.image_every and self.evals % cfg.image_every == 0 and self.variant.actor_head:
            monitor.log_attention_image(self.policy, eval_env, cfg.eval_seed, self.episodes)
        if result.paper_mean_reward > self.best_eval:
            self.best_eval = result.paper_mean_reward
            self.save("best.pt")

    def _summary(self, start: float, frames_at_start: int = 0, updates_at_start: int = 0) -> dict[str, Any]:
        elapsed = time.perf_counter() - start
        return {
            "run_dir": str(self.run_dir),
            "variant": self.config.variant,
            "seed": self.config.seed,
            "episodes": self.episodes,
            "frames": self.frames,
            "updates": self.updates,
            "wall_clock_s": elapsed,
            "frames_per_s": (self.frames - frames_at_start) / max(elapsed, 1e-9),
            "updates_per_s": (self.updates - updates_at_start) / max(elapsed, 1e-9),
            "best_eval_paper_mean_reward": self.best_eval if self.history else None,
            "last_eval": self.history[-1] if self.history else None,
        }


def _TensorboardLogger(exp_name: str, log_dir: str, purge_step: int | None = None):
    """TorchRL's :class:`TensorboardLogger` whose ``SummaryWriter`` gets ``purge_step``."""
    from torch.utils.tensorboard import SummaryWriter
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    class _Logger(TensorboardLogger):
        def _create_experiment(self) -> SummaryWriter:
            return SummaryWriter(log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=purge_step)

    return _Logger(exp_name=exp_name, log_dir=log_dir)


def _scalars(d: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in d.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _round_up(x: int, m: int) -> int:
    return -(-x // m) * m


def _progress(cfg: TrainConfig, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=cfg.episodes, initial=initial, unit="ep", disable=not cfg.progress, dynamic_ncols=True)


def _numpy_rng_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def _set_numpy_rng_state(s: dict[str, Any]) -> None:
    np.random.set_state((s["name"], s["keys"].numpy().astype(np.uint32), s["pos"], s["has_gauss"], s["cached"]))


def _python_rng_state() -> list[int]:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _set_python_rng_state(s) -> None:
    random.setstate((s[0], tuple(s[1]), s[2]))


def load_policy(checkpoint: str | os.PathLike, env=None):
    """Rebuild the trained policy (and its env) from a checkpoint: ``(policy, env, config)``."""
    state = load_checkpoint(checkpoint)
    config = TrainConfig(**{k: v for k, v in state["config"].items() if k in TrainConfig.__dataclass_fields__})
    env = env or make_simple_spread_env(
        n_agents=config.n_agents, max_cycles=config.max_cycles, local_ratio=config.local_ratio
    )
    policy = make_policy(env, config.variant, hidden=config.hidden)
    try:
        policy.load_state_dict(state["policy"])
    except (KeyError, RuntimeError) as err:
        raise CheckpointError(f"checkpoint {str(checkpoint)!r} holds no policy for {config.variant!r}: {err}") from err
    return policy, env, config
