"""Visual explanation of the actor-attention policy (Itaya et al., Fig. 4 and Section IV-D).

What this module gives:

* :func:`explain_episode` plays one seeded episode and records, per step, the world state from the
  simulator (agent and landmark positions), the actions, the actor-attention and, with a critic,
  the critic's attention: an :class:`ExplanationEpisode`.
* :func:`draw_attention_grid` draws the paper's Fig. 4 from it: one row per target agent (panel
  border in the target's colour), one column per step, agents coloured (agent_0 red, agent_1
  green, agent_2 blue, further agents in :data:`AGENT_COLORS`), landmarks black, an arrow from
  the target to every other agent whose shaft width is proportional to the target's attention to
  it and whose value is written on it. :func:`save_attention_gif` makes an animated GIF of the
  whole episode with the same overlay (one frame per step, all targets side by side), and
  :func:`plot_attention_over_time` plots every agent's attention to every other agent across the
  episode, the critic's attention (mean over heads) beside the actor's.
* :func:`find_cooperative_scenes` scans seeded episodes for cooperative scenes (the Table III
  criterion: the target ends at a landmark other than the one nearest its start, while another
  agent takes that one) and ranks them.
* :func:`scene_image` is the TensorBoard hook: the Fig. 4 grid of one episode as an ``HxWx3``
  uint8 array (tag ``explain/scene``).
* :func:`faithfulness` checks that the attention is faithful to the policy: masking the input of
  the most-attended other agent must change the action distribution more than masking the
  least-attended one.

**Coordinates.** Everything is drawn by matplotlib (Agg canvas, no display needed) in *fixed world
coordinates* read from the mpe2 world (``world.agents[i].state.p_pos``, ``world.landmarks[k]
.state.p_pos``), ``+x`` right and ``+y`` up, entities as discs of their true radius
(``entity.size``: 0.15 for agents, 0.05 for landmarks), one view for all panels of a figure
(square, fitted to the landmarks and the agents' positions at the drawn steps; the GIF's to every
state of the episode). mpe2's own renderer (``render_rgb``) differs: its
camera re-centres on ``max |p|`` of the current frame every step (the view zooms as the agents
move) while the disc radii stay fixed in pixels, so its frames are not metrically comparable from
step to step. Positions drawn here are the simulator's state exactly (checked by the tests against
the observations).

**Steps.** Step ``s`` (1-based, as in the paper) shows the state in which the agents chose their
``s``-th action, and the attention of that decision: ``agent_pos[s - 1]`` and
``actor_attention[s - 1]``.
"""

from __future__ import annotations

import io
import json
import math
import numbers
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type, step_mdp

from .actor import ActorAttentionNet
from .checkpoint import atomic_write_bytes, atomic_write_text

__all__ = [
    "AGENT_COLORS",
    "AGENT_COLOR_NAMES",
    "ARROW_COLOR",
    "AttentionFigure",
    "CooperativeScene",
    "ExplanationEpisode",
    "Panel",
    "actor_net",
    "cooperative_scenes",
    "draw_attention_grid",
    "explain_episode",
    "faithfulness",
    "find_cooperative_scenes",
    "load_critic",
    "parse_steps",
    "plot_attention_over_time",
    "reinitialized_actor",
    "sample_states",
    "save_attention_gif",
    "scene_image",
    "write_explanation",
]

#: Agent colours by index: agent_0 red, agent_1 green, agent_2 blue (the paper's), then more.
AGENT_COLORS = (
    "#d62728", "#2ca02c", "#1f77b4", "#9467bd", "#17becf",
    "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#393b79",
)
#: Names of :data:`AGENT_COLORS`, for labels.
AGENT_COLOR_NAMES = ("red", "green", "blue", "purple", "cyan", "brown", "pink", "gray", "olive", "indigo")
#: Colour of the attention arrows (not used by any agent).
ARROW_COLOR = "#ffb000"
LANDMARK_COLOR = "#000000"
#: Default distance within which an agent is "at" a landmark for the scene finder: an agent's
#: radius (the landmark lies under the agent's disc).
AT_RADIUS = 0.15


def agent_color(i: int) -> str:
    """Colour of agent ``i`` (cycling through :data:`AGENT_COLORS` beyond ten agents).

    Example:
        >>> agent_color(0), agent_color(2)
        ('#d62728', '#1f77b4')
    """
    return AGENT_COLORS[i % len(AGENT_COLORS)]


def _color_name(i: int) -> str:
    return AGENT_COLOR_NAMES[i % len(AGENT_COLOR_NAMES)]


def _check_int(value, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    return int(value)


def _check_positive(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number, got {value!r}")
    return float(value)


def parse_steps(text: str) -> tuple[int, ...]:
    """Parse a step selection such as ``"1-4"``, ``"3"`` or ``"1,5,9-10"`` (1-based, inclusive).

    Example:
        >>> parse_steps("1-4"), parse_steps("2,7-8")
        ((1, 2, 3, 4), (2, 7, 8))
        >>> parse_steps("4-1")
        Traceback (most recent call last):
        ...
        ValueError: bad step range '4-1': expected a-b with 1 <= a <= b
    """
    if not isinstance(text, str) or not text.strip():
        raise ValueError(f"steps must be a non-empty string like '1-4' or '1,3', got {text!r}")
    steps: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if not 1 <= a <= b:
                    raise ValueError
                steps.extend(range(a, b + 1))
            else:
                a = int(part)
                if a < 1:
                    raise ValueError
                steps.append(a)
        except ValueError:
            kind = "range" if "-" in part else "step"
            expect = "a-b with 1 <= a <= b" if "-" in part else "an int >= 1"
            raise ValueError(f"bad step {kind} {part!r}: expected {expect}") from None
    return tuple(steps)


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


def _world(env):
    world = getattr(env, "world", None)
    base = env
    while world is None and hasattr(base, "base_env"):
        base = base.base_env
        world = getattr(base, "world", None)
    if world is None or not hasattr(world, "agents") or not hasattr(world, "landmarks"):
        raise TypeError(
            f"expected a simple_spread env exposing the mpe2 world (make_simple_spread_env), got {type(env).__name__}"
        )
    return world


def _group(env) -> str:
    group = getattr(env, "group", None)
    if group is None:
        group_map = getattr(env, "group_map", None) or {}
        if len(group_map) != 1:
            raise TypeError(f"expected an env with one agent group, got {type(env).__name__}")
        group = next(iter(group_map))
    return group


def _max_cycles(env) -> int:
    try:
        return int(env.pettingzoo_env.unwrapped.max_cycles)
    except AttributeError:
        return 25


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
            :class:`~torchrl_actor_attn.scripted.TargetAgentPolicy` around one).
        env: a :func:`~torchrl_actor_attn.make_simple_spread_env` env (its mpe2 world is read).
        seed: reset seed (``env.reset(seed=seed)``, as :func:`~torchrl_actor_attn.evaluation.evaluate`
            seeds episode ``k`` with ``seed + k``); torch's RNG is seeded with it too, in a forked
            RNG state, for sampled actions.
        steps: the steps (1-based) to draw by default; must lie within the episode.
        critic: optional attention critic (e.g. :func:`load_critic`); its attention is recorded at
            the actions taken.
        deterministic: arg-max actions (``True``) or sampled ones.
        max_steps: steps to play (default: the env's ``max_cycles``).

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
    seed = _check_int(seed, "seed", 0)
    if not isinstance(deterministic, bool):
        raise TypeError(f"deterministic must be a bool, got {deterministic!r}")
    world = _world(env)
    group = _group(env)
    horizon = _max_cycles(env) if max_steps is None else _check_int(max_steps, "max_steps", 1)
    att_key, action_key = (group, "actor_attention"), (group, "action")
    records: dict[str, list] = {k: [] for k in ("pos", "att", "catt", "act", "logits", "rew", "obs")}
    modules = [m for m in (policy, critic) if isinstance(m, torch.nn.Module)]
    modes = [m.training for m in modules]
    exploration = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    try:
        for m in modules:
            m.eval()
        with torch.random.fork_rng(devices=[]), torch.no_grad(), set_exploration_type(exploration):
            torch.manual_seed(seed)
            td = env.reset(seed=seed)
            landmarks = np.array([lm.state.p_pos for lm in world.landmarks], dtype=np.float64)
            for _ in range(horizon):
                records["pos"].append(np.array([a.state.p_pos for a in world.agents], dtype=np.float64))
                records["obs"].append(td.get((group, "observation")).numpy().copy())
                out = policy(td)
                td = out if out is not None else td
                att = td.get(att_key, None)
                if att is None:
                    raise ValueError(
                        f"the policy wrote no actor-attention at {att_key!r}: explanations need a "
                        "variant with an actor head (ac-head, a-head, *-share)"
                    )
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
                td = env.step(td)
                records["rew"].append(td.get(("next", group, "reward")).reshape(-1).numpy().copy())
                done = bool(td.get(("next", "done")).any())
                td = step_mdp(td)
                if done:
                    break
            records["pos"].append(np.array([a.state.p_pos for a in world.agents], dtype=np.float64))
    finally:
        for m, mode in zip(modules, modes):
            m.train(mode)
    n_steps = len(records["att"])
    steps = tuple(s for s in steps)
    return ExplanationEpisode(
        agent_pos=np.stack(records["pos"]),
        landmark_pos=landmarks,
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


# ---------------------------------------------------------------------------------------- drawing


@dataclass
class Panel:
    """Geometry of one drawn panel (for tests and for users who annotate the image further).

    Attributes:
        target: the target agent (row) of the panel.
        step: the step (1-based) shown.
        bbox: ``(row0, col0, row1, col1)`` pixel box of the panel's axes in the image.
        transform: ``3x3`` affine map from world ``(x, y, 1)`` to display pixels (origin at the
            bottom left, as matplotlib's ``transData``).
        arrow_widths: other agent -> shaft width of its arrow (world units), ``max_width * attention``.
        attention: other agent -> the attention value written on its arrow.
    """

    target: int
    step: int
    bbox: tuple[int, int, int, int]
    transform: np.ndarray
    arrow_widths: dict[int, float] = field(default_factory=dict)
    attention: dict[int, float] = field(default_factory=dict)


@dataclass
class AttentionFigure:
    """A drawn figure: the ``HxWx3`` uint8 image and the geometry of its panels."""

    image: np.ndarray
    panels: list[Panel]

    def panel(self, target: int, step: int) -> Panel:
        """The panel of ``target`` at ``step``."""
        for p in self.panels:
            if p.target == target and p.step == step:
                return p
        raise ValueError(f"no panel for target {target} at step {step}")

    def pixel(self, panel: Panel, xy) -> tuple[int, int]:
        """Image ``(row, col)`` of world point ``xy`` in ``panel``."""
        x, y, _ = panel.transform @ np.array([float(xy[0]), float(xy[1]), 1.0])
        return int(round(self.image.shape[0] - y)), int(round(x))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the image as PNG (atomically)."""
        return _save_png(self.image, path)


def _save_png(image: np.ndarray, path) -> Path:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", optimize=True)
    return atomic_write_bytes(path, lambda f: f.write(buf.getvalue()))


def _figure(width_in: float, height_in: float, dpi: int):
    """A matplotlib figure on its own Agg canvas (headless; no pyplot state involved)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _render(fig) -> np.ndarray:
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()


#: Smallest half side of a view (world units): mpe2 spawns everything in [-1, 1]^2.
MIN_HALF_VIEW = 0.8


def _limits(episode: ExplanationEpisode, steps: Sequence[int] | None = None) -> tuple[float, float, float]:
    """``(cx, cy, half)`` of a square view holding the landmarks and the agents at ``steps``
    (default: every state of the episode)."""
    agents = episode.agent_pos if steps is None else episode.agent_pos[[s - 1 for s in steps]]
    pts = np.concatenate([agents.reshape(-1, 2), episode.landmark_pos])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = float(episode.agent_size.max()) + 0.08
    centre = (lo + hi) / 2
    half = max(float((hi - lo).max()) / 2 + pad, MIN_HALF_VIEW)
    return float(centre[0]), float(centre[1]), half


def _draw_panel(ax, episode: ExplanationEpisode, step: int, target: int, attention: np.ndarray,
                view: tuple[float, float, float], max_width: float, values: bool,
                border_width: float) -> tuple[dict[int, float], dict[int, float]]:
    """Draw one Fig. 4 panel; return the arrow widths and attention values by other agent."""
    from matplotlib.patches import Circle, FancyArrow

    cx, cy, half = view
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_facecolor("white")
    for spine in ax.spines.values():
        spine.set_edgecolor(agent_color(target))
        spine.set_linewidth(border_width)
    pos = episode.agent_pos[step - 1]
    # Landmarks above the agents: a black dot inside an agent's disc shows a covered landmark.
    for k, lm in enumerate(episode.landmark_pos):
        ax.add_patch(Circle(lm, episode.landmark_size[k], facecolor=LANDMARK_COLOR, edgecolor="none", zorder=3.5))
    for i, p in enumerate(pos):
        ax.add_patch(Circle(p, episode.agent_size[i], facecolor=agent_color(i), edgecolor="black",
                            linewidth=1.6 if i == target else 0.6, zorder=3))
    widths, shown = {}, {}
    row = attention[step - 1, target]
    for j in range(episode.n_agents):
        if j == target:
            continue
        a = float(row[j])
        w = max_width * a
        widths[j], shown[j] = w, a
        start, end = pos[target], pos[j]
        delta = end - start
        dist = float(np.hypot(*delta))
        r0, r1 = episode.agent_size[target], episode.agent_size[j]
        if dist > r0 + r1 + 1e-6:  # from disc edge to disc edge
            u = delta / dist
            start, end = start + r0 * u, end - r1 * u
            delta = end - start
        length = float(np.hypot(*delta))
        if length < 1e-9:
            continue
        head_w = max(2.2 * w, 0.35 * max_width)
        head_l = min(max(1.4 * w, 0.35 * max_width), 0.5 * length)
        if w > 0:
            ax.add_patch(FancyArrow(start[0], start[1], delta[0], delta[1], width=w,
                                    length_includes_head=True, head_width=head_w, head_length=head_l,
                                    facecolor=ARROW_COLOR, edgecolor="none", zorder=4))
        if values:
            mid = start + 0.5 * delta
            ax.text(mid[0], mid[1], f"{a:.2f}", ha="center", va="center", fontsize=7, zorder=5,
                    bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.8})
    return widths, shown


def _panel_geometry(fig, ax) -> tuple[tuple[int, int, int, int], np.ndarray]:
    height = fig.canvas.get_width_height()[1]
    bb = ax.get_window_extent()
    bbox = (int(round(height - bb.y1)), int(round(bb.x0)), int(round(height - bb.y0)), int(round(bb.x1)))
    return bbox, ax.transData.frozen().get_matrix().copy()


def draw_attention_grid(
    episode: ExplanationEpisode,
    steps: Iterable[int] | None = None,
    *,
    targets: Iterable[int] | None = None,
    source: str = "actor",
    path: str | os.PathLike | None = None,
    title: str | None = None,
    panel_size: float = 2.2,
    dpi: int = 100,
    max_width: float | None = None,
    values: bool = True,
    border_width: float = 4.0,
) -> AttentionFigure:
    """Draw the paper's Fig. 4: rows = target agents, columns = steps, arrows ∝ attention.

    Every panel shows the world at that step (agents in :data:`AGENT_COLORS`, landmarks black and
    drawn above the agents, so that a covered landmark shows as a dot inside the agent's disc,
    true radii, fixed world coordinates shared by all panels: a square view fitted to the
    landmarks and the agents at the drawn steps) and an arrow from the row's target
    to every other agent, coloured :data:`ARROW_COLOR`, whose shaft width is ``max_width *
    attention`` and on which the attention value is written. The panel border has the target's
    colour.

    Args:
        episode: the recorded episode (:func:`explain_episode`, or built by hand).
        steps: steps (1-based) to show, one column each; default ``episode.steps``.
        targets: target agents, one row each; default all.
        source: ``"actor"`` (actor-attention, the paper's figure) or ``"critic"`` (the critic's
            attention, mean over heads).
        path: also write the PNG there (atomically).
        title: figure title (default: seed and source).
        panel_size: panel side in inches.
        dpi: resolution.
        max_width: shaft width (world units) of an arrow with attention 1; default 7% of the
            view's side.
        values: write the attention values on the arrows.
        border_width: width (points) of the coloured panel border.

    Returns:
        an :class:`AttentionFigure` (image and per-panel geometry, including the arrow widths).

    Example:
        >>> ep = ExplanationEpisode(
        ...     agent_pos=[[[-1, 0], [0, 1], [1, 0]]] * 2, landmark_pos=[[0, 0], [0, -1], [1, 1]],
        ...     actor_attention=[[[0, 0.8, 0.2], [0.5, 0, 0.5], [0.1, 0.9, 0]]])
        >>> fig = draw_attention_grid(ep, [1])
        >>> fig.image.dtype, fig.image.shape[2], len(fig.panels)
        (dtype('uint8'), 3, 3)
        >>> w = fig.panel(0, 1).arrow_widths
        >>> round(w[1] / w[2], 6)
        4.0
    """
    steps = episode._check_steps(episode.steps if steps is None else steps)
    targets = _targets(episode, targets)
    attention = episode.attention(source)
    panel_size = _check_positive(panel_size, "panel_size")
    dpi = _check_int(dpi, "dpi", 10)
    view = _limits(episode, steps)
    max_width = 0.14 * view[2] if max_width is None else _check_positive(max_width, "max_width")
    left, top, gap, right, bottom = 0.32, 0.30, 0.08, 0.06, 0.06
    title_h = 0.30
    rows, cols = len(targets), len(steps)
    width = left + cols * panel_size + (cols - 1) * gap + right
    height = title_h + top + rows * panel_size + (rows - 1) * gap + bottom
    fig = _figure(width, height, dpi)
    fig.patch.set_facecolor("white")
    label = "actor-attention" if source == "actor" else "critic attention (mean over heads)"
    if title is None:
        title = f"{label}" + (f", seed {episode.seed}" if episode.seed is not None else "")
    fig.text(0.5, 1 - (title_h / 2) / height, title, ha="center", va="center", fontsize=10)
    axes = []
    for r, target in enumerate(targets):
        for c, step in enumerate(steps):
            x0 = left + c * (panel_size + gap)
            y0 = height - title_h - top - (r + 1) * panel_size - r * gap
            ax = fig.add_axes((x0 / width, y0 / height, panel_size / width, panel_size / height))
            widths, shown = _draw_panel(ax, episode, step, target, attention, view, max_width, values, border_width)
            if r == 0:
                ax.set_title(f"step {step}", fontsize=9)
            if c == 0:
                ax.set_ylabel(f"agent_{target} ({_color_name(target)})", color=agent_color(target), fontsize=9)
            axes.append((ax, target, step, widths, shown))
    image = _render(fig)
    panels = []
    for ax, target, step, widths, shown in axes:
        bbox, transform = _panel_geometry(fig, ax)
        panels.append(Panel(target, step, bbox, transform, widths, shown))
    result = AttentionFigure(image, panels)
    if path is not None:
        result.save(path)
    return result


def _targets(episode: ExplanationEpisode, targets) -> tuple[int, ...]:
    if targets is None:
        return tuple(range(episode.n_agents))
    targets = tuple(targets)
    if not targets or any(isinstance(t, bool) or not isinstance(t, numbers.Integral)
                          or not 0 <= t < episode.n_agents for t in targets):
        raise ValueError(f"targets must be agent indices in [0, {episode.n_agents}), got {list(targets)}")
    return tuple(int(t) for t in targets)


def _gif_frames(episode: ExplanationEpisode, targets, source, panel_size, dpi) -> list[np.ndarray]:
    attention = episode.attention(source)
    view = _limits(episode)
    max_width = 0.14 * view[2]
    gap, pad, title_h = 0.06, 0.06, 0.28
    width = len(targets) * panel_size + (len(targets) - 1) * gap + 2 * pad
    height = panel_size + title_h + pad
    frames = []
    for step in range(1, episode.n_steps + 1):
        fig = _figure(width, height, dpi)
        fig.patch.set_facecolor("white")
        seed = f"seed {episode.seed}, " if episode.seed is not None else ""
        fig.text(0.5, 1 - (title_h / 2) / height, f"{seed}step {step}/{episode.n_steps}", ha="center",
                 va="center", fontsize=9)
        for c, target in enumerate(targets):
            x0 = pad + c * (panel_size + gap)
            ax = fig.add_axes((x0 / width, pad / height, panel_size / width, panel_size / height))
            _draw_panel(ax, episode, step, target, attention, view, max_width, True, 3.0)
        frames.append(_render(fig))
    return frames


def save_attention_gif(
    episode: ExplanationEpisode,
    path: str | os.PathLike,
    *,
    targets: Iterable[int] | None = None,
    source: str = "actor",
    duration_ms: int = 400,
    panel_size: float = 2.0,
    dpi: int = 100,
    colors: int = 64,
) -> Path:
    """Write the whole episode as an animated GIF with the Fig. 4 overlay, one frame per step.

    Each frame shows every target agent's panel side by side (border in the target's colour).
    Frames are quantised to ``colors`` palette entries (Pillow's GIF writer) to keep files small.

    Args:
        episode: the recorded episode.
        path: output file (written atomically).
        targets: the targets shown in every frame; default all agents.
        source: ``"actor"`` or ``"critic"`` attention.
        duration_ms: display time of a frame.
        panel_size: panel side in inches.
        dpi: resolution.
        colors: palette size (2..256).

    Returns:
        the path written.

    Example:
        >>> import tempfile, pathlib
        >>> from PIL import Image
        >>> ep = ExplanationEpisode(
        ...     agent_pos=[[[-1, 0], [0, 1], [1, 0]]] * 3, landmark_pos=[[0, 0], [0, -1], [1, 1]],
        ...     actor_attention=[[[0, 0.8, 0.2], [0.5, 0, 0.5], [0.1, 0.9, 0]]] * 2)
        >>> p = save_attention_gif(ep, pathlib.Path(tempfile.mkdtemp()) / "ep.gif", dpi=30)
        >>> Image.open(p).n_frames
        2
    """
    from PIL import Image

    targets = _targets(episode, targets)
    duration_ms = _check_int(duration_ms, "duration_ms", 1)
    colors = _check_int(colors, "colors", 2)
    if colors > 256:
        raise ValueError(f"colors must be <= 256 (GIF palette), got {colors}")
    frames = _gif_frames(episode, targets, source, _check_positive(panel_size, "panel_size"),
                         _check_int(dpi, "dpi", 10))
    images = [Image.fromarray(f).quantize(colors=colors, method=Image.Quantize.MEDIANCUT) for f in frames]
    buf = io.BytesIO()
    # disposal=1 and no optimisation: every step stays its own frame, even if two look alike.
    images[0].save(buf, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms,
                   loop=0, disposal=1, optimize=False)
    return atomic_write_bytes(path, lambda f: f.write(buf.getvalue()))


def plot_attention_over_time(
    episode: ExplanationEpisode,
    path: str | os.PathLike | None = None,
    *,
    dpi: int = 100,
) -> np.ndarray:
    """Plot each agent's attention to each other agent across the episode.

    One row per agent ``i``; the left column is the actor-attention ``att[t, i, j]`` for every
    ``j != i`` (line in agent ``j``'s colour), the right column (when the episode has it) the
    critic's attention, mean over heads. The dotted line is uniform attention ``1 / (N - 1)``.

    Returns:
        the figure as an ``HxWx3`` uint8 array (also written as PNG to ``path`` if given).

    Example:
        >>> ep = ExplanationEpisode(
        ...     agent_pos=np.zeros((4, 3, 2)), landmark_pos=np.ones((3, 2)),
        ...     actor_attention=np.full((3, 3, 3), 0.5) * (1 - np.eye(3)))
        >>> plot_attention_over_time(ep, dpi=40).shape[2]
        3
    """
    dpi = _check_int(dpi, "dpi", 10)
    n, t = episode.n_agents, episode.n_steps
    sources = [("actor", "actor-attention")]
    if episode.critic_attention is not None:
        heads = episode.critic_attention.shape[2]
        sources.append(("critic", f"critic attention (mean of {heads} heads)"))
    fig = _figure(4.2 * len(sources), 1.9 * n + 0.5, dpi)
    fig.patch.set_facecolor("white")
    axes = fig.subplots(n, len(sources), squeeze=False, sharex=True, sharey=True)
    x = np.arange(1, t + 1)
    for c, (source, label) in enumerate(sources):
        att = episode.attention(source)
        for i in range(n):
            ax = axes[i, c]
            for j in range(n):
                if j != i:
                    ax.plot(x, att[:, i, j], color=agent_color(j), marker="o", markersize=2.5,
                            linewidth=1.4, label=f"to agent_{j}")
            ax.axhline(1.0 / (n - 1), color="0.6", linestyle=":", linewidth=1)
            ax.set_ylim(-0.02, 1.02)
            ax.set_xlim(0.5, t + 0.5)
            for spine in ax.spines.values():
                spine.set_edgecolor(agent_color(i))
            ax.set_title(f"agent_{i} ({_color_name(i)}): {label}", fontsize=8, color=agent_color(i))
            ax.tick_params(labelsize=7)
            if c == 0:
                ax.set_ylabel("attention", fontsize=8)
            if i == n - 1:
                ax.set_xlabel("step", fontsize=8)
            ax.legend(fontsize=6, loc="best", ncol=min(n - 1, 3), frameon=False)
    fig.tight_layout()
    image = _render(fig)
    if path is not None:
        _save_png(image, path)
    return image


def scene_image(policy, env, seed: int = 0, steps: Iterable[int] = range(1, 5), *, critic=None,
                dpi: int = 70) -> np.ndarray:
    """The TensorBoard hook: the Fig. 4 grid of one deterministic episode as ``HxWx3`` uint8.

    ``steps`` beyond the episode's end are dropped (all steps if none is left). Logged by :class:`~torchrl_actor_attn.monitoring.TrainingMonitor` under ``explain/scene``.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=4)
        >>> img = scene_image(make_policy(env, hidden=8), env, seed=0, dpi=30)
        >>> img.dtype, img.ndim
        (dtype('uint8'), 3)
    """
    episode = explain_episode(policy, env, seed, (1,), critic=critic)
    shown = [s for s in steps if isinstance(s, numbers.Integral) and 1 <= s <= episode.n_steps]
    return draw_attention_grid(episode, shown or None, dpi=dpi).image


def write_explanation(
    episode: ExplanationEpisode,
    out_dir: str | os.PathLike,
    stem: str,
    *,
    steps: Iterable[int] | None = None,
    title: str | None = None,
    gif: bool = True,
    meta: dict[str, Any] | None = None,
) -> dict[str, str]:
    """Write the Fig. 4 grid (PNG), the episode GIF, the over-time plot and the episode as JSON.

    Files: ``<stem>.png``, ``<stem>.gif``, ``<stem>_over_time.png``, ``<stem>.json`` (and, with
    critic attention, ``<stem>_critic.png``: the same grid with the critic's attention). ``meta``
    (e.g. the command that made them) is stored in the JSON beside the episode.

    Returns:
        kind -> path of every file written.
    """
    out_dir = Path(out_dir)
    files = {"grid": out_dir / f"{stem}.png", "over_time": out_dir / f"{stem}_over_time.png",
             "episode": out_dir / f"{stem}.json"}
    draw_attention_grid(episode, steps, path=files["grid"], title=title)
    if episode.critic_attention is not None:
        files["critic_grid"] = out_dir / f"{stem}_critic.png"
        draw_attention_grid(episode, steps, source="critic", path=files["critic_grid"],
                            title=None if title is None else f"{title} (critic attention, mean over heads)")
    plot_attention_over_time(episode, files["over_time"])
    if gif:
        files["gif"] = out_dir / f"{stem}.gif"
        save_attention_gif(episode, files["gif"])
    atomic_write_text(files["episode"], json.dumps({**(meta or {}), "files": {k: str(v) for k, v in files.items()},
                                                    "episode": episode.to_dict()}))
    return {k: str(v) for k, v in files.items()}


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
    at_radius = _check_positive(at_radius, "at_radius")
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
    episodes = _check_int(episodes, "episodes", 1)
    seed = _check_int(seed, "seed", 0)
    if top is not None:
        top = _check_int(top, "top", 1)
    found: list[CooperativeScene] = []
    for k in range(episodes):
        ep = explain_episode(policy, env, seed + k, steps=(1,))
        scenes = cooperative_scenes(ep, at_radius=at_radius, targets=targets)
        found.extend(scenes[:1] if one_per_episode else scenes)
    found.sort(key=lambda s: s.score)
    return found if top is None else found[:top]


# ---------------------------------------------------------------------------------------- faithfulness


def actor_net(policy) -> ActorAttentionNet:
    """The :class:`~torchrl_actor_attn.ActorAttentionNet` inside a policy (or the net itself).

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> type(actor_net(make_policy(make_simple_spread_env(), hidden=8))).__name__
        'ActorAttentionNet'
    """
    if isinstance(policy, ActorAttentionNet):
        net = policy
    elif isinstance(policy, torch.nn.Module):
        nets = [m for m in policy.modules() if isinstance(m, ActorAttentionNet)]
        if len(nets) != 1:
            raise TypeError(f"expected one ActorAttentionNet inside the policy, found {len(nets)}")
        net = nets[0]
    else:
        raise TypeError(f"expected a policy module or an ActorAttentionNet, got {type(policy).__name__}")
    if not net.head:
        raise ValueError("the actor has no attention head (variant without actor-attention)")
    return net


def reinitialized_actor(policy, seed: int = 0) -> ActorAttentionNet:
    """A freshly initialised copy of the policy's actor net (same architecture, new weights).

    The sanity check of :func:`faithfulness`: an untrained actor's attention carries no learned
    meaning, so masking its most-attended agent should not matter systematically more.

    Example:
        >>> net = ActorAttentionNet(3, 18, 5, hidden=8)
        >>> fresh = reinitialized_actor(net, seed=1)
        >>> bool(torch.equal(fresh.encoder.weight, net.encoder.weight)), fresh.hidden
        (False, 8)
    """
    net = actor_net(policy)
    seed = _check_int(seed, "seed", 0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        fresh = ActorAttentionNet(net.n_agents, net.obs_dim, net.n_actions, hidden=net.hidden, head=True,
                                  share_encoder=net.share_encoder, share_head=net.share_head)
    return fresh


def sample_states(policy, env, states: int = 500, seed: int = 0, *, deterministic: bool = True) -> torch.Tensor:
    """Observations ``[states, N, obs_dim]`` met by ``policy`` in seeded episodes.

    Episodes ``seed, seed + 1, ...`` are played (arg-max actions by default) and every step's
    joint observation is kept, in order, until ``states`` are collected.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=4)
        >>> sample_states(make_policy(env, hidden=8), env, states=6).shape
        torch.Size([6, 3, 18])
    """
    states = _check_int(states, "states", 1)
    seed = _check_int(seed, "seed", 0)
    chunks, total, k = [], 0, 0
    while total < states:
        ep = explain_episode(policy, env, seed + k, steps=(1,), deterministic=deterministic)
        chunks.append(ep.observations)
        total += len(ep.observations)
        k += 1
    return torch.as_tensor(np.concatenate(chunks)[:states], dtype=torch.float32)


def _kl(logits_p: torch.Tensor, logits_q: torch.Tensor) -> torch.Tensor:
    logp, logq = logits_p.log_softmax(-1), logits_q.log_softmax(-1)
    return (logp.exp() * (logp - logq)).sum(-1).clamp_min(0.0)


@torch.no_grad()
def faithfulness(
    policy,
    env=None,
    states: int | torch.Tensor = 500,
    seed: int = 0,
    *,
    baseline: str | torch.Tensor = "mean",
    tie_tol: float = 1e-10,
) -> dict[str, Any]:
    """Does the actor-attention say which other agent the action depends on?

    For every sampled state and agent ``i``: find the most- and the least-attended other agent
    (``argmax``/``argmin`` of ``att_ij`` over ``j != i``), replace *that agent's observation
    ``s_j`` in agent ``i``'s attention input only* by a neutral value (agent ``i``'s own
    observation and every other agent's view stay as they are; via the ``others`` argument of
    :meth:`ActorAttentionNet.forward`), and measure ``KL(pi_i(.|original) || pi_i(.|masked))``.
    A faithful attention changes the policy more when the most-attended agent is masked.

    **Neutral value.** ``baseline="mean"`` (default) uses the mean of agent ``j``'s observation over
    the sampled states: an "average agent j" that stays inside the data distribution on average,
    so the change measures the information lost about ``j`` rather than the network's reaction to
    an impossible input. ``"zeros"`` uses all-zero observations (an agent at the origin, at rest,
    on top of every landmark and every other agent: off-distribution). A tensor ``[N, obs_dim]``
    gives an explicit value per agent ``j``.

    Args:
        policy: the policy (or its :class:`ActorAttentionNet`, e.g. :func:`reinitialized_actor`).
        env: the env the states are sampled from (needed when ``states`` is an int).
        states: number of states to sample with :func:`sample_states` (episodes from ``seed``), or
            the observations themselves ``[S, N, obs_dim]``.
        seed: first episode seed for sampling.
        baseline: ``"mean"``, ``"zeros"`` or a tensor ``[N, obs_dim]``.
        tie_tol: ``|KL_most - KL_least| <= tie_tol`` counts as a tie (half a win each).

    Returns:
        a dict with ``fraction_most_greater`` (fraction of (state, agent) pairs where masking the
        most-attended agent changes the policy more; ties count 1/2; 0.5 = no relation),
        ``ties``, ``mean_kl_most``, ``mean_kl_least``, ``ratio_of_means`` (``mean_kl_most /
        mean_kl_least``), ``median_ratio`` (median of the per-pair ratios), ``mean_log10_ratio``,
        ``mean_attention_most``/``_least`` and ``fraction_per_agent``.

    Example:
        >>> net = ActorAttentionNet(3, 18, 5, hidden=8)
        >>> r = faithfulness(net, states=torch.randn(32, 3, 18))
        >>> r["pairs"], 0.0 <= r["fraction_most_greater"] <= 1.0
        (96, True)
    """
    net = actor_net(policy)
    n, d = net.n_agents, net.obs_dim
    if n < 3:
        raise ValueError(f"faithfulness compares the most- and least-attended agents: needs >= 3 agents, got {n}")
    if isinstance(states, torch.Tensor):
        obs = states.detach().to(torch.float32)
        if obs.dim() != 3 or obs.shape[1:] != (n, d) or obs.shape[0] < 1:
            raise ValueError(f"states must be [S >= 1, n_agents={n}, obs_dim={d}], got {list(obs.shape)}")
    elif isinstance(states, numbers.Integral) and not isinstance(states, bool):
        if env is None:
            raise ValueError("pass env= to sample states (or pass the states as a tensor)")
        if isinstance(policy, ActorAttentionNet):
            raise TypeError("sampling states needs the TensorDict policy, not its net: pass states as a tensor")
        obs = sample_states(policy, env, int(states), seed)
    else:
        raise TypeError(f"states must be an int or a tensor [S, N, obs_dim], got {type(states).__name__}")
    if isinstance(baseline, str):
        if baseline == "mean":
            base = obs.mean(0)
        elif baseline == "zeros":
            base = torch.zeros(n, d)
        else:
            raise ValueError(f"baseline must be 'mean', 'zeros' or a tensor [N, obs_dim], got {baseline!r}")
    elif isinstance(baseline, torch.Tensor):
        if baseline.shape != (n, d):
            raise ValueError(f"baseline tensor must be [n_agents={n}, obs_dim={d}], got {list(baseline.shape)}")
        base = baseline.to(torch.float32)
    else:
        raise TypeError(f"baseline must be a str or a tensor, got {type(baseline).__name__}")
    was_training = net.training
    net.eval()
    try:
        logits, att = net(obs)
        eye = torch.eye(n, dtype=torch.bool)
        most = att.masked_fill(eye, -1.0).argmax(-1)  # [S, N]
        least = att.masked_fill(eye, 2.0).argmin(-1)
        obs_all = obs.unsqueeze(1).expand(-1, n, n, d)  # [S, N(i), N(j), D]: s_j as i sees it
        base_all = base.expand(obs.shape[0], n, n, d)
        kls = []
        for who in (most, least):
            mask = torch.nn.functional.one_hot(who, n).bool().unsqueeze(-1)  # [S, N(i), N(j), 1]
            masked_logits, _ = net(obs, torch.where(mask, base_all, obs_all))
            kls.append(_kl(logits, masked_logits))
    finally:
        net.train(was_training)
    kl_most, kl_least = kls
    diff = kl_most - kl_least
    ties = diff.abs() <= tie_tol
    wins = (diff > tie_tol).double() + 0.5 * ties.double()
    eps = 1e-12
    ratio = (kl_most + eps) / (kl_least + eps)
    att_most = att.gather(-1, most.unsqueeze(-1)).squeeze(-1)
    att_least = att.gather(-1, least.unsqueeze(-1)).squeeze(-1)
    mean_least = float(kl_least.mean())
    return {
        "states": int(obs.shape[0]),
        "pairs": int(kl_most.numel()),
        "baseline": baseline if isinstance(baseline, str) else "tensor",
        "fraction_most_greater": float(wins.mean()),
        "ties": int(ties.sum()),
        "mean_kl_most": float(kl_most.mean()),
        "mean_kl_least": mean_least,
        "ratio_of_means": float(kl_most.mean()) / mean_least if mean_least > 0 else (1.0 if float(kl_most.mean()) == 0 else math.inf),
        "median_ratio": float(ratio.median()),
        "mean_log10_ratio": float(ratio.log10().mean()),
        "mean_attention_most": float(att_most.mean()),
        "mean_attention_least": float(att_least.mean()),
        "fraction_per_agent": [float(x) for x in wins.mean(0)],
    }


# ---------------------------------------------------------------------------------------- checkpoints


def load_critic(checkpoint: str | os.PathLike, env):
    """The *trained* attention critic of a checkpoint, or ``None`` when the variant has no critic head.

    The checkpoint's loss state holds the trained critic parameters under
    ``qvalue_network_params.*`` (stacked over the Q-networks; network 0 is taken); they are loaded
    into a fresh :func:`~torchrl_actor_attn.make_critic` of the checkpoint's variant.
    """
    from .checkpoint import CheckpointError, load_checkpoint
    from .critic import make_critic
    from .variants import get_variant

    state = load_checkpoint(checkpoint)
    config = state["config"]
    if not get_variant(config["variant"]).critic_head:
        return None
    critic = make_critic(env, config["variant"], hidden=config["hidden"], n_heads=config["n_heads"])
    prefix = "qvalue_network_params."
    params = {k[len(prefix):]: v[0] for k, v in state.get("loss", {}).items() if k.startswith(prefix)}
    try:
        critic.load_state_dict(params)
    except RuntimeError as err:
        raise CheckpointError(f"checkpoint {str(checkpoint)!r} holds no critic for {config['variant']!r}: {err}") from err
    return critic.eval()

