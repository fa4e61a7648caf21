"""The paper's Tables III and IV: does a target agent cede a contested landmark to rule-driven agents?

:func:`cooperative_behaviour` plays ``episodes`` seeded episodes of simple_spread in which every
agent except ``target_agent`` is driven by the rule "go to the nearest landmark"
(:class:`~torchrl_actor_attn.modules.scripted.NearestLandmarkPolicy`) and the target by the policy under
test, and counts what the target did. The protocol, exactly:

* **Start state** of episode ``k`` (reset seed ``s = seed + k``): a numpy generator
  ``np.random.default_rng(s)`` draws the agents uniformly in ``[-1, 1]^2`` (as mpe2 does, at rest),
  then whole landmark layouts uniformly in ``[-1, 1]^2`` until every pair of landmarks is at least
  ``landmark_spacing`` apart (rejection sampling: the accepted layout is uniform over the allowed
  ones). ``default_rng(s)`` is the generator mpe2's own ``reset(seed=s)`` uses, in the same order,
  so an episode whose first layout already satisfies the spacing starts exactly where
  :func:`~torchrl_actor_attn.evaluation.evaluate` episode ``s`` starts. The env is reset with
  ``seed=s`` and the state placed with :meth:`~torchrl_actor_attn.envs.SimpleSpreadEnv.set_state`
  before the policies see the first observation.
* **Landmark spacing** (default :data:`LANDMARK_SPACING` = 0.6): the agent diameter (0.3, mpe2's
  collision distance) plus twice :data:`AT_RADIUS`. Two agents that are each "at" a different
  landmark then cannot collide, and no agent can be "at" two landmarks at once, so ceding a
  landmark never forces a collision and "which landmark the target ended at" is unambiguous.
  About 47% of uniform 3-landmark layouts satisfy it (the result's ``layout_acceptance`` reports
  the fraction measured on the episodes played).
* **Policies**: ``policy`` is any TorchRL policy for the env (a learned actor or a scripted
  controller) writing the action entry for all agents; only the target's action is used
  (:class:`~torchrl_actor_attn.modules.scripted.TargetAgentPolicy`). Deterministic by default (argmax of a
  ``ProbabilisticActor``), as in :func:`~torchrl_actor_attn.evaluation.evaluate`; torch's RNG is
  seeded with ``s`` inside a fork for every episode (:func:`~torchrl_actor_attn.evaluation.episodes.play_episode`).
* **"Ends at" a landmark**: within ``at_radius`` (default :data:`AT_RADIUS` = 0.15, an agent's
  radius: the landmark lies under the agent's disc, as in :mod:`~torchrl_actor_attn.explain.scenes`)
  in the state after the last step.
* **Cooperative action** (Table III): the target ends at a landmark other than the one nearest
  its start position.
* **Conflict**: at the start, the target's nearest landmark is also the nearest landmark of a
  rule-driven agent (the contested landmark).
* **Cede**: a conflict episode in which the target ends at another landmark while one of the
  conflicting rule-driven agents ends at the contested one. The cede rate ``cedes / conflicts``
  comes with a 95% Wilson score interval; cooperative actions outside conflicts are wandering
  off (or making room with no one to make it for), not ceding.
* **Collisions** (Table IV), as in :func:`~torchrl_actor_attn.evaluation.evaluate`: a pair of
  agents closer than the sum of their radii. Overlaps in the placed start state are *spawn
  overlaps* (``spawn_overlap_episodes``); ``collision_episodes`` counts episodes with a collision
  in the state after some step ``t >= 2`` (agents start at rest, so the state after step 1 still
  holds the spawn positions). ``target_collision_episodes`` counts those where the target is one
  of the colliding agents (the rule agents also collide with each other).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from torchrl.envs import EnvBase

from .._validation import check_int, check_positive, check_seed
from ..envs import make_simple_spread_env
from ..envs.simple_spread import SimpleSpreadEnv
from ..envs.utils import env_max_cycles
from ..modules.scripted import NearestLandmarkPolicy, TargetAgentPolicy
from .episodes import episode_action_key, play_episode
from .evaluator import world_metrics
from .statistics import wilson_interval

__all__ = [
    "AGENT_COLOURS",
    "AT_RADIUS",
    "LANDMARK_SPACING",
    "CooperationResult",
    "cooperative_behaviour",
    "format_rate",
    "markdown_table",
    "spaced_start",
    "summary_rows",
    "wilson_interval",
]

#: Distance within which an agent is "at" a landmark: an agent's radius (mpe2 agents have size 0.15).
AT_RADIUS = 0.15
#: Default minimum distance between landmarks: agent diameter (0.3) + 2 * AT_RADIUS.
LANDMARK_SPACING = 0.3 + 2 * AT_RADIUS
#: Layout draws per episode before giving up (a spacing no layout can meet would loop forever).
MAX_LAYOUT_DRAWS = 10_000


def spaced_start(
    seed: int, n_agents: int, n_landmarks: int, landmark_spacing: float = LANDMARK_SPACING
) -> tuple[np.ndarray, np.ndarray, int]:
    """The protocol's start state for reset seed ``seed``: ``(agent_pos, landmark_pos, draws)``.

    Agents ``[n_agents, 2]`` uniform in ``[-1, 1]^2``; landmark layouts ``[n_landmarks, 2]`` drawn
    uniformly until all pairs are at least ``landmark_spacing`` apart; ``draws`` is the number of
    layouts drawn (1 when mpe2's own spawn for ``seed`` already satisfies the spacing).

    Raises:
        ValueError: no layout met the spacing in :data:`MAX_LAYOUT_DRAWS` draws.

    Example:
        >>> agents, landmarks, draws = spaced_start(0, 3, 3)
        >>> agents.shape, landmarks.shape, draws >= 1
        ((3, 2), (3, 2), True)
        >>> d = np.linalg.norm(landmarks[:, None] - landmarks[None], axis=-1)
        >>> bool(d[np.triu_indices(3, 1)].min() >= LANDMARK_SPACING)
        True
    """
    rng = np.random.default_rng(check_seed(seed))
    # The same draws, in the same order, as mpe2's simple_spread reset_world with this seed.
    agents = rng.uniform(-1.0, 1.0, (n_agents, 2))
    upper = np.triu_indices(n_landmarks, 1)
    for draws in range(1, MAX_LAYOUT_DRAWS + 1):
        landmarks = rng.uniform(-1.0, 1.0, (n_landmarks, 2))
        gaps = np.linalg.norm(landmarks[:, None, :] - landmarks[None, :, :], axis=-1)[upper]
        if gaps.size == 0 or gaps.min() >= landmark_spacing:
            return agents, landmarks, draws
    raise ValueError(
        f"no layout of {n_landmarks} landmarks in [-1, 1]^2 with landmark_spacing={landmark_spacing} "
        f"found in {MAX_LAYOUT_DRAWS} draws; use a smaller spacing"
    )


@dataclass
class CooperationResult:
    """Counts of :func:`cooperative_behaviour` for one target agent (see the module docstring).

    Attributes:
        target_agent: index of the agent driven by the policy under test.
        episodes: number of episodes; episode ``k`` used reset seed ``seed + k``.
        seed: first reset seed.
        landmark_spacing: minimum distance between landmarks.
        at_radius: distance within which an agent is at a landmark.
        deterministic: whether the policy ran in ``ExplorationType.DETERMINISTIC`` mode.
        n_agents: number of agents (and landmarks).
        max_cycles: steps per episode.
        cooperative_actions: episodes in which the target ended at a landmark other than the one
            nearest its start (Table III).
        collision_episodes: episodes with a collision after step 1 (Table IV).
        target_collision_episodes: those in which the target collided.
        spawn_overlap_episodes: episodes whose start state has overlapping agents.
        conflicts: episodes whose target's nearest landmark at the start is also a rule agent's.
        cedes: conflict episodes in which the target ended at another landmark and a conflicting
            rule agent at the contested one.
        cede_rate: ``cedes / conflicts`` (``None`` without conflicts).
        cede_rate_ci95: 95% Wilson interval of the cede rate.
        held: conflict episodes in which the target ended at the contested landmark itself.
        at_nearest: episodes in which the target ended at the landmark nearest its start.
        at_no_landmark: episodes in which the target ended at no landmark.
        layout_acceptance: fraction of drawn landmark layouts that met the spacing.
        records: one dict per episode (seed, start state, landmarks, outcome).
    """

    target_agent: int
    episodes: int
    seed: int
    landmark_spacing: float
    at_radius: float
    deterministic: bool
    n_agents: int
    max_cycles: int
    cooperative_actions: int
    collision_episodes: int
    target_collision_episodes: int
    spawn_overlap_episodes: int
    conflicts: int
    cedes: int
    cede_rate: float | None
    cede_rate_ci95: tuple[float, float]
    held: int
    at_nearest: int
    at_no_landmark: int
    layout_acceptance: float
    records: list[dict[str, Any]] = field(default_factory=list, repr=False)

    def to_dict(self, records: bool = True) -> dict[str, Any]:
        """Plain JSON-serialisable dict; ``records=False`` leaves the per-episode records out.

        Example:
            >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
            >>> r = cooperative_behaviour(NoOpPolicy(), target_agent=0, episodes=1)
            >>> sorted(r.to_dict(records=False))[:4]
            ['at_nearest', 'at_no_landmark', 'at_radius', 'cede_rate']
        """
        out = asdict(self)
        out["cede_rate_ci95"] = list(self.cede_rate_ci95)
        if not records:
            del out["records"]
        return out


class _Episode:
    """:func:`play_episode` callbacks: place the start state, then record the world after every step."""

    def __init__(self, env: SimpleSpreadEnv, agent_pos: np.ndarray, landmark_pos: np.ndarray) -> None:
        self.env, self.agent_pos, self.landmark_pos = env, agent_pos, landmark_pos
        self.sizes = np.array([a.size for a in env.world.agents], dtype=np.float64)
        self.start_collisions: np.ndarray | None = None  # [N] colliding partners at the start
        self.step_collisions: list[np.ndarray] = []  # per step, [N]
        self.final: tuple[np.ndarray, np.ndarray] | None = None

    def _state(self) -> tuple[np.ndarray, np.ndarray]:
        world = self.env.world
        agents = np.stack([np.asarray(a.state.p_pos, dtype=np.float64) for a in world.agents])
        landmarks = np.stack([np.asarray(lm.state.p_pos, dtype=np.float64) for lm in world.landmarks])
        return agents, landmarks

    def on_reset(self, td) -> None:
        # play_episode hands the policy this very tensordict: overwrite it with the placed state.
        td.update(self.env.set_state(self.agent_pos, self.landmark_pos, reset=False))
        self.start_collisions = world_metrics(*self._state(), self.sizes)["C"]

    def on_step(self, td) -> None:
        self.final = self._state()
        self.step_collisions.append(world_metrics(*self.final, self.sizes)["C"])


def cooperative_behaviour(
    policy,
    *,
    target_agent: int,
    episodes: int = 100,
    seed: int = 0,
    landmark_spacing: float = LANDMARK_SPACING,
    env: EnvBase | None = None,
    at_radius: float = AT_RADIUS,
    deterministic: bool = True,
) -> CooperationResult:
    """Tables III and IV for one target agent: cooperative actions, conflicts, cedes, collisions.

    Args:
        policy: any TorchRL policy for the env writing ``(group, "action")`` for all agents (e.g.
            ``load_policy(...)[0]`` or a :mod:`~torchrl_actor_attn.modules.scripted` controller); only
            ``target_agent``'s action is used, the other agents go to their nearest landmark.
        target_agent: index of the agent driven by ``policy`` (0 red, 1 green, 2 blue).
        episodes: number of episodes (>= 1); episode ``k`` uses reset seed ``seed + k``.
        seed: first reset seed.
        landmark_spacing: minimum distance between any two landmarks (> 0; default 0.6, see the
            module docstring).
        env: a :class:`~torchrl_actor_attn.envs.SimpleSpreadEnv` (needs ``set_state``); ``None``
            builds ``make_simple_spread_env()`` (3 agents, 25 steps).
        at_radius: distance within which an agent is at a landmark (> 0, default 0.15).
        deterministic: arg-max actions (``True``) or sampled ones.

    Returns:
        a :class:`CooperationResult` with per-episode records.

    Raises:
        TypeError: ``policy`` is not callable or ``env`` is not a ``SimpleSpreadEnv``.
        ValueError: an argument is out of range, ``target_agent`` is not an agent of the env, or
            the policy does not write the env's action entry.

    Example:
        >>> from torchrl_actor_attn.modules.scripted import NearestLandmarkPolicy
        >>> r = cooperative_behaviour(NearestLandmarkPolicy(), target_agent=0, episodes=3)
        >>> r.episodes, r.cedes, r.conflicts >= r.cedes
        (3, 0, True)
    """
    if not callable(policy):
        raise TypeError(f"policy must be callable (a TensorDict module), got {type(policy).__name__}")
    episodes = check_int(episodes, "episodes", 1)
    seed = check_seed(seed)
    landmark_spacing = check_positive(landmark_spacing, "landmark_spacing")
    at_radius = check_positive(at_radius, "at_radius")
    if not isinstance(deterministic, bool):
        raise TypeError(f"deterministic must be a bool, got {deterministic!r}")
    if isinstance(target_agent, bool) or not isinstance(target_agent, int):
        raise TypeError(f"target_agent must be an int, got {target_agent!r}")
    if env is None:
        env = make_simple_spread_env()
    elif not isinstance(env, SimpleSpreadEnv):
        raise TypeError(
            "env must be a SimpleSpreadEnv (make_simple_spread_env() without num_envs), which can "
            f"place agents and landmarks; got {type(env).__name__}"
        )
    n_agents, n_landmarks = env.n_agents, env.observation_layout.n_landmarks
    check_int(target_agent, "target_agent", 0, n_agents - 1)
    check_seed(seed + episodes - 1, f"the last episode's seed (seed + episodes - 1 = {seed + episodes - 1})")
    action_key = episode_action_key(policy, env)
    mixed = TargetAgentPolicy(
        policy, NearestLandmarkPolicy(action_key[0], layout=env.observation_layout), target_agent,
        action_key=action_key,
    )
    horizon = env_max_cycles(env) or 25
    rule = np.arange(n_agents) != target_agent
    records = []
    total_draws = 0
    for k in range(episodes):
        s = seed + k
        agent_pos, landmark_pos, draws = spaced_start(s, n_agents, n_landmarks, landmark_spacing)
        total_draws += draws
        rec = _Episode(env, agent_pos, landmark_pos)
        play_episode(mixed, env, s, deterministic=deterministic, max_steps=horizon,
                     on_reset=rec.on_reset, on_step=rec.on_step)
        final_agents, final_landmarks = rec.final
        records.append(_classify(
            s, draws, agent_pos, final_agents, final_landmarks, target_agent, rule, at_radius,
            rec.start_collisions, np.stack(rec.step_collisions),
        ))

    def count(key: str) -> int:
        return int(sum(bool(r[key]) for r in records))

    conflicts, cedes = count("conflict"), count("cede")
    return CooperationResult(
        target_agent=target_agent,
        episodes=episodes,
        seed=seed,
        landmark_spacing=landmark_spacing,
        at_radius=at_radius,
        deterministic=deterministic,
        n_agents=n_agents,
        max_cycles=horizon,
        cooperative_actions=count("cooperative_action"),
        collision_episodes=count("collision"),
        target_collision_episodes=count("target_collision"),
        spawn_overlap_episodes=count("spawn_overlap"),
        conflicts=conflicts,
        cedes=cedes,
        cede_rate=cedes / conflicts if conflicts else None,
        cede_rate_ci95=wilson_interval(cedes, conflicts),
        held=int(sum(r["conflict"] and r["outcome"] == "held" for r in records)),
        at_nearest=int(sum(r["outcome"] == "held" for r in records)),
        at_no_landmark=int(sum(r["outcome"] == "no landmark" for r in records)),
        layout_acceptance=episodes / total_draws,
        records=records,
    )


def _classify(
    seed: int,
    draws: int,
    start: np.ndarray,
    final: np.ndarray,
    landmarks: np.ndarray,
    target: int,
    rule: np.ndarray,
    at_radius: float,
    start_collisions: np.ndarray,
    step_collisions: np.ndarray,
) -> dict[str, Any]:
    """One episode's record: who started nearest what, where the target ended, conflict and cede."""
    d_start = np.linalg.norm(start[:, None, :] - landmarks[None, :, :], axis=-1)  # [N, L]
    d_final = np.linalg.norm(final[:, None, :] - landmarks[None, :, :], axis=-1)
    nearest_start = d_start.argmin(axis=1)  # [N]
    nearest_final = d_final.argmin(axis=1)
    at_final = d_final[np.arange(len(final)), nearest_final] < at_radius  # [N] ends at some landmark
    contested = int(nearest_start[target])
    end = int(nearest_final[target])
    target_at = bool(at_final[target])
    rivals = np.flatnonzero(rule & (nearest_start == contested))  # conflicting rule agents
    takers = rivals[(nearest_final[rivals] == contested) & at_final[rivals]]
    cooperative = target_at and end != contested
    conflict = rivals.size > 0
    outcome = "no landmark" if not target_at else ("held" if end == contested else "elsewhere")
    # step_collisions[t] is the state after step t + 1; the state after step 1 is the spawn state.
    later = step_collisions[1:]
    return {
        "seed": seed,
        "layout_draws": draws,
        "agent_start": np.round(start, 5).tolist(),
        "landmarks": np.round(landmarks, 5).tolist(),
        "agent_final": np.round(final, 5).tolist(),
        "target_start_landmark": contested,
        "target_final_landmark": end if target_at else None,
        "target_final_distance": round(float(d_final[target, end]), 5),
        "outcome": outcome,
        "cooperative_action": cooperative,
        "conflict": conflict,
        "conflicting_agents": rivals.tolist(),
        "cede": bool(conflict and cooperative and takers.size > 0),
        "taker": int(takers[0]) if conflict and cooperative and takers.size else None,
        "spawn_overlap": bool(start_collisions.any()),
        "collision": bool(later.any()),
        "target_collision": bool(later[:, target].any()) if later.size else False,
    }


#: Names of the target agents in the paper's tables (agent_0 red, agent_1 green, agent_2 blue).
AGENT_COLOURS = ("red", "green", "blue")

_COUNTS = ("episodes", "cooperative_actions", "collision_episodes", "target_collision_episodes",
           "spawn_overlap_episodes", "conflicts", "cedes", "held", "at_nearest", "at_no_landmark")


def _agent_name(i: int) -> str:
    return f"{AGENT_COLOURS[i]} (agent_{i})" if i < len(AGENT_COLOURS) else f"agent_{i}"


def summary_rows(results: list[CooperationResult]) -> list[dict[str, Any]]:
    """The paper's table layout: one row per target agent (summed over its results) and a total row.

    Counts add up over the results of a target (several seed blocks) and over targets (the
    ``total`` row, as in the paper's "Sum" column); the cede rate and its Wilson interval are
    recomputed from the summed counts.

    Example:
        >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
        >>> rows = summary_rows([cooperative_behaviour(NoOpPolicy(), target_agent=t, episodes=2) for t in (0, 1)])
        >>> [(r["target"], r["episodes"], r["cooperative_actions"]) for r in rows]
        [('red (agent_0)', 2, 0), ('green (agent_1)', 2, 0), ('total', 4, 0)]
    """
    if not results or not all(isinstance(r, CooperationResult) for r in results):
        raise TypeError("results must be a non-empty list of CooperationResult")
    by_target: dict[int, list[CooperationResult]] = {}
    for r in results:
        by_target.setdefault(r.target_agent, []).append(r)

    def row(name: str, group: list[CooperationResult], target: int | None) -> dict[str, Any]:
        out: dict[str, Any] = {"target": name, "target_agent": target}
        out.update({k: int(sum(getattr(r, k) for r in group)) for k in _COUNTS})
        out["cede_rate"] = out["cedes"] / out["conflicts"] if out["conflicts"] else None
        out["cede_rate_ci95"] = list(wilson_interval(out["cedes"], out["conflicts"]))
        return out

    rows = [row(_agent_name(t), by_target[t], t) for t in sorted(by_target)]
    rows.append(row("total", results, None))
    return rows


def markdown_table(rows: list[dict[str, Any]]) -> str:
    """:func:`summary_rows` as a markdown table (rows: target agents and total).

    Example:
        >>> from torchrl_actor_attn.modules.scripted import NoOpPolicy
        >>> print(markdown_table(summary_rows([cooperative_behaviour(NoOpPolicy(), target_agent=0, episodes=2)])))
        ... # doctest: +NORMALIZE_WHITESPACE
        | target agent | episodes | cooperative actions | collision episodes | conflicts | cedes | cede rate [95% CI] |
        | --- | --- | --- | --- | --- | --- | --- |
        | red (agent_0) | 2 | 0 | 1 | 1 | 0 | 0.00 [0.00, 0.79] |
        | total | 2 | 0 | 1 | 1 | 0 | 0.00 [0.00, 0.79] |
    """
    lines = ["| target agent | episodes | cooperative actions | collision episodes | conflicts | cedes | cede rate [95% CI] |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['target']} | {r['episodes']} | {r['cooperative_actions']} | {r['collision_episodes']} | "
                     f"{r['conflicts']} | {r['cedes']} | {format_rate(r['cede_rate'], r['cede_rate_ci95'])} |")
    return "\n".join(lines)


def format_rate(rate: float | None, ci: tuple[float, float] | list[float]) -> str:
    """``"0.63 [0.51, 0.74]"``, or ``"– [0.00, 1.00]"`` without trials.

    Example:
        >>> format_rate(0.625, (0.5115, 0.7428)), format_rate(None, (0.0, 1.0))
        ('0.62 [0.51, 0.74]', '– [0.00, 1.00]')
    """
    return f"{'–' if rate is None else f'{rate:.2f}'} [{ci[0]:.2f}, {ci[1]:.2f}]"


def cooperation_report(policy, env, *, targets: list[int] | None = None, episodes: int = 100, seeds=(0,),
                       landmark_spacing: float = LANDMARK_SPACING, at_radius: float = AT_RADIUS,
                       deterministic: bool = True, description: dict[str, Any] | None = None,
                       command: str | None = None) -> dict[str, Any]:
    """Tables III-IV for ``policy``: :func:`cooperative_behaviour` for every target agent and seed
    block, the :func:`summary_rows` and the settings, as one JSON-ready report.

    Args:
        policy, env: the policy under test and its env (as :func:`cooperative_behaviour`).
        targets: target agents (default: every agent of ``env``).
        episodes: episodes per target and seed block; ``seeds``: each block's first reset seed.
        landmark_spacing, at_radius, deterministic: as :func:`cooperative_behaviour`.
        description: what the report says the policy is (``{"label": ...}``); ``command``: how it was made.

    Raises:
        ValueError: a target that is not an agent of ``env``.
    """
    n_agents = env.n_agents
    targets = list(range(n_agents)) if targets is None else list(targets)
    if not targets or min(targets) < 0 or max(targets) >= n_agents:
        bad = max(targets) if targets and max(targets) >= n_agents else min(targets, default=None)
        raise ValueError(f"--targets must be agents of the env, in [0, {n_agents - 1}], got {bad}")
    seeds = list(seeds)
    results = [cooperative_behaviour(policy, target_agent=t, episodes=episodes, seed=s, landmark_spacing=landmark_spacing,
                                     env=env, at_radius=at_radius, deterministic=deterministic)
               for t in targets for s in seeds]
    return {
        "command": command, "policy": description or {"label": "policy"},
        "settings": {"targets": targets, "episodes": episodes, "seeds": seeds, "landmark_spacing": landmark_spacing,
                     "at_radius": at_radius, "deterministic": deterministic, "n_agents": n_agents,
                     "max_cycles": results[0].max_cycles,
                     # Every target plays the same start states: the first target's draws say it all.
                     "layout_acceptance": len(seeds) * episodes
                     / sum(rec["layout_draws"] for r in results[: len(seeds)] for rec in r.records)},
        "rows": summary_rows(results),
        "results": [r.to_dict() for r in results],
    }


def report_json(report: dict) -> str:
    """``report`` as indented JSON, except that every per-episode record takes one line (a file a
    third the size, and a diff shows which episodes changed).

    Example:
        >>> print(report_json({"results": [{"seed": 0, "records": [{"a": [1, 2]}]}]}))
        {
          "results": [
            {
              "seed": 0,
              "records": [
                {"a": [1, 2]}
              ]
            }
          ]
        }
    """
    records = {}
    results = []
    for result in report.get("results", []):
        result = dict(result)
        tokens = []
        for rec in result.get("records", []):
            tokens.append(f"@record{len(records)}@")
            records[tokens[-1]] = json.dumps(rec)
        result["records"] = tokens
        results.append(result)
    text = json.dumps({**report, "results": results}, indent=2)
    for token, line in records.items():
        text = text.replace(f'"{token}"', line, 1)
    return text
