"""Write one recorded episode's explanation files: figures, GIF, the episode JSON and the browser page.

Above :mod:`.draw` (the figures) and :mod:`.viewer` (the page), which it calls; neither calls it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..checkpoint import atomic_write_text
from .draw import draw_attention_grid, plot_attention_over_time, save_attention_gif
from .record import EPISODE_FORMAT, ExplanationEpisode
from .viewer import write_viewer

__all__ = ["write_explanation"]


def write_explanation(
    episode: ExplanationEpisode,
    out_dir: str | os.PathLike,
    stem: str,
    *,
    steps: Iterable[int] | None = None,
    title: str | None = None,
    gif: bool = True,
    meta: dict[str, Any] | None = None,
    html: bool = False,
) -> dict[str, str]:
    """Write the Fig. 4 grid (PNG), the episode GIF, the over-time plot and the episode as JSON.

    Files: ``<stem>.png``, ``<stem>.gif``, ``<stem>_over_time.png``, ``<stem>.json`` (and, with
    critic attention, ``<stem>_critic.png``: the same grid with the critic's attention; with
    ``html``, ``<stem>.html``: the browser viewer, :func:`~torchrl_actor_attn.explain.viewer.write_viewer`,
    made from the JSON file just written). ``meta`` (e.g. the command that made them) is stored in
    the JSON beside the episode and ``"format":`` :data:`~torchrl_actor_attn.explain.record.EPISODE_FORMAT`.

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
    if html:
        files["html"] = out_dir / f"{stem}.html"
    atomic_write_text(files["episode"], json.dumps({"format": EPISODE_FORMAT, **{k: v for k, v in (meta or {}).items() if k != "format"},
                                                    "files": {k: str(v) for k, v in files.items()},
                                                    "episode": episode.to_dict()}))
    if html:  # one source: the page is made from the file just written
        write_viewer(files["episode"], files["html"], title=title)
    return {k: str(v) for k, v in files.items()}
