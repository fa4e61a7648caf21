"""Seeded evaluation of any TorchRL policy on simple_spread: the paper's mean reward, returns, collisions, coverage.

:func:`evaluate` plays ``episodes`` episodes one after the other with
:func:`~torchrl_actor_attn.evaluation.episodes.play_episode`; episode ``k`` is reset with seed ``seed + k``
(``env.reset(seed=seed + k)``, which seeds mpe2's spawn RNG), so every policy sees the same initial
states for the same ``seed``, and episode 0 is the episode that
:func:`~torchrl_actor_attn.explain.explain_episode` and the TensorBoard ``explain/*`` images show
for that seed. Metrics are computed from the mpe2 world state after
every step (float64, ``env.world``), not from the rewards, and vectorised over agents and
landmarks:

* ``D`` = sum over landmarks of the distance to the nearest agent;
* ``C_i`` = number of other agents closer to agent ``i`` than the sum of their radii (0.3);
* ``paper_mean_reward`` = mean over agents and steps of ``-D - C_i - 1`` (MAAC's logged value on
  the original MPE, which counts an agent's collision with itself), averaged over episodes. At
  ``local_ratio = 0.5`` it equals ``2 * mean(r_i) - 1`` of the mpe2 rewards; this is checked in the
  tests, and the value does not depend on ``local_ratio``;
* collisions: a pair of agents closer than the sum of their radii. mpe2 spawns agents at rest, so
  the state after step 1 has the spawn positions: overlaps there are *spawn overlaps*
  (``spawn_overlap_episodes``, decided on the reset state) and are not the policy's doing.
  ``collision_episodes`` counts episodes with a collision in the state after any step ``t >= 2``;
* coverage: fraction of landmarks with an agent within ``coverage_radius`` (0.1, mpe2's own
  capture radius of ``terminate_on_success``/``benchmark_data``) in the final state.

The 95% confidence interval is the t-interval of the mean over episodes
(:func:`~torchrl_actor_attn.evaluation.statistics.mean_ci`: ``mean +- t(0.975, episodes - 1) * sd
/ sqrt(episodes)``, the sample standard deviation with ``ddof=1``); one episode gives ``(mean, mean)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torchrl.envs import EnvBase

from .._validation import check_int, check_seed
from ..envs import make_simple_spread_env
from ..envs.utils import env_max_cycles, env_world
from .episodes import episode_action_key, fork_devices, play_episode, policy_device
from .statistics import mean_ci

__all__ = ["EvaluationResult", "evaluate", "world_metrics"]

#: Distance within which an agent covers a landmark (mpe2's ``Scenario.CAPTURE_RADIUS``).
COVERAGE_RADIUS = 0.1


@dataclass
class EvaluationResult:
    """Metrics of :func:`evaluate`; means are over episodes unless said otherwise.

    Attributes:
        episodes: number of evaluated episodes.
        seed: episode ``k`` was reset with seed ``seed + k``.
        deterministic: whether the policy ran in ``ExplorationType.DETERMINISTIC`` mode.
        n_agents: number of agents.
        max_cycles: episode length limit of the env.
        steps_per_episode: mean number of steps played per episode.
        paper_mean_reward: mean over episodes of the per-episode mean over agents and steps of
            ``-D - C_i - 1`` (the paper's "mean reward").
        paper_mean_reward_std: sample std of the per-episode values (0 for one episode).
        paper_mean_reward_ci95: ``(low, high)`` normal-approximation 95% CI of the mean.
        mpe2_mean_reward: mean over agents and steps of the env's reward ``r_i``.
        return_per_agent: mean episode return (sum over steps of ``r_i``) of every agent.
        team_return: mean over episodes of the sum over agents and steps of ``r_i``.
        team_return_std: sample std over episodes of the team return.
        collision_episodes: episodes with a collision in the state after some step ``t >= 2``.
        spawn_overlap_episodes: episodes whose agents overlap at reset (counted separately).
        collisions_per_episode: mean number of colliding (unordered) pairs summed over all steps.
        collisions_after_spawn_per_episode: the same over steps ``t >= 2``.
        final_coverage: mean fraction of landmarks with an agent within ``coverage_radius`` at the
            end of the episode.
        all_covered_episodes: episodes ending with every landmark covered.
        final_distance: mean final ``D`` (sum over landmarks of the nearest agent's distance).
        final_mean_min_distance: mean final ``D / n_landmarks``.
        coverage_radius: the coverage threshold used.
        episode_paper_mean_reward: the per-episode ``paper_mean_reward`` values, in seed order.
    """

    episodes: int
    seed: int
    deterministic: bool
    n_agents: int
    max_cycles: int
    steps_per_episode: float
    paper_mean_reward: float
    paper_mean_reward_std: float
    paper_mean_reward_ci95: tuple[float, float]
    mpe2_mean_reward: float
    return_per_agent: list[float]
    team_return: float
    team_return_std: float
    collision_episodes: int
    spawn_overlap_episodes: int
    collisions_per_episode: float
    collisions_after_spawn_per_episode: float
    final_coverage: float
    all_covered_episodes: int
    final_distance: float
    final_mean_min_distance: float
    coverage_radius: float
    episode_paper_mean_reward: list[float] = field(default_factory=list, repr=False)

    @property
    def score(self) -> float:
        """What training keeps the best checkpoint by: :attr:`paper_mean_reward`."""
        return self.paper_mean_reward

    def to_dict(self) -> dict:
        """Plain JSON-serialisable dict (tuples become lists).

        Example:
            >>> import json
            >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
            >>> r = evaluate(NoOpPolicy(), episodes=1)
            >>> sorted(json.loads(json.dumps(r.to_dict())))[:3]
            ['all_covered_episodes', 'collision_episodes', 'collisions_after_spawn_per_episode']
        """
        out = asdict(self)
        out["paper_mean_reward_ci95"] = list(self.paper_mean_reward_ci95)
        return out


def world_metrics(
    agent_pos: np.ndarray,
    landmark_pos: np.ndarray,
    agent_size: np.ndarray,
    coverage_radius: float = COVERAGE_RADIUS,
) -> dict[str, np.ndarray]:
    """Per-state simple_spread quantities from positions, vectorised.

    Args:
        agent_pos: agent positions ``[N, 2]``.
        landmark_pos: landmark positions ``[L, 2]``.
        agent_size: agent radii ``[N]``.
        coverage_radius: distance under which an agent covers a landmark.

    Returns:
        ``D`` (scalar), ``C`` (``[N]`` other agents colliding with each agent), ``pairs`` (number
        of colliding unordered pairs), ``covered`` (``[L]`` bool) and ``paper`` (``[N]``,
        ``-D - C_i - 1``).

    Example:
        >>> m = world_metrics(np.array([[0.0, 0.0], [0.2, 0.0]]),
        ...                   np.array([[0.0, 0.05], [1.0, 0.0]]), np.array([0.15, 0.15]))
        >>> round(float(m["D"]), 6), m["C"].tolist(), int(m["pairs"]), m["covered"].tolist()
        (0.85, [1, 1], 1, [True, False])
    """
    lm_dist = np.linalg.norm(landmark_pos[:, None, :] - agent_pos[None, :, :], axis=-1)  # [L, N]
    nearest = lm_dist.min(axis=1)
    d = float(nearest.sum())
    ag_dist = np.linalg.norm(agent_pos[:, None, :] - agent_pos[None, :, :], axis=-1)
    colliding = ag_dist < (agent_size[:, None] + agent_size[None, :])
    np.fill_diagonal(colliding, False)
    c = colliding.sum(axis=1)
    return {
        "D": np.float64(d),
        "C": c,
        "pairs": np.int64(c.sum() // 2),
        "covered": nearest < coverage_radius,
        "paper": -d - c - 1.0,
    }


def _std(x: np.ndarray) -> float:
    return float(x.std(ddof=1)) if x.size > 1 else 0.0


def evaluate(
    policy,
    env: EnvBase | None = None,
    episodes: int = 100,
    seed: int = 0,
    deterministic: bool = True,
    n_agents: int | None = None,
    max_cycles: int | None = None,
    *,
    coverage_radius: float = COVERAGE_RADIUS,
) -> EvaluationResult:
    """Evaluate ``policy`` on seeded simple_spread episodes.

    Args:
        policy: any TorchRL policy for the env: a callable taking the env's tensordict and writing
            the env's action entry (``(group, "action")``), e.g. ``make_policy(env)``, a
            :mod:`~torchrl_actor_attn.modules.scripted` policy or a ``TargetAgentPolicy``. It is put in
            eval mode for the call (and its mode restored) and run under ``torch.no_grad()``.
        env: the env; ``None`` builds ``make_simple_spread_env(n_agents, max_cycles)``. Must expose
            the mpe2 world (``env.world`` or a wrapped mpe2 PettingZoo env) and a single group.
        episodes: number of episodes (>= 1); episode ``k`` uses reset seed ``seed + k``.
        seed: first episode seed (>= 0). torch's global RNG is also seeded with it inside a forked RNG
            state, so stochastic policies drawing from it are reproducible and the caller's RNG is
            untouched.
        deterministic: ``ExplorationType.DETERMINISTIC`` (argmax of a ``ProbabilisticActor``) if
            ``True``, else ``ExplorationType.RANDOM`` (sampling).
        n_agents: agents of the env to build (default 3); with ``env`` given it must match it.
        max_cycles: episode length of the env to build (default 25); with ``env`` given it must
            match it.
        coverage_radius: landmark coverage threshold (default 0.1).

    Returns:
        an :class:`EvaluationResult` (see its attributes and the module docstring).

    Example:
        >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
        >>> r = evaluate(NoOpPolicy(), episodes=2, seed=0)
        >>> r.episodes, r.n_agents, r.steps_per_episode
        (2, 3, 25.0)
        >>> r.paper_mean_reward < -1.0
        True
    """
    if not callable(policy):
        raise TypeError(f"policy must be callable (a TensorDict module), got {type(policy).__name__}")
    check_int(episodes, "episodes", 1)
    check_seed(seed)  # a negative seed would fail deep in gymnasium, after the policy is built
    if not isinstance(deterministic, bool):
        raise TypeError(f"deterministic must be a bool, got {deterministic!r}")
    if isinstance(coverage_radius, bool) or not isinstance(coverage_radius, (int, float)) or not coverage_radius > 0:
        raise ValueError(f"coverage_radius must be a positive number, got {coverage_radius!r}")
    if n_agents is not None:
        check_int(n_agents, "n_agents", 1)
    if max_cycles is not None:
        check_int(max_cycles, "max_cycles", 1)
    if env is None:
        env = make_simple_spread_env(
            n_agents=3 if n_agents is None else n_agents,
            max_cycles=25 if max_cycles is None else max_cycles,
        )
    elif not isinstance(env, EnvBase):
        raise TypeError(f"env must be a torchrl EnvBase or None, got {type(env).__name__}")

    world = env_world(env)
    env_agents = len(world.agents)
    if n_agents is not None and n_agents != env_agents:
        raise ValueError(f"n_agents={n_agents} but the env has {env_agents} agents")
    env_cycles = env_max_cycles(env)
    if max_cycles is not None and env_cycles is not None and max_cycles != env_cycles:
        raise ValueError(f"max_cycles={max_cycles} but the env has max_cycles={env_cycles}")
    horizon = env_cycles if env_cycles is not None else (25 if max_cycles is None else max_cycles)

    action_key = episode_action_key(policy, env)
    reward_key = ("next", *action_key[:-1], "reward")

    per_episode = {k: [] for k in ("paper", "returns", "steps", "spawn", "coll", "pairs",
                                    "pairs_after", "coverage", "all_cov", "final_d")}
    sizes = np.array([a.size for a in world.agents], dtype=np.float64)
    n_landmarks = len(world.landmarks)

    # One fork and one seed for all episodes (not one per episode): a stochastic policy's draws
    # run on from episode to episode, and episode 0 equals play_episode(policy, env, seed).
    # A policy on a GPU samples from that GPU's generator: fork it too (manual_seed seeds it).
    with torch.random.fork_rng(devices=fork_devices(policy_device(policy))):
        torch.manual_seed(seed)
        for k in range(episodes):
            rec = _EpisodeMetrics(world, sizes, coverage_radius, reward_key)
            play_episode(policy, env, seed + k, deterministic=deterministic, max_steps=horizon,
                         on_reset=rec.on_reset, on_step=rec.on_step, seed_torch=False)
            m, pairs = rec.last, rec.pairs
            per_episode["paper"].append(float(np.mean(rec.paper)))
            per_episode["returns"].append(np.sum(rec.rewards, axis=0))
            per_episode["steps"].append(len(rec.paper))
            per_episode["spawn"].append(int(rec.first["pairs"]) > 0)
            per_episode["coll"].append(any(p > 0 for p in pairs[1:]))
            per_episode["pairs"].append(sum(pairs))
            per_episode["pairs_after"].append(sum(pairs[1:]))
            per_episode["coverage"].append(float(m["covered"].mean()))
            per_episode["all_cov"].append(bool(m["covered"].all()))
            per_episode["final_d"].append(float(m["D"]))

    paper = np.asarray(per_episode["paper"])
    returns = np.stack(per_episode["returns"])  # [episodes, n_agents]
    team = returns.sum(axis=1)
    steps = np.asarray(per_episode["steps"], dtype=np.float64)
    mean = float(paper.mean())
    ci95 = mean_ci(paper)["ci95"] or [mean, mean]
    final_d = np.asarray(per_episode["final_d"])
    return EvaluationResult(
        episodes=episodes,
        seed=seed,
        deterministic=deterministic,
        n_agents=env_agents,
        max_cycles=horizon,
        steps_per_episode=float(steps.mean()),
        paper_mean_reward=mean,
        paper_mean_reward_std=_std(paper),
        paper_mean_reward_ci95=tuple(ci95),
        mpe2_mean_reward=float(returns.sum() / (steps.sum() * env_agents)),
        return_per_agent=[float(x) for x in returns.mean(axis=0)],
        team_return=float(team.mean()),
        team_return_std=_std(team),
        collision_episodes=int(sum(per_episode["coll"])),
        spawn_overlap_episodes=int(sum(per_episode["spawn"])),
        collisions_per_episode=float(np.mean(per_episode["pairs"])),
        collisions_after_spawn_per_episode=float(np.mean(per_episode["pairs_after"])),
        final_coverage=float(np.mean(per_episode["coverage"])),
        all_covered_episodes=int(sum(per_episode["all_cov"])),
        final_distance=float(final_d.mean()),
        final_mean_min_distance=float(final_d.mean() / n_landmarks),
        coverage_radius=float(coverage_radius),
        episode_paper_mean_reward=[float(x) for x in paper],
    )


class _EpisodeMetrics:
    """:func:`play_episode` callbacks that collect one episode's world metrics and rewards."""

    def __init__(self, world, sizes: np.ndarray, coverage_radius: float, reward_key: tuple) -> None:
        self.world, self.sizes, self.radius, self.reward_key = world, sizes, coverage_radius, reward_key
        self.paper: list[np.ndarray] = []
        self.rewards: list[np.ndarray] = []
        self.pairs: list[int] = []
        self.first: dict | None = None
        self.last: dict | None = None

    def _metrics(self) -> dict:
        return world_metrics(*_positions(self.world), self.sizes, self.radius)

    def on_reset(self, td) -> None:
        self.first = self._metrics()

    def on_step(self, td) -> None:
        m = self.last = self._metrics()
        self.paper.append(m["paper"])
        self.pairs.append(int(m["pairs"]))
        self.rewards.append(td.get(self.reward_key).reshape(-1).double().cpu().numpy())


def _positions(world) -> tuple[np.ndarray, np.ndarray]:
    agents = np.stack([np.asarray(a.state.p_pos, dtype=np.float64) for a in world.agents])
    landmarks = np.stack([np.asarray(lm.state.p_pos, dtype=np.float64) for lm in world.landmarks])
    return agents, landmarks
