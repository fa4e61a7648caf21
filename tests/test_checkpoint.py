"""Checkpoints: atomic writes, code-free loading, and clear refusals of bad or foreign files."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import stat
from pathlib import Path

import pytest
import torch

from torchrl_actor_attn.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    atomic_write_bytes,
    atomic_write_text,
    load_checkpoint,
    save_checkpoint,
)
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.training import TrainConfig, Trainer, load_policy

SMALL = {"episodes": 8, "batch_size": 64, "num_envs": 1, "hidden": 16, "eval_every": 0, "progress": False}


def _config(run_dir: Path, **overrides) -> TrainConfig:
    return TrainConfig(**{**SMALL, "run_dir": str(run_dir), **overrides})


def _make_run(run_dir: Path, **overrides) -> Path:
    """A run folder (config.json + last.pt of an untrained model), as a killed run leaves it."""
    cfg = _config(run_dir, **overrides)
    trainer = Trainer(cfg)
    trainer.save("last.pt")
    atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict()))
    return run_dir


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("runs")
    return {
        "ac-head": _make_run(base / "ac"),
        "a-head": _make_run(base / "a", variant="a-head"),
        "n4": _make_run(base / "n4", n_agents=4),
    }


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


# -- loading -------------------------------------------------------------------------------------


def test_real_checkpoint_loads(runs):
    state = load_checkpoint(runs["ac-head"] / "last.pt", expect={"variant": "ac-head", "n_agents": 3, "hidden": 16})
    assert state["format_version"] == FORMAT_VERSION
    assert state["counters"] == {"episodes": 0, "frames": 0, "updates": 0, "evals": 0}
    assert {"policy", "loss", "critic_optim", "actor_optim", "reward_norm", "rng"} <= set(state)


def _assert_refused(path: Path, *words: str) -> None:
    with pytest.raises(CheckpointError) as exc:
        load_checkpoint(path)
    assert str(path) in str(exc.value)
    for word in words:
        assert word in str(exc.value)


@pytest.mark.parametrize("fraction", [0.5, 0.9, 0.0])
def test_truncated_checkpoint(runs, tmp_path, fraction):
    data = (runs["ac-head"] / "last.pt").read_bytes()
    path = tmp_path / "last.pt"
    path.write_bytes(data[: int(len(data) * fraction)])
    _assert_refused(path, "corrupt, truncated or unsafe")


def test_random_bytes(tmp_path):
    path = tmp_path / "noise.pt"
    path.write_bytes(torch.randint(0, 256, (4096,), dtype=torch.uint8).numpy().tobytes())
    _assert_refused(path, "corrupt, truncated or unsafe")


class Payload:
    """Unpickling this runs code: it touches ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


class Custom:
    def __init__(self) -> None:
        self.w = torch.ones(2)


def test_pickle_with_code_is_not_executed(tmp_path):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"format_version": FORMAT_VERSION, "config": {"variant": "ac-head"}, "x": Payload(marker)}, path)
    _assert_refused(path, "unsafe")
    assert not marker.exists()
    plain = tmp_path / "evil.pkl"
    plain.write_bytes(pickle.dumps(Payload(marker)))
    _assert_refused(plain)
    assert not marker.exists()
    torch.load(path, weights_only=False)  # the payload is real: a full unpickle does run it
    assert marker.exists()


def test_custom_class_is_refused(tmp_path):
    path = tmp_path / "custom.pt"
    torch.save({"format_version": FORMAT_VERSION, "config": {}, "model": Custom()}, path)
    _assert_refused(path, "unsafe")


@pytest.mark.parametrize("payload", [[1, 2], {"config": {}}, {"format_version": 99, "config": {}},
                                     {"format_version": FORMAT_VERSION}],
                         ids=["list", "no-version", "future-version", "no-config"])
def test_not_a_checkpoint_of_this_format(tmp_path, payload):
    path = tmp_path / "other.pt"
    torch.save(payload, path)
    _assert_refused(path, "not a torchrl_actor_attn checkpoint")


def test_missing_file_and_folder(tmp_path):
    _assert_refused(tmp_path / "nope.pt", "does not exist")
    _assert_refused(tmp_path, "is a directory")  # not "does not exist"


def test_expect_names_the_mismatch(runs):
    path = runs["ac-head"] / "last.pt"
    with pytest.raises(CheckpointError, match=r"n_agents=3, expected n_agents=5") as exc:
        load_checkpoint(path, expect={"variant": "ac-head", "n_agents": 5})
    assert str(path) in str(exc.value)


# -- resuming from a foreign checkpoint ----------------------------------------------------------


@pytest.mark.parametrize("source,setting,words", [
    ("a-head", {"variant": "ac-head"}, ["variant='a-head'", "expected variant='ac-head'"]),
    ("ac-head", {"variant": "c-head"}, ["variant='ac-head'", "expected variant='c-head'"]),
    ("n4", {"n_agents": 3}, ["n_agents=4", "expected n_agents=3"]),
    ("ac-head", {"n_agents": 5}, ["n_agents=3", "expected n_agents=5"]),
    ("ac-head", {"hidden": 32}, ["hidden=16", "expected hidden=32"]),
    ("ac-head", {"n_heads": 2}, ["n_heads=4", "expected n_heads=2"]),
    ("ac-head", {"num_qvalue_nets": 2}, ["num_qvalue_nets=1", "expected num_qvalue_nets=2"]),
])
def test_resume_refuses_other_model(runs, tmp_path, source, setting, words):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    shutil.copy(runs[source] / "last.pt", run_dir / "last.pt")
    with pytest.raises(CheckpointError) as exc:
        Trainer(_config(run_dir, **setting), resume=True)
    for word in words:
        assert word in str(exc.value)
    assert str(run_dir / "last.pt") in str(exc.value)
    assert _files(run_dir) == ["last.pt"]


def test_cli_resume_refuses_checkpoint_of_other_variant(runs, tmp_path, capsys):
    run_dir = tmp_path / "run"
    shutil.copytree(runs["ac-head"], run_dir)
    shutil.copy(runs["a-head"] / "last.pt", run_dir / "last.pt")  # config.json says ac-head
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    assert main(["train", "--resume", str(run_dir), "--episodes", "12"]) == 2
    err = capsys.readouterr().err
    assert "actor-attn train: error:" in err and "variant='a-head'" in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in run_dir.iterdir()} == before


def test_cli_resume_without_checkpoint_starts_over_with_saved_config(tmp_path, capsys):
    """A run killed before its first checkpoint (config.json, partial logs, no last.pt) is
    started again from the beginning with its saved config (it used to be refused)."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(_config(run_dir, episodes=4).to_dict()))
    (run_dir / "tb").mkdir()
    (run_dir / "tb" / "events.out.tfevents.0.stale").write_bytes(b"partial")
    assert main(["train", "--resume", str(run_dir)]) == 0
    assert "Traceback" not in capsys.readouterr().err
    state = load_checkpoint(run_dir / "last.pt")
    assert state["counters"]["episodes"] == 4 and state["config"]["hidden"] == 16  # the saved config's
    assert not (run_dir / "tb" / "events.out.tfevents.0.stale").exists()  # the killed part's logs went


def test_checkpoint_with_missing_parts_is_refused(runs, tmp_path):
    state = load_checkpoint(runs["ac-head"] / "last.pt")
    del state["critic_optim"]
    run_dir = tmp_path / "run"
    save_checkpoint(run_dir / "last.pt", {k: v for k, v in state.items() if k not in ("format_version", "checksums")})
    with pytest.raises(CheckpointError, match="does not fit this model"):
        Trainer(_config(run_dir), resume=True)


def test_load_policy_refuses_policy_of_other_variant(runs, tmp_path):
    state = load_checkpoint(runs["a-head"] / "last.pt")
    state["config"]["variant"] = "no-head"  # the config lies about the weights
    path = tmp_path / "lie.pt"
    save_checkpoint(path, {k: v for k, v in state.items() if k != "format_version"})
    with pytest.raises(CheckpointError, match="holds no policy for 'no-head'"):
        load_policy(path)
    policy, _, config = load_policy(runs["a-head"] / "last.pt")
    assert config.variant == "a-head"


# -- atomic writes -------------------------------------------------------------------------------


class Boom(Exception):
    pass


@pytest.mark.parametrize("error", [Boom, KeyboardInterrupt])
def test_atomic_write_keeps_old_file_when_writer_fails(tmp_path, error):
    path = tmp_path / "file.bin"
    atomic_write_bytes(path, lambda f: f.write(b"old contents"))

    def half_then_fail(f):
        f.write(b"new cont")
        f.flush()
        raise error("disk on fire")

    with pytest.raises(error):
        atomic_write_bytes(path, half_then_fail)
    assert path.read_bytes() == b"old contents"
    assert _files(tmp_path) == ["file.bin"]  # no temp file left behind


def test_atomic_write_keeps_old_file_when_rename_fails(tmp_path, monkeypatch):
    path = tmp_path / "config.json"
    atomic_write_text(path, "{}")

    def no_replace(src, dst):
        raise OSError("read-only file system")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError):
        atomic_write_text(path, '{"a": 1}')
    monkeypatch.undo()
    assert path.read_text() == "{}"
    assert _files(tmp_path) == ["config.json"]


def test_save_checkpoint_failure_keeps_previous_checkpoint(runs, tmp_path):
    path = tmp_path / "last.pt"
    shutil.copy(runs["ac-head"] / "last.pt", path)
    original = path.read_bytes()
    with pytest.raises((AttributeError, TypeError, pickle.PicklingError)):
        save_checkpoint(path, {"config": {}, "oops": lambda: None})  # unpicklable, fails mid-write
    assert path.read_bytes() == original
    assert _files(tmp_path) == ["last.pt"]
    load_checkpoint(path, expect={"variant": "ac-head"})


def test_atomic_write_creates_parents_and_normal_permissions(tmp_path):
    path = tmp_path / "a" / "b" / "c.json"
    assert atomic_write_text(path, "{}") == path
    assert path.read_text() == "{}"
    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask  # not mkstemp's private 0o600
    save_checkpoint(tmp_path / "ck.pt", {"config": {}})
    assert stat.S_IMODE((tmp_path / "ck.pt").stat().st_mode) == 0o666 & ~mask


def test_save_load_round_trip(tmp_path):
    state = {"config": {"variant": "ac-head", "n_agents": 3}, "w": torch.arange(6.0).view(2, 3),
             "nested": {"a": [1, 2.5, "x", None], "t": (torch.zeros(1), 3)}}
    path = save_checkpoint(tmp_path / "ck.pt", state)
    back = load_checkpoint(path, expect={"variant": "ac-head", "n_agents": 3})
    torch.testing.assert_close(back["w"], state["w"])
    assert back["nested"]["a"] == [1, 2.5, "x", None] and back["nested"]["t"][1] == 3
