"""The explanation viewer: one self-contained HTML page per recorded episode (``actor-attn view``).

:func:`write_viewer` turns an episode file (the ``<stem>.json`` that ``actor-attn explain`` writes,
read by :func:`~torchrl_actor_attn.explain.record.load_episode`) into one HTML file that holds its
data, script and style inline: it opens from disk in a browser, with no server, no network and no
download. The page draws the world on a canvas as the PNG figures draw it (agents in their colours
or their group's, landmarks black, true radii, fixed world coordinates) with trails, plays the
episode back (slider, play/pause, speed, arrow keys), draws the chosen agents' attention as arrows
as wide as the weights (hover names the key and its value), switches between the actor-attention,
the critic's attention (mean or one head) and a measured ``importance`` where the file has one,
shows keys of exactly zero weight as *ignored*, plots the chosen agent's attention over time
(click to jump) and lists the episode's facts: returns, collisions, the cooperative scene and the
true partners where the file records them.

:func:`page_data` is what the page's script reads (the file's arrays regrouped per source, with
the colours, labels and view the figures use); :func:`episode_page` wraps it into the HTML text.
"""

from __future__ import annotations

import html
import json
import os
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ..checkpoint import atomic_write_text
from .draw import (
    ARENA_RADIUS,
    ARROW_COLOR,
    LANDMARK_ARROW_COLOR,
    LANDMARK_COLOR,
    _agent_color,
    _agent_label,
    _limits,
    agent_color,
)
from .record import EPISODE_FORMAT, ExplanationEpisode, load_episode

__all__ = ["CHROMIUM_ARGS", "IMPORTANCE_COLOR", "episode_page", "page_data", "write_viewer"]

#: Colour of the importance arrows (apart from the attention's :data:`~torchrl_actor_attn.explain.ARROW_COLOR`).
IMPORTANCE_COLOR = "#785ef0"
#: Colour of the marks of steps where the most-attended key is not the most important one.
MISMATCH_COLOR = "#dc267f"
_ASSETS = ("viewer.css", "viewer.js")
#: Flags for a headless Chromium that opens a page and nothing else (no sandbox for root in CI, no
#: GPU, no background fetches): the browser tests and ``scripts/viewer_screenshot.py`` launch the
#: system's ``chromium`` with them through Playwright (``executable_path=shutil.which("chromium")``).
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                 "--disable-sync", "--no-first-run")


def _array(episode: dict[str, Any], name: str, shape: tuple[int, ...]) -> np.ndarray | None:
    """``episode[name]`` as a float array of ``shape``, ``None`` where absent; a ``ValueError`` otherwise."""
    value = episode.get(name)
    if value is None:
        return None
    if isinstance(value, dict):  # {"values": [...], ...}: an importance with its method beside it
        value = value.get("values")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"the episode's {name!r} must be an array of numbers") from None
    if arr.shape != shape:
        raise ValueError(f"the episode's {name!r} must be {list(shape)} (as the attention), got {list(arr.shape)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"the episode's {name!r} must be finite")
    return arr


def _mask(episode: dict[str, Any], name: str, default: np.ndarray) -> np.ndarray:
    value = episode.get(name)
    if value is None:
        return default
    arr = np.asarray(value)
    if arr.shape != default.shape or arr.dtype != bool:
        raise ValueError(f"the episode's {name!r} must be a boolean mask of shape {list(default.shape)}, "
                         f"got {arr.dtype} {list(arr.shape)}")
    return arr


def _round(arr: np.ndarray | None):
    return None if arr is None else np.round(arr, 5).tolist()


def _maxima(row: np.ndarray) -> set[int]:
    """Indices of a row's largest entries (ties kept), none for an all-zero row."""
    if not row.size or np.max(row) <= 0:
        return set()
    return set(np.flatnonzero(row == np.max(row)).tolist())


def _mismatch(attention: np.ndarray, importance: np.ndarray) -> np.ndarray:
    """``[T, N]``: the most-attended key (ties: any of them) is not the most important one (largest ``|importance|``).

    Both are ``[T, N, K]`` over the same keys (the other agents, then the landmarks); an agent's own
    column must be zero in both.

    Example:
        >>> att = np.array([[[0, 0.7, 0.3], [0.5, 0, 0.5], [0.9, 0.1, 0]]])
        >>> imp = np.array([[[0, 0.1, -0.4], [0.2, 0, 0.2], [1.0, 0.0, 0]]])
        >>> _mismatch(att, imp).tolist()
        [[True, False, False]]
    """
    out = np.zeros(attention.shape[:2], dtype=bool)
    for t in range(attention.shape[0]):
        for i in range(attention.shape[1]):
            most, important = _maxima(attention[t, i]), _maxima(np.abs(importance[t, i]))
            out[t, i] = bool(most and important and not most & important)
    return out


def page_data(document: dict[str, Any], *, title: str | None = None) -> dict[str, Any]:
    """What the viewer's script reads, from an episode file's dict (:func:`~torchrl_actor_attn.explain.record.load_episode`).

    Args:
        document: the file's dict: ``"episode"`` (:meth:`~torchrl_actor_attn.explain.ExplanationEpisode.to_dict`,
            with the ``ignored`` masks and optionally ``importance`` ``[T, N, N]`` and
            ``landmark_importance`` ``[T, N, L]``, shaped as the attention), and the command's metadata.
        title: the page's title (default: variant and seed).

    Returns:
        a JSON-ready dict: ``agents`` and ``landmarks`` (names, labels, colours, radii), the positions
        per state, the ``view`` ``(cx, cy, half)`` of the GIF, one entry of ``sources`` per
        attention (``actor``, ``critic`` mean, ``critic-h`` per head, ``importance``) with its values
        and ``ignored`` masks on the agents and the landmarks, ``mismatch`` ``[T, N]`` (or ``None``),
        rewards and returns, the agents in contact in each state, the true partners and the
        cooperative scene where the file has them.

    Example:
        >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
        ...                         actor_attention=[[[0, 1, 0], [0.5, 0, 0.5], [0, 1, 0]]])
        >>> data = page_data({"episode": ep.to_dict()})
        >>> [s["id"] for s in data["sources"]], data["sources"][0]["ignored"][0][0]
        (['actor'], [False, False, True])
    """
    if not isinstance(document, dict) or not isinstance(document.get("episode"), dict):
        raise ValueError("an episode document must be a dict with an 'episode' entry (load_episode)")
    raw = document["episode"]
    ep = ExplanationEpisode.from_dict(raw)
    t, n, n_lm = ep.n_steps, ep.n_agents, ep.landmark_pos.shape[-2]
    computed = ep.ignored()
    names = list(ep.agent_names or [f"agent_{i}" for i in range(n)])
    agents = [{"name": names[i], "label": _agent_label(ep, i), "color": _agent_color(ep, i),
               "group": ep.agent_groups[i] if ep.agent_groups else None, "size": float(ep.agent_size[i])}
              for i in range(n)]
    groups = list(dict.fromkeys(ep.agent_groups)) if ep.grouped else []
    smallest = float(ep.agent_size.min())
    landmarks = [{"name": f"landmark_{k}", "label": f"landmark_{k}", "size": float(ep.landmark_size[k]),
                  "above": bool(ep.landmark_size[k] <= smallest)} for k in range(n_lm)]
    states = np.broadcast_to(ep.landmark_pos, (t + 1, n_lm, 2)) if ep.landmark_pos.ndim == 2 else ep.landmark_pos

    sources = [{"id": "actor", "label": "actor-attention", "kind": "attention",
                "agents": _round(ep.actor_attention), "landmarks": _round(ep.landmark_attention),
                "ignored": _mask(raw, "ignored", computed["ignored"]).tolist(),
                "landmark_ignored": None if ep.landmark_attention is None else
                _mask(raw, "landmark_ignored", computed["landmark_ignored"]).tolist()}]
    if ep.critic_attention is not None:
        heads = ep.critic_attention.shape[2]
        critic_ignored = _mask(raw, "critic_ignored", computed["critic_ignored"])
        sources.append({"id": "critic", "label": f"critic attention (mean of {heads} heads)", "kind": "attention",
                        "agents": _round(ep.critic_attention.mean(axis=2)), "landmarks": None,
                        "ignored": critic_ignored.all(axis=2).tolist(), "landmark_ignored": None})
        for h in range(heads):
            sources.append({"id": f"critic-{h}", "label": f"critic attention, head {h}", "kind": "attention",
                            "agents": _round(ep.critic_attention[:, :, h]), "landmarks": None,
                            "ignored": critic_ignored[:, :, h].tolist(), "landmark_ignored": None})
    importance = _array(raw, "importance", (t, n, n))
    landmark_importance = _array(raw, "landmark_importance", (t, n, n_lm))
    mismatch = None
    if importance is not None:
        about = raw["importance"] if isinstance(raw["importance"], dict) else {}
        details = ", ".join(f"{k} {about[k]}" for k in ("method", "baseline") if k in about)
        importance = importance * ~np.eye(n, dtype=bool)  # an agent's own column is not a key
        sources.append({"id": "importance", "label": "importance" + (f" ({details})" if details else ""),
                        "kind": "importance", "agents": _round(importance), "landmarks": _round(landmark_importance),
                        "ignored": None, "landmark_ignored": None})
        att = ep.actor_attention if ep.landmark_attention is None else np.concatenate(
            [ep.actor_attention, ep.landmark_attention], axis=-1)
        imp = importance if ep.landmark_attention is None else np.concatenate(
            [importance, landmark_importance if landmark_importance is not None else np.zeros((t, n, n_lm))], axis=-1)
        mismatch = _mismatch(att, imp).tolist()

    contacts = []
    for s in range(t + 1):
        pos = ep.agent_pos[s]
        gap = np.linalg.norm(pos[:, None] - pos[None], axis=-1) - (ep.agent_size[:, None] + ep.agent_size[None])
        contacts.append([[int(i), int(j)] for i, j in zip(*np.nonzero(np.triu(gap < 0, 1)))])
    meta = {k: v for k, v in document.items() if k not in ("episode", "files", "format")}
    if title is None:
        title = ", ".join(str(x) for x in (meta.get("variant"), meta.get("scenario"),
                                           None if ep.seed is None else f"seed {ep.seed}") if x) or "episode"
    rewards = None if ep.rewards is None else np.asarray(ep.rewards, dtype=float)
    return {
        "format": EPISODE_FORMAT,
        "title": title,
        "meta": meta,
        "seed": ep.seed,
        "n_steps": t,
        "agents": agents,
        "groups": [{"name": g, "color": agent_color(k)} for k, g in enumerate(groups)],
        "landmarks": landmarks,
        "agent_pos": _round(ep.agent_pos),
        "landmark_pos": _round(np.asarray(states)),
        "arena_radius": ARENA_RADIUS,
        "view": list(_limits(ep)),
        "sources": sources,
        "mismatch": mismatch,
        "actions": None if ep.actions is None else (np.asarray(ep.actions).astype(int).tolist() if ep.actions.ndim == 2
                                                    else np.round(np.asarray(ep.actions, dtype=float), 3).tolist()),
        "rewards": _round(rewards),
        "returns": None if rewards is None else _round(rewards.sum(axis=0)),
        "contacts": contacts,
        "partners": None if ep.partners is None else list(ep.partners),
        "scene": meta.get("scene"),
        "colors": {"landmark": LANDMARK_COLOR, "arrow": ARROW_COLOR, "landmark_arrow": LANDMARK_ARROW_COLOR,
                   "importance": IMPORTANCE_COLOR, "mismatch": MISMATCH_COLOR},
    }


def _asset(name: str) -> str:
    return resources.files(__package__).joinpath(name).read_text(encoding="utf-8")


def episode_page(document: dict[str, Any], *, title: str | None = None) -> str:
    """The viewer page of an episode file's dict, as one self-contained HTML text.

    The data sits in a ``<script type="application/json">`` block (``<`` escaped, so no text in it
    can close the block), the script and the style inline; the page loads nothing else.

    Example:
        >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
        ...                         actor_attention=[[[0, 1, 0], [0.5, 0, 0.5], [0, 1, 0]]])
        >>> page = episode_page({"episode": ep.to_dict(), "command": "</script>"})
        >>> page.startswith("<!DOCTYPE html>"), page.count("</script>"), "://" in page
        (True, 2, False)
    """
    data = page_data(document, title=title)
    text = json.dumps(data, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
    css, js = (_asset(name) for name in _ASSETS)
    return (
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n"
        "<meta http-equiv=\"Content-Security-Policy\" content=\"default-src 'none'; "
        "script-src 'unsafe-inline'; style-src 'unsafe-inline'; img-src data:\">\n"
        "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n"
        f"<title>{html.escape(data['title'])}</title>\n<style>\n{css}</style>\n</head>\n<body>\n"
        f"<script type=\"application/json\" id=\"episode-data\">{text}</script>\n"
        f"<script>\n{js}</script>\n</body>\n</html>\n"
    )


def write_viewer(episode_file: str | os.PathLike, out: str | os.PathLike | None = None, *,
                 title: str | None = None) -> Path:
    """Write the viewer page of an episode file (atomically).

    Args:
        episode_file: the episode JSON (``actor-attn explain`` writes ``<stem>.json``).
        out: the HTML file (default: ``<stem>.html`` beside the JSON).
        title: the page's title (default: variant and seed).

    Returns:
        the path written.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a file that is not an episode file, of an unknown format, or malformed.

    Example:
        >>> import json, tempfile, pathlib
        >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
        ...                         actor_attention=[[[0, 1, 0], [0.5, 0, 0.5], [0, 1, 0]]])
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "seed0.json"
        >>> _ = path.write_text(json.dumps({"format": "torchrl_actor_attn.episode.1", "episode": ep.to_dict()}))
        >>> write_viewer(path).name
        'seed0.html'
    """
    _, document = load_episode(episode_file)
    out = Path(episode_file).with_suffix(".html") if out is None else Path(out)
    return atomic_write_text(out, episode_page(document, title=title))
