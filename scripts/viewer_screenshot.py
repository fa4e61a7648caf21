"""Screenshot a viewer page (``actor-attn view``) in headless Chromium, as the browser tests open it.

Usage::

    python scripts/viewer_screenshot.py results/explain/viewer/seed3.html --step 4 --agents 1 \\
        --out results/explain/viewer/seed3_viewer.png

It needs ``playwright`` (the ``test`` extra) and the system's Chromium (``apt-get install chromium``);
no browser is downloaded. The page is opened from disk, set to the step, agents and source given,
and the whole page is written as PNG. A console error, a page error or a request that is not
``file:``/``data:`` fails the script (exit 1), so the picture in the docs is of a page that works.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path


def screenshot(page: Path, out: Path, *, step: int = 1, agents: list[int] | None = None, source: str = "actor",
               width: int = 1100, height: int = 900, browser=None) -> list[str]:
    """Write ``out`` (PNG) from ``page``; return the problems seen (console errors, page errors, requests).

    ``browser``: a Playwright browser to use (the tests pass theirs); by default the system's Chromium
    is launched for this one picture.
    """
    from torchrl_actor_attn.checkpoint import atomic_write_bytes

    if browser is None:
        from playwright.sync_api import sync_playwright

        from torchrl_actor_attn.explain.viewer import CHROMIUM_ARGS

        chromium = shutil.which("chromium") or shutil.which("chromium-browser")
        if chromium is None:
            raise SystemExit("no chromium executable: apt-get install chromium")
        with sync_playwright() as p:
            launched = p.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS))
            try:
                return screenshot(page, out, step=step, agents=agents, source=source, width=width, height=height,
                                  browser=launched)
            finally:
                launched.close()
    problems: list[str] = []
    tab = browser.new_page(viewport={"width": width, "height": height}, device_scale_factor=1)
    try:
        tab.on("console", lambda m: problems.append(f"console {m.type}: {m.text}") if m.type == "error" else None)
        tab.on("pageerror", lambda e: problems.append(f"page error: {e}"))
        tab.on("request", lambda r: None if r.url.startswith(("file:", "data:")) else problems.append(f"request {r.url}"))
        tab.goto(Path(page).resolve().as_uri())
        tab.wait_for_selector("body[data-ready=true]")
        tab.evaluate("([s, a, src]) => { viewer.setSource(src); if (a) viewer.setAgents(a); viewer.setStep(s); }",
                     [step, agents, source])
        png = tab.screenshot(full_page=True)
    finally:
        tab.close()
    atomic_write_bytes(out, lambda f: f.write(png))
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("page", type=Path, help="an HTML page written by actor-attn view or explain --html")
    parser.add_argument("--out", type=Path, required=True, help="the PNG to write")
    parser.add_argument("--step", type=int, default=1, help="the step shown (1-based)")
    parser.add_argument("--agents", default=None, help="the agents whose attention is drawn, e.g. 0 or 0,2")
    parser.add_argument("--source", default="actor", help="actor, critic, critic-<head> or importance")
    parser.add_argument("--width", type=int, default=1100, help="viewport width in pixels")
    parser.add_argument("--height", type=int, default=900, help="viewport height (the whole page is taken)")
    args = parser.parse_args(argv)
    agents = None if args.agents is None else [int(a) for a in args.agents.split(",")]
    problems = screenshot(args.page, args.out, step=args.step, agents=agents, source=args.source,
                          width=args.width, height=args.height)
    for problem in problems:
        print(problem, file=sys.stderr)
    print(f"written: {args.out}")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
