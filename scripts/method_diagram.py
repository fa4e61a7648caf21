"""Draw the manual's diagram of the method (docs/_static/how_it_works.svg): the actor-attention head
inside agent i's actor, MAAC's attention critic, and which attention ``actor-attn explain`` draws.

Usage (from the repository root)::

    python scripts/method_diagram.py          # writes docs/_static/how_it_works.svg

The figure is drawn from the boxes below, not from a model; rerun the script after editing them.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

OUT = Path("docs") / "_static" / "how_it_works.svg"
ACTOR, CRITIC, EXPLAIN, PLAIN = "#dbe9f6", "#fbe3cf", "#d9f0d3", "#f2f2f2"

#: name -> (x, y, width, height, text, colour); the canvas is 16 x 9 units.
BOXES = {
    "obs_i": (0.3, 6.9, 2.3, 0.9, "$o_i$\nagent i's observation", PLAIN),
    "obs_j": (0.3, 2.6, 2.3, 0.9, "$o_j$, $j \\neq i$\nthe others' observations", PLAIN),
    "mlp": (3.2, 6.9, 2.2, 0.9, "MLP $M_i$\n$h_i$", ACTOR),
    "enc": (3.2, 2.6, 2.2, 0.9, "encoder $E_i$\n$e_{ij} = E_i(o_j)$", ACTOR),
    "head": (6.0, 2.3, 2.6, 1.5, "actor-attention head\nquery from $e_{ii}$,\nkeys, values from $e_{ij}$", ACTOR),
    "alpha": (6.0, 4.6, 2.6, 1.1, "actor-attention $\\alpha_{ij}$\n$x_i = \\sum_j \\alpha_{ij} v_{ij}$", EXPLAIN),
    "policy": (6.0, 6.9, 2.6, 0.9, "policy net $P_i([h_i, x_i])$", ACTOR),
    "pi": (9.3, 6.9, 2.4, 0.9, "$\\pi_i(a_i \\mid o)$\naction of agent i", PLAIN),
    "sa": (9.3, 4.6, 2.6, 0.9, "$g_j(o_j, a_j)$, $j \\neq i$\nkeys and values", CRITIC),
    "q_in": (12.6, 4.6, 3.0, 0.9, "$f_i(o_i)$: the query", CRITIC),
    "heads": (10.3, 2.4, 4.4, 1.1, "shared heads: the critic attention\nof agent i over the others", CRITIC),
    "q": (12.6, 6.9, 3.0, 0.9, "$Q_i(o, a)$ for every $a_i$\n(training only)", CRITIC),
    "explain": (0.3, 0.3, 15.3, 1.2, "", EXPLAIN),
}
ARROWS = [("obs_i", "mlp"), ("obs_j", "enc"), ("obs_i", "enc"), ("enc", "head"), ("head", "alpha"),
          ("alpha", "policy"), ("mlp", "policy"), ("policy", "pi"), ("pi", "sa"), ("sa", "heads"),
          ("q_in", "heads"), ("heads", "q")]


def _anchor(box: tuple, towards: tuple) -> tuple[float, float]:
    """The point on ``box``'s edge facing the centre of ``towards``."""
    x, y, w, h = box[:4]
    cx, cy, tx, ty = x + w / 2, y + h / 2, towards[0] + towards[2] / 2, towards[1] + towards[3] / 2
    dx, dy = tx - cx, ty - cy
    if abs(dx) * h > abs(dy) * w:  # leaves through a side
        return (x + w if dx > 0 else x), cy + dy * (w / 2) / abs(dx)
    return cx + dx * (h / 2) / abs(dy), (y + h if dy > 0 else y)


def draw(out: Path = OUT) -> Path:
    plt.rcParams.update({"svg.fonttype": "none", "svg.hashsalt": "how_it_works", "font.size": 10})
    fig, ax = plt.subplots(figsize=(12, 6.75))
    ax.set_xlim(0, 16), ax.set_ylim(0, 9), ax.axis("off")
    ax.add_patch(FancyBboxPatch((0.1, 2.1), 8.8, 6.6, boxstyle="round,pad=0.05", fc="none", ec="#4a7ab0", ls="--"))
    ax.text(0.3, 8.35, "Actor of agent i (ac-head), its own parameters",
            color="#24507f", weight="bold")
    ax.add_patch(FancyBboxPatch((9.1, 2.1), 6.8, 6.6, boxstyle="round,pad=0.05", fc="none", ec="#b86b2c", ls="--"))
    ax.text(9.3, 8.35, "MAAC's attention critic (c-head)", color="#8a4a14", weight="bold")
    for x, y, w, h, text, colour in BOXES.values():
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.04", fc=colour, ec="#555555"))
        ax.text(x + w / 2, y + h / 2, text, ha="center", va="center")
    for a, b in ARROWS:
        start, end = _anchor(BOXES[a], BOXES[b]), _anchor(BOXES[b], BOXES[a])
        ax.add_patch(FancyArrowPatch(start, end, arrowstyle="-|>", mutation_scale=12, color="#333333"))
    ax.add_patch(FancyArrowPatch((10.3, 2.9), (8.7, 2.9), arrowstyle="-|>", mutation_scale=12, color="#8a4a14",
                                 ls="--"))
    ax.text(10.0, 1.75, "MAACLoss: the policy gradient of $\\pi_i$ against $Q_i$", color="#8a4a14", ha="center")
    ax.text(8.0, 0.9, "actor-attn explain draws $\\alpha_{ij}$ (green): an arrow from agent i to every other agent j, "
            "as wide as $\\alpha_{ij}$ (Fig. 4),\nwith the Shapley importance of $o_j$ beside it. "
            "The critic's attention (mean over heads) is drawn over time beside it.", ha="center", va="center")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, format="svg", bbox_inches="tight", metadata={"Date": None})
    plt.close(fig)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=OUT, help=f"the SVG to write (default {OUT})")
    draw(parser.parse_args(argv).out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
