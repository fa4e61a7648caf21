"""Exact resume after a kill, run-folder safety, wall-clock checkpoints, the non-finite guard.

The kill tests run the real CLI in a subprocess (``sys.executable -m torchrl_actor_attn.cli``
with this worktree on ``PYTHONPATH``), kill it with SIGKILL, resume it, and compare the final
``last.pt`` with that of an uninterrupted run of the same seed: every tensor and every counter.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_actor_attn.checkpoint import (
    CheckpointError,
    load_checkpoint,
    save_checkpoint,
)
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.training import TrainConfig, Trainer
from torchrl_actor_attn.training.components import RewardNormalizer
from torchrl_actor_attn.training.restore import load_policy
from torchrl_actor_attn.training.trainer import TrainingDiverged

ROOT = Path(__file__).resolve().parents[1]

# A few seconds of training: 2 lockstep envs of 5-step episodes, tiny nets, a 64-row ring buffer
# (it wraps: 40 episodes store 200 rows), a checkpoint at every episode boundary (by wall clock).
KILL_RUN = ["--episodes", "40", "--max-cycles", "5", "--steps-per-update", "10", "--num-envs", "2",
            "--hidden", "8", "--n-heads", "2", "--batch-size", "16", "--buffer-size", "64",
            "--eval-every", "10", "--eval-episodes", "1", "--image-every", "0", "--log-every", "4",
            "--checkpoint-every", "1000", "--checkpoint-minutes", "0.00001", "--progress", "false",
            "--seed", "3"]
SMALL = dict(episodes=8, max_cycles=5, steps_per_update=10, hidden=8, n_heads=2, batch_size=8, num_envs=1,
             eval_every=0, image_every=0, log_every=2, checkpoint_every=2, progress=False)


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "torchrl_actor_attn.cli", *args]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}


def _run_cli(*args: str) -> subprocess.CompletedProcess:
    out = subprocess.run(_cli(*args), env=_env(), capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out


def _diff(a, b, path: str = "") -> list[str]:
    """Where two loaded checkpoints differ (tensors compared bit for bit, dtype and shape included)."""
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path}: keys {sorted(map(str, a.keys() ^ b.keys()))}"]
        return [d for k in a for d in _diff(a[k], b[k], f"{path}/{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path}: {len(a)} != {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _diff(x, y, f"{path}/{i}")]
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        same = a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b)
        return [] if same else [path]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def _comparable(path: Path) -> dict:
    """A last.pt minus what legitimately differs: the run folder's name, the wall-clock and launch
    count, and how the same buffer rows are split into chunk files (it depends on when the
    checkpoints happened)."""
    state = load_checkpoint(path)
    state["config"].pop("run_dir")
    state.pop("checksums")  # of the whole state, run_dir and timing included
    timing = state.pop("timing")
    assert timing["trained_s"] > 0 and timing["launches"] >= 1
    buffer = state.pop("buffer")
    state["buffer_rows"] = buffer["rows"]
    return state


def _assert_clean_run_folder(run_dir: Path) -> None:
    stray = [p.name for p in run_dir.rglob("*") if p.name.endswith(".tmp")]
    assert stray == [], stray
    assert {p.name for p in (run_dir / "buffer").iterdir()} == _named_chunks(run_dir)


def _named_chunks(run_dir: Path) -> set[str]:
    """The chunk files last.pt and prev.pt (the checkpoint before it) name."""
    return {f"chunk_{c[0]:06d}.pt" for name in ("last.pt", "prev.pt") if (run_dir / name).exists()
            for c in load_checkpoint(run_dir / name)["buffer"]["chunks"]}


def _tb_steps(run_dir: Path) -> dict[str, list[int]]:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [e.step for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted run of KILL_RUN."""
    run_dir = tmp_path_factory.mktemp("ref") / "run"
    _run_cli("train", *KILL_RUN, "--run-dir", str(run_dir))
    return run_dir


def _kill_when(run_dir: Path, ready, delay: float, extra: list[str] | None = None, code: str | None = None):
    """Start KILL_RUN, SIGKILL it ``delay`` s after ``ready(run_dir)`` holds; True if it was killed."""
    cmd = _cli("train", *KILL_RUN, "--run-dir", str(run_dir), *(extra or []))
    if code is not None:  # the CLI with a patch applied first (to die at a precise moment)
        cmd = [sys.executable, "-c", code, *cmd[3:]]
    proc = subprocess.Popen(cmd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not ready(run_dir) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode == -signal.SIGKILL


def _resume_and_compare(run_dir: Path, reference: Path) -> None:
    _run_cli("train", "--resume", str(run_dir))
    diff = _diff(_comparable(reference / "last.pt"), _comparable(run_dir / "last.pt"))
    assert diff == [], diff[:10]
    _assert_clean_run_folder(run_dir)
    for tag, steps in _tb_steps(run_dir).items():  # continue without duplicates or gaps
        assert steps == _tb_steps(reference)[tag], tag


def test_kill_at_a_random_moment_then_resume_is_bit_exact(reference, tmp_path):
    """SIGKILL at a random moment once a checkpoint exists; the resumed run's last.pt equals the
    uninterrupted run's: weights, optimisers, target nets, RNGs, counters, history, buffer rows."""
    delay = random.Random(time.time_ns()).uniform(0.0, 1.5)
    run_dir = tmp_path / "run"
    killed = _kill_when(run_dir, lambda d: (d / "last.pt").exists(), delay)
    print(f"SIGKILL after {delay:.3f} s: killed={killed}")
    if killed:
        episodes = load_checkpoint(run_dir / "last.pt")["counters"]["episodes"]
        assert 0 < episodes <= 40  # a kill after the final last.pt is a moment too
    _resume_and_compare(run_dir, reference)


_DIE_DURING = """
import os, signal, sys
import torchrl_actor_attn.checkpoint as ck
import torchrl_actor_attn.evaluation.evaluator as ev
TARGET = {target!r}
calls = [0]
real_write, real_eval = ck.atomic_write_bytes, ev.evaluate
def write(path, fn):
    if TARGET == "write" and str(path).endswith("last.pt"):
        calls[0] += 1
        if calls[0] == 3:  # the third checkpoint: die with half a temp file on disk
            def half(f):
                f.write(b"PK half a checkpoint")
                f.flush()
                os.kill(os.getpid(), signal.SIGKILL)
            return real_write(path, half)
    return real_write(path, fn)
def evaluate(*args, **kwargs):
    calls[0] += 1
    if TARGET == "eval" and calls[0] == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return real_eval(*args, **kwargs)
ck.atomic_write_bytes = write
ev.evaluate = evaluate
from torchrl_actor_attn.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow  # ~15 s each; the random-moment kill above stays in the default suite
@pytest.mark.parametrize("target", ["write", "eval"])
def test_kill_during_checkpoint_write_or_evaluation_then_resume_is_bit_exact(reference, tmp_path, target):
    run_dir = tmp_path / "run"
    # The patched process kills itself; _kill_when's own SIGKILL then finds it dead.
    _kill_when(run_dir, lambda d: False, 0.0, code=_DIE_DURING.format(target=target))
    assert (run_dir / "last.pt").exists()
    if target == "write":
        assert [p.name for p in run_dir.glob(".last.pt.*.tmp")]  # the kill left a temp file behind
    _resume_and_compare(run_dir, reference)


# -- the replay buffer ---------------------------------------------------------------------------


def test_resumed_buffer_is_the_ring_buffer_row_for_row(tmp_path):
    """40 rows into a 16-row ring: the chunks are replayed into the same slots, cursor and length."""
    cfg = TrainConfig(**{**SMALL, "buffer_size": 16, "run_dir": str(tmp_path / "run")})
    trainer = Trainer(cfg)
    trainer.run()
    resumed = Trainer(cfg, resume=True)
    assert len(resumed.buffer) == len(trainer.buffer) == 16
    assert resumed.buffer._writer._cursor == trainer.buffer._writer._cursor == 40 % 16
    a, b = trainer.buffer.storage.get(torch.arange(16)), resumed.buffer.storage.get(torch.arange(16))
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    # chunks wholly overwritten by the ring are deleted and no longer named
    chunks = load_checkpoint(tmp_path / "run" / "last.pt")["buffer"]["chunks"]
    assert all(start + rows > 40 - 16 for _, start, rows, _sha in chunks)
    assert {p.name for p in (tmp_path / "run" / "buffer").iterdir()} == _named_chunks(tmp_path / "run")


def test_chunks_and_temporaries_left_by_a_kill_are_removed_on_resume(tmp_path):
    run_dir = tmp_path / "run"
    cfg = TrainConfig(**{**SMALL, "run_dir": str(run_dir)})
    Trainer(cfg).run()
    stray = [run_dir / "buffer" / "chunk_000099.pt", run_dir / ".last.pt.x1y2.tmp",
             run_dir / "buffer" / ".chunk_000100.pt.abc.tmp", run_dir / ".config.json.q.tmp"]
    for p in stray:
        p.write_bytes(b"written after the checkpoint, before the kill")
    (run_dir / ".notes.tmp").write_text("not the run's")
    assert main(["train", "--resume", str(run_dir), "--episodes", "10"]) == 0
    assert not any(p.exists() for p in stray)
    assert (run_dir / ".notes.tmp").exists()
    (run_dir / ".notes.tmp").unlink()
    _assert_clean_run_folder(run_dir)


def test_stale_temporaries_are_removed_on_a_fresh_start(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / ".last.pt.abc.tmp").write_bytes(b"half")
    Trainer(TrainConfig(**{**SMALL, "episodes": 2, "run_dir": str(run_dir)})).run()
    assert not (run_dir / ".last.pt.abc.tmp").exists()


# -- run-folder safety ---------------------------------------------------------------------------


def test_an_existing_run_folder_is_refused(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["train", "--episodes", "4", *_flags(SMALL), "--run-dir", str(run_dir)]) == 0
    before = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()}
    capsys.readouterr()
    assert main(["train", "--episodes", "2", "--seed", "5", *_flags(SMALL), "--run-dir", str(run_dir)]) == 2
    err = capsys.readouterr().err
    assert "already holds a run" in err and "--resume" in err and "--overwrite" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file()} == before
    with pytest.raises(ValueError, match="already holds a run"):
        Trainer(TrainConfig(**{**SMALL, "run_dir": str(run_dir)}))


def test_overwrite_clears_the_runs_own_files_only(tmp_path):
    run_dir = tmp_path / "run"
    assert main(["train", "--episodes", "4", *_flags(SMALL), "--run-dir", str(run_dir)]) == 0
    (run_dir / "last.eval.json").write_text("{}")
    (run_dir / "notes.txt").write_text("mine")
    old_chunks = {p.name for p in (run_dir / "buffer").iterdir()}
    assert main(["train", "--episodes", "2", "--seed", "5", *_flags(SMALL), "--run-dir", str(run_dir),
                 "--overwrite"]) == 0
    assert json.loads((run_dir / "config.json").read_text())["seed"] == 5
    assert load_checkpoint(run_dir / "last.pt")["counters"]["episodes"] == 2
    assert not (run_dir / "last.eval.json").exists() and (run_dir / "notes.txt").read_text() == "mine"
    assert len((run_dir / "command.txt").read_text().splitlines()) == 1
    assert {p.name for p in (run_dir / "buffer").iterdir()} < old_chunks | {"chunk_000000.pt"}
    assert all(min(s) <= 2 for s in _tb_steps(run_dir).values())  # the old run's curves are gone
    assert main(["train", "--resume", str(run_dir), "--overwrite"]) == 2


def _flags(d: dict) -> list[str]:
    out = []
    for k, v in d.items():
        if k != "episodes":
            out += ["--" + k.replace("_", "-"), str(v).lower() if isinstance(v, bool) else str(v)]
    return out


def test_resuming_a_finished_run_or_a_smaller_budget_changes_nothing(tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert main(["train", "--episodes", "4", *_flags(SMALL), "--run-dir", str(run_dir)]) == 0
    snapshot = {str(p): (p.read_bytes() if p.is_file() else None) for p in run_dir.rglob("*")}
    for budget in ([], ["--episodes", "2"]):
        capsys.readouterr()
        assert main(["train", "--resume", str(run_dir), *budget]) == 0
        out = capsys.readouterr().out
        assert "already finished at 4 episodes" in out and "frames_per_s" not in out
        assert {str(p): (p.read_bytes() if p.is_file() else None) for p in run_dir.rglob("*")} == snapshot
    assert main(["train", "--resume", str(run_dir), "--episodes", "6"]) == 0  # a larger budget continues
    assert load_checkpoint(run_dir / "last.pt")["counters"]["episodes"] == 6


# -- wall-clock checkpoints, non-finite guard, time split ----------------------------------------


class _Crash(Exception):
    pass


def test_wall_clock_checkpoints_bound_the_loss_of_a_kill(tmp_path, monkeypatch):
    """checkpoint_every far beyond the budget: only checkpoint_minutes writes last.pt mid-run."""
    cfg = TrainConfig(**{**SMALL, "episodes": 20, "checkpoint_every": 10_000, "checkpoint_minutes": 1e-6,
                         "run_dir": str(tmp_path / "run")})
    real_save = Trainer.save

    def save_then_crash(self, name):
        path = real_save(self, name)
        if name == "last.pt" and self.episodes >= 6:
            raise _Crash
        return path

    monkeypatch.setattr(Trainer, "save", save_then_crash)
    with pytest.raises(_Crash):
        Trainer(cfg).run()
    assert load_checkpoint(tmp_path / "run" / "last.pt")["counters"]["episodes"] == 6  # a boundary: every 2


@pytest.mark.parametrize("value,error", [(0, ValueError), (-1.0, ValueError), (float("nan"), ValueError),
                                         ("5", TypeError), (True, TypeError)])
def test_checkpoint_minutes_is_checked(value, error):
    with pytest.raises(error, match="checkpoint_minutes"):
        TrainConfig(checkpoint_minutes=value).validate()


def test_non_finite_loss_stops_the_run_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    cfg = TrainConfig(**{**SMALL, "episodes": 20, "run_dir": str(run_dir)})
    real = RewardNormalizer.__call__
    snapshot = {}

    def poisoned(self, reward):
        if self.count >= 50:  # after a few checkpoints: NaN rewards -> NaN critic loss
            if "last" not in snapshot:
                snapshot["last"] = (run_dir / "last.pt").read_bytes()
            return torch.full_like(reward, float("nan"))
        return real(self, reward)

    monkeypatch.setattr(RewardNormalizer, "__call__", poisoned)
    with pytest.raises(TrainingDiverged, match=r"non-finite loss_qvalue=nan.*last good checkpoint") as exc:
        Trainer(cfg).run()
    assert "episode" in str(exc.value)
    assert (run_dir / "last.pt").read_bytes() == snapshot["last"]
    assert not (run_dir / "summary.json").exists()


def test_cli_reports_a_diverged_run(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(RewardNormalizer, "__call__", lambda self, r: torch.full_like(r, float("inf")))
    code = main(["train", "--episodes", "6", *_flags(SMALL), "--run-dir", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 3 and "non-finite" in err and "Traceback" not in err


def test_summary_time_split_includes_the_final_evaluation(tmp_path, monkeypatch):
    real = Trainer._evaluate

    def slow_evaluate(self, *args):
        time.sleep(0.5)
        return real(self, *args)

    monkeypatch.setattr(Trainer, "_evaluate", slow_evaluate)
    # eval_every beyond the budget: the only evaluation is the final one, after the loop
    cfg = TrainConfig(**{**SMALL, "episodes": 2, "eval_every": 100, "eval_episodes": 1, "run_dir": str(tmp_path / "r")})
    summary = Trainer(cfg).run()
    assert summary["time_split"]["eval_and_checkpoint_s"] >= 0.5


# -- old and foreign checkpoints -----------------------------------------------------------------


def test_format_1_run_folder_resumes_with_a_warning(tmp_path):
    run_dir = tmp_path / "run"
    cfg = TrainConfig(**{**SMALL, "episodes": 4, "run_dir": str(run_dir)})
    Trainer(cfg).run()
    state = load_checkpoint(run_dir / "last.pt")
    old = {k: v for k, v in state.items() if k not in ("buffer", "env", "loop", "format_version", "checksums")}
    torch.save({"format_version": 1, **old}, run_dir / "last.pt")  # as the first version wrote it
    with pytest.warns(RuntimeWarning, match="format 1.*empty buffer.*not exactly"):
        resumed = Trainer(TrainConfig(**{**cfg.to_dict(), "episodes": 8}), resume=True)
    assert len(resumed.buffer) == 0 and resumed.episodes == 4
    assert resumed.run()["episodes"] == 8
    load_policy(run_dir / "last.pt")


def test_future_format_says_what_it_found(tmp_path):
    path = tmp_path / "x.pt"
    torch.save({"format_version": 99, "config": {}}, path)
    with pytest.raises(CheckpointError, match=r"found format 99, supported formats 1, 2, 3"):
        load_checkpoint(path)


def test_config_lying_about_the_weights_gives_one_line(tmp_path):
    """A checkpoint whose config says 4 agents over weights for 3: one line naming the mismatch."""
    cfg = TrainConfig(**{**SMALL, "run_dir": str(tmp_path / "a")})
    state = Trainer(cfg)._weights_state()
    state["config"]["n_agents"] = 4
    path = save_checkpoint(tmp_path / "liar.pt", state)
    with pytest.raises(CheckpointError) as exc:
        load_policy(path)
    message = str(exc.value)
    assert "\n" not in message and "differ in shape" in message and "in the checkpoint" in message
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    save_checkpoint(run_dir / "last.pt", state)
    with pytest.raises(CheckpointError) as exc:
        Trainer(TrainConfig(**{**SMALL, "n_agents": 4, "run_dir": str(run_dir)}), resume=True)
    assert "\n" not in str(exc.value) and "differ in shape" in str(exc.value)


def test_a_run_killed_after_its_final_checkpoint_gets_its_summary_on_resume(tmp_path):
    """The last moments of a run: final last.pt written, summary.json not yet (a kill there). The
    resume changes nothing in the checkpoint, says it is finished and completes the run folder."""
    run_dir = tmp_path / "run"
    Trainer(TrainConfig(**{**SMALL, "run_dir": str(run_dir)})).run()
    last = (run_dir / "last.pt").read_bytes()
    (run_dir / "summary.json").unlink()
    resumed = Trainer(TrainConfig(**{**SMALL, "run_dir": str(run_dir)}), resume=True).run()
    assert resumed["already_finished"] and resumed["episodes"] == SMALL["episodes"]
    assert (run_dir / "last.pt").read_bytes() == last
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["episodes"] == SMALL["episodes"] and summary["wall_clock_s"] is None


# -- preemption: stop signals, the run lock, checksums and the previous checkpoint ----------------


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGUSR1])
def test_a_stop_signal_checkpoints_exits_75_and_resumes_bit_exact(reference, tmp_path, sig):
    """The signal at a random moment: the run writes last.pt at the next episode boundary, exits
    with 75 and says how to continue; the resumed run equals the uninterrupted one."""
    _signal_then_resume(KILL_RUN, reference, tmp_path, sig)


def test_another_scenario_resumes_bit_exact_too(tmp_path):
    """Rover-Tower trains through a SerialEnv of the lean wrapper, whose spawn-RNG states let the
    resumed run redraw the very episodes (pairings included) of the uninterrupted one."""
    run = ["--scenario", "rover_tower", *KILL_RUN[:1], "16", *KILL_RUN[2:]]
    reference = tmp_path / "reference"
    _run_cli("train", *run, "--run-dir", str(reference))
    _signal_then_resume(run, reference, tmp_path, signal.SIGTERM, episodes=16)


@pytest.mark.parametrize("scenario", ["simple_spread", "simple_tag"])
def test_a_continuous_run_resumes_bit_exact_too(tmp_path, scenario):
    """Continuous actions (TorchRL's SACLoss, or CrossGroupSACLoss across groups, and the TanhNormal
    policy's draws) resume as exactly."""
    run = [*KILL_RUN[:1], "16", *KILL_RUN[2:], "--scenario", scenario, "--scenario-kwargs",
           '{"continuous_actions": true}', "--num-qvalue-nets", "2"]
    reference = tmp_path / "reference"
    _run_cli("train", *run, "--run-dir", str(reference))
    _signal_then_resume(run, reference, tmp_path, signal.SIGTERM, episodes=16)


def _signal_then_resume(run_args, reference, tmp_path, sig, episodes: int = 40) -> None:
    delay = random.Random(time.time_ns()).uniform(0.0, 1.0)
    run_dir = tmp_path / "run"
    proc = subprocess.Popen(_cli("train", *run_args, "--run-dir", str(run_dir)), env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (run_dir / "last.pt").exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(delay)
    proc.send_signal(sig)
    err = proc.communicate(timeout=120)[1]
    print(f"{sig.name} after {delay:.3f} s: exit {proc.returncode}")
    if proc.returncode == -sig:  # after the run finished and let go of its handler, in the interpreter's exit
        assert json.loads((run_dir / "summary.json").read_text())["episodes"] >= episodes, err[-2000:]
    elif proc.returncode != 0:  # 0: the signal came after the run had finished its loop
        assert proc.returncode == 75, err[-2000:]
        assert f"{sig.name} received: checkpointed at episode" in err and "--resume" in err
        assert load_checkpoint(run_dir / "last.pt")["counters"]["episodes"] < episodes
    _resume_and_compare(run_dir, reference)


_HOLD_LOCK = """
import sys, time
from torchrl_actor_attn.training.run_lock import RunLock
with RunLock(sys.argv[1], command="actor-attn train --the-holder"):
    print("locked", flush=True)
    time.sleep(60)
"""


def test_a_locked_run_folder_is_refused_naming_the_holder_and_a_stale_lock_is_taken_over(tmp_path, capsys):
    run_dir = tmp_path / "run"
    Trainer(TrainConfig(**{**SMALL, "episodes": 4, "run_dir": str(run_dir)})).run()
    before = {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file() and p.name != ".lock"}
    holder = subprocess.Popen([sys.executable, "-c", _HOLD_LOCK, str(run_dir)], env=_env(), stdout=subprocess.PIPE,
                              text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        capsys.readouterr()
        assert main(["train", "--resume", str(run_dir), "--episodes", "8"]) == 2
        err = capsys.readouterr().err
        assert f"is in use by pid {holder.pid} on host" in err and "actor-attn train --the-holder" in err
        assert "Traceback" not in err
    finally:
        holder.kill()  # SIGKILL: it cannot release the lock, and its record stays in the file
        holder.wait()
    assert {p.name: p.read_bytes() for p in run_dir.iterdir() if p.is_file() and p.name != ".lock"} == before
    assert json.loads((run_dir / ".lock").read_text())["pid"] == holder.pid
    with pytest.warns(RuntimeWarning, match=f"took over the stale lock of pid {holder.pid}"):
        assert main(["train", "--resume", str(run_dir), "--episodes", "8"]) == 0
    assert load_checkpoint(run_dir / "last.pt")["counters"]["episodes"] == 8
    assert (run_dir / ".lock").read_text() == ""  # released cleanly


def test_two_trainers_set_up_on_one_folder_cannot_both_train_it(tmp_path):
    """The second one loaded last.pt before the first trained on: it must not train from the old state."""
    run_dir = tmp_path / "run"
    Trainer(TrainConfig(**{**SMALL, "episodes": 4, "run_dir": str(run_dir)})).run()
    cfg = TrainConfig(**{**SMALL, "episodes": 8, "run_dir": str(run_dir)})
    first, second = Trainer(cfg, resume=True), Trainer(cfg, resume=True)
    first.run()
    with pytest.raises(CheckpointError, match="changed after this run loaded it"):
        second.run()
    assert load_checkpoint(run_dir / "last.pt")["counters"]["episodes"] == 8


def _flip(path: Path, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + n] = bytes(b ^ 0xFF for b in data[middle:middle + n])
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", ["flipped chunk", "flipped last.pt", "truncated last.pt", "no last.pt"])
def test_a_damaged_last_checkpoint_falls_back_to_the_previous_one(tmp_path, damage):
    """SHA-256 of the state and of every chunk, checked on resume; prev.pt takes over with a
    warning, the damaged file is kept aside, and the run goes on to its budget."""
    run_dir = tmp_path / "run"
    cfg = TrainConfig(**{**SMALL, "run_dir": str(run_dir)})
    Trainer(cfg).run()
    last, prev = (load_checkpoint(run_dir / n) for n in ("last.pt", "prev.pt"))
    assert prev["counters"]["episodes"] < last["counters"]["episodes"] == 8
    newest = run_dir / "buffer" / f"chunk_{last['buffer']['chunks'][-1][0]:06d}.pt"
    assert newest.name not in {f"chunk_{c[0]:06d}.pt" for c in prev["buffer"]["chunks"]}
    if damage == "flipped chunk":
        _flip(newest)
    elif damage == "flipped last.pt":
        _flip(run_dir / "last.pt")
    elif damage == "truncated last.pt":
        (run_dir / "last.pt").write_bytes((run_dir / "last.pt").read_bytes()[:1000])
    else:
        (run_dir / "last.pt").unlink()
    with pytest.warns(RuntimeWarning, match="resuming from the previous checkpoint"):
        resumed = Trainer(TrainConfig(**{**cfg.to_dict(), "episodes": 12}), resume=True)
    assert resumed.episodes == prev["counters"]["episodes"]
    assert len(list(run_dir.glob("last.damaged-*.pt"))) == (damage != "no last.pt")
    assert resumed.run()["episodes"] == 12
    _assert_clean_run_folder(run_dir)


def test_a_chunk_both_checkpoints_need_is_refused_by_name(tmp_path):
    run_dir = tmp_path / "run"
    Trainer(TrainConfig(**{**SMALL, "run_dir": str(run_dir)})).run()
    oldest = run_dir / "buffer" / f"chunk_{load_checkpoint(run_dir / 'prev.pt')['buffer']['chunks'][0][0]:06d}.pt"
    _flip(oldest)
    with pytest.raises(CheckpointError, match=f"no usable checkpoint.*{oldest.name}.* is damaged"):
        Trainer(TrainConfig(**{**SMALL, "episodes": 12, "run_dir": str(run_dir)}), resume=True)
    assert (run_dir / "last.pt").exists()  # nothing moved aside when neither is usable


def test_a_sparse_attention_run_resumes_bit_exact_and_rebuilds_its_mapping(tmp_path):
    """--actor-attention is a model setting: saved in config.json, rebuilt on --resume (and by load_policy)."""
    run = ["--variant", "ac-local", "--actor-attention", "entmax15", *KILL_RUN[:1], "16", *KILL_RUN[2:]]
    reference = tmp_path / "reference"
    _run_cli("train", *run, "--run-dir", str(reference))
    assert json.loads((reference / "config.json").read_text())["actor_attention"] == "entmax15"
    _signal_then_resume(run, reference, tmp_path, signal.SIGTERM, episodes=16)
