"""Record one seeded episode for explanation: :class:`ExplanationEpisode` and :func:`explain_episode`.

The episode is played by :func:`~torchrl_actor_attn.evaluation.episodes.play_episode`, the loop that
:func:`~torchrl_actor_attn.evaluation.evaluate` uses too: ``explain_episode(policy, env, seed)`` is
episode 0 of ``evaluate(policy, env, seed=seed)`` (same reset, same torch seed, same actions).

**Steps.** Step ``s`` (1-based, as in the paper) shows the state in which the agents chose their
``s``-th action, and the attention of that decision: ``agent_pos[s - 1]`` and
``actor_attention[s - 1]``.
"""

from __future__ import annotations

import numbers
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .._validation import check_seed
from ..envs.utils import env_group, env_world
from ..evaluation.episodes import play_episode

# ---------------------------------------------------------------------------------------- record


@dataclass
class ExplanationEpisode:
    """One episode as the explanation figures need it (numpy arrays, ``T`` steps, ``N`` agents).

    Attributes:
        agent_pos: ``[T + 1, N, 2]`` agent positions; row ``t`` is the state before action
            ``t + 1`` (row 0 the reset state, row ``T`` the final state).
        landmark_pos: ``[L, 2]`` landmark positions (landmarks do not move in simple_spread).
        actor_attention: ``[T, N, N]``; row ``[t, i]`` is agent ``i``'s attention over the other
            agents when choosing action ``t + 1`` (zero diagonal, rows sum to one).
        critic_attention: ``[T, N, H, N]`` attention of the critic's ``H`` heads (agent ``i``'s
            query over the other agents' state-action encodings, evaluated at the actions taken),
            or ``None``.
        actions: ``[T, N]`` actions taken (``None`` for hand-built episodes).
        logits: ``[T, N, n_actions]`` action logits, or ``None``.
        rewards: ``[T, N]`` mpe2 rewards, or ``None``.
        observations: ``[T, N, obs_dim]`` the observations the actions were chosen from, or ``None``.
        agent_size: ``[N]`` agent radii (default 0.15, mpe2's).
        landmark_size: ``[L]`` landmark radii (default 0.05).
        seed: reset seed of the episode, if known.
        steps: the steps to draw by default (1-based), e.g. ``(1, 2, 3, 4)``.

    Example:
        >>> ep = ExplanationEpisode(
        ...     agent_pos=np.zeros((3, 3, 2)), landmark_pos=np.ones((3, 2)),
        ...     actor_attention=np.full((2, 3, 3), 0.5) * (1 - np.eye(3)))
        >>> ep.n_steps, ep.n_agents, ep.steps
        (2, 3, (1, 2))
    """

    agent_pos: np.ndarray
    landmark_pos: np.ndarray
    actor_attention: np.ndarray
    critic_attention: np.ndarray | None = None
    actions: np.ndarray | None = None
    logits: np.ndarray | None = None
    rewards: np.ndarray | None = None
    observations: np.ndarray | None = None
    agent_size: np.ndarray | None = None
    landmark_size: np.ndarray | None = None
    seed: int | None = None
    steps: tuple[int, ...] = ()

    def __post_init__(self):
        self.agent_pos = _as_array(self.agent_pos, "agent_pos", 3)
        self.landmark_pos = _as_array(self.landmark_pos, "landmark_pos", 2)
        self.actor_attention = _as_array(self.actor_attention, "actor_attention", 3)
        t1, n, d = self.agent_pos.shape
        if d != 2 or n < 2:
            raise ValueError(f"agent_pos must be [T + 1, N >= 2, 2], got {list(self.agent_pos.shape)}")
        if self.landmark_pos.shape[-1] != 2:
            raise ValueError(f"landmark_pos must be [L, 2], got {list(self.landmark_pos.shape)}")
        if self.actor_attention.shape != (t1 - 1, n, n) or t1 < 2:
            raise ValueError(
                f"actor_attention must be [T, N, N] = {[t1 - 1, n, n]} for agent_pos "
                f"{list(self.agent_pos.shape)} (T >= 1), got {list(self.actor_attention.shape)}"
            )
        if self.critic_attention is not None:
            self.critic_attention = _as_array(self.critic_attention, "critic_attention", 4)
            c = self.critic_attention.shape
            if c[:2] != (t1 - 1, n) or c[3] != n:
                raise ValueError(f"critic_attention must be [T, N, heads, N] with T={t1 - 1}, N={n}, got {list(c)}")
        for name in ("actions", "rewards"):
            value = getattr(self, name)
            if value is not None:
                value = np.asarray(value)
                if value.shape != (t1 - 1, n):
                    raise ValueError(f"{name} must be [T, N] = {[t1 - 1, n]}, got {list(value.shape)}")
                setattr(self, name, value)
        for name in ("logits", "observations"):
            value = getattr(self, name)
            if value is not None:
                value = _as_array(value, name, 3)
                if value.shape[:2] != (t1 - 1, n):
                    raise ValueError(f"{name} must be [T, N, *] with T={t1 - 1}, N={n}, got {list(value.shape)}")
                setattr(self, name, value)
        self.agent_size = _sizes(self.agent_size, n, 0.15, "agent_size")
        self.landmark_size = _sizes(self.landmark_size, len(self.landmark_pos), 0.05, "landmark_size")
        self.steps = tuple(self.steps) if self.steps else tuple(range(1, t1))
        self._check_steps(self.steps)

    @property
    def n_steps(self) -> int:
        """Number of steps ``T``."""
        return self.actor_attention.shape[0]

    @property
    def n_agents(self) -> int:
        """Number of agents ``N``."""
        return self.agent_pos.shape[1]

    def attention(self, source: str = "actor") -> np.ndarray:
        """``[T, N, N]`` attention: ``"actor"``, or ``"critic"`` (mean over the critic's heads)."""
        if source == "actor":
            return self.actor_attention
        if source == "critic":
            if self.critic_attention is None:
                raise ValueError("this episode has no critic attention (explain_episode(..., critic=...))")
            return self.critic_attention.mean(axis=2)
        raise ValueError(f"attention source must be 'actor' or 'critic', got {source!r}")

    def _check_steps(self, steps: Sequence[int]) -> tuple[int, ...]:
        steps = tuple(steps)
        if not steps:
            raise ValueError("steps must not be empty")
        for s in steps:
            if isinstance(s, bool) or not isinstance(s, numbers.Integral) or not 1 <= s <= self.n_steps:
                raise ValueError(f"steps must be ints in [1, {self.n_steps}] (1-based), got {list(steps)}")
        return tuple(int(s) for s in steps)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready lists of every recorded array."""
        out: dict[str, Any] = {"seed": self.seed, "steps": list(self.steps), "n_steps": self.n_steps}
        for name in ("agent_pos", "landmark_pos", "actor_attention", "critic_attention", "actions",
                     "rewards", "agent_size", "landmark_size"):
            value = getattr(self, name)
            out[name] = None if value is None else np.round(np.asarray(value, dtype=float), 5).tolist()
        if self.actions is not None:
            out["actions"] = np.asarray(self.actions).astype(int).tolist()
        return out


def _as_array(value, name: str, ndim: int) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        value = value.detach().cpu().numpy()
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be an array of numbers, got {type(value).__name__}") from err
    if arr.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {list(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


def _sizes(value, n: int, default: float, name: str) -> np.ndarray:
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (n,) or not (arr > 0).all():
        raise ValueError(f"{name} must hold {n} positive radii, got {arr.tolist()}")
    return arr


def explain_episode(
    policy,
    env,
    seed: int = 0,
    steps: Iterable[int] = range(1, 5),
    *,
    critic=None,
    deterministic: bool = True,
    max_steps: int | None = None,
) -> ExplanationEpisode:
    """Play one seeded episode with ``policy`` and record what the explanation figures need.

    Args:
        policy: a TorchRL policy writing ``(group, "action")`` and ``(group, "actor_attention")``
            (:func:`~torchrl_actor_attn.make_policy` of a variant with an actor head, or a
            :class:`~torchrl_actor_attn.modules.scripted.TargetAgentPolicy` around one).
        env: a :func:`~torchrl_actor_attn.make_simple_spread_env` env (its mpe2 world is read).
        seed: reset seed (``env.reset(seed=seed)``, as :func:`~torchrl_actor_attn.evaluation.evaluate`
            seeds episode ``k`` with ``seed + k``); torch's RNG is seeded with it too, in a forked
            RNG state, for sampled actions (see :func:`~torchrl_actor_attn.evaluation.episodes.play_episode`).
        steps: the steps (1-based) to draw by default; must lie within the episode.
        critic: optional attention critic (e.g. :func:`load_critic`); its attention is recorded at
            the actions taken.
        deterministic: arg-max actions (``True``) or sampled ones.
        max_steps: steps to play at most (default: the env's ``max_cycles``; a ``ValueError``
            says so when the env does not tell it).

    Returns:
        an :class:`ExplanationEpisode`.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=5)
        >>> ep = explain_episode(make_policy(env, hidden=8), env, seed=3)
        >>> ep.agent_pos.shape, ep.actor_attention.shape, ep.steps
        ((6, 3, 2), (5, 3, 3), (1, 2, 3, 4))
    """
    if not callable(policy):
        raise TypeError(f"policy must be a callable TensorDict module, got {type(policy).__name__}")
    seed = check_seed(seed)
    world = env_world(env)
    group = env_group(env)
    att_key, action_key = (group, "actor_attention"), (group, "action")
    records: dict[str, list] = {k: [] for k in ("pos", "att", "catt", "act", "logits", "rew", "obs")}
    landmark_pos: list[np.ndarray] = []  # filled at reset (landmarks do not move)

    def positions() -> np.ndarray:
        return np.array([a.state.p_pos for a in world.agents], dtype=np.float64)

    def on_reset(td) -> None:
        landmark_pos.append(np.array([lm.state.p_pos for lm in world.landmarks], dtype=np.float64))
        records["pos"].append(positions())

    def on_step(td) -> None:
        # td is the transition: its root holds what the policy saw and wrote, the world the next state
        att = td.get(att_key, None)
        if att is None:
            raise ValueError(
                f"the policy wrote no actor-attention at {att_key!r}: explanations need a "
                "variant with an actor head (ac-head, a-head, *-share)"
            )
        records["obs"].append(td.get((group, "observation")).numpy().copy())
        records["att"].append(att.numpy().copy())
        records["act"].append(td.get(action_key).numpy().copy())
        logits = td.get((group, "logits"), None)
        if logits is not None:
            records["logits"].append(logits.numpy().copy())
        if critic is not None:
            ctd = critic(td.select((group, "observation"), action_key).clone())
            catt = ctd.get((group, "critic_attention"), None)
            if catt is None:
                raise ValueError("the critic wrote no (group, 'critic_attention'): pass an AttentionCritic")
            records["catt"].append(catt.numpy().copy())
        records["rew"].append(td.get(("next", group, "reward")).reshape(-1).numpy().copy())
        records["pos"].append(positions())

    critic_training = critic.training if isinstance(critic, torch.nn.Module) else None
    try:
        if critic_training is not None:
            critic.eval()
        play_episode(policy, env, seed, deterministic=deterministic, max_steps=max_steps,
                     on_reset=on_reset, on_step=on_step)
    finally:
        if critic_training is not None:
            critic.train(critic_training)
    n_steps = len(records["att"])
    steps = tuple(s for s in steps)
    return ExplanationEpisode(
        agent_pos=np.stack(records["pos"]),
        landmark_pos=landmark_pos[0],
        actor_attention=np.stack(records["att"]),
        critic_attention=np.stack(records["catt"]) if records["catt"] else None,
        actions=np.stack(records["act"]),
        logits=np.stack(records["logits"]) if len(records["logits"]) == n_steps else None,
        rewards=np.stack(records["rew"]),
        observations=np.stack(records["obs"]),
        agent_size=np.array([a.size for a in world.agents]),
        landmark_size=np.array([lm.size for lm in world.landmarks]),
        seed=seed,
        steps=steps,
    )


