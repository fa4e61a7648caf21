"""Print the README's TensorBoard tags table, generated from ``torchrl_actor_attn.training.monitoring``.

Usage::

    python scripts/tags_table.py                    # print the markdown table
    python scripts/tags_table.py --check README.md  # exit 1 if README's tags block is out of date
    python scripts/tags_table.py --write README.md  # rewrite README's tags block in place

The README block is everything between the lines ``<!-- tags:start -->`` and ``<!-- tags:end -->``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

START = "<!-- tags:start -->"
END = "<!-- tags:end -->"


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def tags_table() -> str:
    """The markdown table ``tag | meaning`` of every scalar and image tag the trainer writes."""
    from torchrl_actor_attn.training.monitoring import IMAGE_TAGS, SCALAR_TAGS, SCENARIO_TAGS

    rows = ["| tag | meaning |", "| --- | --- |"]
    rows += [f"| `{tag}` | {_cell(meaning)} |" for tag, meaning in SCALAR_TAGS.items()]
    rows += [f"| `{tag}` | image: {_cell(meaning)} |" for tag, meaning in IMAGE_TAGS.items()]
    rows += [f"| `{tag}` | other scenarios than simple_spread: {_cell(meaning)} |" for tag, meaning in SCENARIO_TAGS.items()]
    return "\n".join(rows) + "\n"


def _split(text: str, path: Path) -> tuple[str, str, str]:
    """``(before, block, after)`` around the tags markers; ``ValueError`` if they are missing."""
    start, end = text.find(START), text.find(END)
    if start < 0 or end < 0 or end < start:
        raise ValueError(f"{path}: no '{START}' ... '{END}' block")
    head = text.index("\n", start) + 1 if "\n" in text[start:end] else start + len(START)
    return text[:head], text[head:end], text[end:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--check", metavar="README", type=Path, help="compare README's tags block with the table")
    group.add_argument("--write", metavar="README", type=Path, help="replace README's tags block with the table")
    args = parser.parse_args(argv)
    table = tags_table()
    path = args.check or args.write
    if path is None:
        sys.stdout.write(table)
        return 0
    try:
        text = path.read_text()
        before, block, after = _split(text, path)
    except (OSError, ValueError) as err:
        print(f"tags_table: {err}", file=sys.stderr)
        return 1
    if args.write:
        path.write_text(before + table + after)
        return 0
    if block.strip() != table.strip():
        print(f"tags_table: the tags table in {path} is out of date; run "
              f"`python scripts/tags_table.py --write {path}`", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
