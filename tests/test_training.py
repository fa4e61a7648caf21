"""Training runs end to end: TensorBoard tags, run-folder files, resume, load_policy, bad configs.

Every run is tiny (a few hundred frames, hidden 16) so the module stays within seconds.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from tensordict import TensorDict

from torchrl_actor_attn.checkpoint import load_checkpoint
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.training import TrainConfig, Trainer, load_policy
from torchrl_actor_attn.training.monitoring import IMAGE_TAGS, SCALAR_TAGS
from torchrl_actor_attn.variants import get_variant

_SIZES = {k: 0 for k in ("compressedHistograms", "images", "audio", "scalars", "histograms", "tensors")}

# The brief's tiny run: 12 episodes = 300 frames, 3 update rounds, an evaluation every 4 episodes.
TINY = ["--num-envs", "1", "--batch-size", "64", "--hidden", "16", "--eval-every", "4", "--eval-episodes", "1",
        "--image-every", "1", "--log-every", "4", "--checkpoint-every", "4", "--progress", "false"]


def _train(run_dir: Path, episodes: int, *extra: str) -> int:
    return main(["train", "--episodes", str(episodes), *TINY, *extra, "--run-dir", str(run_dir)])


def read_tb(run_dir: Path) -> EventAccumulator:
    """All events of the run's main TensorBoard folder (every events file in ``tb/``, in order)."""
    acc = EventAccumulator(str(run_dir / "tb"), size_guidance=_SIZES)
    acc.Reload()
    return acc


def scalar_steps(acc: EventAccumulator) -> dict[str, list[int]]:
    return {tag: [e.step for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}


def expected_scalar_tags(variant: str, local_ratio: float = 0.5) -> set[str]:
    """The documented tags a run of ``variant`` must write (attention tags only where the head exists)."""
    v = get_variant(variant)
    tags = set(SCALAR_TAGS)
    if not v.actor_head:
        tags.discard("attention/actor_entropy")
    if not v.critic_head:
        tags.discard("attention/critic_entropy")
    if local_ratio != 0.5:
        tags.discard("train/paper_mean_reward")
    return tags


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    run_dir = tmp_path_factory.mktemp("tiny") / "run"
    assert _train(run_dir, 12) == 0
    return run_dir


def test_tiny_run_writes_run_folder(tiny_run):
    for name in ("config.json", "last.pt", "best.pt", "summary.json"):
        assert (tiny_run / name).is_file(), name
    assert not list(tiny_run.glob(".*.tmp")), "temp files left behind"
    summary = json.loads((tiny_run / "summary.json").read_text())
    assert summary["episodes"] == 12
    assert summary["frames"] == 12 * 25
    assert summary["updates"] > 0
    assert summary["last_eval"]["episodes"] == 12
    config = json.loads((tiny_run / "config.json").read_text())
    assert config["episodes"] == 12 and config["hidden"] == 16 and config["variant"] == "ac-head"
    assert config["run_dir"] == str(tiny_run)
    state = load_checkpoint(tiny_run / "last.pt", expect={"variant": "ac-head", "hidden": 16})
    assert state["counters"]["episodes"] == 12
    assert state["counters"]["updates"] == summary["updates"]


def test_tiny_run_tensorboard_tags(tiny_run):
    acc = read_tb(tiny_run)
    steps = scalar_steps(acc)
    assert set(steps) == set(SCALAR_TAGS)  # exactly the documented tags, no undocumented extras
    for tag in SCALAR_TAGS:
        assert steps[tag] == sorted(set(steps[tag])), tag  # one point per step, in order
        assert steps[tag][-1] == 12, tag
    # log_every 4 / eval_every 4: the training and evaluation curves have points at 4, 8, 12
    assert steps["train/episode_return"] == [4, 8, 12]
    assert steps["eval/paper_mean_reward"] == [4, 8, 12]
    assert set(acc.Tags()["images"]) == set(IMAGE_TAGS)
    images = acc.Images("explain/actor_attention")
    assert [im.step for im in images] == [4, 8, 12]  # image_every 1: one per evaluation
    assert images[0].width > 0 and images[0].height > 0
    summary = json.loads((tiny_run / "summary.json").read_text())
    last_eval = acc.Scalars("eval/paper_mean_reward")[-1].value
    assert last_eval == pytest.approx(summary["last_eval"]["eval_paper_mean_reward"], rel=1e-6)


def test_tiny_run_logs_hparams(tiny_run):
    from tensorboard.plugins.hparams import plugin_data_pb2

    sub_runs = [p for p in (tiny_run / "tb").iterdir() if p.is_dir()]
    assert len(sub_runs) == 1
    acc = EventAccumulator(str(sub_runs[0]), size_guidance=_SIZES)
    acc.Reload()
    content = acc.PluginTagToContent("hparams")
    start = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    hparams = start.session_start_info.hparams
    assert set(hparams) == set(TrainConfig.__dataclass_fields__)
    assert hparams["variant"].string_value == "ac-head"
    assert hparams["hidden"].number_value == 16
    assert hparams["episodes"].number_value == 12
    assert hparams["critic_grad_clip"].string_value == "None"


@pytest.mark.parametrize("variant", ["a-head", "no-head", "c-head"])
def test_variant_tags(tmp_path, variant):
    """Variants without an actor (critic) head write every documented tag but that head's entropy."""
    run_dir = tmp_path / "run"
    assert _train(run_dir, 4, "--variant", variant, "--image-every", "1") == 0
    acc = read_tb(run_dir)
    assert set(acc.Tags()["scalars"]) == expected_scalar_tags(variant)
    # the attention image needs an actor head
    assert set(acc.Tags()["images"]) == (set(IMAGE_TAGS) if get_variant(variant).actor_head else set())


def test_local_ratio_drops_paper_reward_tag(tmp_path):
    run_dir = tmp_path / "run"
    assert _train(run_dir, 4, "--variant", "a-head", "--local-ratio", "0.25", "--image-every", "0") == 0
    acc = read_tb(run_dir)
    assert set(acc.Tags()["scalars"]) == expected_scalar_tags("a-head", local_ratio=0.25)
    assert acc.Tags()["images"] == []  # image_every 0: never


def test_resume_continues_counters_and_curves(tmp_path):
    run_dir = tmp_path / "run"
    assert _train(run_dir, 8) == 0
    first = json.loads((run_dir / "summary.json").read_text())
    first_steps = scalar_steps(read_tb(run_dir))
    assert first["episodes"] == 8
    assert main(["train", "--resume", str(run_dir), "--episodes", "16"]) == 0
    second = json.loads((run_dir / "summary.json").read_text())
    assert second["episodes"] == 16
    assert second["frames"] == 16 * 25
    assert second["updates"] > first["updates"]
    assert json.loads((run_dir / "config.json").read_text())["episodes"] == 16
    state = load_checkpoint(run_dir / "last.pt")
    assert state["counters"]["episodes"] == 16 and state["counters"]["updates"] == second["updates"]
    # wall_clock_s is this launch's loop; total_wall_clock_s sums the launches (last.pt carries it)
    assert (first["launches"], second["launches"]) == (1, 2) and state["timing"]["launches"] == 2
    assert first["total_wall_clock_s"] == pytest.approx(first["wall_clock_s"], rel=0.05)
    assert second["total_wall_clock_s"] == pytest.approx(first["total_wall_clock_s"] + second["wall_clock_s"], rel=0.05)
    # the evaluation history spans both parts
    assert [h["episodes"] for h in state["history"]] == [4, 8, 12, 16]
    steps = scalar_steps(read_tb(run_dir))
    assert set(steps) == set(SCALAR_TAGS)
    for tag, s in steps.items():
        resumed = s[len(first_steps[tag]):]
        assert s[: len(first_steps[tag])] == first_steps[tag], tag
        assert resumed and min(resumed) > 8, tag  # continues at the training episode, no restart at 0
        assert s == sorted(set(s)), tag
    # the hparams are logged once, by the first part only
    assert len([p for p in (run_dir / "tb").iterdir() if p.is_dir()]) == 1


def test_resume_with_finished_budget_is_a_no_op(tmp_path):
    run_dir = tmp_path / "run"
    assert _train(run_dir, 4) == 0
    before = load_checkpoint(run_dir / "last.pt")["counters"]
    assert main(["train", "--resume", str(run_dir)]) == 0
    assert load_checkpoint(run_dir / "last.pt")["counters"] == before


def _snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in folder.rglob("*") if p.is_file()}


@pytest.mark.parametrize("change", [["--hidden", "32"], ["--variant", "a-head"], ["--seed", "3"],
                                    ["--batch-size", "32"]])
def test_resume_refuses_model_changes(tmp_path, capsys, change):
    run_dir = tmp_path / "run"
    assert _train(run_dir, 4, "--eval-every", "0") == 0
    before = _snapshot(run_dir)
    capsys.readouterr()
    assert main(["train", "--resume", str(run_dir), "--episodes", "8", *change]) == 2
    err = capsys.readouterr().err
    name = change[0][2:].replace("-", "_")
    assert "cannot change" in err and name in err and "Traceback" not in err
    assert _snapshot(run_dir) == before  # nothing written


def test_resume_refuses_a_folder_that_is_no_run(tmp_path, capsys):
    assert main(["train", "--resume", str(tmp_path / "nope")]) == 2
    assert "not a run folder" in capsys.readouterr().err
    assert not (tmp_path / "nope").exists()


def test_resume_restores_the_trained_weights(tmp_path):
    cfg = TrainConfig(episodes=8, batch_size=64, num_envs=1, hidden=16, eval_every=0, progress=False,
                      run_dir=str(tmp_path / "run"))
    trainer = Trainer(cfg)
    trainer.run()
    resumed = Trainer(TrainConfig(**{**cfg.to_dict(), "episodes": 12}), resume=True)
    assert resumed.episodes == 8 and resumed.updates == trainer.updates
    for (k, a), (_, b) in zip(trainer.policy.state_dict().items(), resumed.policy.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    for (k, a), (_, b) in zip(trainer.loss.state_dict().items(), resumed.loss.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=k)
    assert resumed.reward_norm.count == trainer.reward_norm.count
    assert resumed.critic_optim.state_dict()["state"].keys() == trainer.critic_optim.state_dict()["state"].keys()


def _fixed_obs(n_agents=3, obs_dim=18) -> TensorDict:
    g = torch.Generator().manual_seed(123)
    return TensorDict({"agent": TensorDict({"observation": torch.randn(n_agents, obs_dim, generator=g)},
                                           batch_size=[n_agents])}, batch_size=[])


def _logits(policy) -> torch.Tensor:
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(_fixed_obs())["agent", "logits"]


def test_load_policy_matches_trained_policy(tmp_path):
    cfg = TrainConfig(episodes=8, batch_size=64, num_envs=1, hidden=16, eval_every=4, eval_episodes=1,
                      image_every=0, progress=False, run_dir=str(tmp_path / "run"))
    trainer = Trainer(cfg)
    summary = trainer.run()
    assert summary["updates"] > 0
    policy, env, config = load_policy(tmp_path / "run" / "last.pt")
    assert config.variant == "ac-head" and config.hidden == 16 and config.episodes == 8
    assert env.group == "agent"
    expected = _logits(trainer.policy)
    torch.testing.assert_close(_logits(policy), expected, rtol=0, atol=0)
    # training changed the weights: a fresh policy with the same seed gives other logits
    fresh = Trainer(TrainConfig(**{**cfg.to_dict(), "run_dir": str(tmp_path / "fresh")}))
    assert not torch.equal(_logits(fresh.policy), expected)
    assert not (tmp_path / "fresh").exists()  # building a Trainer writes nothing


BAD_CONFIGS = {
    "batch_over_buffer": ({"batch_size": 128, "num_envs": 1, "buffer_size": 64}, "batch_size"),
    "lr_actor_zero": ({"lr_actor": 0.0}, "lr_actor"),
    "lr_critic_negative": ({"lr_critic": -1e-3}, "lr_critic"),
    "lr_alpha_nan": ({"lr_alpha": float("nan")}, "lr_alpha"),
    "episodes_zero": ({"episodes": 0}, "episodes"),
    "unknown_variant": ({"variant": "d-head"}, "variant"),
    "one_agent": ({"n_agents": 1}, "n_agents"),
    "eleven_agents": ({"n_agents": 11}, "n_agents"),
    "gamma_zero": ({"gamma": 0.0}, "gamma"),
    "gamma_above_one": ({"gamma": 1.5}, "gamma"),
    "tau_zero": ({"tau": 0.0}, "tau"),
    "tau_above_one": ({"tau": 2.0}, "tau"),
    "batch_over_budget": ({"episodes": 2, "batch_size": 64}, "budget"),
    "heads_do_not_divide": ({"hidden": 18, "n_heads": 4}, "n_heads"),
    "negative_weight_decay": ({"critic_weight_decay": -0.1}, "critic_weight_decay"),
    "nan_weight_decay": ({"critic_weight_decay": float("nan")}, "critic_weight_decay"),
    "bool_episodes": ({"episodes": True}, "episodes"),
    "bool_eval_every": ({"eval_every": True}, "eval_every"),
    "string_gamma": ({"gamma": "0.9"}, "gamma"),
    "bad_loss_form": ({"actor_loss_form": "mean"}, "actor_loss_form"),
    "three_q_nets": ({"num_qvalue_nets": 3}, "num_qvalue_nets"),
    "zero_envs": ({"num_envs": 0}, "num_envs"),
    "bad_precision": ({"precision": "float16"}, "precision"),
}


@pytest.mark.parametrize("name", list(BAD_CONFIGS))
def test_bad_config_refused_before_writing(tmp_path, name):
    overrides, word = BAD_CONFIGS[name]
    run_dir = tmp_path / "run"
    cfg = TrainConfig(**{"episodes": 8, "batch_size": 64, "num_envs": 1, "hidden": 16, "progress": False,
                         "run_dir": str(run_dir), **overrides})
    with pytest.raises(ValueError, match=word):
        cfg.validate()
    with pytest.raises(ValueError, match=word):
        Trainer(cfg)
    assert not run_dir.exists()
    assert not os.listdir(tmp_path)


def test_good_config_validates():
    cfg = TrainConfig()
    assert cfg.validate() is cfg
    TrainConfig(n_agents=2, gamma=1.0, tau=1.0, critic_grad_clip=5.0, eval_every=0).validate()


class _Crash(Exception):
    pass


def test_resume_after_a_checkpoint_inside_an_episode(tmp_path, monkeypatch):
    """steps_per_update 30 with 25-step episodes: a checkpoint due inside an episode waits for the
    first round that ends on an episode boundary (30 and 25 meet every 150 frames, 6 episodes),
    where a resume is exact; the resumed run still ends with the full episode budget. (It used to
    checkpoint at episode 2, 10 frames into episode 3, and replay that episode.)"""
    cfg = TrainConfig(episodes=12, steps_per_update=30, batch_size=32, num_envs=1, hidden=16, eval_every=0,
                      checkpoint_every=2, log_every=2, progress=False, run_dir=str(tmp_path / "run"))
    real_save = Trainer.save

    def save_then_crash(self, name):
        path = real_save(self, name)
        if name == "last.pt":
            raise _Crash  # dies right after its first checkpoint, like a kill
        return path

    monkeypatch.setattr(Trainer, "save", save_then_crash)
    with pytest.raises(_Crash):
        Trainer(cfg).run()
    monkeypatch.undo()
    counters = load_checkpoint(tmp_path / "run" / "last.pt")["counters"]
    assert counters["episodes"] == 6 and counters["frames"] == 150  # the first boundary after episode 2
    summary = Trainer(cfg, resume=True).run()
    assert summary["episodes"] == 12
    assert summary["frames"] == 150 + 6 * 25
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["episodes"] == 12


def test_attention_image_plays_the_whole_episode():
    from torchrl_actor_attn.envs import make_simple_spread_env
    from torchrl_actor_attn.modules.actor import make_policy
    from torchrl_actor_attn.training.monitoring import attention_matrix_image

    env = make_simple_spread_env(max_cycles=40)
    policy = make_policy(env, "a-head", hidden=16)
    lengths = []
    step, reset = env.step, env.reset

    def spy_reset(*args, **kwargs):
        lengths.append(0)
        return reset(*args, **kwargs)

    def spy_step(td):
        lengths[-1] += 1  # steps played in the current image's episode
        return step(td)

    env.reset, env.step = spy_reset, spy_step
    a = attention_matrix_image(policy, env, seed=5)
    b = attention_matrix_image(policy, env, seed=5)
    assert lengths == [40, 40]
    assert a.dtype.name == "uint8" and a.ndim == 3 and a.shape[-1] == 3
    assert (a == b).all()  # same seed, same picture


def test_batched_envs_store_each_env_in_time_order(tmp_path):
    """num_envs=3: the budget rounds up to 3 episodes at a time, every frame lands in the buffer, and
    the buffer holds each env's transitions in time order (row t's next observation is row t+1's
    observation within an episode), not the envs interleaved."""
    cfg = TrainConfig(episodes=5, num_envs=3, steps_per_update=30, batch_size=32, hidden=16, eval_every=0,
                      log_every=1, progress=False, run_dir=str(tmp_path / "run"))
    trainer = Trainer(cfg)
    summary = trainer.run()
    assert summary["episodes"] == 6 and summary["frames"] == 6 * 25
    assert summary["updates"] == 4 * (150 // 30 - 1)  # 5 rounds of 30 frames; the first is < batch_size
    split = summary["time_split"]
    assert set(split) == {"collect_s", "update_s", "eval_and_checkpoint_s"}
    assert min(split.values()) >= 0 and split["update_s"] > 0 and sum(split.values()) <= summary["wall_clock_s"]
    assert len(trainer.buffer) == 150
    # 5 rounds, each [E=3, T=10] flattened env-major: regroup into each env's own time line.
    data = trainer.buffer.storage[:150].reshape(5, 3, 10).transpose(0, 1).reshape(3, 50)
    obs, nxt = data["agent", "observation"], data["next", "agent", "observation"]
    done = data["next", "agent", "done"][..., 0, 0]  # [E, T]; the buffer keeps the agents' done flags
    assert done.sum(1).tolist() == [2, 2, 2] and done[:, 24].all() and done[:, 49].all()
    within = ~done[:, :-1]
    assert torch.equal(nxt[:, :-1][within], obs[:, 1:][within])
    # three different envs (seeds seed + k), not one env copied three times
    assert len({tuple(o.flatten().tolist()) for o in obs[:, 0]}) == 3


def test_resume_with_batched_envs(tmp_path):
    run_dir = tmp_path / "run"
    assert _train(run_dir, 4, "--num-envs", "2") == 0
    assert main(["train", "--resume", str(run_dir), "--episodes", "8"]) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["episodes"] == 8 and summary["frames"] == 8 * 25


def test_bfloat16_updates_autocast_only_the_arithmetic(tmp_path):
    """precision="bfloat16": the same update on the same batch gives nearly (not exactly) the float32
    losses; weights, gradients and optimiser state stay float32."""
    from tensordict import TensorDict

    def trainer(precision):
        cfg = TrainConfig(episodes=8, batch_size=64, num_envs=1, hidden=32, eval_every=0, progress=False,
                          precision=precision, run_dir=str(tmp_path / precision))
        return Trainer(cfg)

    g = torch.Generator().manual_seed(0)
    zeros = torch.zeros(64, 3, 1, dtype=torch.bool)
    batch = TensorDict({
        ("agent", "observation"): torch.randn(64, 3, 18, generator=g),
        ("agent", "action"): torch.randint(5, (64, 3), generator=g),
        ("next", "agent", "observation"): torch.randn(64, 3, 18, generator=g),
        ("next", "agent", "reward"): torch.randn(64, 3, 1, generator=g),
        ("next", "agent", "done"): zeros, ("next", "agent", "terminated"): zeros,
        ("next", "done"): zeros[:, 0], ("next", "terminated"): zeros[:, 0],
    }, [64])
    outs = {}
    for precision in ("float32", "bfloat16"):
        t = trainer(precision)
        torch.manual_seed(1)
        outs[precision] = t.update(batch.clone())
        for p in t.critic_params + t.actor_params:
            assert p.dtype == torch.float32 and p.grad.dtype == torch.float32
        assert all(v.dtype == torch.float32 for s in t.critic_optim.state.values() for v in s.values()
                   if isinstance(v, torch.Tensor) and v.is_floating_point())
    for key in ("loss_qvalue", "loss_actor"):
        a, b = outs["float32"][key].item(), outs["bfloat16"][key].item()
        assert outs["bfloat16"][key].dtype == torch.float32
        assert a != b and abs(a - b) <= 0.05 * abs(a) + 1e-3, (key, a, b)
