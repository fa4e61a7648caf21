"""Build mpe2 ``simple_spread`` for TorchRL: :func:`make_simple_spread_env`."""

from __future__ import annotations

import numbers

import torch

from .._validation import check_int, check_seed
from .batched import BatchedSimpleSpreadEnv
from .simple_spread import MAX_AGENTS, MIN_AGENTS, SimpleSpreadEnv

__all__ = ["make_simple_spread_env"]


def make_simple_spread_env(
    n_agents: int = 3,
    max_cycles: int = 25,
    local_ratio: float = 0.5,
    seed: int | None = None,
    render: bool = False,
    device: torch.device | str | None = "cpu",
    lean: bool = True,
    num_envs: int | None = None,
    **kwargs,
) -> SimpleSpreadEnv | BatchedSimpleSpreadEnv:
    """Build mpe2 ``simple_spread`` (N agents, N landmarks, discrete actions) for TorchRL.

    Picklable as a factory (``functools.partial(make_simple_spread_env, n_agents=3)``), e.g. for
    multi-process collectors.

    Args:
        n_agents: number of agents and landmarks, an int in [2, 10].
        max_cycles: episode length in steps (episodes end by truncation), >= 1.
        local_ratio: weight of the local (collision) reward, in [0, 1]; the global
            (landmark-coverage) reward gets ``1 - local_ratio``.
        seed: seeds the env (``env.set_seed(seed)``); ``None`` leaves it unseeded.
        render: create with ``render_mode="rgb_array"`` so that :meth:`SimpleSpreadEnv.render_rgb`
            works.
        device: device of the output tensors (``None``: no device, like the stock wrapper's
            default; tensors then live on the CPU).
        lean: use :class:`SimpleSpreadEnv`'s fast path (same outputs as the stock wrapper).
            ``False`` runs the stock :class:`~torchrl.envs.PettingZooWrapper` code.
        num_envs: ``None`` (the default) builds one :class:`SimpleSpreadEnv` (batch size
            ``[]``). An int ``E >= 1`` builds a :class:`BatchedSimpleSpreadEnv` of ``E`` such envs
            (batch size ``[E]``; needs ``lean=True`` and ``render=False``), sub-env ``k`` seeded
            with ``seed + k``: each sub-env is exactly ``make_simple_spread_env(..., seed=seed + k)``.
        **kwargs: extra keyword arguments of ``mpe2.simple_spread_v3.parallel_env``
            (e.g. ``dynamic_rescaling``, ``terminate_on_success``). Partial observability
            (``num_agent_neighbors``/``num_landmark_neighbors``) is not supported here: use
            ``make_env("simple_spread", num_agent_neighbors=...)`` (the stock wrapper).

    Examples:
        >>> env = make_simple_spread_env(n_agents=3, seed=0)
        >>> td = env.rollout(25, break_when_any_done=False)
        >>> td["next", "agent", "reward"].shape, bool(td["next", "truncated"][-1])
        (torch.Size([25, 3, 1]), True)
    """
    n_agents = check_int(n_agents, "n_agents", MIN_AGENTS, MAX_AGENTS)
    max_cycles = check_int(max_cycles, "max_cycles", 1)
    if isinstance(local_ratio, bool) or not isinstance(local_ratio, numbers.Real):
        raise ValueError(f"local_ratio must be a number in [0, 1], got {local_ratio!r}")
    if not 0.0 <= float(local_ratio) <= 1.0:
        raise ValueError(f"local_ratio must be in [0, 1], got {local_ratio}")
    if seed is not None:
        seed = check_seed(seed)
    if not isinstance(render, bool):
        raise TypeError(f"render must be a bool, got {type(render).__name__}")
    if num_envs is not None:
        num_envs = check_int(num_envs, "num_envs", 1)
        if not lean:
            raise ValueError("num_envs needs lean=True (sub-envs are stepped with the lean code)")
        if render:
            raise ValueError("num_envs does not support render=True")
    for reserved in ("N", "continuous_actions", "render_mode"):
        if reserved in kwargs:
            raise ValueError(f"{reserved!r} is set by make_simple_spread_env; pass it differently")
    if num_envs is not None:
        env = BatchedSimpleSpreadEnv(
            [
                make_simple_spread_env(
                    n_agents, max_cycles, local_ratio, None, render, device, lean, **kwargs
                )
                for _ in range(num_envs)
            ]
        )
        if seed is not None:
            env.set_seed(seed)  # sub-env k: seed + k
        return env
    from mpe2 import simple_spread_v3

    pz_env = simple_spread_v3.parallel_env(
        N=n_agents,
        local_ratio=float(local_ratio),
        max_cycles=max_cycles,
        continuous_actions=False,
        render_mode="rgb_array" if render else None,
        **kwargs,
    )
    env = SimpleSpreadEnv(
        pz_env, lean=lean, use_mask=False, categorical_actions=True, device=device
    )
    if seed is not None:
        env.set_seed(seed)
    return env
