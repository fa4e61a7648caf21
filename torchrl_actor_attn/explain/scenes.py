"""Find cooperative scenes (the Table III criterion) in seeded episodes and rank them."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._validation import check_int, check_positive, check_seed
from .draw import _color_name, _targets
from .record import ExplanationEpisode, explain_episode

#: Default distance within which an agent is "at" a landmark for the scene finder: an agent's
#: radius (the landmark lies under the agent's disc).
AT_RADIUS = 0.15


# ---------------------------------------------------------------------------------------- scenes


@dataclass
class CooperativeScene:
    """A cooperative action: ``target`` ends at another landmark than its nearest at the start,
    ``taker`` ends at that nearest one.

    Attributes:
        seed: the episode's reset seed (replay with ``explain_episode(policy, env, seed)``).
        target: the agent that ceded.
        taker: the agent that ended at the target's initially nearest landmark.
        initial_landmark: the landmark nearest the target at the start.
        final_landmark: the landmark the target ended at.
        target_final_distance: target's final distance to ``final_landmark``.
        taker_final_distance: taker's final distance to ``initial_landmark``.
        detour: how much farther the target's final landmark was from its start than its nearest
            one (``>= 0``): how much it gave up.
        taker_start_advantage: how much closer the target was than the taker to
            ``initial_landmark`` at the start (> 0: the target had the better claim).
        score: ``target_final_distance + taker_final_distance``: lower is a clearer scene.
    """

    seed: int
    target: int
    taker: int
    initial_landmark: int
    final_landmark: int
    target_final_distance: float
    taker_final_distance: float
    detour: float
    taker_start_advantage: float
    score: float

    def describe(self) -> str:
        """One line for titles and logs."""
        return (f"seed {self.seed}: agent_{self.target} ({_color_name(self.target)}) cedes landmark "
                f"{self.initial_landmark} to agent_{self.taker} ({_color_name(self.taker)}) and takes "
                f"landmark {self.final_landmark}")

    def to_dict(self) -> dict[str, Any]:
        return {k: (round(v, 5) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def cooperative_scenes(
    episode: ExplanationEpisode, *, at_radius: float = AT_RADIUS, targets: Iterable[int] | None = None
) -> list[CooperativeScene]:
    """The cooperative actions in one episode (Table III criterion), best (lowest score) first.

    Agent ``i`` acts cooperatively when, in the final state, it is within ``at_radius`` of a
    landmark ``f`` other than ``n``, the landmark nearest it at the start, and another agent ``j``
    is within ``at_radius`` of ``n`` (and ``n`` is the landmark nearest ``j``).

    Example:
        >>> ep = ExplanationEpisode(  # agent 0 starts nearest landmark 0 but agent 1 takes it
        ...     agent_pos=[[[0.1, 0], [0.5, 0], [5, 5]], [[-1, 0], [0, 0.05], [5, 5]]],
        ...     landmark_pos=[[0, 0], [-1, 0], [5, 5]], actor_attention=np.zeros((1, 3, 3)) + 0.5, seed=7)
        >>> [(s.target, s.taker, s.initial_landmark, s.final_landmark) for s in cooperative_scenes(ep)]
        [(0, 1, 0, 1)]
    """
    at_radius = check_positive(at_radius, "at_radius")
    targets = _targets(episode, targets)
    lm = episode.landmark_pos
    start, final = episode.agent_pos[0], episode.agent_pos[-1]
    d_start = np.linalg.norm(start[:, None, :] - lm[None, :, :], axis=-1)  # [N, L]
    d_final = np.linalg.norm(final[:, None, :] - lm[None, :, :], axis=-1)
    nearest_final = d_final.argmin(axis=1)
    scenes = []
    for i in targets:
        n0 = int(d_start[i].argmin())
        f = int(nearest_final[i])
        if f == n0 or d_final[i, f] >= at_radius:
            continue
        takers = [j for j in range(episode.n_agents)
                  if j != i and nearest_final[j] == n0 and d_final[j, n0] < at_radius]
        if not takers:
            continue
        j = min(takers, key=lambda j: d_final[j, n0])
        scenes.append(CooperativeScene(
            seed=-1 if episode.seed is None else int(episode.seed), target=int(i), taker=int(j),
            initial_landmark=n0, final_landmark=f,
            target_final_distance=float(d_final[i, f]), taker_final_distance=float(d_final[j, n0]),
            detour=float(d_start[i, f] - d_start[i, n0]),
            taker_start_advantage=float(d_start[j, n0] - d_start[i, n0]),
            score=float(d_final[i, f] + d_final[j, n0]),
        ))
    return sorted(scenes, key=lambda s: s.score)


def find_cooperative_scenes(
    policy,
    env,
    episodes: int = 200,
    seed: int = 0,
    *,
    top: int | None = None,
    at_radius: float = AT_RADIUS,
    targets: Iterable[int] | None = None,
    one_per_episode: bool = True,
) -> list[CooperativeScene]:
    """Scan seeded deterministic episodes (seeds ``seed .. seed + episodes - 1``) for cooperative scenes.

    Scenes are ranked by :attr:`CooperativeScene.score` (the target's final distance to its
    landmark plus the taker's to the ceded one: lower is clearer).

    Args:
        policy: the learned policy (with an actor head), all agents acting.
        env: a simple_spread env.
        episodes: number of episodes to scan.
        seed: first reset seed.
        top: keep only the best ``top`` scenes (default: all).
        at_radius: distance within which an agent is "at" a landmark (default 0.15, an agent's radius).
        targets: agents considered as targets (default all).
        one_per_episode: keep only the best scene of each episode.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=3)
        >>> scenes = find_cooperative_scenes(make_policy(env, hidden=8), env, episodes=2)
        >>> isinstance(scenes, list)
        True
    """
    episodes = check_int(episodes, "episodes", 1)
    seed = check_seed(seed)
    if top is not None:
        top = check_int(top, "top", 1)
    found: list[CooperativeScene] = []
    for k in range(episodes):
        ep = explain_episode(policy, env, seed + k, steps=(1,))
        scenes = cooperative_scenes(ep, at_radius=at_radius, targets=targets)
        found.extend(scenes[:1] if one_per_episode else scenes)
    found.sort(key=lambda s: s.score)
    return found if top is None else found[:top]


