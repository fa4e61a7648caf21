"""Every setting of a training run: :class:`TrainConfig` (one documented field per flag of ``actor-attn train``)."""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..objectives.maac import ACTOR_LOSS_FORM, ALPHA_INIT, FIXED_ALPHA, TARGET_ENTROPY
from ..variants import VARIANTS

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
    alpha: float = _f(ALPHA_INIT, "entropy coefficient; the initial value when learned (MAAC: fixed 1 / reward_scale = 0.01)")
    learn_alpha: bool = _f(not FIXED_ALPHA, "learn alpha towards target_entropy (MAAC: false, fixed alpha)")
    target_entropy: float = _f(TARGET_ENTROPY, "target policy entropy (nats) when alpha is learned (log 5 = 1.61 is uniform)")
    lr_alpha: float = _f(1e-3, "Adam learning rate of log(alpha) when learned")
    num_qvalue_nets: int = _f(1, "1 (MAAC) or 2 (clipped double Q)")
    actor_loss_form: str = _f(ACTOR_LOSS_FORM, "'expectation' (exact discrete-SAC expectation) or 'sample' (MAAC)")
    critic_grad_clip: float | None = _f(None, "critic grad-norm clip (None: MAAC's 10 * n_agents)")
    actor_grad_clip: float = _f(0.5, "actor grad-norm clip, per agent (MAAC)")
    normalize_rewards: bool = _f(True, "standardise rewards by the running mean/std of all stored rewards (MAAC)")
    eval_every: int = _f(1000, "evaluate every this many training episodes (0: never)")
    eval_episodes: int = _f(20, "episodes per evaluation")
    eval_seed: int = _f(1_000_000, "first seed of the evaluation episodes")
    image_every: int = _f(5, "log an actor-attention image every this many evaluations (0: never)")
    checkpoint_every: int = _f(1000, "write last.pt every this many episodes (at the next round that ends "
                                     "every env's episode, where a resume is exact)")
    checkpoint_minutes: float = _f(5.0, "also write last.pt when this many minutes passed since the last one "
                                        "(at the same boundaries), so a kill loses a bounded amount of work")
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
        self._validate_checkpointing()
        return self

    def _validate_checkpointing(self) -> None:
        """Checks of the checkpoint fields (kept apart from the rest of :meth:`validate`)."""
        from .._validation import check_positive

        check_positive(self.checkpoint_minutes, "checkpoint_minutes")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def default_run_dir(config: TrainConfig) -> Path:
    return Path("runs") / f"{TASK}__{config.variant}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
