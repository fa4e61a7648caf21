"""Play one seeded episode of a TorchRL policy: the single episode loop behind :func:`evaluate`, :func:`explain_episode` and the TensorBoard images.

:func:`play_episode` resets the env with ``env.reset(seed=seed)`` (which seeds mpe2's spawn RNG),
then lets the policy act, under ``torch.no_grad()`` and the exploration type, until the env says
``done`` or the horizon is reached. What a caller records comes from two callbacks: ``on_reset``
sees the reset tensordict and ``on_step`` every transition right after ``env.step``, while the
mpe2 world already holds the state after that step. Because every episode that the package plays
for a seed goes through this one function, :func:`~torchrl_actor_attn.evaluation.evaluate`
episode 0 with ``seed=s``, ``explain_episode(policy, env, s)`` and the ``explain/*`` TensorBoard
images for ``eval_seed = s`` show the same episode.

**Torch's RNG** (stochastic policies sample from it): by default the episode runs in a forked RNG
state seeded with ``seed``, so the caller's RNG is left untouched and sampled actions are
reproducible. :func:`~torchrl_actor_attn.evaluation.evaluate` forks and seeds once with its first
seed and plays all its episodes with ``seed_torch=False``; its first episode therefore equals
``play_episode(policy, env, seed)``.

**Devices**: the env steps where it is (the CPU); a policy whose parameters are on another device
(a GPU) gets each step's tensordict moved there, and its output moved back before ``env.step``.
The forked RNG state includes that device's generator.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from .._validation import check_int, check_seed
from ..envs.utils import env_max_cycles

__all__ = ["episode_action_key", "episode_action_keys", "play_episode", "policy_device"]

Callback = Callable[[TensorDictBase], None]


def policy_device(policy) -> torch.device | None:
    """The device of a policy's first parameter (or buffer); ``None`` for one without tensors.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
        >>> policy_device(make_policy(make_simple_spread_env(), hidden=8)), policy_device(NoOpPolicy())
        (device(type='cpu'), None)
    """
    if not isinstance(policy, torch.nn.Module):
        return None
    for tensor in policy.parameters():
        return tensor.device
    for tensor in policy.buffers():
        return tensor.device
    return None


def fork_devices(device: torch.device | None) -> list[int]:
    """The CUDA devices whose RNG a ``torch.random.fork_rng`` around a policy on ``device`` must fork."""
    if device is None or device.type != "cuda":
        return []
    return [device.index if device.index is not None else torch.cuda.current_device()]


def episode_action_key(policy, env: EnvBase) -> tuple[str, ...]:
    """The env's action entry ``(group, "action")``, checked against what ``policy`` says it writes.

    Raises:
        TypeError: ``env`` is not a TorchRL env.
        ValueError: the env has more than one agent group, or the policy's ``out_keys`` do not
            include the env's action entry.

    Example:
        >>> from torchrl_actor_attn import make_simple_spread_env
        >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
        >>> episode_action_key(NoOpPolicy(), make_simple_spread_env(max_cycles=2))
        ('agent', 'action')
    """
    if not isinstance(env, EnvBase):
        raise TypeError(f"env must be a torchrl EnvBase, got {type(env).__name__}")
    action_keys = list(env.action_keys)
    if len(action_keys) != 1 or not isinstance(action_keys[0], tuple):
        raise ValueError(f"expected an env with a single agent group, the env has actions {action_keys}")
    action_key = action_keys[0]
    policy_out = getattr(policy, "out_keys", None)
    if policy_out is not None and action_key not in list(policy_out):
        raise ValueError(
            f"policy writes {list(policy_out)} but the env (group {action_key[0]!r}) expects {action_key!r}"
        )
    return action_key


def episode_action_keys(policy, env: EnvBase) -> list[tuple[str, ...]]:
    """Every group's action entry ``(group, "action")`` of the env, checked against what ``policy`` writes.

    Raises:
        TypeError: ``env`` is not a TorchRL env.
        ValueError: the policy's ``out_keys`` miss one of the env's action entries.

    Example:
        >>> from torchrl_actor_attn import make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_tag", max_cycles=2)
        >>> episode_action_keys(make_policy(env, hidden=8), env)
        [('adversary', 'action'), ('agent', 'action')]
    """
    if not isinstance(env, EnvBase):
        raise TypeError(f"env must be a torchrl EnvBase, got {type(env).__name__}")
    action_keys = list(env.action_keys)
    policy_out = getattr(policy, "out_keys", None)
    missing = [k for k in action_keys if policy_out is not None and k not in list(policy_out)]
    if missing:
        raise ValueError(f"policy writes {list(policy_out)} but the env expects {action_keys} (missing {missing})")
    return action_keys


def play_episode(
    policy,
    env: EnvBase,
    seed: int,
    *,
    deterministic: bool = True,
    max_steps: int | None = None,
    on_reset: Callback | None = None,
    on_step: Callback | None = None,
    seed_torch: bool = True,
) -> int:
    """Play one episode reset with ``env.reset(seed=seed)`` and report it through callbacks.

    Args:
        policy: a callable taking the env's tensordict and writing its action entry
            (``(group, "action")``), e.g. ``make_policy(env)`` or a
            :mod:`~torchrl_actor_attn.modules.scripted` policy. An ``nn.Module`` is put in eval mode for
            the episode and its mode restored afterwards.
        env: a TorchRL env (e.g. :func:`~torchrl_actor_attn.make_simple_spread_env`, or any scenario of
            :func:`~torchrl_actor_attn.envs.make_env`: the policy writes every group's action).
        seed: reset seed (>= 0); with ``seed_torch`` torch's RNG is seeded with it too.
        deterministic: ``ExplorationType.DETERMINISTIC`` (argmax of a ``ProbabilisticActor``) if
            ``True``, else ``ExplorationType.RANDOM`` (sampling).
        max_steps: steps to play at most (default: the env's ``max_cycles``); the episode ends
            earlier when the env reports ``done``.
        on_reset: called once with the tensordict returned by ``env.reset``.
        on_step: called after every ``env.step`` with the transition: its root holds the state the
            policy acted in and everything the policy wrote (action, logits, attention), ``"next"``
            the env's reply (reward, done, next observation). The mpe2 world already holds the
            state after the step. Called under ``torch.no_grad()`` and the exploration type.
        seed_torch: run the episode in a forked torch RNG state seeded with ``seed`` (the
            caller's RNG is untouched); ``False`` uses the caller's RNG as it is.

    Returns:
        the number of steps played.

    Raises:
        TypeError: ``policy`` is not callable or an argument has the wrong type.
        ValueError: ``max_steps`` is not given and the env's episode length is unknown, or the
            policy does not write the env's action entry.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=5)
        >>> actions = []
        >>> play_episode(make_policy(env, hidden=8), env, seed=3,
        ...              on_step=lambda td: actions.append(td["agent", "action"]))
        5
        >>> torch.stack(actions).shape
        torch.Size([5, 3])
    """
    if not callable(policy):
        raise TypeError(f"policy must be callable (a TensorDict module), got {type(policy).__name__}")
    seed = check_seed(seed)
    for name, flag in (("deterministic", deterministic), ("seed_torch", seed_torch)):
        if not isinstance(flag, bool):
            raise TypeError(f"{name} must be a bool, got {flag!r}")
    for name, fn in (("on_reset", on_reset), ("on_step", on_step)):
        if fn is not None and not callable(fn):
            raise TypeError(f"{name} must be callable or None, got {type(fn).__name__}")
    if not isinstance(env, EnvBase):
        raise TypeError(f"env must be a torchrl EnvBase, got {type(env).__name__}")
    if max_steps is None:
        horizon = env_max_cycles(env)
        if horizon is None:
            raise ValueError(f"cannot read the episode length of {type(env).__name__}; pass max_steps=")
    else:
        horizon = check_int(max_steps, "max_steps", 1)
    action_keys = episode_action_keys(policy, env)

    module = policy if isinstance(policy, torch.nn.Module) else None
    was_training = module.training if module is not None else False
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    device = policy_device(policy)
    # manual_seed seeds every CUDA generator too: fork the policy's, so the caller's is untouched.
    rng = torch.random.fork_rng(devices=fork_devices(device)) if seed_torch else contextlib.nullcontext()
    steps = 0
    try:
        if module is not None:
            module.eval()
        with rng, torch.no_grad(), set_exploration_type(exploration):
            if seed_torch:
                torch.manual_seed(seed)
            td = env.reset(seed=seed)
            if on_reset is not None:
                on_reset(td)
            for _ in range(horizon):
                env_td = td
                if device is not None and td.device != device:
                    td = td.to(device)  # observations to the policy's device, its output back below
                out = policy(td)
                td = out if out is not None else td
                if td.device != env_td.device and env_td.device is not None:
                    td = td.to(env_td.device)
                for action_key in action_keys:
                    if td.get(action_key, None) is None:
                        raise ValueError(f"policy did not write the env's action entry {action_key!r}")
                td = env.step(td)
                steps += 1
                if on_step is not None:
                    on_step(td)
                done = bool(td.get(("next", "done")).any())
                td = step_mdp(td)
                if done:
                    break
    finally:
        if module is not None:
            module.train(was_training)
    return steps
