"""The pieces of a MAAC training run, shared by :class:`~torchrl_actor_attn.training.Trainer` and the example script."""

from __future__ import annotations

import contextlib
import functools
import math
import numbers
import warnings
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SoftUpdate, ValueEstimators

from .._validation import ArgumentTypeError, check_int, check_positive
from ..envs import make_env, make_simple_spread_env
from ..modules.actor import make_policy
from ..modules.critic import make_critic
from ..objectives import MAACLoss, continuous_sac_loss
from .bfloat16 import (
    bfloat16_gemms_in_float32,
    computes_bfloat16_in_float32,
    has_fast_bfloat16,
    resolve_precision,
)
from .config import PRECISIONS, TASK, TrainConfig, check_device_spec


def resolve_device(device: str | torch.device = "auto") -> torch.device:
    """The :class:`torch.device` of a ``--device`` value: ``"auto"`` (CUDA when present, else the
    CPU), ``"cpu"``, ``"cuda"`` or ``"cuda:K"``, or a ``torch.device``.

    A CUDA device always comes back with its index (``cuda`` -> ``cuda:0`` on the current device),
    so that comparisons with a parameter's device (TorchRL's collector copies a policy whose
    parameters are on "another" device) hold.

    Raises:
        ValueError: the string is none of the forms above, or names a CUDA device this machine
            does not have (no CUDA at all, or an index past ``torch.cuda.device_count()``).
        TypeError: ``device`` is neither a string nor a ``torch.device``.

    Example:
        >>> resolve_device("cpu")
        device(type='cpu')
        >>> resolve_device("auto") == (torch.device("cuda", 0) if torch.cuda.is_available() else torch.device("cpu"))
        True
    """
    if isinstance(device, str):
        check_device_spec(device)
        if device == "auto":
            # The one place the CPU is named: the fallback of "auto".
            device = "cuda" if torch.cuda.is_available() else "cpu"
        device = torch.device(device)
    elif not isinstance(device, torch.device):
        raise ArgumentTypeError(f"device must be a str or torch.device, got {type(device).__name__}")
    if device.type == "cuda":
        if not torch.cuda.is_available():
            build = "a CPU-only build" if torch.version.cuda is None else f"built for CUDA {torch.version.cuda}"
            raise ValueError(f"device {str(device)!r} asked for, but CUDA is not available here (torch "
                             f"{torch.__version__}, {build}, or no GPU visible); use 'cpu' or 'auto'")
        count = torch.cuda.device_count()
        index = torch.cuda.current_device() if device.index is None else device.index
        if index >= count:
            raise ValueError(f"device {str(device)!r} does not exist: {count} CUDA device(s) visible")
        device = torch.device("cuda", index)
    return device


class RewardNormalizer:
    """Running per-agent mean/std of every reward added to the buffer (MAAC standardises rewards
    with the buffer's statistics); applied to sampled batches, never to stored data."""

    def __init__(self, n_agents: int) -> None:
        self.count = 0
        self.sum = torch.zeros(n_agents, dtype=torch.float64)
        self.sum_sq = torch.zeros(n_agents, dtype=torch.float64)

    def update(self, reward: torch.Tensor) -> None:  # [*, N, 1]
        # The statistics stay where they were made (host, float64): rewards from any device add in.
        r = reward.reshape(-1, reward.shape[-2]).to(self.sum.device, torch.float64)
        self.count += r.shape[0]
        self.sum += r.sum(0)
        self.sum_sq += (r**2).sum(0)

    def __call__(self, reward: torch.Tensor) -> torch.Tensor:
        if self.count < 2:
            return reward
        mean = self.sum / self.count
        std = (self.sum_sq / self.count - mean**2).clamp_min(1e-12).sqrt()
        mean, std = mean.to(reward.device, torch.float32), std.to(reward.device, torch.float32)
        return ((reward - mean.unsqueeze(-1)) / std.clamp_min(1e-6).unsqueeze(-1))

    def state_dict(self) -> dict[str, Any]:
        return {"count": self.count, "sum": self.sum, "sum_sq": self.sum_sq}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.count, self.sum, self.sum_sq = int(state["count"]), state["sum"], state["sum_sq"]


def clip_grad_norm_per_agent(params: list[torch.nn.Parameter], max_norm: float, n_agents: int) -> torch.Tensor:
    """Clip each agent's gradient norm separately (MAAC clips each agent's policy on its own).

    Parameters stacked per agent (``p.per_agent``, leading dim ``n_agents``) are clipped row by
    row; shared ones count towards every agent and are scaled by the smallest agent factor. A
    parameter of one group's agents only (ac-local across groups) has leading dim ``n_g`` and
    ``p.agent_offset``, the index of its first agent among all ``n_agents``.
    Returns the per-agent norms before clipping (on the gradients' device).
    """
    device = next((p.grad.device for p in params if p.grad is not None), None)
    sq = torch.zeros(n_agents, device=device)
    shared_sq = torch.zeros((), device=device)
    for p in params:
        if p.grad is None:
            continue
        if getattr(p, "per_agent", False):
            rows = _agent_rows(p, n_agents)
            sq = sq + p.grad.pow(2).reshape(n_agents, -1).sum(-1) if rows is None else \
                sq.index_add(0, rows.to(sq.device), p.grad.pow(2).reshape(len(rows), -1).sum(-1))
        else:
            shared_sq = shared_sq + p.grad.pow(2).sum()
    norms = (sq + shared_sq).sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        if p.grad is None:
            continue
        if getattr(p, "per_agent", False):
            rows = _agent_rows(p, n_agents)
            c = coef if rows is None else coef[rows.to(coef.device)]
            p.grad.mul_(c.view(-1, *([1] * (p.grad.dim() - 1))))
        else:
            p.grad.mul_(coef.min())
    return norms


def _agent_rows(p: torch.nn.Parameter, n_agents: int) -> torch.Tensor | None:
    """The agents of a per-agent parameter's rows; ``None`` for all ``n_agents`` in order."""
    offset = getattr(p, "agent_offset", 0)
    if offset == 0 and p.shape[0] == n_agents:
        return None
    if offset + p.shape[0] > n_agents:
        raise ValueError(f"a per-agent parameter of {p.shape[0]} agents at offset {offset} does not fit {n_agents} agents")
    return torch.arange(offset, offset + p.shape[0])


def make_training_env(config: TrainConfig, *, seed: int | None = None, num_envs: int | None = None):
    """The env of a config's scenario: simple_spread through its lean (``num_envs > 1``: batched) env,
    any other mpe2 scenario through :func:`~torchrl_actor_attn.envs.make_env`
    (``num_envs > 1``: TorchRL's :class:`~torchrl.envs.SerialEnv` of them, seeded ``seed, seed + 1, ...``).

    Example:
        >>> env = make_training_env(TrainConfig(scenario="simple_tag", scenario_kwargs={"num_adversaries": 2}))
        >>> {g: len(a) for g, a in env.group_map.items()}
        {'adversary': 2, 'agent': 1}
    """
    kwargs = config.scenario_kwargs
    if config.scenario == TASK and (config.continuous or not config.paper_task):  # the generic env
        kwargs = {"N": config.n_agents, "local_ratio": config.local_ratio, **kwargs}
    if config.paper_task and not config.continuous:  # the lean env is simple_spread's discrete one
        return make_simple_spread_env(n_agents=config.n_agents, max_cycles=config.max_cycles,
                                      local_ratio=config.local_ratio, seed=seed, num_envs=num_envs,
                                      **config.scenario_kwargs)
    if num_envs is None or num_envs == 1:
        return make_env(config.scenario, seed=seed, max_cycles=config.max_cycles, **kwargs)
    from torchrl.envs import SerialEnv

    env = SerialEnv(num_envs, functools.partial(make_env, config.scenario, max_cycles=config.max_cycles, **kwargs))
    if seed is not None:
        env.set_seed(seed)
    return env


def env_agents(env) -> int:
    """The number of agents of all the env's groups together."""
    return sum(len(agents) for agents in env.group_map.values())


def build_components(config: TrainConfig, env=None, device: str | torch.device | None = None, *, modules=None):
    """``(env, policy, critic, loss, target_updater)`` for a config; the pieces a user could build by hand.

    The env steps where the factory puts it (the CPU); policy, critic and loss (with its target
    networks and ``log_alpha``) are on ``device`` (default: :func:`resolve_device` of
    ``config.device``). ``modules``, a function ``env -> (policy, critic)``, replaces the config
    variant's modules by others with the same keys (``benchmarks/stock_masac.py`` trains TorchRL's
    own multi-agent SAC modules this way); the config's ``variant`` then only names the run.

    Example:
        >>> cfg = TrainConfig(hidden=16, n_heads=2, device="cpu")
        >>> env, policy, critic, loss, updater = build_components(cfg)
        >>> {p.device.type for p in loss.parameters()}, env.device
        ({'cpu'}, device(type='cpu'))
    """
    device = resolve_device(config.device if device is None else device)
    env = env or make_training_env(config, seed=config.seed)
    # Moved before the loss is built, so that the loss's functional parameters are these very
    # tensors (the collector's policy and the loss's actor share weights, no copy to sync).
    if modules is None:
        policy = make_policy(env, config.variant, hidden=config.hidden, actor_attention=config.actor_attention)
        critic = make_critic(env, config.variant, hidden=config.hidden, n_heads=config.n_heads)
    else:
        policy, critic = modules(env)
    policy, critic = policy.to(device), critic.to(device)
    if config.continuous:
        loss = continuous_sac_loss(env, policy, critic, num_qvalue_nets=config.num_qvalue_nets, alpha_init=config.alpha,
                                   fixed_alpha=not config.learn_alpha)
    else:
        loss = MAACLoss(
            policy,
            critic,
            num_qvalue_nets=config.num_qvalue_nets,
            alpha_init=config.alpha,
            fixed_alpha=not config.learn_alpha,
            target_entropy=config.target_entropy,
        actor_loss_form=config.actor_loss_form,
        )
    loss.to(device)  # the tensors the loss makes itself (alpha, target entropy) follow
    loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
    updater = FusedSoftUpdate(loss, tau=config.tau)
    return env, policy, critic, loss, updater


class FusedSoftUpdate(SoftUpdate):
    """TorchRL's :class:`~torchrl.objectives.SoftUpdate` (``target <- target + (1 - eps) (source - target)``)
    as one ``torch._foreach_lerp_`` over cached lists of the parameters' tensors.

    Bit-identical to ``SoftUpdate.step`` (the same lerp per tensor) at about a tenth of its cost:
    SoftUpdate walks TensorDicts on every step, 0.8 ms against 0.07 ms here for a MAAC learner,
    after each of the 100k updates of a paper-scale run. The lists hold the parameters' storage,
    so in-place loads (``load_state_dict``) keep them valid.

    Example:
        >>> from torchrl_actor_attn.training import TrainConfig
        >>> env, policy, critic, loss, updater = build_components(TrainConfig(hidden=8, n_heads=2))
        >>> type(updater).__name__, len(updater._flat[0]) == len(updater._flat[1]) > 0
        ('FusedSoftUpdate', True)
    """

    def init_(self) -> None:
        super().init_()
        sources, targets = [], []
        for key, source in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            sources.append(source.data)
            targets.append(self._targets.get(("target_" + key[0], *key[1:])).data)
        self._flat = (sources, targets)

    def step(self) -> None:
        if not self.initialized:
            raise RuntimeError(f"{type(self).__name__} must be initialized (init_()) before calling step()")
        sources, targets = self._flat
        torch._foreach_lerp_(targets, sources, 1 - self.eps)



class MAACUpdater:
    """One MAAC gradient step on critic, actor (and alpha), then the soft target update.

    Holds what a step needs: the loss, its target updater, the Adam optimisers, the clip
    settings, the reward normaliser and the arithmetic precision. :class:`~torchrl_actor_attn.training.Trainer`
    and ``examples/train_simple_spread.py`` both train through :meth:`step`.

    Args:
        loss: a :class:`~torchrl_actor_attn.MAACLoss` (or another TorchRL SAC-family loss with
            ``actor_network_params`` / ``qvalue_network_params``) with its value estimator set.
        target_updater: the loss's target updater (e.g. :class:`~torchrl.objectives.SoftUpdate`),
            stepped after every gradient step (MAAC).
        n_agents: agents of the group (of all groups, for modules across groups); the actor
            gradient is clipped per agent.
        lr_actor: Adam learning rate of the actor.
        lr_critic: Adam learning rate of the critic.
        critic_weight_decay: Adam weight decay of the critic (>= 0).
        lr_alpha: Adam learning rate of ``log(alpha)``; ``None`` keeps alpha fixed (no optimiser,
            ``loss_alpha`` is not back-propagated).
        actor_grad_clip: per-agent gradient-norm clip of the actor (MAAC: 0.5).
        critic_grad_clip: gradient-norm clip of the critic; ``None``: MAAC's ``10 * n_agents``.
        reward_norm: standardises the sampled batch's rewards (MAAC); ``None``: rewards as stored.
        precision: ``"float32"``, or ``"bfloat16"`` (autocast of the forward pass on the device of
            the loss's parameters: ``torch.autocast("cpu")`` or ``torch.autocast("cuda")``; weights,
            gradients, optimiser state and losses stay float32). On a CPU without bfloat16
            hardware the products run in float32 on the bfloat16 operands, rounded to bfloat16
            (:func:`~torchrl_actor_attn.training.bfloat16.bfloat16_gemms_in_float32`: the same
            arithmetic at about float32's speed, instead of autocast's slow fallback kernels).

    Attributes:
        critic_optim, actor_optim, alpha_optim: the optimisers (``alpha_optim`` is ``None`` when
            alpha is fixed); replace them to train with another optimiser.
        critic_params, actor_params: the loss's trainable parameters (gradients land there, not
            on the modules passed to the loss).
        device: where the loss's parameters are; :meth:`step` moves a batch from elsewhere there.
        bfloat16_gemms_in_float32: whether :meth:`step` computes bfloat16 products in float32
            (``precision="bfloat16"`` on a CPU without bfloat16 hardware).

    Example:
        >>> from torchrl_actor_attn import MAACLoss, make_critic, make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(seed=0)
        >>> loss = MAACLoss(make_policy(env, hidden=16), make_critic(env, hidden=16))
        >>> loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
        >>> updater = MAACUpdater(loss, SoftUpdate(loss, tau=1e-3), n_agents=3, lr_alpha=None)
        >>> out = updater.step(env.rollout(8))
        >>> float(out["critic_grad_norm"]) > 0, out["loss_actor"].requires_grad
        (True, False)
        >>> sorted(updater.state_dict())
        ['actor_optim', 'alpha_optim', 'critic_optim']
    """

    def __init__(
        self,
        loss,
        target_updater,
        *,
        n_agents: int,
        lr_actor: float = 1e-3,
        lr_critic: float = 1e-3,
        critic_weight_decay: float = 0.0,
        lr_alpha: float | None = 1e-3,
        actor_grad_clip: float = 0.5,
        critic_grad_clip: float | None = None,
        reward_norm: RewardNormalizer | None = None,
        precision: str = "float32",
    ) -> None:
        for name in ("actor_network_params", "qvalue_network_params"):
            if not hasattr(loss, name):
                raise ArgumentTypeError(
                    f"loss must be a SAC-family TorchRL loss such as MAACLoss (no {name}), got {type(loss).__name__}"
                )
        if not hasattr(target_updater, "step"):
            raise ArgumentTypeError(f"target_updater must have a step() method, got {type(target_updater).__name__}")
        self.n_agents = check_int(n_agents, "n_agents", 1)
        if (isinstance(critic_weight_decay, bool) or not isinstance(critic_weight_decay, numbers.Real)
                or not (math.isfinite(critic_weight_decay) and critic_weight_decay >= 0)):
            raise ValueError(f"critic_weight_decay must be a finite number >= 0, got {critic_weight_decay!r}")
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)} (resolve 'auto' with "
                             f"resolve_precision first), got {precision!r}")
        if reward_norm is not None and not isinstance(reward_norm, RewardNormalizer):
            raise ArgumentTypeError(f"reward_norm must be a RewardNormalizer or None, got {type(reward_norm).__name__}")
        self.loss, self.target_updater, self.reward_norm = loss, target_updater, reward_norm
        self.actor_grad_clip = check_positive(actor_grad_clip, "actor_grad_clip")
        self.critic_grad_clip = (10.0 * self.n_agents if critic_grad_clip is None
                                 else check_positive(critic_grad_clip, "critic_grad_clip"))
        self.precision = precision
        self._autocast_dtype = torch.bfloat16 if precision == "bfloat16" else None  # None: no autocast
        # Every group's reward (one group: the loss's reward key); normalised over all agents together.
        rewards = [keys.reward for keys in getattr(loss, "group_keys", [loss.tensor_keys])]
        self.reward_keys = [("next", *(r if isinstance(r, tuple) else (r,))) for r in rewards]
        self.critic_params = list(loss.qvalue_network_params.values(True, True))
        self.actor_params = list(loss.actor_network_params.values(True, True))
        self.device = self.critic_params[0].device
        # A CPU without bfloat16 hardware gets the same arithmetic from float32 products (at about
        # float32's speed instead of 0.13x of it); a GPU without it is only warned about.
        self.bfloat16_gemms_in_float32 = computes_bfloat16_in_float32(precision, self.device)
        if precision == "bfloat16" and self.device.type != "cpu" and not has_fast_bfloat16(self.device):
            warnings.warn(f"precision='bfloat16' on {self.device} without bfloat16 support: the updates run "
                          "emulated and slower than with precision='float32'", RuntimeWarning, stacklevel=2)
        # fused: one kernel for all parameters instead of a Python loop of small ops per tensor.
        self.critic_optim = torch.optim.Adam(
            self.critic_params, lr=check_positive(lr_critic, "lr_critic"), weight_decay=critic_weight_decay,
            fused=True,
        )
        self.actor_optim = torch.optim.Adam(self.actor_params, lr=check_positive(lr_actor, "lr_actor"), fused=True)
        self.alpha_optim = (None if lr_alpha is None
                            else torch.optim.Adam([loss.log_alpha], lr=check_positive(lr_alpha, "lr_alpha")))

    def step(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on ``batch`` (its rewards are normalised in place; a batch on another
        device than the learner's is copied there first, and normalised in the copy).

        Returns:
            The loss's output, detached, plus ``critic_grad_norm`` and ``actor_grad_norm`` (mean
            over agents), both before clipping.
        """
        if not isinstance(batch, TensorDictBase):
            raise ArgumentTypeError(f"batch must be a TensorDict, got {type(batch).__name__}")
        # A no-op for a replay buffer stored on the learner's device; a batch without a device is
        # taken as it is (and keeps the in-place normalisation below).
        if batch.device is not None and batch.device != self.device:
            batch = batch.to(self.device)
        if self.reward_norm is not None:
            if len(self.reward_keys) == 1:
                batch.set(self.reward_keys[0], self.reward_norm(batch.get(self.reward_keys[0])))
            else:
                parts = [batch.get(key) for key in self.reward_keys]
                normalised = self.reward_norm(torch.cat(parts, dim=-2)).split([p.shape[-2] for p in parts], dim=-2)
                for key, part in zip(self.reward_keys, normalised):
                    batch.set(key, part)
        dtype = self._autocast_dtype
        # The backward pass's products are bfloat16 too: it runs inside the float32-products context.
        products = bfloat16_gemms_in_float32() if self.bfloat16_gemms_in_float32 else contextlib.nullcontext()
        with products:
            # Autocast covers the forward pass only; backward follows the forward's dtypes by itself.
            # Its device type is the parameters' (where the matrix products run), not the batch's.
            with torch.autocast(self.device.type, dtype=dtype, enabled=dtype is not None):
                out = self.loss(batch)
                total = out["loss_qvalue"] + out["loss_actor"]
                if self.alpha_optim is not None:
                    total = total + out["loss_alpha"]
            self.critic_optim.zero_grad(set_to_none=True)
            self.actor_optim.zero_grad(set_to_none=True)
            if self.alpha_optim is not None:
                self.alpha_optim.zero_grad(set_to_none=True)
            total.backward()
        critic_norm = torch.nn.utils.clip_grad_norm_(self.critic_params, self.critic_grad_clip)
        actor_norms = clip_grad_norm_per_agent(self.actor_params, self.actor_grad_clip, self.n_agents)
        self.critic_optim.step()
        self.actor_optim.step()
        if self.alpha_optim is not None:
            self.alpha_optim.step()
        self.target_updater.step()
        out = out.detach()
        out.set("critic_grad_norm", critic_norm.detach())
        out.set("actor_grad_norm", actor_norms.mean())
        return out

    def state_dict(self) -> dict[str, Any]:
        """The optimisers' states (``alpha_optim`` is ``None`` when alpha is fixed); the weights
        live in ``loss.state_dict()`` and the reward statistics in ``reward_norm.state_dict()``."""
        return {
            "critic_optim": self.critic_optim.state_dict(),
            "actor_optim": self.actor_optim.state_dict(),
            "alpha_optim": self.alpha_optim.state_dict() if self.alpha_optim is not None else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.actor_optim.load_state_dict(state["actor_optim"])
        if self.alpha_optim is not None and state["alpha_optim"] is not None:
            self.alpha_optim.load_state_dict(state["alpha_optim"])


def make_maac_updater(
    config: TrainConfig, loss, target_updater, reward_norm: RewardNormalizer | None = None,
    n_agents: int | None = None,
) -> MAACUpdater:
    """The :class:`MAACUpdater` of a :class:`TrainConfig` (its optimiser, clip, alpha and precision
    settings, ``"auto"`` precision resolved for the loss's device); ``reward_norm`` is used only
    when ``config.normalize_rewards``; ``n_agents``: all groups' agents (default ``config.n_agents``)."""
    device = next(iter(loss.parameters())).device
    return MAACUpdater(
        loss,
        target_updater,
        n_agents=config.n_agents if n_agents is None else n_agents,
        lr_actor=config.lr_actor,
        lr_critic=config.lr_critic,
        critic_weight_decay=config.critic_weight_decay,
        lr_alpha=config.lr_alpha if config.learn_alpha else None,
        actor_grad_clip=config.actor_grad_clip,
        critic_grad_clip=config.critic_grad_clip,
        reward_norm=reward_norm if config.normalize_rewards else None,
        precision=resolve_precision(config.precision, device),
    )
