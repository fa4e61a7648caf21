"""The shipped pretrained policies: code-free, small, true to their provenance, in the wheel, on the CLI."""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import torch

from torchrl_actor_attn import (
    available_pretrained,
    evaluate,
    load_pretrained,
    make_simple_spread_env,
    pretrained_info,
)
from torchrl_actor_attn.checkpoint import CheckpointError, load_checkpoint
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.pretrained import FORMAT, FORMAT_VERSION, export_policy, load_export

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "torchrl_actor_attn" / "pretrained"
NAMES = ["ac-head", "c-head"]


def _snapshot(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_the_shipped_models_are_listed():
    assert available_pretrained() == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_export_is_code_free_small_float32_and_versioned(name):
    path = DATA / f"{name}.pt"
    info = pretrained_info(name)
    assert path.stat().st_size < 1_000_000
    assert path.stat().st_size == info["export"]["bytes"]
    assert hashlib.sha256(path.read_bytes()).hexdigest() == info["export"]["sha256"]
    state = torch.load(path, map_location="cpu", weights_only=True)  # refuses anything that carries code
    assert set(state) == {"format", "format_version", "name", "config", "policy"}
    assert (state["format"], state["format_version"], state["name"]) == (FORMAT, FORMAT_VERSION, name)
    assert state["config"]["variant"] == info["variant"] == name
    assert all(v.dtype == torch.float32 for v in state["policy"].values())
    assert sum(v.numel() for v in state["policy"].values()) == info["export"]["parameters"]
    assert not any("qvalue" in k or "critic" in k for k in state["policy"])  # policy only


@pytest.mark.parametrize("name", NAMES)
def test_provenance_matches_its_committed_source_run(name):
    info = pretrained_info(name)
    source = REPO / info["source"]["checkpoint"]
    if not source.is_file():
        pytest.skip("the source run folder is not in this checkout")
    assert re.fullmatch(r"[0-9a-f]{40}", info["source"]["commit"])
    run = source.parent
    assert info["evaluation"] == json.loads((run / "eval_best.json").read_text())
    assert info["training"]["config"] == json.loads((run / "config.json").read_text())
    assert info["training"]["command_txt"] == (run / "command.txt").read_text()
    assert info["training"]["commands"] and all(c.startswith("actor-attn train") for c in info["training"]["commands"])
    ev = info["evaluation"]
    assert ev["episodes"] == 100 and len(ev["episode_paper_mean_reward"]) == 100
    lo, hi = ev["paper_mean_reward_ci95"]
    assert lo < ev["paper_mean_reward"] < hi
    # the shipped weights are the run's best.pt policy, unchanged
    shipped = torch.load(DATA / f"{name}.pt", weights_only=True)["policy"]
    trained = load_checkpoint(source)["policy"]
    assert shipped.keys() == trained.keys()
    assert all(torch.equal(shipped[k], trained[k].float()) for k in trained)
    assert "no critic" in info["export"]["contents"] and "not shipped" in info["critic"]


def test_shipped_models_are_trained_at_the_papers_budget_with_the_same_settings():
    """ac-head and c-head (MAAC) ship as a pair: 100k episodes each, identical training flags but
    the variant, so comparing them compares the heads (a caveat note would say otherwise)."""
    ac, c = pretrained_info("ac-head"), pretrained_info("c-head")
    assert ac["training"]["episodes"] >= 100_000 and c["training"]["episodes"] >= 100_000
    assert not ac.get("note") and not c.get("note")
    flags = {k: v for k, v in ac["training"]["config"].items() if k not in ("variant", "run_dir", "checkpoint_minutes", "device")}
    assert flags == {k: v for k, v in c["training"]["config"].items() if k not in ("variant", "run_dir", "checkpoint_minutes", "device")}


@pytest.mark.parametrize("name", NAMES)
def test_loaded_model_reproduces_its_recorded_evaluation(name):
    policy, env, config = load_pretrained(name)
    assert config.variant == name
    ev = pretrained_info(name)["evaluation"]
    result = evaluate(policy, env=env, episodes=3, seed=ev["seed"], deterministic=ev["deterministic"])
    assert result.episode_paper_mean_reward == ev["episode_paper_mean_reward"][:3]  # exactly


def test_load_pretrained_into_a_given_env_and_refusals(tmp_path):
    env = make_simple_spread_env(seed=0)
    policy, same_env, _ = load_pretrained("ac-head", env=env)
    assert same_env is env
    td = policy(env.reset())
    assert td["agent", "actor_attention"].shape == (3, 3)
    with pytest.raises(ValueError, match=r"unknown pretrained model 'd-head'; available: ac-head, c-head"):
        load_pretrained("d-head")
    with pytest.raises(TypeError, match=r"pretrained model name must be a str, got None"):
        load_pretrained(None)
    with pytest.raises(ValueError, match=r"trained with n_agents=3; the env has 4 agents"):
        load_pretrained("ac-head", env=make_simple_spread_env(n_agents=4))
    # a damaged file is refused by its hash, a future format by its version
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes((DATA / "ac-head.pt").read_bytes()[:-10] + b"0123456789")
    with pytest.raises(CheckpointError, match=r"damaged or was replaced"):
        load_export(damaged, sha256=pretrained_info("ac-head")["export"]["sha256"])
    future = tmp_path / "future.pt"
    torch.save({**torch.load(DATA / "ac-head.pt", weights_only=True), "format_version": 99}, future)
    with pytest.raises(CheckpointError, match=r"format version 99; this version reads 1"):
        load_export(future)


# -- the export script ------------------------------------------------------------------------------


def _script(*args: str) -> subprocess.CompletedProcess:
    """``python scripts/export_pretrained.py ARGS``, as a user runs it."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run([sys.executable, str(REPO / "scripts" / "export_pretrained.py"), *args], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=300)


@pytest.fixture
def export_main(capsys):
    """The script's ``main`` in-process (a subprocess pays for importing torch each time): ``(code, stderr)``."""
    sys.path.insert(0, str(REPO / "scripts"))
    try:
        import export_pretrained
    finally:
        sys.path.remove(str(REPO / "scripts"))

    def run(*args: str):
        code = export_pretrained.main(list(args))
        return code, capsys.readouterr().err

    return run


def test_export_script_reproduces_the_shipped_ac_head(tmp_path, export_main):
    info = pretrained_info("ac-head")
    if not (REPO / info["source"]["checkpoint"]).is_file() or not (REPO / ".git").exists():
        pytest.skip("needs the git checkout with the source run")
    code, err = export_main(info["source"]["checkpoint"], "ac-head", "--out-dir", str(tmp_path))
    assert code == 0, err
    assert (tmp_path / "ac-head.pt").read_bytes() == (DATA / "ac-head.pt").read_bytes()
    new = json.loads((tmp_path / "ac-head.json").read_text())
    assert new["export"].pop("command").endswith(f"ac-head --out-dir {tmp_path}")
    info["export"].pop("command")
    assert new == info


def _git(*args: str, cwd: Path) -> None:
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=cwd, check=True,
                   capture_output=True)


def test_export_script_on_a_fresh_run_checks_commit_and_evaluation(tmp_path, export_main):
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    repo = tmp_path / "repo"
    run = repo / "results" / "learning" / "tiny"
    assert main(["train", "--episodes", "4", "--num-envs", "1", "--batch-size", "32", "--hidden", "8", "--n-heads", "2",
                 "--eval-every", "2", "--eval-episodes", "1", "--progress", "false", "--run-dir", str(run)]) == 0
    assert main(["eval", str(run / "best.pt"), "--episodes", "4", "--out", str(run / "eval_best.json")]) == 0
    (run / "command.txt").write_text("actor-attn train --episodes 4 --hidden 8\n")
    shutil.rmtree(run / "tb"), shutil.rmtree(run / "buffer", ignore_errors=True)
    out = tmp_path / "out"

    _git("init", "-q", cwd=repo)
    (repo / "README.md").write_text("a repository whose run is not committed yet\n")
    _git("add", "README.md", cwd=repo), _git("commit", "-qm", "start", cwd=repo)
    code, err = export_main(str(run / "best.pt"), "tiny", "--out-dir", str(out))  # not committed yet
    assert code == 2 and "is not committed" in err, err
    _git("add", "-A", cwd=repo), _git("commit", "-qm", "tiny run", cwd=repo)

    # an evaluation that the checkpoint does not reproduce is refused, and nothing is written
    recorded = json.loads((run / "eval_best.json").read_text())
    wrong = {**recorded, "episode_paper_mean_reward": [x + 1e-9 for x in recorded["episode_paper_mean_reward"]]}
    (run / "eval_best.json").write_text(json.dumps(wrong))
    _git("commit", "-qam", "tamper", cwd=repo)
    code, err = export_main(str(run / "best.pt"), "tiny", "--out-dir", str(out))
    assert code == 2 and "does not reproduce its recorded evaluation" in err, err
    assert not out.exists()

    (run / "eval_best.json").write_text(json.dumps(recorded))
    _git("commit", "-qam", "restore", cwd=repo)
    result = _script(str(run / "best.pt"), "tiny", "--out-dir", str(out), "--note", "tiny test run")
    assert result.returncode == 0, result.stderr  # once as a command
    info = json.loads((out / "tiny.json").read_text())
    assert info["source"]["checkpoint"] == "results/learning/tiny/best.pt" and info["note"] == "tiny test run"
    assert info["export"]["verified_episodes"] == 3 and info["training"]["episodes"] == 4
    policy, env, config = load_export(out / "tiny.pt", sha256=info["export"]["sha256"])
    assert config.hidden == 8
    assert evaluate(policy, env=env, episodes=4, seed=0).episode_paper_mean_reward == recorded["episode_paper_mean_reward"]

    for argv, message in [((str(run / "best.pt"), "Bad Name"), "name must be lower-case"),
                          ((str(run / "best.pt"), "tiny", "--max-bytes", "100"), "over --max-bytes 100"),
                          ((str(run / "last.pt"), "tiny", "--check-episodes", "0"), "--check-episodes must be")]:
        code, err = export_main(*argv, "--out-dir", str(tmp_path / "never"))
        assert code == 2 and message in err, err
    assert not (tmp_path / "never").exists()


def test_export_policy_keeps_only_the_policy(tmp_path):
    from torchrl_actor_attn.cli import main as cli

    run = tmp_path / "run"
    assert cli(["train", "--episodes", "2", "--num-envs", "1", "--batch-size", "8", "--hidden", "8", "--n-heads", "2",
                "--eval-every", "0", "--progress", "false", "--run-dir", str(run)]) == 0
    facts = export_policy(run / "last.pt", tmp_path / "x.pt", "x")
    assert facts["bytes"] < (run / "last.pt").stat().st_size / 2
    state = torch.load(tmp_path / "x.pt", weights_only=True)
    assert set(state) == {"format", "format_version", "name", "config", "policy"}
    with pytest.raises(CheckpointError, match=r"is not a pretrained export"):
        load_export(run / "last.pt")


# -- packaging ---------------------------------------------------------------------------------------


def test_a_non_editable_install_carries_and_loads_the_models(tmp_path):
    if importlib.util.find_spec("setuptools") is None:
        pytest.skip("setuptools is needed to build the wheel")
    src = tmp_path / "src"  # build from a copy: the build must not leave build/ or *.egg-info in the repo
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    shutil.copytree(REPO / "torchrl_actor_attn", src / "torchrl_actor_attn",
                    ignore=shutil.ignore_patterns("__pycache__"))
    wheels = tmp_path / "whl"
    subprocess.run([sys.executable, "-m", "pip", "wheel", ".", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(wheels)], cwd=src, check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for model in NAMES:
            for ext in (".pt", ".json"):
                member = f"torchrl_actor_attn/pretrained/{model}{ext}"
                assert member in names, f"{member} missing from the wheel"
                assert z.read(member) == (DATA / f"{model}{ext}").read_bytes()
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    # torch-free look-ups (fast); loading reads the same files through the same importlib.resources path
    code = ("import torchrl_actor_attn as t, json, hashlib, importlib.resources as r; "
            "data = r.files('torchrl_actor_attn.pretrained').joinpath('ac-head.pt').read_bytes(); "
            "ok = hashlib.sha256(data).hexdigest() == t.pretrained_info('ac-head')['export']['sha256']; "
            "print(json.dumps([t.__file__, t.available_pretrained(), ok]))")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    result = subprocess.run([sys.executable, "-W", "ignore", "-c", code], cwd=tmp_path, env=env,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    where, names, hash_ok = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(where).is_relative_to(site) and names == NAMES and hash_ok


# -- the CLI -----------------------------------------------------------------------------------------


def test_cli_eval_and_faithfulness_with_pretrained_write_into_the_working_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    before = _snapshot(DATA)
    assert main(["eval", "--pretrained", "ac-head", "--episodes", "3"]) == 0
    report = json.loads((tmp_path / "ac-head.eval.json").read_text())
    assert report["pretrained"] == "ac-head" and report["checkpoint"] is None
    assert report["command"] == "actor-attn eval --pretrained ac-head --episodes 3"
    assert report["episode_paper_mean_reward"] == pretrained_info("ac-head")["evaluation"]["episode_paper_mean_reward"][:3]
    assert main(["faithfulness", "--pretrained", "ac-head", "--states", "5", "--n-samples", "4", "--adversarial-states", "4", "--adversarial-steps", "10"]) == 0
    report = json.loads((tmp_path / "ac-head.faithfulness.json").read_text())
    assert report["pretrained"] == "ac-head" and report["trained"]["states"] == 5
    assert _snapshot(DATA) == before  # nothing written into the package


def test_cli_cooperate_with_pretrained(tmp_path, monkeypatch, capsys):
    """``actor-attn cooperate --pretrained ac-head``: Tables III/IV rows with no training at all."""
    monkeypatch.chdir(tmp_path)
    before = _snapshot(DATA)
    assert main(["cooperate", "--pretrained", "ac-head", "--targets", "0", "--episodes", "3"]) == 0
    report = json.loads((tmp_path / "ac-head.cooperate.json").read_text())
    assert report["policy"]["pretrained"] == "ac-head" and report["policy"]["checkpoint"] is None
    assert "| red (agent_0) | 3 |" in capsys.readouterr().out
    assert (tmp_path / "ac-head.cooperate.md").is_file()
    assert _snapshot(DATA) == before


def test_cli_explain_and_scenes_with_pretrained(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["explain", "--pretrained", "ac-head", "--seed", "2", "--no-gif"]) == 0
    out = capsys.readouterr().out
    assert "ships no critic" in out
    episode = json.loads((tmp_path / "explain" / "seed2.json").read_text())
    assert episode["pretrained"] == "ac-head" and episode["checkpoint"] is None
    assert (tmp_path / "explain" / "seed2.png").stat().st_size > 1000
    assert main(["scenes", "--pretrained", "ac-head", "--episodes", "4", "--top", "1"]) == 0
    report = json.loads((tmp_path / "scenes" / "scenes.json").read_text())
    assert report["pretrained"] == "ac-head" and report["variant"] == "ac-head" and report["episodes"] == 4
    # c-head has no actor head: nothing to explain, said in one line
    assert main(["explain", "--pretrained", "c-head", "--out", "c"]) == 2
    assert "explanations need a variant with an actor head" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["eval"], r"required: checkpoint \(or --pretrained NAME, one of ac-head, c-head\)"),
    (["explain", "x.pt", "--pretrained", "ac-head"], r"give CHECKPOINT or --pretrained NAME, not both"),
    (["scenes", "--pretrained", "maac"], r"unknown pretrained model 'maac'; available: ac-head, c-head"),
    (["faithfulness", "c-head"], r"checkpoint 'c-head' does not exist; .*use --pretrained c-head"),
])
def test_cli_policy_source_errors(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert re.search(message, err) and err.startswith(f"actor-attn {argv[0]}: error:"), err
    assert list(tmp_path.iterdir()) == []


# -- the manual ---------------------------------------------------------------------------------------


def _pretrained_section() -> str:
    """The section "## Pretrained models" of the manual's quickstart (docs/quickstart.md)."""
    page = (REPO / "docs" / "quickstart.md").read_text()
    return page.split("## Pretrained models", 1)[1].split("\n## ", 1)[0]


def test_manual_pretrained_section_has_the_generated_table_and_a_working_snippet():
    section = _pretrained_section()
    block = section.split("<!-- pretrained:start -->", 1)[1].split("<!-- pretrained:end -->", 1)[0]
    for name in NAMES:  # the block's freshness is tests/test_readme.py's drift check
        assert f"| `{name}` |" in block and f"{pretrained_info(name)['evaluation']['paper_mean_reward']:.3f}" in block
    assert "actor-attn explain --pretrained ac-head" in section
    snippet = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    ns: dict = {}
    exec(compile(snippet, "docs/quickstart.md", "exec"), ns)  # its assert compares with the provenance
    assert ns["td"]["agent", "actor_attention"].shape == (3, 3)
