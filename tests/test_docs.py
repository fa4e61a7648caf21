"""The docs cannot go stale silently: the manual's layout table (docs/layout.md) == package files;
every public module has an API page; no machine paths in committed text; recorded commands are
repository-relative."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "torchrl_actor_attn"


# ---------------------------------------------------------------------------------- layout table
def layout_table(page: str) -> dict[str, str]:
    """``{module path: concept}`` from the first table (its consecutive ``|`` lines) of a page."""
    match = re.search(r"^\| module \| concept \|\n(?:^\|.*\n?)*", page, flags=re.M)
    assert match, 'the page has no "| module | concept |" table'
    rows = match.group(0).splitlines()
    assert rows[:2] == ["| module | concept |", "| --- | --- |"], rows[:2]
    table = {}
    for line in rows[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert len(cells) == 2 and re.fullmatch(r"`[\w/.]+\.py`", cells[0]), f"bad layout row: {line}"
        module = cells[0].strip("`")
        assert module not in table, f"{module} is listed twice"
        assert cells[1], f"{module} has no concept"
        table[module] = cells[1]
    return table


def test_layout_table_parser_catches_drift():
    readme = "# Layout\n\n| module | concept |\n| --- | --- |\n| `a/b.py` | thing |\n| `a/c.py` | other |\n\nmore | text\n"
    assert layout_table(readme) == {"a/b.py": "thing", "a/c.py": "other"}
    with pytest.raises(AssertionError, match="no"):
        layout_table("# Layout\n\nnothing\n")
    with pytest.raises(AssertionError, match="twice"):
        layout_table(readme.replace("a/c.py", "a/b.py"))
    with pytest.raises(AssertionError, match="bad layout row"):
        layout_table(readme.replace("| `a/c.py` | other |", "| a/c | other |"))


def test_layout_table_lists_every_module_and_nothing_else():
    listed = set(layout_table((ROOT / "docs" / "layout.md").read_text()))
    on_disk = {p.relative_to(ROOT).as_posix() for p in (ROOT / PACKAGE).rglob("*.py")}
    missing, stale = sorted(on_disk - listed), sorted(listed - on_disk)
    assert not missing, f"modules missing from the layout table (docs/layout.md): {missing}"
    assert not stale, f"the layout table (docs/layout.md) lists modules that do not exist: {stale}"


# ---------------------------------------------------------------------------------- API reference
def test_every_public_module_has_an_api_page():
    """Each module of the package outside ``_private`` ones is ``automodule``'d on a page of docs/api/,
    and every ``automodule`` there names a module that exists."""
    documented = set(re.findall(r"^\.\. automodule:: ([\w.]+)", "".join(
        p.read_text() for p in (ROOT / "docs" / "api").glob("*.md")), flags=re.M))
    modules = set()
    for path in (ROOT / PACKAGE).rglob("*.py"):
        parts = path.relative_to(ROOT).with_suffix("").parts
        parts = parts[:-1] if parts[-1] == "__init__" else parts
        if not any(part.startswith("_") for part in parts):
            modules.add(".".join(parts))
    missing, stale = sorted(modules - documented), sorted(documented - modules)
    assert not missing, f"public modules without an API page (docs/api/*.md): {missing}"
    assert not stale, f"docs/api/ documents modules that do not exist: {stale}"


# ---------------------------------------------------------------------------------- machine paths
# An absolute path: POSIX (/x/y), home-relative (~/x) or Windows (C:\x), at a word boundary.
_ABSOLUTE = re.compile(r"""(?:^|[\s"'`(=\[,:;])((?:/|~/|[A-Za-z]:\\)[\w.~+-]+(?:[/\\][\w.~+-]*)+)""", re.M)
_ALLOWED = {"/proc/cpuinfo", "/proc/self/status"}  # the kernel's interface, the same on every Linux machine


def absolute_paths(text: str) -> list[str]:
    """The absolute file-system paths in ``text`` (URLs and relative paths are not)."""
    return [m.group(1) for m in _ABSOLUTE.finditer(text) if m.group(1) not in _ALLOWED]


def test_absolute_path_finder():
    text = 'ran "/opt/venv/bin/python x.py" --out /tmp/a.json ~/runs/x C:\\Users\\me\\r'
    assert absolute_paths(text) == ["/opt/venv/bin/python", "/tmp/a.json", "~/runs/x", "C:\\Users\\me\\r"]
    clean = "see https://github.com/pytorch/rl, results/x.json, .venv/bin/python, 1/N, ms / GFLOP, /proc/cpuinfo"
    assert absolute_paths(clean) == []


def committed_text_files(*paths: str) -> dict[str, str]:
    """The text files under ``paths`` that git tracks or would add (not ignored), by name."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", *paths],
                             cwd=ROOT, capture_output=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    files = {}
    for name in filter(None, out.stdout.decode().split("\0")):
        path = ROOT / name
        if not path.is_file():  # deleted in the working tree, not yet committed
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:
            continue  # binary (png, gif, checkpoints)
        try:
            files[name] = data.decode("utf-8")
        except UnicodeDecodeError:
            continue
    return files


def test_committed_results_readme_docs_and_benchmarks_hold_no_absolute_paths():
    files = committed_text_files("results", "README.md", "docs", "benchmarks")
    assert "README.md" in files and any(n.startswith("results/") for n in files)
    assert "docs/index.md" in files and "docs/conf.py" in files
    found = {name: paths for name, text in files.items() if (paths := absolute_paths(text))}
    assert not found, f"absolute machine paths in committed files (record repository-relative paths): {found}"


# ---------------------------------------------------------------------------------- recorded commands
def test_benchmarks_record_repository_relative_commands(monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import _common
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    monkeypatch.setattr(sys, "executable", "/somewhere/venv/bin/python")
    command = _common.command_line(
        str(ROOT / "benchmarks" / "bench_update.py"), ["--reps", "3", "--out", str(ROOT / "results" / "u.json")]
    )
    assert command == "python benchmarks/bench_update.py --reps 3 --out results/u.json"
    assert _common.machine_info(1, str(ROOT / "benchmarks" / "bench_update.py"), [])["command"] == (
        "python benchmarks/bench_update.py"
    )


def test_cli_records_paths_inside_the_working_directory_relative_to_it(tmp_path, monkeypatch):
    from torchrl_actor_attn.cli import main

    monkeypatch.chdir(tmp_path)
    run = tmp_path / "runs" / "r"
    assert main(["train", "--episodes", "2", "--num-envs", "1", "--batch-size", "8", "--hidden", "8", "--eval-every", "0",
                 "--progress", "false", "--run-dir", str(run)]) == 0
    command = (run / "command.txt").read_text()
    assert command.strip().endswith("--run-dir runs/r"), command
    assert str(tmp_path) not in command


def test_collect_run_writes_no_machine_paths(tmp_path, monkeypatch):
    """A run folder outside the repository is shown as runs/<name> in every collected text file."""
    from torchrl_actor_attn.cli import main

    run = tmp_path / "elsewhere" / "myrun"
    assert main(["train", "--episodes", "4", "--num-envs", "1", "--batch-size", "8", "--hidden", "8", "--eval-every", "2",
                 "--eval-episodes", "1", "--progress", "false", "--run-dir", str(run)]) == 0
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import collect_run
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    monkeypatch.chdir(ROOT)  # collect_run runs from the repository root (it reads results/)
    out = tmp_path / "out"
    assert collect_run.main([str(run), "--name", "x", "--episodes", "1", "--out", str(out)]) == 0
    texts = {p.name: p.read_text() for p in (out / "x").iterdir() if p.suffix in (".json", ".txt", ".csv")}
    assert {"command.txt", "eval_best.json", "config.json", "summary.json"} <= set(texts)
    for name, text in texts.items():
        assert str(run) not in text, name
    assert json.loads(texts["eval_best.json"])["checkpoint"] == "runs/myrun/best.pt"
    assert json.loads(texts["config.json"])["run_dir"] == "runs/myrun"
    assert "outside the repository" in texts["command.txt"]


# ---------------------------------------------------------------------------------- pages a person reads
GUIDE_PAGE_BYTES = 15_000  # a guide page; full generated tables go to docs/reference/
PARAGRAPH_LINES = 8
_FENCE = re.compile(r"^(```|~~~|:::)")
_BLOCK_START, _BLOCK_END = re.compile(r"^<!-- [\w:-]+:start -->"), re.compile(r"^<!-- [\w:-]+:end -->")
_NOT_PROSE = re.compile(r"^(#|\||>|!\[|[-*+]\s|\d+[.)]\s)")
_NOT_TEXT = re.compile(r"^(#|\||>|!\[)")


def prose_paragraphs(page: str, *, lists: bool = False) -> list[tuple[int, list[str]]]:
    """``(first line number, lines)`` of every prose paragraph of a Markdown page: runs of consecutive
    non-blank lines outside code fences, generated blocks and HTML comments that are not headings,
    tables, quotes, images, list items or their indented continuations. With ``lists``, list items
    and their continuations count as text too: a run of items with no blank line between them reads
    as one block."""
    paragraphs, current, start = [], [], 0
    fenced = generated = comment = False
    for number, line in enumerate(page.splitlines(), 1):
        text = line.strip()
        if fenced:
            fenced = not _FENCE.match(text)
        elif generated:
            generated = not _BLOCK_END.match(text)
        elif comment:
            comment = "-->" not in text
        elif _FENCE.match(text):
            fenced = True
        elif _BLOCK_START.match(text):
            generated = True
        elif text.startswith("<!--"):
            comment = "-->" not in text
        elif text and ((lists and not _NOT_TEXT.match(text))
                       or (not _NOT_PROSE.match(text) and not line.startswith(("  ", "\t")))):
            start = start if current else number
            current.append(line)
            continue
        if current:  # anything but a prose line ends the paragraph
            paragraphs.append((start, current))
            current = []
    if current:
        paragraphs.append((start, current))
    return paragraphs


def test_prose_paragraph_finder():
    page = ("# T\n\none\ntwo\n\n- item\n  more\n\n| a |\n| - |\n\n```bash\nx\ny\n```\n"
            "<!-- b:start -->\ng\ng\n<!-- b:end -->\n<!-- note\nhidden\n-->\nthree\n")
    assert prose_paragraphs(page) == [(3, ["one", "two"]), (23, ["three"])]
    assert prose_paragraphs(page, lists=True) == [(3, ["one", "two"]), (6, ["- item", "  more"]), (23, ["three"])]


def guide_pages() -> list[Path]:
    """The pages a person reads: docs/*.md (the reference pages and docs/api/ are not guide pages)."""
    return sorted((ROOT / "docs").glob("*.md"))


def test_guide_pages_are_short_and_their_paragraphs_too():
    pages = guide_pages()
    assert len(pages) > 10 and not any(p.parent.name == "reference" for p in pages)
    big = {p.name: p.stat().st_size for p in pages if p.stat().st_size > GUIDE_PAGE_BYTES}
    assert not big, f"guide pages over {GUIDE_PAGE_BYTES} bytes (move full tables to docs/reference/): {big}"
    long = {f"{p.name}:{start}": len(lines) for p in pages
            for start, lines in prose_paragraphs(p.read_text(), lists=True) if len(lines) > PARAGRAPH_LINES}
    assert not long, f"prose paragraphs over {PARAGRAPH_LINES} lines (split them, or make a list): {long}"


def test_results_page_opens_with_the_claims_table():
    """Before the generated claims table come only the title, a short intro and the section heading."""
    page = (ROOT / "docs" / "results.md").read_text()
    head, found, _ = page.partition("<!-- results:claims:start -->")
    assert found, "docs/results.md has no results:claims block"
    lines = [line for line in head.splitlines() if line.strip()]
    assert lines[0].startswith("# "), lines[0]
    assert not any(_NOT_PROSE.match(line) and not line.startswith("#") or _FENCE.match(line) or "<!--" in line
                   for line in lines), f"something before the claims table: {lines}"
    assert len([line for line in lines if line.startswith("#")]) <= 2 and len(lines) <= 10, lines


def test_claims_table_verdicts_agree_with_the_sweep_reports():
    """The claims block's verdict on the paper's sign is the one each sweep report gives its own
    difference (the two compute it from the same interval)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("readme_tables", ROOT / "scripts" / "readme_tables.py")
    tables = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tables)
    assert [tables.claim_verdict({"ci95": ci}, -0.9) for ci in ([-1, -0.5], [0.1, 0.2], [-0.1, 0.1], [-1, 0.1], None)] == [
        "holds", "reversed", "does not hold", "not resolved", "one seed"]
    reports = {p.parent.name: json.loads(p.read_text()) for p in sorted((ROOT / "results" / "sweeps").glob("*/report.json"))}
    block = (ROOT / "docs" / "results.md").read_text().split("<!-- results:claims:start -->", 1)[1]
    rows = [r for r in block.split("<!-- results:claims:end -->", 1)[0].splitlines() if r.startswith("| ") and "**" in r]
    assert len(rows) >= 8, rows
    for row in rows:
        sweep = re.search(r"#sweep-([\w-]+)\)", row).group(1)
        verdict = re.findall(r"\*\*([a-z ]+)\*\*", row)[-1]
        pair = re.search(r"\| ([\w-]+) - ([\w-]+)(, ([a-z ]+))?: \*\*", row)
        a, b, metric = pair.group(1), pair.group(2), pair.group(4)
        report = reports[sweep]
        if metric:
            d = report["cooperation"]["difference"][metric.replace(" ", "_")]
        else:
            d = next((d for d in report["differences"] if (d["a"], d["b"]) == (a, b)), None)
            if d is None:
                continue  # a difference the report does not hold (made by the script from the per-seed values)
        expected = d["verdict"] if d["verdict"] != "not resolved" else verdict
        assert verdict == expected or (d["verdict"] == "not resolved" and verdict in ("not resolved", "does not hold")), row
