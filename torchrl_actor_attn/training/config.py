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
#: mpe2's partial-observability arguments (nearest entities only).
PARTIAL_OBSERVABILITY = frozenset({"num_agent_neighbors", "num_landmark_neighbors"})
#: The scenarios of :func:`torchrl_actor_attn.envs.make_env` (``envs/scenarios.py``; a test keeps the
#: two lists equal), named here so that ``actor-attn train --help`` needs no import of mpe2 or torch.
SCENARIO_NAMES = ("collect_treasure", "rover_tower", "simple", "simple_adversary", "simple_crypto", "simple_formation",
                  "simple_line", "simple_push", "simple_reference", "simple_speaker_listener", "simple_spread",
                  "simple_tag", "simple_world_comm")

#: The actor heads' mappings from scores to weights (:data:`torchrl_actor_attn.modules.attention_maps.ATTENTION_MAPS`;
#: a test keeps the two equal), named here so that the CLI's parser needs no import of torch.
ACTOR_ATTENTIONS = ("softmax", "sparsemax", "entmax15")

#: The arithmetic a run trains with; ``"auto"`` (a config's default) is resolved to one of them when
#: a run starts (:func:`~torchrl_actor_attn.training.bfloat16.resolve_precision`) and saved so.
PRECISIONS = ("float32", "bfloat16")

#: Named starting points for a config: explicit settings override them.
#: ``"maac"``: MAAC's schedule (one env, batch 1024, float32), this package's defaults before 0.2.
PRESETS: dict[str, dict[str, Any]] = {"maac": {"num_envs": 1, "batch_size": 1024, "precision": "float32"}}

#: Settings a resumed run may change; the rest (its model and schedule) come from its config.json.
RESUMABLE = ("episodes", "threads", "progress", "eval_every", "checkpoint_every", "checkpoint_minutes", "device",
             "log_every")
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


def _f(default, help: str):
    """A config field with its one-line documentation (shown by ``actor-attn train --help``)."""
    return field(default=default, metadata={"help": help})


@dataclass
class TrainConfig:
    """Every setting of a training run. One line of doc per field.

    MAAC's sizes and update schedule (DESIGN §3) with the collection and batch of the committed
    sweep (12 envs stepped as one batch, batch 256: 2.3x faster per episode than MAAC's 1 env and
    batch 1024; ``TrainConfig.preset("maac")`` or ``--preset maac`` restores those), and other
    entropy settings than MAAC's: its fixed alpha = 0.01
    with the sampled actor loss collapsed the policy entropy within ~200 episodes and did not
    learn in the first 1,000 (results/learning/early_recipe_check.json); a learned alpha from 0.1
    towards entropy 1.2 with the exact-expectation actor loss did, and is the default.
    ``--learn-alpha false --alpha 0.01 --actor-loss-form sample`` is MAAC's exact setting.
    """

    variant: str = _f("ac-head", "model variant: " + ", ".join(VARIANTS))
    seed: int = _f(0, "seed of torch, numpy, python and the envs")
    episodes: int = _f(100_000, "training budget in episodes (the paper: 100,000)")
    scenario: str = _f(TASK, "mpe2 scenario (or MAAC's rover_tower): " + ", ".join(SCENARIO_NAMES) + " (agent groups: every agent "
                             "attends over every agent of every group)")
    scenario_kwargs: dict[str, Any] = field(default_factory=dict, metadata={"help": (
        "the scenario's own arguments as a JSON object, e.g. '{\"num_adversaries\": 2}' for simple_tag "
        "(simple_spread's N and local_ratio are --n-agents and --local-ratio)")})
    n_agents: int = _f(3, "agents (and landmarks) in simple_spread")
    max_cycles: int = _f(25, "steps per episode")
    local_ratio: float = _f(0.5, "weight of the local (collision) reward in mpe2's reward")
    hidden: int = _f(128, "hidden width of actor and critic")
    actor_attention: str = _f("softmax", "the actor head's mapping from scores to weights: 'softmax' (the paper's), "
                                         "'sparsemax' or 'entmax15' (exact zeros: an ignored key has weight 0)")
    n_heads: int = _f(4, "critic attention heads")
    buffer_size: int = _f(1_000_000, "replay buffer capacity in joint steps")
    batch_size: int = _f(256, "transitions per gradient step (MAAC: 1024)")
    steps_per_update: int = _f(100, "joint env steps collected between update rounds")
    updates_per_round: int = _f(4, "gradient steps per update round")
    lr_actor: float = _f(1e-3, "Adam learning rate of the actor")
    lr_critic: float = _f(1e-3, "Adam learning rate of the critic")
    critic_weight_decay: float = _f(1e-3, "Adam weight decay of the critic")
    tau: float = _f(1e-3, "soft target update rate, after every gradient step")
    gamma: float = _f(0.99, "discount")
    alpha: float = _f(ALPHA_INIT, "entropy coefficient; the initial value when learned (MAAC: fixed 1 / reward_scale = 0.01)")
    learn_alpha: bool = _f(not FIXED_ALPHA, "learn alpha towards target_entropy (MAAC: false, fixed alpha)")
    target_entropy: float = _f(TARGET_ENTROPY, "target policy entropy (nats) when alpha is learned (log 5 = 1.61 is uniform); "
                                               "continuous actions take SAC's -action_dim per agent instead")
    lr_alpha: float = _f(1e-3, "Adam learning rate of log(alpha) when learned")
    num_qvalue_nets: int = _f(1, "1 (MAAC) or 2 (clipped double Q)")
    actor_loss_form: str = _f(ACTOR_LOSS_FORM, "'expectation' (exact discrete-SAC expectation) or 'sample' (MAAC); "
                                               "continuous actions always sample (TorchRL's SACLoss)")
    critic_grad_clip: float | None = _f(None, "critic grad-norm clip (None: MAAC's 10 * n_agents)")
    actor_grad_clip: float = _f(0.5, "actor grad-norm clip, per agent (MAAC)")
    normalize_rewards: bool = _f(True, "standardise rewards by the running mean/std of all stored rewards (MAAC)")
    eval_every: int = _f(1000, "evaluate every this many training episodes (0: never)")
    eval_episodes: int = _f(20, "episodes per evaluation")
    eval_seed: int = _f(1_000_000, "first seed of the evaluation episodes")
    image_every: int = _f(5, "log an actor-attention image every this many evaluations (0: never)")
    best_group: str | None = _f(None, "keep as best.pt the evaluation with the highest mean return of this agent group "
                                      "(competitive scenarios, e.g. 'adversary' in simple_tag; default: the mean over "
                                      "all agents; simple_spread: the paper's reward)")
    checkpoint_every: int = _f(1000, "write last.pt every this many episodes (at the next round that ends "
                                     "every env's episode, where a resume is exact)")
    checkpoint_minutes: float = _f(5.0, "also write last.pt when this many minutes passed since the last one "
                                        "(at the same boundaries), so a kill loses a bounded amount of work")
    log_every: int = _f(100, "log training scalars every this many episodes")
    threads: int = _f(1, "torch intra-op threads")
    num_envs: int = _f(12, "envs stepped as one batch by the collector (MAAC: 12 rollout threads, stepped one "
                           "after the other); the episode budget is rounded up to a multiple of it")
    precision: str = _f("auto", "arithmetic of the gradient updates: 'float32', 'bfloat16' (autocast: bfloat16 "
                                "matrix products, float32 weights, optimiser and losses) or 'auto' (bfloat16 on "
                                "CUDA or a CPU with bfloat16 matrix units, else float32; saved resolved)")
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
            >>> TrainConfig(episodes=40, n_heads=3, batch_size=1024, precision="float16").validate()
            Traceback (most recent call last):
            ...
            ValueError: 3 invalid settings:
              - precision must be one of auto, float32, bfloat16, got 'float16'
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
        if self.actor_attention not in ACTOR_ATTENTIONS:
            problems.append(f"actor_attention must be one of {', '.join(ACTOR_ATTENTIONS)}, got {self.actor_attention!r}")
        elif self.actor_attention != "softmax" and self.variant in VARIANTS and (
                not VARIANTS[self.variant].actor_head or VARIANTS[self.variant].uniform_actor):
            problems.append(f"actor_attention={self.actor_attention!r} needs a learned actor head; variant "
                            f"{self.variant!r} has {'uniform attention' if VARIANTS[self.variant].uniform_actor else 'none'}")
        if self.precision not in ("auto", *PRECISIONS):
            problems.append(f"precision must be one of auto, {', '.join(PRECISIONS)}, got {self.precision!r}")
        check(check_device_spec, self.device)
        if self.best_group is not None and (not isinstance(self.best_group, str) or self.paper_task):
            problems.append(f"best_group takes a group name of a scenario other than full-observability simple_spread "
                            f"(whose best.pt follows the paper's reward), got {self.best_group!r}")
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
        problems.extend(self._scenario_problems())
        if len(problems) == 1:
            raise type_errors[0] if type_errors else ValueError(problems[0])
        if problems:
            raise ValueError(f"{len(problems)} invalid settings:\n" + "\n".join(f"  - {p}" for p in problems))
        return self

    def _scenario_problems(self) -> list[str]:
        if self.scenario not in SCENARIO_NAMES:
            return [f"unknown scenario {self.scenario!r}; the mpe2 scenarios are: {', '.join(SCENARIO_NAMES)}"]
        kwargs = self.scenario_kwargs
        if not isinstance(kwargs, dict) or not all(isinstance(k, str) for k in kwargs):
            return [f"scenario_kwargs must be a dict of argument name -> value, got {kwargs!r}"]
        problems = []
        own = {"N": "n_agents", "local_ratio": "local_ratio", "max_cycles": "max_cycles"}
        for name in sorted(set(kwargs) & set(own)):
            if name != "max_cycles" and self.scenario != TASK:
                continue
            problems.append(f"scenario_kwargs {name!r}: set it with --{own[name].replace('_', '-')} ({own[name]}=)")
        if self.scenario != TASK and (self.n_agents, self.local_ratio) != (3, 0.5):
            problems.append(f"n_agents and local_ratio are simple_spread's; scenario {self.scenario!r} takes its own "
                            "arguments in scenario_kwargs")
        if not kwargs:
            return problems
        # mpe2 (and torch) are imported only to check given arguments: a bad flag answers without them.
        from ..envs.scenarios import scenario_arguments

        takes = set(scenario_arguments(self.scenario)) | {"continuous_actions"}
        unknown = sorted(set(kwargs) - takes - set(own))
        if unknown:
            problems.append(f"scenario {self.scenario!r} takes no argument {', '.join(map(repr, unknown))}; it takes: "
                            f"{', '.join(sorted(takes - set(own)))}")
        if not isinstance(kwargs.get("continuous_actions", False), bool):
            problems.append(f"scenario_kwargs 'continuous_actions' must be true or false, got {kwargs['continuous_actions']!r}")
        return problems

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def continuous(self) -> bool:
        """Continuous actions (``scenario_kwargs={"continuous_actions": True}``): the policy is a
        ``TanhNormal`` and the loss TorchRL's own ``SACLoss`` (:func:`~torchrl_actor_attn.training.build_components`)."""
        return self.scenario_kwargs.get("continuous_actions") is True

    @property
    def paper_task(self) -> bool:
        """The paper's task: simple_spread with full observability (its metric and fast env apply);
        partial observability (``num_*_neighbors``) goes through the generic env, like other scenarios."""
        return self.scenario == TASK and not set(self.scenario_kwargs) & PARTIAL_OBSERVABILITY

    def hparams(self) -> dict[str, Any]:
        """The settings as TensorBoard hparams take them: ``None`` as ``"None"``, a dict as its JSON.

        Example:
            >>> TrainConfig(scenario_kwargs={"N": 4}).hparams()["scenario_kwargs"]
            '{"N": 4}'
        """
        import json

        return {k: str(v) if v is None else json.dumps(v) if isinstance(v, dict) else v
                for k, v in self.to_dict().items()}

    @classmethod
    def from_dict(cls, settings: dict[str, Any], *, strict: bool = True) -> TrainConfig:
        """The config of ``settings`` (e.g. a run's ``config.json``); unset fields keep their defaults.

        Args:
            settings: field name -> value.
            strict: refuse names that are not fields (``ValueError``); ``False`` ignores them
                (a checkpoint's config may carry keys of other versions).

        Example:
            >>> TrainConfig.from_dict({"variant": "c-head", "hidden": 64}).hidden
            64
            >>> TrainConfig.from_dict({"hiden": 64})
            Traceback (most recent call last):
            ...
            ValueError: unknown train settings ['hiden']
        """
        if not isinstance(settings, dict):
            raise TypeError(f"settings must be a dict, got {type(settings).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(settings) - names)
        if unknown and strict:
            raise ValueError(f"unknown train settings {unknown}")
        return cls(**{k: v for k, v in settings.items() if k in names})

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> TrainConfig:
        """The config of a named preset (:data:`PRESETS`), with ``overrides`` on top.

        Example:
            >>> c = TrainConfig.preset("maac", seed=3)
            >>> c.num_envs, c.batch_size, c.precision, c.seed
            (1, 1024, 'float32', 3)
        """
        if name not in PRESETS:
            raise ValueError(f"unknown preset {name!r}; expected one of {', '.join(PRESETS)}")
        return cls.from_dict({**PRESETS[name], **overrides})


def resumed_config(run_dir: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """The config that resumes the run in ``run_dir``: its own ``config.json``, never today's defaults.

    Only the settings in :data:`RESUMABLE` (budget and runtime knobs) may be changed by
    ``overrides``; a different value of any other setting is refused, so that a resumed run keeps
    its model and schedule.

    Raises:
        ValueError: ``run_dir`` holds no readable ``config.json`` (``CheckpointError``), or an
            override changes a setting that is not resumable.
    """
    import json

    from ..checkpoint import CheckpointError

    run_dir = Path(run_dir)
    try:
        saved = json.loads((run_dir / "config.json").read_text())
    except FileNotFoundError:
        raise CheckpointError(f"{str(run_dir)!r} is not a run folder (no config.json)") from None
    except (OSError, ValueError) as err:
        raise CheckpointError(f"{str(run_dir / 'config.json')!r} cannot be read: {err}") from err
    overrides = dict(overrides or {})
    refused = sorted(k for k, v in overrides.items() if k not in RESUMABLE and saved.get(k) != v)
    if refused:
        raise ValueError(f"cannot change {refused} when resuming; only {sorted(RESUMABLE)} may change")
    return TrainConfig.from_dict({**saved, **overrides, "run_dir": str(run_dir)}, strict=False)


def default_run_dir(config: TrainConfig) -> Path:
    return Path("runs") / f"{config.scenario}__{config.variant}__{config.seed}__{time.strftime('%Y%m%d-%H%M%S')}"
