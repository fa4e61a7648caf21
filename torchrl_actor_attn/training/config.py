"""Every setting of a training run: :class:`TrainConfig` (one documented field per flag of ``actor-attn train``)."""

from __future__ import annotations

import dataclasses
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# Torch-free on purpose: the CLI builds its parser from this module, and ``actor-attn --help`` or a
# bad flag should answer without importing torch.
from .._checks import (
    MAX_EPISODES,
    ArgumentTypeError,
    check_finite,
    check_int,
    check_positive,
    check_seed,
)
from ..objectives.recipe import ACTOR_LOSS_FORM, ALPHA_INIT, FIXED_ALPHA, TARGET_ENTROPY
from ..variants import VARIANTS

TASK = "simple_spread"

_PRECISION_NAMES = ("float32", "bfloat16")
_DEVICE_SPEC = re.compile(r"auto|cpu|cuda(:[0-9]+)?")


def check_device_spec(device: object, name: str = "device") -> str:
    """``device`` if it is ``"auto"``, ``"cpu"``, ``"cuda"`` or ``"cuda:K"``; a format check only.

    Torch-free, so that a bad ``--device`` is refused before torch is imported; whether CUDA is
    there is asked later, by :func:`~torchrl_actor_attn.training.components.resolve_device`.

    Example:
        >>> check_device_spec("cuda:1")
        'cuda:1'
        >>> check_device_spec("gpu")
        Traceback (most recent call last):
        ...
        ValueError: device must be 'auto', 'cpu', 'cuda' or 'cuda:K' (K an int >= 0), got 'gpu'
    """
    if not isinstance(device, str):
        raise ArgumentTypeError(
            f"{name} must be a str ('auto', 'cpu', 'cuda' or 'cuda:K'), got {device!r} ({type(device).__name__})"
        )
    if not _DEVICE_SPEC.fullmatch(device):
        raise ValueError(f"{name} must be 'auto', 'cpu', 'cuda' or 'cuda:K' (K an int >= 0), got {device!r}")
    return device


def __getattr__(name: str):
    # ``_PRECISIONS`` (precision -> autocast dtype, None: no autocast) is built on first use, so
    # that importing the config does not import torch.
    if name == "_PRECISIONS":
        import torch

        return {"float32": None, "bfloat16": torch.bfloat16}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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

    variant: str = _f("ac-head", "model variant: " + ", ".join(VARIANTS))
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
    device: str = _f("auto", "where policy, learner and replay buffer live: 'auto' (CUDA when present, else "
                             "CPU), 'cpu', 'cuda' or 'cuda:K'; the envs always step on the CPU")
    run_dir: str | None = _f(None, "run folder (default runs/<task>__<variant>__<seed>__<time>)")
    progress: bool = _f(True, "show a tqdm progress bar")

    def validate(self) -> TrainConfig:
        """Raise ``ValueError`` on impossible settings; called before anything is written.

        Every problem is reported at once, one per line, so that a command line can be fixed in
        one go (a cross-field check such as the batch budget runs only on valid fields, so it
        cannot hide a more specific problem).

        Example:
            >>> TrainConfig(episodes=40, n_heads=3, precision="float16").validate()
            Traceback (most recent call last):
            ...
            ValueError: 3 invalid settings:
              - precision must be one of float32, bfloat16, got 'float16'
              - hidden=128 must be divisible by n_heads=3
              - batch_size=1024 exceeds the whole budget of 1000 joint steps: no update would ever run
        """
        problems: list[str] = []
        type_errors: list[ArgumentTypeError] = []  # a lone wrong type keeps its TypeError side

        def check(fn, *args, **kwargs):
            try:
                return fn(*args, **kwargs)
            except ValueError as err:  # ArgumentTypeError is one too
                problems.append(str(err))
                if isinstance(err, ArgumentTypeError):
                    type_errors.append(err)
                return None

        if self.variant not in VARIANTS:
            problems.append(f"unknown variant {self.variant!r}; expected one of {', '.join(VARIANTS)}")
        v = {name: check(check_int, getattr(self, name), name, 1) for name in (
            "max_cycles", "hidden", "n_heads", "buffer_size", "batch_size", "steps_per_update",
            "updates_per_round", "eval_episodes", "checkpoint_every", "log_every", "threads", "num_envs",
        )}
        v["episodes"] = check(check_int, self.episodes, "episodes", 1, MAX_EPISODES,
                              why="more would take decades")
        # 2..10: the agent counts the simple_spread env factory accepts.
        v["n_agents"] = check(check_int, self.n_agents, "n_agents", 2, 10)
        for name in ("eval_every", "image_every"):
            check(check_int, getattr(self, name), name, 0)
        for name in ("seed", "eval_seed"):
            check(check_seed, getattr(self, name), name)
        for name in ("lr_actor", "lr_critic", "tau", "alpha", "lr_alpha", "actor_grad_clip"):
            v[name] = check(check_positive, getattr(self, name), name)
        for name in ("gamma", "local_ratio", "critic_weight_decay", "target_entropy"):
            v[name] = check(check_finite, getattr(self, name), name)
        if v["tau"] is not None and v["tau"] > 1:
            problems.append(f"tau must be in (0, 1], got {self.tau}")
        if v["gamma"] is not None and not 0 < v["gamma"] <= 1:
            problems.append(f"gamma must be in (0, 1], got {self.gamma}")
        if v["local_ratio"] is not None and not 0 <= v["local_ratio"] <= 1:
            problems.append(f"local_ratio must be in [0, 1], got {self.local_ratio}")
        if v["critic_weight_decay"] is not None and v["critic_weight_decay"] < 0:
            problems.append(f"critic_weight_decay must be >= 0, got {self.critic_weight_decay}")
        if self.critic_grad_clip is not None:
            check(check_positive, self.critic_grad_clip, "critic_grad_clip (or None)")
        if self.num_qvalue_nets not in (1, 2) or isinstance(self.num_qvalue_nets, bool):
            problems.append(f"num_qvalue_nets must be 1 or 2, got {self.num_qvalue_nets!r}")
        if self.actor_loss_form not in ("sample", "expectation"):
            problems.append(f"actor_loss_form must be 'sample' or 'expectation', got {self.actor_loss_form!r}")
        for name in ("learn_alpha", "normalize_rewards", "progress"):
            if not isinstance(getattr(self, name), bool):
                problems.append(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.precision not in _PRECISION_NAMES:
            problems.append(f"precision must be one of {', '.join(_PRECISION_NAMES)}, got {self.precision!r}")
        check(check_device_spec, self.device)
        if self.run_dir is not None and not isinstance(self.run_dir, str):
            problems.append(f"run_dir must be a str or None, got {type(self.run_dir).__name__}")
        # Cross-field checks, on valid fields only.
        if v["hidden"] and v["n_heads"] and v["hidden"] % v["n_heads"]:
            problems.append(f"hidden={self.hidden} must be divisible by n_heads={self.n_heads}")
        if v["batch_size"] and v["buffer_size"] and v["batch_size"] > v["buffer_size"]:
            problems.append(f"batch_size={self.batch_size} is larger than buffer_size={self.buffer_size}")
        if v["batch_size"] and v["episodes"] and v["max_cycles"] and v["batch_size"] > v["episodes"] * v["max_cycles"]:
            problems.append(
                f"batch_size={self.batch_size} exceeds the whole budget of {self.episodes * self.max_cycles} "
                "joint steps: no update would ever run"
            )
        check(check_positive, self.checkpoint_minutes, "checkpoint_minutes")
        if len(problems) == 1:
            raise type_errors[0] if type_errors else ValueError(problems[0])
        if problems:
            raise ValueError(f"{len(problems)} invalid settings:\n" + "\n".join(f"  - {p}" for p in problems))
        return self

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def default_run_dir(config: TrainConfig) -> Path:
    return Path("runs") / f"{TASK}__{config.variant}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
