"""Evaluation on any scenario: every agent group's episode return (:func:`evaluate_returns`).

:func:`~torchrl_actor_attn.evaluation.evaluate` measures simple_spread (the paper's reward,
collisions, coverage). Other scenarios have no such metric, and several are competitive
(``simple_tag``: predators and prey), so their evaluation reports each group's own return: the
sum over an episode's steps of an agent's reward, averaged over the group's agents and the
episodes. Episodes are played by :func:`~torchrl_actor_attn.evaluation.play_episode` with reset
seeds ``seed, seed + 1, ...``, the deterministic policy by default.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torchrl.envs import EnvBase

from .._validation import check_int, check_seed
from ..envs.utils import env_max_cycles
from .episodes import episode_action_keys, fork_devices, play_episode, policy_device
from .statistics import mean_ci

__all__ = ["ReturnsResult", "evaluate_returns"]


@dataclass
class ReturnsResult:
    """What :func:`evaluate_returns` measured; means are over episodes.

    Attributes:
        episodes: number of evaluated episodes.
        seed: episode ``k`` was reset with seed ``seed + k``.
        deterministic: whether the policy ran in ``ExplorationType.DETERMINISTIC`` mode.
        steps_per_episode: mean number of steps played per episode.
        group_return: group -> mean episode return of its agents.
        group_return_ci95: group -> t-interval (95%) over episodes of that mean (``None`` for one episode).
        mean_return: mean episode return over all agents of all groups (what training keeps the
            best checkpoint by: :attr:`score`).
        mean_return_std: sample std over episodes of the per-episode mean over all agents.
        return_per_agent: group -> each agent's mean episode return.
        episode_mean_return: the per-episode mean over all agents, in seed order.
    """

    episodes: int
    seed: int
    deterministic: bool
    steps_per_episode: float
    group_return: dict[str, float]
    group_return_ci95: dict[str, list[float] | None]
    mean_return: float
    mean_return_std: float
    return_per_agent: dict[str, list[float]]
    episode_mean_return: list[float] = field(default_factory=list, repr=False)

    @property
    def score(self) -> float:
        """:attr:`mean_return`."""
        return self.mean_return

    def to_dict(self) -> dict:
        """Plain JSON-serialisable dict."""
        return asdict(self)


def evaluate_returns(policy, env: EnvBase, episodes: int = 20, seed: int = 0, deterministic: bool = True) -> ReturnsResult:
    """Every group's mean episode return of ``policy`` on seeded episodes of ``env``.

    Args:
        policy: a TorchRL policy writing every group's ``(group, "action")``, e.g. ``make_policy(env)``.
        env: a TorchRL multi-agent env, e.g. :func:`~torchrl_actor_attn.envs.make_env`; one group or several.
        episodes: number of episodes (>= 1); episode ``k`` uses reset seed ``seed + k``.
        seed: first episode seed (>= 0); torch's RNG is seeded with it in a forked state (the caller's is untouched).
        deterministic: argmax actions (``True``) or sampled ones.

    Example:
        >>> from torchrl_actor_attn import make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_tag", max_cycles=5)
        >>> r = evaluate_returns(make_policy(env, hidden=8), env, episodes=2)
        >>> sorted(r.group_return), r.steps_per_episode
        (['adversary', 'agent'], 5.0)
    """
    if not callable(policy):
        raise TypeError(f"policy must be callable (a TensorDict module), got {type(policy).__name__}")
    check_int(episodes, "episodes", 1)
    check_seed(seed)
    if not isinstance(deterministic, bool):
        raise TypeError(f"deterministic must be a bool, got {deterministic!r}")
    action_keys = episode_action_keys(policy, env)
    # Every group's prefix, e.g. ("adversary",), in group_map order (the modules' agent order).
    group_map = getattr(env, "group_map", None)
    groups = [(g,) for g in group_map] if group_map else [key[:-1] for key in action_keys]
    horizon = env_max_cycles(env)
    returns: dict[tuple, list[np.ndarray]] = {g: [] for g in groups}
    steps = []
    with torch.random.fork_rng(devices=fork_devices(policy_device(policy))):
        torch.manual_seed(seed)
        for k in range(episodes):
            episode = {g: [] for g in groups}

            def on_step(td, episode=episode):
                for g in groups:
                    episode[g].append(td.get(("next", *g, "reward")).reshape(-1).double().cpu().numpy())

            steps.append(play_episode(policy, env, seed + k, deterministic=deterministic, max_steps=horizon,
                                      on_step=on_step, seed_torch=False))
            for g in groups:
                returns[g].append(np.sum(episode[g], axis=0))
    per_group = {g: np.stack(r) for g, r in returns.items()}  # [episodes, n agents of g]
    everyone = np.concatenate(list(per_group.values()), axis=1)
    episode_mean = everyone.mean(axis=1)
    name = {g: "/".join(g) for g in groups}
    return ReturnsResult(
        episodes=episodes,
        seed=seed,
        deterministic=deterministic,
        steps_per_episode=float(np.mean(steps)),
        group_return={name[g]: float(r.mean()) for g, r in per_group.items()},
        group_return_ci95={name[g]: mean_ci(r.mean(axis=1))["ci95"] for g, r in per_group.items()},
        mean_return=float(episode_mean.mean()),
        mean_return_std=float(episode_mean.std(ddof=1)) if episodes > 1 else 0.0,
        return_per_agent={name[g]: [float(x) for x in r.mean(axis=0)] for g, r in per_group.items()},
        episode_mean_return=[float(x) for x in episode_mean],
    )
