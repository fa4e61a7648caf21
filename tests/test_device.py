"""``--device``: resolving it, where each piece of a run lives, checkpoints across devices, evaluation
of a policy on another device than its env.

This machine has no GPU: the CUDA paths are checked with a faked ``torch.cuda`` (resolution), the
``meta`` device (where tensors are created) and a checkpoint whose storages are tagged as CUDA ones
(loading). The test at the end runs a real training on CUDA where there is one.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.serialization as serialization
from tensordict import TensorDict

from torchrl_actor_attn import evaluate, make_simple_spread_env
from torchrl_actor_attn.checkpoint import file_sha256, load_checkpoint, save_checkpoint, seal
from torchrl_actor_attn.evaluation.episodes import fork_devices, play_episode, policy_device
from torchrl_actor_attn.modules.scripted import NoOpPolicy
from torchrl_actor_attn.training import (
    RewardNormalizer,
    TrainConfig,
    Trainer,
    build_components,
    clip_grad_norm_per_agent,
    make_maac_updater,
    resolve_device,
)
from torchrl_actor_attn.training import components as components_module
from torchrl_actor_attn.training import trainer as trainer_module
from torchrl_actor_attn.training.restore import load_critic, load_policy

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

REPO = Path(__file__).resolve().parents[1]
META = torch.device("meta")
TINY = dict(episodes=8, batch_size=64, num_envs=1, hidden=16, n_heads=2, eval_every=4, eval_episodes=1, progress=False)


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


@pytest.fixture
def fake_cuda(monkeypatch):
    """``torch.cuda`` says one GPU is there (nothing is ever put on it)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 1)
    monkeypatch.setattr(torch.cuda, "current_device", lambda: 0)


def _loss_fingerprint(trainer: Trainer) -> str:
    h = hashlib.sha1()
    for key, value in sorted(trainer.loss.state_dict().items()):
        h.update(key.encode())
        h.update(value.detach().to(torch.float64).cpu().numpy().tobytes())
    return h.hexdigest()


# -- the setting -----------------------------------------------------------------------------------


@pytest.mark.parametrize("spec", ["auto", "cpu", "cuda", "cuda:0", "cuda:12"])
def test_config_accepts_the_device_forms(spec):
    assert TrainConfig(device=spec).validate().device == spec


@pytest.mark.parametrize("spec, error, message", [
    ("gpu", ValueError, r"device must be 'auto', 'cpu', 'cuda' or 'cuda:K' \(K an int >= 0\), got 'gpu'"),
    ("cuda:", ValueError, r"got 'cuda:'"),
    ("cuda:-1", ValueError, r"got 'cuda:-1'"),
    ("CPU", ValueError, r"got 'CPU'"),
    (0, TypeError, r"device must be a str \('auto', 'cpu', 'cuda' or 'cuda:K'\), got 0 \(int\)"),
])
def test_config_refuses_a_bad_device(spec, error, message):
    with pytest.raises(error, match=message):
        TrainConfig(device=spec).validate()


def test_device_check_does_not_import_torch():
    code = ("import sys\nfrom torchrl_actor_attn.training.config import TrainConfig\n"
            "try:\n    TrainConfig(device='tpu').validate()\nexcept ValueError as e:\n    print(e)\n"
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == ["device must be 'auto', 'cpu', 'cuda' or 'cuda:K' (K an int >= 0), got 'tpu'",
                                       "False"]


def test_resolve_device_without_cuda(no_cuda):
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device(torch.device("meta")) == META
    for spec in ("cuda", "cuda:0", torch.device("cuda")):
        with pytest.raises(ValueError, match=r"asked for, but CUDA is not available here \(torch .*use 'cpu' or 'auto'"):
            resolve_device(spec)
    with pytest.raises(ValueError, match=r"device must be 'auto', 'cpu', 'cuda' or 'cuda:K'"):
        resolve_device("gpu")
    with pytest.raises(TypeError, match=r"device must be a str or torch.device, got int"):
        resolve_device(0)


def test_resolve_device_with_cuda(fake_cuda):
    # "auto" and "cuda" come back with an index, as parameters' devices do (the collector compares them)
    assert resolve_device("auto") == torch.device("cuda", 0)
    assert resolve_device("cuda") == torch.device("cuda", 0)
    assert resolve_device("cuda:0") == torch.device("cuda", 0)
    with pytest.raises(ValueError, match=r"device 'cuda:3' does not exist: 1 CUDA device\(s\) visible"):
        resolve_device("cuda:3")


def test_trainer_refuses_missing_cuda_before_writing(no_cuda, tmp_path):
    run_dir = tmp_path / "run"
    with pytest.raises(ValueError, match=r"'cuda' asked for, but CUDA is not available"):
        Trainer(TrainConfig(**TINY, device="cuda", run_dir=str(run_dir)))
    assert not run_dir.exists()


# -- where the pieces live -------------------------------------------------------------------------


def test_trainer_cpu_and_auto_are_the_same_run(no_cuda, tmp_path):
    """Without CUDA "auto" is the CPU: both runs put everything there and are bit-identical."""
    fingerprints = {}
    for spec in ("cpu", "auto"):
        trainer = Trainer(TrainConfig(**TINY, device=spec, run_dir=str(tmp_path / spec)))
        assert trainer.device == torch.device("cpu")
        summary = trainer.run()
        assert summary["episodes"] == 8 and summary["updates"] > 0
        assert {p.device.type for p in trainer.loss.parameters()} == {"cpu"}
        assert trainer.buffer.storage.device == torch.device("cpu")
        assert trainer.maac_updater.device == torch.device("cpu")
        fingerprints[spec] = _loss_fingerprint(trainer)
    assert fingerprints["cpu"] == fingerprints["auto"]


def test_trainer_puts_policy_and_buffer_on_its_device_and_envs_on_the_cpu(no_cuda, tmp_path, monkeypatch):
    """What the Trainer hands build_components, the replay buffer and the collector for a device
    other than the env's ("cuda" resolves to ``meta`` here, which stands in for a GPU; the modules
    are built on the CPU, since TorchRL's loss set-up reads values, and the collector is stopped
    before it steps)."""
    seen = {}

    class Stop(Exception):
        pass

    def fake_collector(create_env_fn, policy, **kwargs):
        seen.update(kwargs)
        raise Stop

    def fake_build(config, env=None, device=None, modules=None):
        seen["build_device"] = device
        return build_components(config, env, device="cpu", modules=modules)

    monkeypatch.setattr(trainer_module, "resolve_device", lambda spec: META if spec == "cuda" else resolve_device(spec))
    monkeypatch.setattr(trainer_module, "build_components", fake_build)
    monkeypatch.setattr(trainer_module, "Collector", fake_collector)
    trainer = Trainer(TrainConfig(**TINY, device="cuda", run_dir=str(tmp_path / "run")))
    assert trainer.device == META and seen["build_device"] == META
    assert trainer.buffer.storage.device == META
    with pytest.raises(Stop):
        trainer.run()
    assert seen["policy_device"] == META
    assert seen["env_device"] == seen["storing_device"] == trainer.env.device == torch.device("cpu")


def test_trainer_on_one_device_leaves_the_collector_defaults(tmp_path, monkeypatch):
    """On the CPU the collector gets no device arguments: the earlier runs' data, bit for bit."""
    seen = {}

    class Stop(Exception):
        pass

    def fake_collector(create_env_fn, policy, **kwargs):
        seen.update(kwargs)
        raise Stop

    monkeypatch.setattr(trainer_module, "Collector", fake_collector)
    with pytest.raises(Stop):
        Trainer(TrainConfig(**TINY, device="cpu", run_dir=str(tmp_path / "run"))).run()
    assert not {"device", "policy_device", "env_device", "storing_device"} & set(seen)


def test_build_components_moves_the_modules_before_the_loss_is_built(monkeypatch):
    """Policy and critic are on the device when the loss takes their parameters (so the loss and
    the collector's policy share tensors); then the loss's own tensors follow. ``meta`` stands in
    for a GPU; the loss is a recording stand-in (TorchRL's set-up reads parameter values)."""
    seen = {}

    class FakeLoss(torch.nn.Module):
        def __init__(self, policy, critic, **kwargs):
            super().__init__()
            seen["at_build"] = {p.device for p in (*policy.parameters(), *critic.parameters())}
            self.alpha = torch.nn.Parameter(torch.zeros(()))  # made on the default device

        def make_value_estimator(self, *args, **kwargs):
            pass

    monkeypatch.setattr(components_module, "MAACLoss", FakeLoss)
    monkeypatch.setattr(components_module, "FusedSoftUpdate", lambda loss, tau: None)
    env, policy, critic, loss, _ = build_components(TrainConfig(hidden=16, n_heads=2), device=META)
    assert seen["at_build"] == {META} and loss.alpha.device == META
    assert env.device == torch.device("cpu")


def test_build_components_on_the_cpu():
    env, policy, critic, loss, _ = build_components(TrainConfig(hidden=16, n_heads=2, device="cpu"))
    assert {t.device.type for t in (*loss.parameters(), *loss.buffers(), *policy.parameters())} == {"cpu"}
    # the loss trains the policy's own tensors (no copy for the collector to sync)
    assert {p.data_ptr() for p in policy.parameters()} <= {p.data_ptr() for p in loss.parameters()}


def test_reward_normalizer_and_clip_follow_the_tensors_device():
    norm = RewardNormalizer(3)
    norm.update(torch.randn(10, 3, 1))
    assert norm.sum.device == torch.device("cpu")  # the statistics stay on the host

    assert norm(torch.randn(5, 3, 1, device=META)).device == META
    p = torch.nn.Parameter(torch.zeros(3, 4, device=META))
    p.per_agent = True
    p.grad = torch.ones(3, 4, device=META)
    shared = torch.nn.Parameter(torch.zeros(2, device=META))
    shared.grad = torch.ones(2, device=META)
    assert clip_grad_norm_per_agent([p, shared], 0.5, 3).device == META


def test_updater_autocasts_on_the_parameters_device(monkeypatch, make_batch):
    calls = []
    real = torch.autocast

    def spy(device_type, **kwargs):
        calls.append((device_type, kwargs.get("dtype"), kwargs.get("enabled")))
        return real(device_type, **kwargs)

    cfg = TrainConfig(hidden=16, n_heads=2, precision="bfloat16", device="cpu")
    _, _, _, loss, target = build_components(cfg)
    updater = make_maac_updater(cfg, loss, target)
    assert updater.device == torch.device("cpu")
    monkeypatch.setattr(components_module.torch, "autocast", spy)
    out = updater.step(make_batch((16,)))
    assert calls[0] == ("cpu", torch.bfloat16, True)
    assert bool(out["critic_grad_norm"].isfinite())


# -- evaluation with the policy on another device --------------------------------------------------


class _OtherDevicePolicy(torch.nn.Module):
    """Has its parameter on ``meta`` (standing in for a GPU); records where its input arrives and
    plays no-op actions, written into a host tensordict (a meta tensor cannot be copied back)."""

    out_keys = [("agent", "action")]

    def __init__(self):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.zeros(1, device=META))
        self.devices = []

    def forward(self, td):
        self.devices.append(td.device)
        action = torch.zeros(td.batch_size + (3,), dtype=torch.long)
        return TensorDict({("agent", "action"): action}, td.batch_size, device=torch.device("cpu"))


def test_play_episode_moves_observations_to_the_policy_device():
    env = make_simple_spread_env(max_cycles=5)
    policy = _OtherDevicePolicy()
    assert policy_device(policy) == META and policy_device(NoOpPolicy()) is None
    seen = []
    steps = play_episode(policy, env, seed=2, on_step=lambda td: seen.append(td.device))
    assert steps == 5 and policy.devices == [META] * 5
    assert seen == [torch.device("cpu")] * 5  # what the env and the callbacks see stays on its device


def test_evaluate_a_policy_on_another_device_than_the_env():
    env = make_simple_spread_env()
    other = evaluate(_OtherDevicePolicy(), env=env, episodes=2, seed=7)
    noop = evaluate(NoOpPolicy(), env=env, episodes=2, seed=7)
    assert other.episode_paper_mean_reward == noop.episode_paper_mean_reward


def test_fork_devices(fake_cuda):
    assert fork_devices(None) == [] and fork_devices(torch.device("cpu")) == [] and fork_devices(META) == []
    assert fork_devices(torch.device("cuda", 0)) == [0]
    assert fork_devices(torch.device("cuda")) == [0]


# -- checkpoints across devices --------------------------------------------------------------------


@contextlib.contextmanager
def saving_as_cuda():
    """Inside, ``torch.save`` tags host storages as ``cuda:0`` ones: the file is what a GPU run
    writes (loading it without ``map_location`` fails on a machine without CUDA)."""

    def tag(obj):
        device = getattr(obj, "device", None)
        return "cuda:0" if device is not None and device.type == "cpu" else None

    entry = (0, tag, lambda obj, location: None)  # priority 0: asked before torch's own taggers
    serialization._package_registry.insert(0, entry)
    try:
        yield
    finally:
        serialization._package_registry.remove(entry)


def _recorded_map_locations(monkeypatch) -> list:
    calls = []
    real = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs.get("map_location"))
        return real(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    return calls


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("device_run") / "run"
    cfg = TrainConfig(**{**TINY, "eval_every": 0}, device="cpu", run_dir=str(run_dir))
    Trainer(cfg).run()
    return run_dir


def test_a_checkpoint_written_on_cuda_loads_on_the_cpu(no_cuda, run_dir, tmp_path):
    state = load_checkpoint(run_dir / "last.pt")
    cuda_file = tmp_path / "cuda.pt"
    with saving_as_cuda():
        save_checkpoint(cuda_file, {k: v for k, v in state.items() if k != "format_version"})
    with pytest.raises(RuntimeError, match="CUDA"):
        torch.load(cuda_file, weights_only=True)  # it really is a "CUDA" file
    loaded = load_checkpoint(cuda_file)
    assert loaded["policy"].keys() == state["policy"].keys()
    assert all(v.device.type == "cpu" for v in loaded["policy"].values())
    policy, _, config = load_policy(cuda_file)
    assert policy_device(policy) == torch.device("cpu") and config.hidden == 16
    expected = load_policy(run_dir / "last.pt")[0]
    assert all(torch.equal(a, b) for a, b in zip(policy.state_dict().values(), expected.state_dict().values()))
    assert load_critic(cuda_file, make_simple_spread_env()) is not None


def test_a_run_written_on_cuda_resumes_on_the_cpu(no_cuda, run_dir, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(run_dir, copy)
    state = load_checkpoint(copy / "last.pt")
    state["rng"]["cuda"] = torch.zeros(16, dtype=torch.uint8)  # a GPU run's generator state, ignored here
    with saving_as_cuda():
        for chunk in (copy / "buffer").glob("chunk_*.pt"):  # the replay rows too
            torch.save(torch.load(chunk, weights_only=True), chunk)
        for entry in state["buffer"]["chunks"]:  # as a GPU run records them: the SHA-256 of its own files
            entry[3] = file_sha256(copy / "buffer" / f"chunk_{entry[0]:06d}.pt")
        save_checkpoint(copy / "last.pt", seal(state))
    with pytest.raises(RuntimeError, match="CUDA"):
        torch.load(next((copy / "buffer").glob("chunk_*.pt")), weights_only=True)
    cfg = TrainConfig(**{**TINY, "eval_every": 0, "episodes": 12}, device="cpu", run_dir=str(copy))
    summary = Trainer(cfg, resume=True).run()
    assert summary["episodes"] == 12


def test_load_policy_builds_on_the_cpu_by_default_and_uses_map_location(no_cuda, run_dir, monkeypatch):
    calls = _recorded_map_locations(monkeypatch)
    policy, env, _ = load_policy(run_dir / "last.pt")
    assert calls == [torch.device("cpu")] and policy_device(policy) == torch.device("cpu")
    policy, _, _ = load_policy(run_dir / "last.pt", device="auto")
    assert calls[-1] == torch.device("cpu") and env.device == torch.device("cpu")


def test_load_policy_device_on_fake_cuda_maps_there(fake_cuda, run_dir, monkeypatch):
    calls = []

    def fake_load(path, map_location=None, weights_only=None):
        calls.append(map_location)
        raise RuntimeError("stop here")  # nothing may land on a GPU that is not there

    monkeypatch.setattr(torch, "load", fake_load)
    with pytest.raises(ValueError, match="stop here"):
        load_policy(run_dir / "last.pt", device="cuda")
    assert calls == [torch.device("cuda", 0)]


def test_load_policy_refuses_a_bad_device_before_reading(no_cuda, run_dir, monkeypatch):
    calls = _recorded_map_locations(monkeypatch)
    with pytest.raises(ValueError, match=r"'cuda' asked for, but CUDA is not available"):
        load_policy(run_dir / "last.pt", device="cuda")
    with pytest.raises(ValueError, match=r"device must be 'auto', 'cpu', 'cuda' or 'cuda:K'.*got 'tpu'"):
        load_policy(run_dir / "last.pt", device="tpu")
    assert calls == []


# -- the benchmark's --device ----------------------------------------------------------------------


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without CUDA")
def test_bench_training_device_cuda_fails_clearly_without_cuda(tmp_path, capsys):
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        import bench_training
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    with pytest.raises(SystemExit) as exc:
        bench_training.main(["--device", "cuda", "--out", str(tmp_path / "b.json")])
    assert exc.value.code == 2
    assert "--device cuda: CUDA is not available" in capsys.readouterr().err
    assert not (tmp_path / "b.json").exists()


def test_bench_training_process_config_parser():
    sys.path.insert(0, str(REPO / "benchmarks"))
    try:
        from bench_training import parse_process_config
    finally:
        sys.path.remove(str(REPO / "benchmarks"))
    assert parse_process_config("n10_p2=2:10") == ("n10_p2", 2, 10, 12, 256, "bfloat16")
    assert parse_process_config("x=0:3:1:1024:float32") == ("x", 0, 3, 1, 1024, "float32")
    for bad in ("x", "x=1", "x=-1:3", "x=a:3", "x=1:3:1:2:float32:9"):
        with pytest.raises(argparse.ArgumentTypeError, match=r"NAME=procs:n_agents"):
            parse_process_config(bad)


# -- on a real GPU ---------------------------------------------------------------------------------


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_training_on_cuda(tmp_path):
    trainer = Trainer(TrainConfig(**TINY, device="cuda", precision="bfloat16", run_dir=str(tmp_path / "run")))
    summary = trainer.run()
    assert summary["episodes"] == 8 and summary["updates"] > 0
    assert {p.device.type for p in trainer.loss.parameters()} == {"cuda"}
    assert trainer.buffer.storage.device.type == "cuda"
    assert summary["last_eval"] is not None
    policy, _, _ = load_policy(tmp_path / "run" / "last.pt")
    assert policy_device(policy) == torch.device("cpu")
    policy, _, _ = load_policy(tmp_path / "run" / "last.pt", device="cuda")
    assert policy_device(policy).type == "cuda"
    assert evaluate(policy, episodes=1).episodes == 1
