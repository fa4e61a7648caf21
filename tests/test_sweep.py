"""``actor-attn sweep``: the grid, the manifest's refusal of another grid, resume after kill -9, Ray."""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from torchrl_actor_attn import sweep as sweep_mod
from torchrl_actor_attn.experiments.sweep import (
    MANIFEST,
    Sweep,
    check_manifest,
    launch,
    run_status,
    write_manifest,
)

REPO = Path(__file__).resolve().parents[1]
# Tiny runs: one episode per round, a checkpoint every 2 episodes, a few updates.
TINY = {"episodes": 12, "batch_size": 32, "num_envs": 1, "buffer_size": 1000, "hidden": 8, "n_heads": 2, "steps_per_update": 25,
        "checkpoint_every": 2, "eval_every": 6, "eval_episodes": 1, "image_every": 0, "precision": "float32"}
TINY_FLAGS = [a for k, v in TINY.items() for a in ("--" + k.replace("_", "-"), str(v))]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}


def _hashes(folder: Path) -> dict[str, tuple[int, str]]:
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, hashlib.sha1(p.read_bytes()).hexdigest())
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_grid_runs_and_train_arguments(tmp_path):
    s = Sweep("g", ["c-head", "ac-head"], [1, 0], {"episodes": 50, "learn_alpha": False, "alpha": 0.01},
              root=tmp_path).validate()
    assert [(r.variant, r.seed, r.name) for r in s.runs()] == [
        ("c-head", 1, "c-head__s1"), ("c-head", 0, "c-head__s0"), ("ac-head", 1, "ac-head__s1"), ("ac-head", 0, "ac-head__s0")]
    run = s.runs()[0]
    argv = s.train_argv(run, threads=3)
    assert argv[:7] == ["train", "--run-dir", str(run.run_dir), "--variant", "c-head", "--seed", "1"]
    assert "--alpha" in argv and argv[argv.index("--alpha") + 1] == "0.01"
    assert argv[argv.index("--learn-alpha") + 1] == "false" and argv[-4:] == ["--threads", "3", "--progress", "false"]
    from torchrl_actor_attn.cli import build_parser  # the flags parse back to the same settings

    parsed = build_parser().parse_args(argv)
    assert (parsed.episodes, parsed.learn_alpha, parsed.alpha, parsed.threads) == (50, False, 0.01, 3)
    run.run_dir.mkdir(parents=True)
    (run.run_dir / "config.json").write_text("{}")  # a started run is resumed, with the runtime knobs only
    assert s.train_argv(run, threads=2) == ["train", "--resume", str(run.run_dir), "--threads", "2", "--progress", "false"]
    assert run_status(run, 50) == "partial" and run_status(s.runs()[1], 50) == "missing"
    (run.run_dir / "summary.json").write_text(json.dumps({"episodes": 50}))
    assert run_status(run, 50) == "finished" and run_status(run, 60) == "partial"


@pytest.mark.parametrize("kwargs, message", [
    ({"variants": []}, r"empty grid: 0 variants x 1 seeds"),
    ({"seeds": []}, r"empty grid: 1 variants x 0 seeds"),
    ({"variants": ["ac-head", "ac-head"]}, r"--variants lists ac-head more than once"),
    ({"seeds": [0, -1]}, r"--seeds must be an int in \[0, 4294967295\]"),
    ({"shared": {"seed": 3}}, r"the sweep sets \['seed'\] per run"),
    ({"shared": {"episodes": 0}}, r"episodes must be an int in \[1, "),
    ({"shared": {"lr": 1}}, r"unknown train settings \['lr'\]"),
    ({"name": "../up"}, r"--name must be a folder name"),
])
def test_bad_grids_are_refused(tmp_path, kwargs, message):
    args = {"name": "s", "variants": ["ac-head"], "seeds": [0], "shared": {}, **kwargs}
    with pytest.raises(ValueError, match=message):
        Sweep(args["name"], args["variants"], args["seeds"], args["shared"], root=tmp_path).validate()


def test_manifest_refuses_another_grid_or_other_settings(tmp_path):
    s = Sweep("m", ["ac-head", "c-head"], [0, 1], {"episodes": 400}, root=tmp_path).validate()
    assert check_manifest(s) is None
    s.folder.mkdir(parents=True)
    write_manifest(s, None, {"command": "actor-attn sweep ..."})
    manifest = json.loads((s.folder / MANIFEST).read_text())
    assert manifest["grid"] == {"variants": ["ac-head", "c-head"], "seeds": [0, 1]}
    assert manifest["shared"] == {"episodes": 400} and manifest["config"]["episodes"] == 400
    assert "threads" not in manifest["config"] and "seed" not in manifest["config"]
    assert set(manifest["created"]) >= {"package_version", "git_commit", "git_dirty", "time", "command"}
    # The same grid (in any order, a default given explicitly, other threads): accepted.
    same = Sweep("m", ["c-head", "ac-head"], [1, 0], {"episodes": 400, "hidden": 128, "threads": 2}, root=tmp_path)
    assert check_manifest(same.validate())["name"] == "m"
    with pytest.raises(ValueError, match=r"was made with other settings: seeds \[0, 1\] \(this command: \[0, 1, 2\]\)"):
        check_manifest(Sweep("m", ["ac-head", "c-head"], [0, 1, 2], {"episodes": 400}, root=tmp_path).validate())
    with pytest.raises(ValueError, match=r"episodes=400 \(this command: 800\)"):
        check_manifest(Sweep("m", ["ac-head", "c-head"], [0, 1], {"episodes": 800}, root=tmp_path).validate())
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x").write_text("")
    with pytest.raises(ValueError, match=r"exists and is not a sweep"):
        check_manifest(Sweep("other", ["ac-head"], [0], root=tmp_path).validate())


def test_jobs_and_threads_split_the_cores(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(sweep_mod, "available_cores", lambda: 8)
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: seen.append((jobs, threads)) or {})
    for i, (jobs, shared) in enumerate([(None, {}), (2, {}), (3, {}), (None, {"threads": 4})]):
        result = launch(Sweep(f"j{i}", ["ac-head"], [0], {"episodes": 4, "batch_size": 32, "num_envs": 1, **shared}, root=tmp_path),
                        jobs=jobs, progress=False)
        assert result.ok
    assert seen == [(8, 1), (2, 4), (3, 2), (2, 4)]
    with pytest.raises(ValueError, match=r"--jobs must be an int >= 1, got 0"):
        launch(Sweep("j9", ["ac-head"], [0], root=tmp_path), jobs=0)
    with pytest.raises(ValueError, match=r"--ray-address needs --launcher ray"):
        launch(Sweep("j9", ["ac-head"], [0], root=tmp_path), ray_address="auto")
    assert not (tmp_path / "j9").exists()


def _finished_run(folder: Path, variant: str, seed: int, **settings) -> Path:
    """A run folder as ``train`` leaves it at the end (no training: only what the sweep reads)."""
    from torchrl_actor_attn.training.config import TrainConfig

    folder.mkdir(parents=True)
    config = TrainConfig(**{**TINY, "variant": variant, "seed": seed, "run_dir": str(folder), **settings})
    (folder / "config.json").write_text(json.dumps(config.to_dict()))
    (folder / "summary.json").write_text(json.dumps({"episodes": config.episodes}))
    (folder / "best.pt").write_bytes(b"weights")
    return folder


def test_adopt_copies_a_matching_finished_run_into_its_slot(tmp_path, monkeypatch):
    todo_seen = []
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: todo_seen.append(todo) or {})
    source = _finished_run(tmp_path / "runs" / "mine", "c-head", 1, threads=2)  # threads are no setting
    before = _hashes(source)
    s = Sweep("a", ["ac-head", "c-head"], [0, 1], dict(TINY), root=tmp_path / "sweeps")
    result = launch(s, progress=False, adopt=[source])
    slot = tmp_path / "sweeps" / "a" / "c-head__s1"
    assert result.before["c-head__s1"] == "finished" and (slot / "best.pt").read_bytes() == b"weights"
    assert json.loads((slot / "config.json").read_text())["run_dir"] == str(slot)
    assert _hashes(source) == before  # the source is left as it was
    assert [r.name for r in todo_seen[0]] == ["ac-head__s0", "c-head__s0", "ac-head__s1"]
    manifest = json.loads((s.folder / MANIFEST).read_text())
    assert manifest["launches"][-1]["adopted"] == {"c-head__s1": str(source)}
    assert not list(s.folder.glob(".*adopting"))


def test_max_runs_trains_the_first_runs_in_training_order_and_leaves_the_rest(tmp_path, monkeypatch, capsys):
    from torchrl_actor_attn.cli import main

    todo_seen = []
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: todo_seen.append(todo) or {})
    root = tmp_path / "sweeps"
    _finished_run(root / "a" / "ac-head__s0", "ac-head", 0)
    argv = ["sweep", "--name", "a", "--variants", "ac-head", "c-head", "--seeds", "0", "1", "--root", str(root),
            *TINY_FLAGS, "--progress-bar", "false"]
    write_manifest(Sweep("a", ["ac-head", "c-head"], [0, 1], dict(TINY), root=root).validate(), None, {})
    assert main([*argv, "--max-runs", "2"]) == 0
    assert [r.name for r in todo_seen[-1]] == ["c-head__s0", "ac-head__s1"]  # seed-major, the finished one skipped
    out = capsys.readouterr().out
    assert "1 already finished, 0 resumed, 2 started, 1 left for a later launch" in out and "1 runs left" in out
    assert json.loads((root / "a" / MANIFEST).read_text())["launches"][-1]["max_runs"] == 2
    assert main([*argv, "--max-runs", "0"]) == 0 and todo_seen[-1] == []  # adopt/restore only
    assert "0 started, 3 left for a later launch" in capsys.readouterr().out
    assert main(argv) == 0 and len(todo_seen[-1]) == 3 and "all runs finished" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"--max-runs must be an int"):
        launch(Sweep("a", ["ac-head", "c-head"], [0, 1], dict(TINY), root=root), max_runs=-1)


def test_a_second_launch_skips_the_runs_another_process_is_training(tmp_path, monkeypatch, capsys):
    """Two launches of one sweep share its runs: a run whose lock a live process holds is "running",
    not resumed a second time (its worker would only wait for the lock and fail)."""
    from torchrl_actor_attn.cli import main
    from torchrl_actor_attn.experiments.sweep import plan
    from torchrl_actor_attn.training.run_lock import RunLock

    todo_seen = []
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: todo_seen.append(todo) or {})
    root = tmp_path / "sweeps"
    s = Sweep("b", ["ac-head", "c-head"], [0], dict(TINY), root=root).validate()
    write_manifest(s, None, {})
    busy = _finished_run(root / "b" / "ac-head__s0", "ac-head", 0)
    (busy / "summary.json").unlink()  # partial: what the first launch is training
    argv = ["sweep", "--name", "b", "--variants", "ac-head", "c-head", "--seeds", "0", "--root", str(root),
            *TINY_FLAGS, "--progress-bar", "false"]
    with RunLock(busy):  # flock: taken for the launch's own check too, as from another process
        assert [(r.name, st) for r, st in plan(s)] == [("c-head__s0", "missing"), ("ac-head__s0", "running")]
        assert main([*argv, "--max-runs", "1"]) == 0
        assert [r.name for r in todo_seen[-1]] == ["c-head__s0"]
        assert "0 resumed, 1 started, 1 running in another process (skipped)" in capsys.readouterr().out
        assert main([*argv, "--dry-run"]) == 0 and re.search(r"ac-head__s0 +running", capsys.readouterr().out)
    assert [(r.name, st) for r, st in plan(s)] == [("ac-head__s0", "partial"), ("c-head__s0", "missing")]


@pytest.mark.parametrize(("capability", "precision", "in_float32"),
                         [("AVX2", "bfloat16", True), ("AVX512", "bfloat16", False), ("AVX2", "float32", False)])
def test_a_local_launch_records_how_this_machine_computes(tmp_path, monkeypatch, capability, precision, in_float32):
    # Which launch of a sweep trained with bfloat16 products in float32 (a CPU without bfloat16 hardware).
    import torch

    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: capability)
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: {})
    sweep = Sweep("a", ["ac-head"], [0], {**TINY, "precision": precision, "device": "cpu"}, root=tmp_path)
    launch(sweep, progress=False)
    record = json.loads((tmp_path / "a" / MANIFEST).read_text())["launches"][-1]
    assert (record["cpu_capability"], record["bfloat16_gemms_in_float32"]) == (capability, in_float32)


@pytest.mark.parametrize(("variant", "seed", "settings", "message"), [
    ("c-head", 1, {"batch_size": 64}, r"other settings: batch_size=64 \(sweep: 32\)"),
    ("a-head", 1, {}, r"is a-head seed 1, not in the grid"),
    ("c-head", 7, {}, r"is c-head seed 7, not in the grid"),
    ("c-head", 1, {"episodes": 24}, r"other settings: episodes=24"),
])
def test_adopt_refuses_a_run_that_is_not_the_sweeps(tmp_path, variant, seed, settings, message):
    source = _finished_run(tmp_path / "runs" / "mine", variant, seed, **settings)
    with pytest.raises(ValueError, match=message):
        launch(Sweep("a", ["ac-head", "c-head"], [0, 1], dict(TINY), root=tmp_path / "sweeps"), adopt=[source])
    assert not (tmp_path / "sweeps").exists()  # refused before anything is written


def test_adopt_refuses_unfinished_runs_taken_slots_and_non_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(sweep_mod, "_run_local", lambda s, todo, jobs, threads, bar, *_: {})
    s = Sweep("a", ["c-head"], [1], dict(TINY), root=tmp_path / "sweeps")
    unfinished = _finished_run(tmp_path / "u", "c-head", 1)
    (unfinished / "summary.json").write_text(json.dumps({"episodes": 6}))
    with pytest.raises(ValueError, match=r"has not finished its 12 episodes"):
        launch(s, adopt=[unfinished])
    with pytest.raises(ValueError, match=r"is not a run folder \(no readable config.json"):
        launch(s, adopt=[tmp_path / "nothing"])
    done = _finished_run(tmp_path / "d", "c-head", 1)
    with pytest.raises(ValueError, match=r"two runs for the same \(variant, seed\)"):
        launch(s, adopt=[done, done])
    launch(s, progress=False, adopt=[done])
    launch(s, progress=False, adopt=[done])  # the same command again goes on: the slot holds this run
    other = _finished_run(tmp_path / "o", "c-head", 1)
    (other / "summary.json").write_text(json.dumps({"episodes": 12, "best": 1.0}))
    with pytest.raises(ValueError, match=r"slot .*c-head__s1' already exists and holds another run"):
        launch(s, progress=False, adopt=[other])


def test_dry_run_plans_without_writing(tmp_path, capsys):
    from torchrl_actor_attn.cli import main
    from torchrl_actor_attn.experiments.sweep import plan

    s = Sweep("p", ["ac-head", "c-head"], [0, 1], dict(TINY), root=tmp_path / "sweeps")
    s.folder.mkdir(parents=True)
    write_manifest(s.validate(), None, {"command": "actor-attn sweep ..."})
    _finished_run(s.folder / "ac-head__s1", "ac-head", 1)
    partial = _finished_run(s.folder / "c-head__s1", "c-head", 1)
    (partial / "summary.json").unlink()
    source = _finished_run(tmp_path / "mine", "c-head", 0)
    before = _hashes(tmp_path)
    assert [(r.name, st) for r, st in plan(s, adopt=[source])] == [
        ("c-head__s1", "partial"), ("ac-head__s0", "missing"), ("ac-head__s1", "finished"), ("c-head__s0", "adopt")]
    argv = ["sweep", "--name", "p", "--variants", "ac-head", "c-head", "--seeds", "0", "1", "--root",
            str(tmp_path / "sweeps"), *TINY_FLAGS, "--dry-run"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "4 runs of 12 episodes" in out and re.search(r"ac-head__s0 +missing", out)
    assert _hashes(tmp_path) == before  # nothing written
    with pytest.raises(ValueError, match="was made with other settings"):  # the same checks as a launch
        plan(Sweep("p", ["ac-head"], [0, 1], dict(TINY), root=tmp_path / "sweeps"))


def _sweep_command(root: Path, jobs: int) -> list[str]:
    return [sys.executable, "-m", "torchrl_actor_attn.cli", "sweep", "--name", "k", "--variants", "ac-head", "c-head",
            "--seeds", "0", "--jobs", str(jobs), "--progress-bar", "false", "--root", str(root), *TINY_FLAGS]


# In the default suite (~22 s on an idle 2-core machine): a sweep's resume after kill -9 is a CI guarantee.
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_sweep_killed_mid_run_resumes_and_leaves_finished_runs_untouched(tmp_path):
    """kill -9 the sweep while its second run trains; the same command again finishes every run."""
    cmd = _sweep_command(tmp_path, jobs=1)
    first, second = tmp_path / "k" / "ac-head__s0", tmp_path / "k" / "c-head__s0"
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while not (second / "last.pt").exists():  # the second run wrote a checkpoint: it is mid-run
        assert proc.poll() is None, proc.stderr.read().decode()
        assert time.monotonic() < deadline, "the sweep did not reach its second run"
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert (first / "summary.json").is_file() and not (second / "summary.json").exists()
    finished = _hashes(first)
    out = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "2 runs (1 already finished, 1 resumed, 0 started)" in out.stdout
    assert _hashes(first) == finished  # not even reopened
    summary = json.loads((second / "summary.json").read_text())
    assert summary["episodes"] == TINY["episodes"]
    assert "--resume" in (second / "command.txt").read_text().splitlines()[-1]
    assert len(json.loads((tmp_path / "k" / MANIFEST).read_text())["launches"]) == 2
    # A third time: nothing to do, nothing touched.
    every = _hashes(tmp_path / "k" / "c-head__s0")
    out = subprocess.run(cmd, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0 and "2 already finished" in out.stdout, out.stderr
    assert _hashes(tmp_path / "k" / "c-head__s0") == every


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_a_killed_and_resumed_sweep_ends_bit_exact_with_an_uninterrupted_one(tmp_path):
    import torch

    from torchrl_actor_attn.checkpoint import load_checkpoint

    straight, killed = tmp_path / "straight", tmp_path / "killed"
    for root in (straight, killed):
        root.mkdir()
    subprocess.run(_sweep_command(straight, jobs=2), cwd=straight, env=_env(), check=True, timeout=600,
                   capture_output=True)
    proc = subprocess.Popen(_sweep_command(killed, jobs=2), cwd=killed, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    while not all((killed / "k" / r / "last.pt").exists() for r in ("ac-head__s0", "c-head__s0")):
        assert proc.poll() is None
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    subprocess.run(_sweep_command(killed, jobs=2), cwd=killed, env=_env(), check=True, timeout=600, capture_output=True)
    for run in ("ac-head__s0", "c-head__s0"):
        a = load_checkpoint(straight / "k" / run / "last.pt")
        b = load_checkpoint(killed / "k" / run / "last.pt")
        assert a["counters"] == b["counters"] and a["history"] == b["history"]
        for key, value in a["loss"].items():
            assert torch.equal(value, b["loss"][key]), (run, key)


def test_ray_launcher_runs_a_two_run_sweep(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'torchrl-actor-attn[ray]')")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", _env()["PYTHONPATH"])  # the Ray workers' subprocesses import this checkout
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        s = Sweep("r", ["ac-head", "no-head"], [0], {**TINY, "episodes": 4, "eval_every": 0})
        result = launch(s, launcher="ray", jobs=2, progress=False, command="actor-attn sweep ...")
    finally:
        ray.shutdown()
    assert result.ok and result.before == {"ac-head__s0": "missing", "no-head__s0": "missing"}
    for run in s.runs():
        assert run_status(run, 4) == "finished", (run.run_dir / "train.log").read_text()
        assert json.loads((run.run_dir / "config.json").read_text())["variant"] == run.variant
    assert json.loads((s.folder / MANIFEST).read_text())["launches"][0]["launcher"] == "ray"


def test_unreachable_ray_address_fails_before_anything_starts(tmp_path):
    with pytest.raises(ValueError, match=r"--ray-address '127.0.0.1:1': cannot reach a Ray cluster there"):
        launch(Sweep("u", ["ac-head"], [0], root=tmp_path), launcher="ray", ray_address="127.0.0.1:1")
    assert not (tmp_path / "u").exists()


def test_the_committed_sweep_evidence_is_restorable_by_this_version(tmp_path):
    # The manifest and run folders under results/ are files of an older version: a new one must
    # still read them (format strings are file formats, not module paths), or no sweep goes on.
    from torchrl_actor_attn.experiments.sweep import check_restorable

    evidence = REPO / "results" / "sweeps" / "paper"
    manifest = json.loads((evidence / MANIFEST).read_text())
    sweep = Sweep("paper", manifest["grid"]["variants"], manifest["grid"]["seeds"], manifest["shared"],
                  root=tmp_path).validate()
    _, runs = check_restorable(sweep, evidence)
    assert len(runs) == len(manifest["grid"]["variants"]) * len(manifest["grid"]["seeds"])


# -- preemption: a stopped sweep, a preempted worker, a lost Ray worker ---------------------------


def _worker_pids(run_dir: Path) -> list[int]:
    """The pids of the worker processes training ``run_dir`` (from /proc: Linux)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmdline = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if b"torchrl_actor_attn.experiments.sweep" in cmdline and str(run_dir).encode() in cmdline:
            pids.append(int(proc.name))
    return pids


def _wait_for(condition, proc, what: str, timeout: float = 240) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, f"the sweep ended before {what}: {proc.stderr.read()}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


def _final_state(root: Path, run: str) -> dict:
    from torchrl_actor_attn.checkpoint import load_checkpoint

    state = load_checkpoint(root / "k" / run / "last.pt")
    return {"counters": state["counters"], "history": state["history"], "loss": state["loss"]}


def _same(a: dict, b: dict) -> bool:
    import torch

    return a["counters"] == b["counters"] and a["history"] == b["history"] and all(
        torch.equal(v, b["loss"][k]) for k, v in a["loss"].items())


@pytest.fixture(scope="module")
def straight_sweep(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("straight")
    subprocess.run(_sweep_command(root, jobs=2), cwd=root, env=_env(), check=True, timeout=600, capture_output=True)
    return root


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker processes in /proc")
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_sigterm_to_the_sweep_checkpoints_its_workers_and_a_preempted_worker_is_requeued(straight_sweep, tmp_path):
    """SIGTERM to the sweep: its workers checkpoint, it exits 75; the same command resumes them.
    SIGTERM to one worker alone: the sweep starts it again at once (it resumes). Both runs end
    bit-exact with the uninterrupted sweep's."""
    cmd = _sweep_command(tmp_path, jobs=2)
    runs = [tmp_path / "k" / r for r in ("ac-head__s0", "c-head__s0")]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(lambda: all((r / "last.pt").exists() for r in runs), proc, "both runs checkpointed")
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 75, err[-2000:]
    assert "SIGTERM received: the running workers checkpointed and stopped" in err
    stopped = [r for r in runs if not (r / "summary.json").exists()]
    assert stopped, "both runs finished before the signal: the machine is too fast for this test"
    for r in stopped:
        assert "SIGUSR1 received: checkpointed at episode" in (r / "train.log").read_text()
    # Again; this time preempt one worker alone while it trains.
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    target = stopped[0]
    _wait_for(lambda: bool(_worker_pids(target)), proc, "the worker of " + target.name)
    time.sleep(0.5)
    for pid in _worker_pids(target):
        os.kill(pid, signal.SIGTERM)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err[-2000:]
    if (target / "train.log").read_text().count("SIGTERM received") == 1:  # it was still training
        assert f"preempted by a signal and resumed: {target.name} (1x)" in out
    for r in runs:
        assert _same(_final_state(tmp_path, r.name), _final_state(straight_sweep, r.name)), r.name


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="finds the worker processes in /proc")
@pytest.mark.filterwarnings("ignore::UserWarning")
def test_ray_retries_a_run_whose_worker_process_is_killed(straight_sweep, tmp_path, monkeypatch):
    """kill -9 the Ray worker process running a task mid-run: Ray runs the task again, which
    resumes from last.pt, and the run ends bit-exact with the uninterrupted sweep's."""
    import threading

    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'torchrl-actor-attn[ray]')")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", _env()["PYTHONPATH"])
    run_dir = Path("k") / "ac-head__s0"
    killed = []

    def kill_the_ray_worker():
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and not killed:
            if (tmp_path / run_dir / "last.pt").exists():
                for pid in _worker_pids(run_dir):
                    ray_worker = int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[1])
                    os.kill(ray_worker, signal.SIGKILL)  # its training child dies with it (PDEATHSIG)
                    killed.append(ray_worker)
            time.sleep(0.02)

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        s = Sweep("k", ["ac-head", "c-head"], [0], dict(TINY), root=Path("."))
        killer = threading.Thread(target=kill_the_ray_worker, daemon=True)
        killer.start()
        result = launch(s, launcher="ray", jobs=2, progress=False, command="actor-attn sweep ...")
        killer.join(timeout=5)
    finally:
        ray.shutdown()
    assert killed, "the run finished before its worker could be killed"
    assert result.ok, result.failed
    log = (tmp_path / run_dir / "train.log").read_text()
    assert log.count("# ") >= 2  # started twice: the retry resumed it
    for run in ("ac-head__s0", "c-head__s0"):
        assert _same(_final_state(tmp_path, run), _final_state(straight_sweep, run)), run
