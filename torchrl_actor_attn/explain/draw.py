"""Draw recorded episodes: the Fig. 4 attention grid, the episode GIF, attention over time, the TensorBoard scene image.

**Coordinates.** Everything is drawn by matplotlib (Agg canvas, no display needed) in *fixed world
coordinates* read from the mpe2 world (``world.agents[i].state.p_pos``, ``world.landmarks[k]
.state.p_pos``), ``+x`` right and ``+y`` up, entities as discs of their true radius
(``entity.size``: 0.15 for agents, 0.05 for landmarks), one view for all panels of a figure
(square, fitted to the landmarks and the agents' positions at the drawn steps; the GIF's to every
state of the episode). mpe2's own renderer (``render_rgb``) differs: its
camera re-centres on ``max |p|`` of the current frame every step (the view zooms as the agents
move) while the disc radii stay fixed in pixels, so its frames are not metrically comparable from
step to step. Positions drawn here are the simulator's state exactly (checked by the tests against
"""

from __future__ import annotations

import io
import numbers
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._validation import check_int, check_positive
from ..checkpoint import atomic_write_bytes
from .record import ExplanationEpisode, explain_episode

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
#: Arrows to landmarks (ac-local's attention over what each agent observes), apart from those to agents.
LANDMARK_ARROW_COLOR = "#648fff"
#: Colour of the importance arrows drawn beside the attention (the Shapley importance's share of the row).
IMPORTANCE_COLOR = "#8c2d04"
#: Colour of a key whose attention is exactly zero (sparse attention ignores it): a dashed line.
IGNORED_COLOR = "#9a9a9a"


def agent_color(i: int) -> str:
    """Colour of agent ``i`` (cycling through :data:`AGENT_COLORS` beyond ten agents).

    Example:
        >>> agent_color(0), agent_color(2)
        ('#d62728', '#1f77b4')
    """
    return AGENT_COLORS[i % len(AGENT_COLORS)]


def _color_name(i: int) -> str:
    return AGENT_COLOR_NAMES[i % len(AGENT_COLOR_NAMES)]


def _group_index(episode: ExplanationEpisode, i: int) -> int:
    groups = list(dict.fromkeys(episode.agent_groups))
    return groups.index(episode.agent_groups[i])


def _agent_color(episode: ExplanationEpisode, i: int) -> str:
    """Agent ``i``'s colour in a figure: its own (:func:`agent_color`), or its group's when the
    episode's agents come in several groups."""
    return agent_color(_group_index(episode, i)) if episode.grouped else agent_color(i)


def _agent_label(episode: ExplanationEpisode, i: int) -> str:
    """``agent_0 (red)``, or the agent's own name (``adversary_0``) when its group gives the colour."""
    if episode.grouped:
        return episode.agent_names[i] if episode.agent_names else f"{episode.agent_groups[i]} {i}"
    return f"agent_{i} ({_color_name(i)})"


def _group_legend(fig, episode: ExplanationEpisode) -> None:
    """A legend of the groups' colours (only for an episode whose agents come in several groups)."""
    if not episode.grouped:
        return
    from matplotlib.patches import Patch

    groups = list(dict.fromkeys(episode.agent_groups))
    handles = [Patch(facecolor=agent_color(k), edgecolor="black", label=g) for k, g in enumerate(groups)]
    fig.legend(handles=handles, loc="upper right", fontsize=7, frameon=False, ncol=len(groups))


def parse_steps(text: str) -> tuple[int, ...]:
    """Parse a step selection such as ``"1-4"``, ``"3"`` or ``"1,5,9-10"`` (1-based, inclusive).

    Example:
        >>> parse_steps("1-4"), parse_steps("2,7-8")
        ((1, 2, 3, 4), (2, 7, 8))
        >>> parse_steps("4-1")
        Traceback (most recent call last):
        ...
        ValueError: bad step range '4-1': expected a-b with 1 <= a <= b
        >>> parse_steps("abc")
        Traceback (most recent call last):
        ...
        ValueError: bad step 'abc': expected an int >= 1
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
            what = "step range" if "-" in part else "step"
            expect = "a-b with 1 <= a <= b" if "-" in part else "an int >= 1"
            raise ValueError(f"bad {what} {part!r}: expected {expect}") from None
    return tuple(steps)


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
        landmark_arrow_widths: landmark -> shaft width of its arrow (``ac-local``'s attention on
            landmarks; empty for the other variants).
        landmark_attention: landmark -> the attention value written on its arrow.
        importance: key -> the importance share drawn beside its attention arrow (``|importance|``
            over the row's sum): other agents by index, landmarks as ``("landmark", k)``; empty
            without importance.
        mismatch: the most-attended key is not the most important one (marked in the panel).
    """

    target: int
    step: int
    bbox: tuple[int, int, int, int]
    transform: np.ndarray
    arrow_widths: dict[int, float] = field(default_factory=dict)
    attention: dict[int, float] = field(default_factory=dict)
    landmark_arrow_widths: dict[int, float] = field(default_factory=dict)
    landmark_attention: dict[int, float] = field(default_factory=dict)
    importance: dict = field(default_factory=dict)
    mismatch: bool = False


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
    states = list(range(episode.agent_pos.shape[0])) if steps is None else [s - 1 for s in steps]
    agents = episode.agent_pos[states]
    landmarks = episode.landmark_pos if episode.landmark_pos.ndim == 2 else episode.landmark_pos[states]
    landmarks = landmarks.reshape(-1, 2)
    pts = np.concatenate([agents.reshape(-1, 2), landmarks[_in_arena(landmarks)]])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = float(episode.agent_size.max()) + 0.08
    centre = (lo + hi) / 2
    half = max(float((hi - lo).max()) / 2 + pad, MIN_HALF_VIEW)
    return float(centre[0]), float(centre[1]), half


#: Entities farther than this from the origin are parked off the arena (collect_treasure moves a
#: collected treasure to (999, 999) until it respawns): not drawn, and not in the view.
ARENA_RADIUS = 10.0


def _importance_legend(fig, episode: ExplanationEpisode) -> None:
    """What the two arrow colours mean, at the figure's top left."""
    from matplotlib.patches import Patch

    handles = [Patch(color=ARROW_COLOR, label="attention"),
               Patch(color=IMPORTANCE_COLOR, label=f"Shapley importance share (baseline {episode.importance_baseline})")]
    fig.legend(handles=handles, loc="upper left", fontsize=6, frameon=False, ncol=2, borderaxespad=0.2)


def _in_arena(points: np.ndarray) -> np.ndarray:
    return np.abs(points).max(axis=-1) <= ARENA_RADIUS


def _draw_panel(ax, episode: ExplanationEpisode, step: int, target: int, attention: np.ndarray,
                view: tuple[float, float, float], max_width: float, values: bool,
                border_width: float, landmark_attention: np.ndarray | None = None, mark: int | None = None,
                importance: bool = False):
    """Draw one Fig. 4 panel (``mark``: an agent ringed in dashes; ``importance``: the episode's
    importance beside the attention, and the mismatch mark); return the arrow widths and attention
    values by other agent, then by landmark, the importance shares and the mismatch."""
    from matplotlib.patches import Circle

    cx, cy, half = view
    ax.set_xlim(cx - half, cx + half)
    ax.set_ylim(cy - half, cy + half)
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_facecolor("white")
    for spine in ax.spines.values():
        spine.set_edgecolor(_agent_color(episode, target))
        spine.set_linewidth(border_width)
    pos = episode.agent_pos[step - 1]
    # Landmarks above the agents: a black dot inside an agent's disc shows a covered landmark
    # (landmarks larger than the smallest agent, such as simple_tag's obstacles, go below them).
    landmarks = episode.landmarks(step - 1)
    for k in np.flatnonzero(_in_arena(landmarks)):
        lm = landmarks[k]
        above = episode.landmark_size[k] <= episode.agent_size.min()
        ax.add_patch(Circle(lm, episode.landmark_size[k], facecolor=LANDMARK_COLOR, edgecolor="none",
                            zorder=3.5 if above else 2.5))
    for i, p in enumerate(pos):
        ax.add_patch(Circle(p, episode.agent_size[i], facecolor=_agent_color(episode, i), edgecolor="black",
                            linewidth=1.6 if i == target else 0.6, zorder=3))
    if mark is not None:
        ax.add_patch(Circle(pos[mark], 1.9 * episode.agent_size[mark], facecolor="none", edgecolor="black",
                            linestyle=(0, (2, 1.5)), linewidth=1.0, zorder=3.6))
    widths, shown = {}, {}
    row = attention[step - 1, target]
    share = _importance_share(episode, step, target) if importance else None
    for j in range(episode.n_agents):
        if j != target:
            widths[j] = shown[j] = float(row[j])
            _arrow(ax, pos[target], pos[j], episode.agent_size[target], episode.agent_size[j], shown[j], max_width, values,
                   importance=None if share is None else share.get(j))
    lm_widths, lm_shown = {}, {}
    if landmark_attention is not None:  # ac-local: its attention on the landmarks, drawn the same way
        lm_row = landmark_attention[step - 1, target]
        for k in np.flatnonzero(_in_arena(landmarks)):
            lm_widths[k] = lm_shown[k] = float(lm_row[k])
            _arrow(ax, pos[target], landmarks[k], episode.agent_size[target], episode.landmark_size[k], lm_shown[k],
                   max_width, values, color=LANDMARK_ARROW_COLOR,
                   importance=None if share is None else share.get(("landmark", int(k))))
    mismatch = False
    if share is not None:
        mismatch = bool(episode.importance_mismatch()[step - 1, target])
        if mismatch:
            ax.text(0.03, 0.97, "most attended ≠ most important", transform=ax.transAxes, ha="left", va="top",
                    fontsize=5.5, color="white", zorder=6,
                    bbox={"boxstyle": "round,pad=0.2", "facecolor": IMPORTANCE_COLOR, "edgecolor": "none"})
    scale = lambda d: {k: max_width * v for k, v in d.items()}  # noqa: E731
    return scale(widths), shown, scale(lm_widths), lm_shown, share or {}, mismatch


def _importance_share(episode: ExplanationEpisode, step: int, target: int) -> dict | None:
    """Key -> ``|importance|`` over the row's sum (other agents by index, landmarks as ``("landmark", k)``)."""
    if episode.importance is None:
        return None
    row = np.abs(episode.importance[step - 1, target])
    keys = {j: float(row[j]) for j in range(episode.n_agents) if j != target}
    if episode.landmark_importance is not None:
        keys.update({("landmark", k): float(v) for k, v in enumerate(np.abs(episode.landmark_importance[step - 1, target]))})
    total = sum(keys.values())
    return {k: (v / total if total > 0 else 0.0) for k, v in keys.items()}


def _arrow(ax, start, end, r0: float, r1: float, a: float, max_width: float, values: bool,
           color: str | None = None, importance: float | None = None) -> None:
    """An arrow of shaft width ``max_width * a`` from disc edge to disc edge, with ``a`` written on it.

    ``a == 0`` exactly (sparse attention ignores the key): a grey dashed line labelled "0 ignored".
    ``importance``: the key's importance share, drawn as a second arrow of width ``max_width *
    importance`` in :data:`IMPORTANCE_COLOR`, beside the first (offset to its left).
    """
    from matplotlib.patches import FancyArrow

    w = max_width * a
    delta = end - start
    dist = float(np.hypot(*delta))
    if dist > r0 + r1 + 1e-6:  # from disc edge to disc edge
        u = delta / dist
        start, end = start + r0 * u, end - r1 * u
        delta = end - start
    length = float(np.hypot(*delta))
    if length < 1e-9:
        return
    head_w = max(2.2 * w, 0.35 * max_width)
    head_l = min(max(1.4 * w, 0.35 * max_width), 0.5 * length)
    if w > 0:
        ax.add_patch(FancyArrow(start[0], start[1], delta[0], delta[1], width=w,
                                length_includes_head=True, head_width=head_w, head_length=head_l,
                                facecolor=color or ARROW_COLOR, edgecolor="none", zorder=4))
    elif a == 0:  # exactly zero: the head ignores this key
        ax.plot([start[0], end[0]], [start[1], end[1]], color=IGNORED_COLOR, linestyle=(0, (3, 2)), linewidth=0.9,
                zorder=3.8)
    if importance is not None:
        u = delta / length
        side = np.array([-u[1], u[0]]) * 0.45 * max_width  # to the arrow's left
        wi = max_width * importance
        if wi > 0:
            ax.add_patch(FancyArrow(start[0] + side[0], start[1] + side[1], 0.8 * delta[0], 0.8 * delta[1],
                                    width=wi, length_includes_head=True, head_width=max(2.2 * wi, 0.3 * max_width),
                                    head_length=min(max(1.4 * wi, 0.3 * max_width), 0.4 * length),
                                    facecolor=IMPORTANCE_COLOR, edgecolor="none", alpha=0.85, zorder=4.2))
    if values:
        mid = start + 0.5 * delta
        text = "0 ignored" if a == 0 else f"{a:.2f}"
        ax.text(mid[0], mid[1], text, ha="center", va="center", fontsize=7, zorder=5,
                color=IGNORED_COLOR if a == 0 else "black",
                bbox={"boxstyle": "round,pad=0.15", "facecolor": "white", "edgecolor": "none", "alpha": 0.8})
        if importance is not None:
            at = start + 0.75 * delta + 1.6 * side
            ax.text(at[0], at[1], f"{importance:.2f}", ha="center", va="center", fontsize=6, zorder=5,
                    color=IMPORTANCE_COLOR,
                    bbox={"boxstyle": "round,pad=0.1", "facecolor": "white", "edgecolor": "none", "alpha": 0.7})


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
    mark: int | None = None,
) -> AttentionFigure:
    """Draw the paper's Fig. 4: rows = target agents, columns = steps, arrows ∝ attention.

    Every panel shows the world at that step (agents in :data:`AGENT_COLORS`, landmarks black and
    drawn above the agents, so that a covered landmark shows as a dot inside the agent's disc,
    true radii, fixed world coordinates shared by all panels: a square view fitted to the
    landmarks and the agents at the drawn steps) and an arrow from the row's target
    to every other agent, coloured :data:`ARROW_COLOR`, whose shaft width is ``max_width *
    attention`` and on which the attention value is written. The panel border has the target's
    colour. A key whose attention is exactly zero (sparse attention ignores it) is a grey dashed
    line labelled "0 ignored".

    **Importance beside attention.** When the episode holds ``importance``
    (:func:`explain_episode` with ``importance=True``, as ``actor-attn explain`` records it), each
    arrow has a second one beside it in :data:`IMPORTANCE_COLOR` whose width is ``max_width`` times
    the key's share of the row's ``|Shapley importance|``, and a panel whose most-attended key is not
    the most important one is marked "most attended ≠ most important".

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
        mark: an agent drawn with a dashed ring in every panel (Rover-Tower: the true partner).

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
    if mark is not None and (isinstance(mark, bool) or not isinstance(mark, numbers.Integral)
                             or not 0 <= mark < episode.n_agents):
        raise ValueError(f"mark must be an agent index in [0, {episode.n_agents}), got {mark!r}")
    attention = episode.attention(source)
    landmark_attention = episode.landmark_attention if source == "actor" else None
    with_importance = source == "actor" and episode.importance is not None
    panel_size = check_positive(panel_size, "panel_size")
    dpi = check_int(dpi, "dpi", 10)
    view = _limits(episode, steps)
    max_width = 0.14 * view[2] if max_width is None else check_positive(max_width, "max_width")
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
            drawn = _draw_panel(ax, episode, step, target, attention, view, max_width, values, border_width,
                                landmark_attention, mark, importance=with_importance)
            if r == 0:
                ax.set_title(f"step {step}", fontsize=9)
            if c == 0:
                ax.set_ylabel(_agent_label(episode, target), color=_agent_color(episode, target), fontsize=9)
            axes.append((ax, target, step, drawn))
    _group_legend(fig, episode)
    if with_importance:
        _importance_legend(fig, episode)
    image = _render(fig)
    panels = []
    for ax, target, step, drawn in axes:
        bbox, transform = _panel_geometry(fig, ax)
        panels.append(Panel(target, step, bbox, transform, *drawn))
    result = AttentionFigure(image, panels)
    if path is not None:
        result.save(path)
    return result


def draw_agent_across_episodes(
    episodes: Sequence[ExplanationEpisode],
    agent: int,
    steps: Iterable[int] | None = None,
    *,
    titles: Sequence[str] | None = None,
    marks: Sequence[int | None] | None = None,
    source: str = "actor",
    path: str | os.PathLike | None = None,
    panel_size: float = 2.2,
    dpi: int = 100,
) -> np.ndarray:
    """One agent's attention in several episodes: a :func:`draw_attention_grid` row per episode,
    stacked (Rover-Tower: a rover's attention under two different pairings).

    Args:
        episodes: recorded episodes of one env (the agent is ``agent`` in each).
        agent: the agent's index (a row of ``actor_attention``).
        steps: steps (columns), the same for every episode; default the first episode's ``steps``.
        titles: one title per episode (default: its seed).
        marks: one agent per episode to ring in dashes (its true partner), or ``None``.
        source: ``"actor"`` or ``"critic"``.
        path: also write the PNG there (atomically).
        panel_size, dpi: as in :func:`draw_attention_grid`.

    Returns:
        the ``HxWx3`` uint8 image.

    Raises:
        ValueError: no episodes, titles or marks of another count, or an agent an episode does not have.

    Example:
        >>> ep = ExplanationEpisode(
        ...     agent_pos=[[[-1, 0], [0, 1], [1, 0]]] * 2, landmark_pos=[[0, 0]],
        ...     actor_attention=[[[0, 0.8, 0.2], [0.5, 0, 0.5], [0.1, 0.9, 0]]])
        >>> one = draw_attention_grid(ep, [1], targets=[2], dpi=40).image
        >>> both = draw_agent_across_episodes([ep, ep], 2, [1], dpi=40)
        >>> both.shape == (2 * one.shape[0], one.shape[1], 3)
        True
    """
    if not episodes:
        raise ValueError("pass at least one episode")
    if titles is not None and len(titles) != len(episodes):
        raise ValueError(f"{len(titles)} titles for {len(episodes)} episodes")
    if marks is not None and len(marks) != len(episodes):
        raise ValueError(f"{len(marks)} marks for {len(episodes)} episodes")
    steps = episodes[0].steps if steps is None else tuple(steps)
    for ep in episodes:
        if not 0 <= agent < ep.n_agents:
            raise ValueError(f"agent {agent} is not in an episode of {ep.n_agents} agents")
    images = [draw_attention_grid(ep, steps, targets=[agent], source=source, panel_size=panel_size, dpi=dpi,
                                  title=None if titles is None else titles[k],
                                  mark=None if marks is None else marks[k]).image
              for k, ep in enumerate(episodes)]
    width = max(im.shape[1] for im in images)  # pad to one width (tick labels may differ by a pixel)
    image = np.concatenate([np.pad(im, ((0, 0), (0, width - im.shape[1]), (0, 0)), constant_values=255)
                            for im in images])
    if path is not None:
        _save_png(image, path)
    return image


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
            _draw_panel(ax, episode, step, target, attention, view, max_width, True, 3.0,
                        episode.landmark_attention if source == "actor" else None,
                        importance=source == "actor" and episode.importance is not None)
        _group_legend(fig, episode)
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
    duration_ms = check_int(duration_ms, "duration_ms", 1)
    colors = check_int(colors, "colors", 2)
    if colors > 256:
        raise ValueError(f"colors must be <= 256 (GIF palette), got {colors}")
    frames = _gif_frames(episode, targets, source, check_positive(panel_size, "panel_size"),
                         check_int(dpi, "dpi", 10))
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
    ``j != i`` (line in agent ``j``'s colour); beside it (when the episode has ``importance``)
    each other agent's share of the row's ``|Shapley importance|``, with the steps where the
    most-attended key is not the most important one marked (triangles at the top); the right
    column (when the episode has it) the critic's attention, mean over heads. The dotted line is
    uniform attention ``1 / (N - 1)``.

    Returns:
        the figure as an ``HxWx3`` uint8 array (also written as PNG to ``path`` if given).

    Example:
        >>> ep = ExplanationEpisode(
        ...     agent_pos=np.zeros((4, 3, 2)), landmark_pos=np.ones((3, 2)),
        ...     actor_attention=np.full((3, 3, 3), 0.5) * (1 - np.eye(3)))
        >>> plot_attention_over_time(ep, dpi=40).shape[2]
        3
    """
    dpi = check_int(dpi, "dpi", 10)
    n, t = episode.n_agents, episode.n_steps
    sources = [("actor", "actor-attention")]
    if episode.importance is not None:
        sources.append(("importance", f"Shapley importance share (baseline {episode.importance_baseline})"))
    if episode.critic_attention is not None:
        heads = episode.critic_attention.shape[2]
        sources.append(("critic", f"critic attention (mean of {heads} heads)"))
    fig = _figure(4.2 * len(sources), 1.9 * n + 0.5, dpi)
    fig.patch.set_facecolor("white")
    axes = fig.subplots(n, len(sources), squeeze=False, sharex=True, sharey=True)
    x = np.arange(1, t + 1)
    mismatch = episode.importance_mismatch()
    for c, (source, label) in enumerate(sources):
        if source == "importance":
            att = np.zeros_like(episode.actor_attention)
            for step in range(1, t + 1):
                for i in range(n):
                    for j, v in _importance_share(episode, step, i).items():
                        if not isinstance(j, tuple):
                            att[step - 1, i, j] = v
        else:
            att = episode.attention(source)
        for i in range(n):
            ax = axes[i, c]
            for j in range(n):
                if j != i:
                    ax.plot(x, att[:, i, j], color=agent_color(j), marker="o", markersize=2.5,
                            linewidth=1.4, label=f"to {_agent_label(episode, j) if episode.grouped else f'agent_{j}'}")
            ax.axhline(1.0 / (n - 1), color="0.6", linestyle=":", linewidth=1)
            if mismatch is not None and source in ("actor", "importance") and mismatch[:, i].any():
                ax.plot(x[mismatch[:, i]], np.full(int(mismatch[:, i].sum()), 1.0), linestyle="none", marker="v",
                        color=IMPORTANCE_COLOR, markersize=4, label="most attended ≠ most important")
            ax.set_ylim(-0.02, 1.05)
            ax.set_xlim(0.5, t + 0.5)
            for spine in ax.spines.values():
                spine.set_edgecolor(_agent_color(episode, i))
            ax.set_title(f"{_agent_label(episode, i)}: {label}", fontsize=8, color=_agent_color(episode, i))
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
    """The TensorBoard hook: the Fig. 4 grid of one deterministic episode as ``HxWx3`` uint8, with the
    Shapley importance beside the attention (:func:`explain_episode` with ``importance=True``).

    ``steps`` beyond the episode's end are dropped (all steps if none is left). Logged by :class:`~torchrl_actor_attn.training.monitoring.TrainingMonitor` under ``explain/scene``.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=4)
        >>> img = scene_image(make_policy(env, hidden=8), env, seed=0, dpi=30)
        >>> img.dtype, img.ndim
        (dtype('uint8'), 3)
    """
    return scene_grid_image(explain_episode(policy, env, seed, (1,), critic=critic, importance=True), steps, dpi=dpi)


def scene_grid_image(episode: ExplanationEpisode, steps: Iterable[int] = range(1, 5), *,
                     dpi: int = 70) -> np.ndarray:
    """:func:`scene_image` of an already recorded episode (the TensorBoard logger records one
    episode and draws both of its images from it).

    ``steps`` beyond the episode's end are dropped (all steps if none is left).

    Example:
        >>> ep = ExplanationEpisode(
        ...     agent_pos=np.arange(18.0).reshape(3, 3, 2) / 10, landmark_pos=np.ones((3, 2)),
        ...     actor_attention=np.full((2, 3, 3), 0.5) * (1 - np.eye(3)))
        >>> scene_grid_image(ep, range(1, 9), dpi=30).shape[-1]
        3
    """
    shown = [s for s in steps if isinstance(s, numbers.Integral) and 1 <= s <= episode.n_steps]
    return draw_attention_grid(episode, shown or None, dpi=dpi).image
