"""Record one seeded episode for explanation: :class:`ExplanationEpisode` and :func:`explain_episode`.

The episode is played by :func:`~torchrl_actor_attn.evaluation.episodes.play_episode`, the loop that
:func:`~torchrl_actor_attn.evaluation.evaluate` uses too: ``explain_episode(policy, env, seed)`` is
episode 0 of ``evaluate(policy, env, seed=seed)`` (same reset, same torch seed, same actions).

**Steps.** Step ``s`` (1-based, as in the paper) shows the state in which the agents chose their
``s``-th action, and the attention of that decision: ``agent_pos[s - 1]`` and
``actor_attention[s - 1]``.

**The episode file.** :meth:`ExplanationEpisode.to_dict` is the ``"episode"`` entry of the JSON file
that ``actor-attn explain`` writes (:func:`~torchrl_actor_attn.explain.write_explanation`), beside the
command's metadata and ``"format": EPISODE_FORMAT``; :func:`load_episode` reads it back (files written
before the format was versioned load too). The format is documented in ``docs/viewer.md``.
"""

from __future__ import annotations

import json
import numbers
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from .._validation import check_seed
from ..envs.utils import env_group, env_world
from ..evaluation.episodes import play_episode
from ..modules.groups import join_padded

#: The ``"format"`` of the episode JSON that :func:`~torchrl_actor_attn.explain.write_explanation`
#: writes; :func:`load_episode` reads this one and the files written before it (no ``"format"``).
EPISODE_FORMAT = "torchrl_actor_attn.episode.1"
_FORMAT_PREFIX = "torchrl_actor_attn.episode."

# ---------------------------------------------------------------------------------------- record


@dataclass
class ExplanationEpisode:
    """One episode as the explanation figures need it (numpy arrays, ``T`` steps, ``N`` agents).

    Attributes:
        agent_pos: ``[T + 1, N, 2]`` agent positions; row ``t`` is the state before action
            ``t + 1`` (row 0 the reset state, row ``T`` the final state).
        landmark_pos: ``[L, 2]`` landmark positions (landmarks do not move in simple_spread), or
            ``[T + 1, L, 2]`` for landmarks that move (``collect_treasure``'s treasures respawn).
        actor_attention: ``[T, N, N]``; row ``[t, i]`` is agent ``i``'s attention over the other
            agents when choosing action ``t + 1`` (zero diagonal, rows sum to one).
        critic_attention: ``[T, N, H, N]`` attention of the critic's ``H`` heads (agent ``i``'s
            query over the other agents' state-action encodings, evaluated at the actions taken),
            or ``None``.
        actions: ``[T, N]`` actions taken (continuous actions: ``[T, N, action_dim]``; ``None`` for
            hand-built episodes).
        logits: ``[T, N, n_actions]`` action logits, or ``None``.
        rewards: ``[T, N]`` mpe2 rewards, or ``None``.
        observations: ``[T, N, obs_dim]`` the observations the actions were chosen from, or ``None``.
        agent_size: ``[N]`` agent radii (default 0.15, mpe2's).
        landmark_size: ``[L]`` landmark radii (default 0.05).
        seed: reset seed of the episode, if known.
        steps: the steps to draw by default (1-based), e.g. ``(1, 2, 3, 4)``.
        agent_groups: the agent group of each agent (an env with several groups), or ``None``;
            with several groups the figures colour agents by group, with a legend.
        agent_names: each agent's name (e.g. mpe2's ``adversary_0``), or ``None``.
        landmark_attention: ``[T, N, L]`` attention on the landmarks (``ac-local``'s actor attends
            over landmarks and agents: a row of ``actor_attention`` and ``landmark_attention``
            together sums to one), or ``None``.
        partners: each agent's true partner (an agent index) where the scenario declares one
            (Rover-Tower: a rover's own tower; :func:`~torchrl_actor_attn.envs.scenarios.attention_ground_truth`),
            ``None`` for an agent without one; ``None`` for a scenario without a ground truth.
        importance: ``[T, N, N]``, the shape of ``actor_attention``: the Shapley importance of
            every key agent ``i``'s attention ranks, to the log-probability of the action it took
            (:func:`~torchrl_actor_attn.explain.importance.key_importance`, signed, in nats; 0 where
            ``actor_attention`` ranks nothing), or ``None``.
        landmark_importance: ``[T, N, L]``, the shape of ``landmark_attention`` (ac-local), or ``None``.
        importance_baseline: the baseline of ``importance`` (``"resample"``: each key from another
            step of the episode; ``"mean"``; ``"zeros"``), or ``None``.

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
    agent_groups: tuple[str, ...] | None = None
    agent_names: tuple[str, ...] | None = None
    landmark_attention: np.ndarray | None = None
    partners: tuple[int | None, ...] | None = None
    importance: np.ndarray | None = None
    landmark_importance: np.ndarray | None = None
    importance_baseline: str | None = None

    def __post_init__(self):
        self.agent_pos = _as_array(self.agent_pos, "agent_pos", 3)
        self.landmark_pos = _as_array(self.landmark_pos, "landmark_pos", np.ndim(self.landmark_pos) if
                                      np.ndim(self.landmark_pos) in (2, 3) else 2)
        self.actor_attention = _as_array(self.actor_attention, "actor_attention", 3)
        t1, n, d = self.agent_pos.shape
        if d != 2 or n < 2:
            raise ValueError(f"agent_pos must be [T + 1, N >= 2, 2], got {list(self.agent_pos.shape)}")
        if self.landmark_pos.shape[-1] != 2 or (self.landmark_pos.ndim == 3 and len(self.landmark_pos) != t1):
            raise ValueError(f"landmark_pos must be [L, 2] or [T + 1 = {t1}, L, 2], got {list(self.landmark_pos.shape)}")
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
                vector = name == "actions" and value.ndim == 3  # continuous: one action vector per agent
                if value.shape[:2] != (t1 - 1, n) or value.ndim != 2 + vector:
                    shape = "[T, N] (or [T, N, action_dim])" if name == "actions" else "[T, N]"
                    raise ValueError(f"{name} must be {shape} with T={t1 - 1}, N={n}, got {list(value.shape)}")
                setattr(self, name, value)
        for name in ("logits", "observations"):
            value = getattr(self, name)
            if value is not None:
                value = _as_array(value, name, 3)
                if value.shape[:2] != (t1 - 1, n):
                    raise ValueError(f"{name} must be [T, N, *] with T={t1 - 1}, N={n}, got {list(value.shape)}")
                setattr(self, name, value)
        if self.landmark_attention is not None:
            self.landmark_attention = _as_array(self.landmark_attention, "landmark_attention", 3)
            want = (t1 - 1, n, self.landmark_pos.shape[-2])
            if self.landmark_attention.shape != want:
                raise ValueError(f"landmark_attention must be [T, N, L] = {list(want)}, got "
                                 f"{list(self.landmark_attention.shape)}")
        for name, like in (("importance", "actor_attention"), ("landmark_importance", "landmark_attention")):
            value = getattr(self, name)
            if value is not None:
                value = _as_array(value, name, 3)
                if getattr(self, like) is None or value.shape != getattr(self, like).shape:
                    shape = None if getattr(self, like) is None else list(getattr(self, like).shape)
                    raise ValueError(f"{name} must have the shape of {like} ({shape}), got {list(value.shape)}")
                setattr(self, name, value)
        self.agent_size = _sizes(self.agent_size, n, 0.15, "agent_size")
        self.landmark_size = _sizes(self.landmark_size, self.landmark_pos.shape[-2], 0.05, "landmark_size")
        for name in ("agent_groups", "agent_names"):
            value = getattr(self, name)
            if value is not None:
                value = tuple(str(v) for v in value)
                if len(value) != n:
                    raise ValueError(f"{name} must name each of the {n} agents, got {list(value)}")
                setattr(self, name, value)
        if self.partners is not None:
            partners = tuple(self.partners)
            if len(partners) != n or any(
                    p is not None and (isinstance(p, bool) or not isinstance(p, numbers.Integral) or not 0 <= p < n)
                    for p in partners):
                raise ValueError(f"partners must give each of the {n} agents an agent index or None, got {list(partners)}")
            self.partners = tuple(None if p is None else int(p) for p in partners)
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

    def landmarks(self, state: int) -> np.ndarray:
        """``[L, 2]`` landmark positions in state ``state`` (0: the reset state, ``s``: after step ``s``)."""
        return self.landmark_pos if self.landmark_pos.ndim == 2 else self.landmark_pos[state]

    @property
    def grouped(self) -> bool:
        """Whether the agents come in several groups (the figures colour them by group)."""
        return self.agent_groups is not None and len(set(self.agent_groups)) > 1

    def attention(self, source: str = "actor") -> np.ndarray:
        """``[T, N, N]`` attention: ``"actor"``, or ``"critic"`` (mean over the critic's heads)."""
        if source == "actor":
            return self.actor_attention
        if source == "critic":
            if self.critic_attention is None:
                raise ValueError("this episode has no critic attention (explain_episode(..., critic=...))")
            return self.critic_attention.mean(axis=2)
        raise ValueError(f"attention source must be 'actor' or 'critic', got {source!r}")

    def importance_mismatch(self) -> np.ndarray | None:
        """``[T, N]`` bool: the most-attended key of agent ``i`` at step ``t`` is not its most important one
        (largest ``|importance|``, over the other agents and, for ac-local, the landmarks); False where no
        key has any importance. ``None`` without :attr:`importance`.

        Example:
            >>> ep = ExplanationEpisode(
            ...     agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((3, 2)),
            ...     actor_attention=[[[0, .8, .2], [.5, 0, .5], [.1, .9, 0]]],
            ...     importance=[[[0, .1, -.3], [0, 0, 0], [0, .2, .1]]])
            >>> ep.importance_mismatch().tolist()
            [[True, False, False]]
        """
        if self.importance is None:
            return None
        att, imp = self.actor_attention, np.abs(self.importance)
        eye = np.eye(self.n_agents, dtype=bool)
        att = np.where(eye, -np.inf, att)
        imp = np.where(eye, -np.inf, imp)
        if self.landmark_attention is not None and self.landmark_importance is not None:
            att = np.concatenate([att, self.landmark_attention], -1)
            imp = np.concatenate([imp, np.abs(self.landmark_importance)], -1)
        some = imp.max(-1) > 0
        return (att.argmax(-1) != imp.argmax(-1)) & some

    def _check_steps(self, steps: Sequence[int]) -> tuple[int, ...]:
        steps = tuple(steps)
        if not steps:
            raise ValueError("steps must not be empty")
        for s in steps:
            if isinstance(s, bool) or not isinstance(s, numbers.Integral) or not 1 <= s <= self.n_steps:
                raise ValueError(f"steps must be ints in [1, {self.n_steps}] (1-based), got {list(steps)}")
        return tuple(int(s) for s in steps)

    def ignored(self) -> dict[str, np.ndarray]:
        """The keys with *exactly* zero attention, as boolean masks beside each attention array.

        ``"ignored"`` is ``[T, N, N]`` beside ``actor_attention`` (an agent's own column is never a key:
        ``False``), ``"landmark_ignored"`` ``[T, N, L]`` beside ``landmark_attention`` and
        ``"critic_ignored"`` ``[T, N, H, N]`` beside ``critic_attention``, where the episode has them.
        Sparse attention (sparsemax, entmax) gives exact zeros, and so do ac-local's padding slots;
        the masks are taken from the unrounded values (the JSON rounds them to 5 decimals).

        Example:
            >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
            ...                         actor_attention=[[[0, 1, 0], [0.5, 0, 0.5], [0, 1, 0]]])
            >>> ep.ignored()["ignored"][0].astype(int).tolist()
            [[0, 0, 1], [0, 0, 0], [1, 0, 0]]
        """
        n = self.n_agents
        off_diagonal = ~np.eye(n, dtype=bool)
        out = {"ignored": (self.actor_attention == 0) & off_diagonal}
        if self.landmark_attention is not None:
            out["landmark_ignored"] = self.landmark_attention == 0
        if self.critic_attention is not None:
            out["critic_ignored"] = (self.critic_attention == 0) & off_diagonal[None, :, None, :]
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready lists of every recorded array (the ``"episode"`` entry of the episode file),
        with the :meth:`ignored` masks beside the attention."""
        out: dict[str, Any] = {"seed": self.seed, "steps": list(self.steps), "n_steps": self.n_steps}
        for name in ("agent_groups", "agent_names"):
            if getattr(self, name) is not None:
                out[name] = list(getattr(self, name))
        for name in ("agent_pos", "landmark_pos", "actor_attention", "critic_attention", "landmark_attention",
                     "actions", "rewards", "agent_size", "landmark_size", "importance", "landmark_importance"):
            value = getattr(self, name)
            out[name] = None if value is None else np.round(np.asarray(value, dtype=float), 5).tolist()
        if self.actions is not None and np.asarray(self.actions).ndim == 2:  # categorical: indices
            out["actions"] = np.asarray(self.actions).astype(int).tolist()
        for name, mask in self.ignored().items():
            out[name] = mask.tolist()
        if self.partners is not None:
            out["partners"] = list(self.partners)
        out["importance_baseline"] = self.importance_baseline
        mismatch = self.importance_mismatch()
        out["importance_mismatch"] = None if mismatch is None else mismatch.tolist()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExplanationEpisode:
        """The episode of a :meth:`to_dict` dict (the ``"episode"`` entry of an episode file).

        Entries it does not know (the ``ignored`` masks, which it recomputes, and fields added by later
        versions) are skipped; a missing or malformed entry raises a ``ValueError`` naming it.

        Example:
            >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
            ...                         actor_attention=[[[0, 1, 0], [0.5, 0, 0.5], [0, 1, 0]]], seed=4)
            >>> back = ExplanationEpisode.from_dict(ep.to_dict())
            >>> back.seed, back.actor_attention.shape
            (4, (1, 3, 3))
            >>> ExplanationEpisode.from_dict({"agent_pos": []})
            Traceback (most recent call last):
            ...
            ValueError: the episode has no 'landmark_pos'
        """
        if not isinstance(data, dict):
            raise TypeError(f"an episode must be a dict (ExplanationEpisode.to_dict()), got {type(data).__name__}")
        for name in ("agent_pos", "landmark_pos", "actor_attention"):
            if data.get(name) is None:
                raise ValueError(f"the episode has no {name!r}")
        fields = ("agent_pos", "landmark_pos", "actor_attention", "critic_attention", "actions", "rewards",
                  "agent_size", "landmark_size", "seed", "steps", "agent_groups", "agent_names",
                  "landmark_attention", "partners")
        kwargs = {name: data[name] for name in fields if data.get(name) is not None}
        if isinstance(kwargs["landmark_pos"], list) and not kwargs["landmark_pos"]:
            kwargs["landmark_pos"] = np.zeros((0, 2))  # a scenario without landmarks: [] in the JSON
        try:
            return cls(**kwargs)
        except TypeError as err:  # a list of strings where numbers belong: bad input, not a bug here
            raise ValueError(f"malformed episode: {err}") from None


def load_episode(path: str | os.PathLike) -> tuple[ExplanationEpisode, dict[str, Any]]:
    """Read an episode file (the ``<stem>.json`` that ``actor-attn explain`` writes).

    Files of :data:`EPISODE_FORMAT` and files written before the format was versioned (no
    ``"format"`` entry) load; a missing file raises ``FileNotFoundError``, anything else unusable
    a ``ValueError`` that names the file and the problem.

    Args:
        path: the JSON file.

    Returns:
        ``(episode, document)``: the :class:`ExplanationEpisode`, and the whole file as a dict
        (the command's metadata, ``"files"``, ``"episode"``), upgraded to :data:`EPISODE_FORMAT`:
        ``"format"`` set and the ``ignored`` masks filled in where an older file has none (taken
        from its rounded values there). Entries the episode class does not know, such as an
        ``importance`` array beside the attention, stay in ``document["episode"]``.

    Example:
        >>> import json, tempfile, pathlib
        >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
        ...                         actor_attention=[[[0, 1, 0], [0.5, 0, 0.5], [0, 1, 0]]])
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "old.json"
        >>> _ = path.write_text(json.dumps({"episode": ep.to_dict()}))  # no "format": an old file
        >>> episode, document = load_episode(path)
        >>> document["format"], episode.n_agents
        ('torchrl_actor_attn.episode.1', 3)
        >>> _ = path.write_text(json.dumps({"format": "torchrl_actor_attn.episode.9", "episode": {}}))
        >>> load_episode(path)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ...old.json: episode format 'torchrl_actor_attn.episode.9' is newer than this package reads (torchrl_actor_attn.episode.1); update torchrl_actor_attn
    """
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = f.read()
    try:
        document = json.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a JSON file (not UTF-8 text)") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not a JSON file ({err})") from None
    if not isinstance(document, dict) or not isinstance(document.get("episode"), dict):
        raise ValueError(f"{path}: not an episode file (expected a JSON object with an \"episode\" entry, as "
                         "actor-attn explain writes)")
    fmt = document.get("format")
    if fmt is not None and fmt != EPISODE_FORMAT:
        version = fmt[len(_FORMAT_PREFIX):] if isinstance(fmt, str) and fmt.startswith(_FORMAT_PREFIX) else ""
        if version.isdigit() and int(version) > int(EPISODE_FORMAT[len(_FORMAT_PREFIX):]):
            raise ValueError(f"{path}: episode format {fmt!r} is newer than this package reads ({EPISODE_FORMAT}); "
                             "update torchrl_actor_attn")
        raise ValueError(f"{path}: unknown episode format {fmt!r} (this package reads {EPISODE_FORMAT})")
    try:
        episode = ExplanationEpisode.from_dict(document["episode"])
    except (ValueError, TypeError) as err:
        raise ValueError(f"{path}: {err}") from None
    upgraded = dict(document["episode"])
    for name, mask in episode.ignored().items():
        upgraded.setdefault(name, mask.tolist())
    return episode, {**document, "format": EPISODE_FORMAT, "episode": upgraded}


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


def _local_layouts(policy, env, groups: list[str]):
    """The entity layouts behind an ac-local policy (which writes ``(group, "entity_attention")``), else ``None``."""
    out_keys = getattr(policy, "out_keys", None) or []
    if not all((g, "entity_attention") in out_keys for g in groups):
        return None
    from ..envs.entities import entity_layouts

    return entity_layouts(env)


def explain_episode(
    policy,
    env,
    seed: int = 0,
    steps: Iterable[int] = range(1, 5),
    *,
    critic=None,
    deterministic: bool = True,
    max_steps: int | None = None,
    partners: Callable[[Any], dict[str, str]] | None = None,
    importance: bool = False,
    baseline: str = "resample",
    n_samples: int = 25,
) -> ExplanationEpisode:
    """Play one seeded episode with ``policy`` and record what the explanation figures need.

    Args:
        policy: a TorchRL policy writing ``(group, "action")`` and ``(group, "actor_attention")``
            (:func:`~torchrl_actor_attn.make_policy` of a variant with an actor head, or a
            :class:`~torchrl_actor_attn.modules.scripted.TargetAgentPolicy` around one), or
            ``ac-local``'s ``(group, "entity_attention")``: its slots are mapped to the agents and
            landmarks they show at that step (:meth:`~torchrl_actor_attn.envs.entities.EntityLayout.resolve`),
            into ``actor_attention`` and ``landmark_attention``.
        env: a :func:`~torchrl_actor_attn.make_simple_spread_env` env, or any mpe2 scenario of
            :func:`~torchrl_actor_attn.envs.make_env` (its mpe2 world is read; with several agent
            groups, every group's attention rows are joined in the agent order of ``group_map``).
        seed: reset seed (``env.reset(seed=seed)``, as :func:`~torchrl_actor_attn.evaluation.evaluate`
            seeds episode ``k`` with ``seed + k``); torch's RNG is seeded with it too, in a forked
            RNG state, for sampled actions (see :func:`~torchrl_actor_attn.evaluation.episodes.play_episode`).
        steps: the steps (1-based) to draw by default; must lie within the episode.
        critic: optional attention critic (e.g. :func:`load_critic`); its attention is recorded at
            the actions taken.
        deterministic: arg-max actions (``True``) or sampled ones.
        max_steps: steps to play at most (default: the env's ``max_cycles``; a ``ValueError``
            says so when the env does not tell it).
        partners: the scenario's ground truth, a function of the mpe2 world after the reset ->
            ``{agent name: partner name}`` (:func:`~torchrl_actor_attn.envs.scenarios.attention_ground_truth`);
            recorded as :attr:`ExplanationEpisode.partners`.
        importance: also compute, for every step and agent, the Shapley importance of the keys
            its attention ranks (:func:`~torchrl_actor_attn.explain.importance.key_importance`),
            into ``importance`` (and ``landmark_importance`` for ac-local).
        baseline: the importance's baseline; ``"resample"`` takes each key from another step of
            this episode.
        n_samples: Shapley value sampling's key orders.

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
    groups = [env_group(env)] if hasattr(env, "group") else list(env.group_map)
    # The joint agent order (groups in group_map order) -> the world's agents, matched by name.
    names = [name for g in groups for name in env.group_map[g]] if not hasattr(env, "group") else None
    by_name = {a.name: a for a in world.agents}
    agents = world.agents if names is None else [by_name[name] for name in names]
    agents_of = {g: [by_name[name] for name in env.group_map[g]] for g in groups}
    layouts = _local_layouts(policy, env, groups)
    records: dict[str, list] = {k: [] for k in ("pos", "lm", "att", "latt", "catt", "act", "logits", "rew", "obs",
                                                "gobs", "slots")}
    joint_names = [a.name for a in agents]
    partner_of: list = []
    slots: list = []  # ac-local: the entity behind each attention slot of each agent, in the current state

    def joined(td, leaf: str, dim: int = -2):
        parts = [td.get((g, leaf), None) for g in groups]
        if any(p is None for p in parts):
            return None
        return (parts[0] if len(parts) == 1 else torch.cat(parts, dim=dim)).numpy().copy()

    def positions() -> None:
        records["pos"].append(np.array([a.state.p_pos for a in agents], dtype=np.float64))
        records["lm"].append(np.array([lm.state.p_pos for lm in world.landmarks], dtype=np.float64).reshape(-1, 2))
        if layouts is not None:
            slots[:] = [layouts[g].resolve(a, world) for g in groups for a in agents_of[g]]

    def entity_attention(td) -> tuple[np.ndarray, np.ndarray]:
        """ac-local's slot attention as ``([N, N] on agents, [N, L] on landmarks)`` of the state it acted in."""
        # One row per agent, groups in order (their slot counts differ, so the rows are not stacked).
        return on_entities([row for g in groups for row in td.get((g, "entity_attention")).numpy()], slots)

    def on_entities(parts, slots) -> tuple[np.ndarray, np.ndarray]:
        """Per-agent slot rows as ``([N, N] on agents, [N, L] on landmarks)`` for the slots' entities."""
        on_agents, on_landmarks = np.zeros((len(agents), len(agents))), np.zeros((len(agents), len(world.landmarks)))
        agent_index = {id(a): k for k, a in enumerate(agents)}
        landmark_index = {id(lm): k for k, lm in enumerate(world.landmarks)}
        for i, (row, entities) in enumerate(zip(parts, slots)):
            for a, entity in zip(row, entities):
                if entity is None:
                    continue
                if id(entity) in agent_index:
                    on_agents[i, agent_index[id(entity)]] += a
                else:  # two slots can show one landmark (simple_adversary's goal is also a landmark)
                    on_landmarks[i, landmark_index[id(entity)]] += a
        return on_agents, on_landmarks

    def on_reset(td) -> None:
        positions()
        if partners is not None:
            truth = partners(world)
            partner_of[:] = [joint_names.index(truth[name]) if truth.get(name) in joint_names else None
                             for name in joint_names]

    def on_step(td) -> None:
        # td is the transition: its root holds what the policy saw and wrote, the world the next state
        att = joined(td, "actor_attention")
        if att is None and layouts is not None:
            att, on_landmarks = entity_attention(td)
            records["latt"].append(on_landmarks)
            records["slots"].append(list(slots))
        records["gobs"].append({g: td.get((g, "observation")).clone() for g in groups})
        if att is None:
            raise ValueError(
                f"the policy wrote no actor-attention at {(groups[0], 'actor_attention')!r}: explanations need a "
                "variant with an actor head (ac-head, a-head, ac-local, *-share)"
            )
        if len(groups) == 1:  # observations and logits of agents of different kinds differ in width
            records["obs"].append(joined(td, "observation"))
            logits = joined(td, "logits")
            if logits is not None:
                records["logits"].append(logits)
        records["att"].append(att)
        actions = [td.get((g, "action")) for g in groups]
        if actions[0].is_floating_point():  # continuous: action vectors, zero-padded to the widest group's
            records["act"].append(join_padded(actions).numpy().copy())
        else:
            records["act"].append(joined(td, "action", dim=-1))
        if critic is not None:
            keys = [k for g in groups for k in ((g, "observation"), (g, "action"))]
            ctd = critic(td.select(*keys).clone())
            catt = joined(ctd, "critic_attention", dim=-3)
            if catt is None:
                raise ValueError("the critic wrote no (group, 'critic_attention'): pass an attention critic")
            records["catt"].append(catt)
        records["rew"].append(np.concatenate([td.get(("next", g, "reward")).reshape(-1).numpy() for g in groups]))
        positions()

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
    imp = limp = None
    if importance:
        rows = _episode_importance(policy, groups, records["gobs"], layouts is not None, baseline, n_samples)
        if layouts is None:
            imp = rows
        else:
            resolved = [on_entities(per_agent, step_slots) for per_agent, step_slots in zip(rows, records["slots"])]
            imp, limp = np.stack([r[0] for r in resolved]), np.stack([r[1] for r in resolved])
    landmarks = np.stack(records["lm"])  # [T + 1, L, 2]
    return ExplanationEpisode(
        agent_pos=np.stack(records["pos"]),
        landmark_pos=landmarks[0] if np.array_equal(landmarks, np.broadcast_to(landmarks[0], landmarks.shape)) else landmarks,
        actor_attention=np.stack(records["att"]),
        critic_attention=np.stack(records["catt"]) if records["catt"] else None,
        actions=np.stack(records["act"]),
        logits=np.stack(records["logits"]) if len(records["logits"]) == n_steps else None,
        rewards=np.stack(records["rew"]),
        observations=np.stack(records["obs"]) if records["obs"] else None,
        agent_size=np.array([a.size for a in agents]),
        landmark_size=np.array([lm.size for lm in world.landmarks]),
        seed=seed,
        steps=steps,
        agent_groups=None if names is None else tuple(g for g in groups for _ in env.group_map[g]),
        agent_names=None if names is None else tuple(names),
        landmark_attention=np.stack(records["latt"]) if records["latt"] else None,
        partners=tuple(partner_of) if partners is not None else None,
        importance=imp,
        landmark_importance=limp,
        importance_baseline=baseline if importance else None,
    )


def _episode_importance(policy, groups: list[str], observations: list[dict], local: bool, baseline: str,
                        n_samples: int):
    """Shapley importance of every step's keys: ``[T, N, N]`` (attention over agents), or for ac-local a
    list over steps of per-agent slot rows (groups in order; their slot counts differ)."""
    from .importance import key_importance
    from .nets import _local_actors, actor_net

    stacked = {g: torch.stack([o[g] for o in observations]).to(torch.float32) for g in groups}  # [T, n_g, D_g]
    if local:
        nets = _local_actors(policy) or {groups[0]: actor_net(policy)}
        per_group = [key_importance(nets[g], stacked[g], baseline=baseline, n_samples=n_samples).numpy()
                     for g in groups]  # [T, n_g, E_g]
        return [[row for part in per_group for row in part[t]] for t in range(len(observations))]
    cross = getattr(policy, "groups", None)
    obs = stacked[groups[0]] if cross is None or len(cross) < 2 else cross.block([stacked[g] for g in cross.names])
    return key_importance(policy, obs, baseline=baseline, n_samples=n_samples).numpy()


