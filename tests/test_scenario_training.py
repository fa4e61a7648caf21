"""``actor-attn train`` / ``eval`` on every mpe2 scenario: tiny runs, their TensorBoard tags, resume and bad settings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from torchrl_actor_attn.cli import main
from torchrl_actor_attn.envs import list_scenarios, make_env
from torchrl_actor_attn.envs.utils import group_dims
from torchrl_actor_attn.modules.scripted import reference_policy
from torchrl_actor_attn.training import TrainConfig
from torchrl_actor_attn.training.config import SCENARIO_NAMES

TINY = ["--episodes", "4", "--num-envs", "2", "--max-cycles", "10", "--batch-size", "16", "--hidden", "16",
        "--n-heads", "2", "--eval-every", "4", "--eval-episodes", "1", "--log-every", "2", "--progress", "false"]
# simple_spread trains through its own fast env (tests/test_training.py); "simple" has one agent.
SCENARIOS = [s for s in list_scenarios() if s not in ("simple", "simple_spread")]


def test_the_config_names_every_scenario():
    assert list(SCENARIO_NAMES) == list_scenarios()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_train_and_eval_on_every_scenario(tmp_path, scenario, capsys):
    run = tmp_path / "run"
    assert main(["train", "--scenario", scenario, *TINY, "--run-dir", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 4 and summary["updates"] > 0
    assert summary["best_eval_mean_return"] is not None and "best_eval_paper_mean_reward" not in summary
    config = json.loads((run / "config.json").read_text())
    assert config["scenario"] == scenario
    assert main(["eval", str(run / "best.pt"), "--episodes", "2", "--out", str(tmp_path / "eval.json")]) == 0
    report = json.loads((tmp_path / "eval.json").read_text())
    assert report["scenario"] == scenario and report["episodes"] == 2
    assert set(report["group_return"]) == set(report["return_per_agent"])
    assert main(["explain", str(run / "best.pt"), "--steps", "1-2", "--no-gif", "--out", str(tmp_path / "explain")]) == 0
    episode = json.loads((tmp_path / "explain" / "seed0.json").read_text())["episode"]
    n = len(episode["agent_names"])
    assert len(episode["actor_attention"][0]) == n == len(episode["agent_groups"])
    assert list(dict.fromkeys(episode["agent_groups"])) == list(report["group_return"])
    assert (tmp_path / "explain" / "seed0.png").is_file()


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_reference_controllers_play_every_scenario(scenario):
    env = make_env(scenario, max_cycles=5)
    for kind in ("random", "noop"):
        td = env.rollout(5, reference_policy(env, kind, seed=0))
        for group in env.group_map:
            n_actions = group_dims(env, group)[2]
            action = td.get((group, "action"))
            assert int(action.min()) >= 0 and int(action.max()) < n_actions
            if kind == "noop":
                assert not action.any()
    a = env.rollout(5, reference_policy(env, "random", seed=1))
    b = env.rollout(5, reference_policy(env, "random", seed=1))
    for key in env.action_keys:
        assert torch.equal(a.get(key), b.get(key))


def test_multi_group_run_writes_group_tags_and_resumes(tmp_path):
    run = tmp_path / "run"
    kwargs = json.dumps({"num_adversaries": 2, "num_obstacles": 1})
    assert main(["train", "--scenario", "simple_tag", "--scenario-kwargs", kwargs, *TINY, "--run-dir", str(run)]) == 0
    assert main(["train", "--resume", str(run), "--episodes", "8"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["episodes"] == 8 and summary["launches"] == 2
    acc = EventAccumulator(str(run / "tb"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"train/group_return/adversary", "train/group_return/agent", "eval/mean_return",
            "eval/group_return/adversary", "eval/group_return/agent", "attention/actor_entropy",
            "attention/critic_entropy", "loss/critic"} <= tags
    assert "train/paper_mean_reward" not in tags and "eval/paper_mean_reward" not in tags
    assert [e.step for e in acc.Scalars("eval/mean_return")] == [4, 8]


@pytest.mark.parametrize(("settings", "message"), [
    ({"scenario": "simple_tagg"}, "unknown scenario 'simple_tagg'"),
    ({"scenario": "simple_tag", "scenario_kwargs": {"num_adversary": 2}}, "takes no argument 'num_adversary'"),
    ({"scenario": "simple_tag", "n_agents": 4}, "n_agents and local_ratio are simple_spread's"),
    ({"scenario": "simple_spread", "scenario_kwargs": {"N": 4}}, "--n-agents"),
    ({"scenario": "simple_tag", "scenario_kwargs": {"max_cycles": 4}}, "--max-cycles"),
    ({"scenario": "simple_tag", "scenario_kwargs": [1]}, "must be a dict"),
])
def test_bad_scenario_settings_are_named(settings, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**settings).validate()


def test_bad_scenario_flags_are_refused_before_writing(tmp_path, capsys):
    run = tmp_path / "run"
    with pytest.raises(SystemExit):
        main(["train", "--scenario", "simple_tag", "--scenario-kwargs", "{num_adversaries: 2}", "--run-dir", str(run)])
    assert "expected a JSON object" in capsys.readouterr().err
    assert main(["train", "--scenario", "simple", *TINY, "--run-dir", str(run)]) == 2
    assert "attention needs other agents" in capsys.readouterr().err
    assert not (run / "config.json").exists()


def test_simple_spread_commands_refuse_other_scenarios(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--scenario", "simple_adversary", *TINY, "--eval-every", "0", "--run-dir", str(run)]) == 0
    for command in ("scenes", "cooperate"):  # faithfulness reports attention per group there (test_ground_truth.py)
        assert main([command, str(Path(run) / "last.pt")]) == 2
        assert "works on simple_spread runs" in capsys.readouterr().err


def test_explanation_episode_with_groups_and_moving_landmarks():
    import numpy as np

    from torchrl_actor_attn.explain import ExplanationEpisode, draw_attention_grid
    from torchrl_actor_attn.explain.draw import _limits

    att = np.full((2, 3, 3), 0.5) * (1 - np.eye(3))
    landmarks = np.zeros((3, 2, 2))
    landmarks[1:, 1] = 999.0  # collected (parked off the arena), as collect_treasure does
    ep = ExplanationEpisode(agent_pos=np.zeros((3, 3, 2)) + [[0, 0], [0.5, 0], [0, 0.5]], landmark_pos=landmarks,
                            actor_attention=att, agent_groups=("a", "a", "b"), agent_names=("a_0", "a_1", "b_0"))
    assert ep.grouped and ep.landmarks(2).tolist() == [[0.0, 0.0], [999.0, 999.0]]
    assert _limits(ep)[2] < 2  # the parked landmark is out of the view
    assert draw_attention_grid(ep, [1, 2]).image.shape[2] == 3
    with pytest.raises(ValueError, match="agent_groups must name each of the 3 agents"):
        ExplanationEpisode(agent_pos=np.zeros((3, 3, 2)), landmark_pos=landmarks, actor_attention=att,
                           agent_groups=("a", "b"))
    with pytest.raises(ValueError, match=r"landmark_pos must be \[L, 2\] or \[T \+ 1 = 3, L, 2\]"):
        ExplanationEpisode(agent_pos=np.zeros((3, 3, 2)), landmark_pos=landmarks[:2], actor_attention=att)


@pytest.mark.parametrize("scenario,kwargs", [("simple_tag", "{}"), ("simple_spread", '{"num_agent_neighbors": 1}'),
                                             ("simple_world_comm", "{}"), ("simple_crypto", "{}")])
def test_ac_local_trains_and_explains_across_groups_and_partial_observability(tmp_path, scenario, kwargs):
    run = tmp_path / "run"
    assert main(["train", "--scenario", scenario, "--scenario-kwargs", kwargs, "--variant", "ac-local", *TINY,
                 "--run-dir", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["best_eval_mean_return"] is not None  # partial observability: no paper metric
    assert main(["explain", str(run / "best.pt"), "--steps", "1-2", "--no-gif", "--out", str(tmp_path / "explain")]) == 0
    episode = json.loads((tmp_path / "explain" / "seed0.json").read_text())["episode"]
    agents, landmarks = np.array(episode["actor_attention"]), np.array(episode["landmark_attention"])
    total = agents.sum(-1) + landmarks.sum(-1)
    # A row is empty only where every slot the agent sees is all zero (simple_crypto's eve before alice speaks).
    assert (np.isclose(total, 1.0, atol=1e-4) | (total == 0)).all() and np.isclose(total[1:], 1.0, atol=1e-4).all()


def test_best_checkpoint_by_one_groups_return(tmp_path, capsys):
    run = tmp_path / "run"
    args = ["train", "--scenario", "simple_tag", *TINY, "--episodes", "8"]
    assert main([*args, "--best-group", "agent", "--run-dir", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    history = torch.load(run / "last.pt", map_location="cpu", weights_only=False)["history"]
    assert summary["best_eval_mean_return"] == pytest.approx(max(h["eval_group_return_agent"] for h in history))
    assert all(h["eval_group_return_agent"] != h["eval_mean_return"] for h in history)  # the prey's, not everyone's
    assert main([*args, "--best-group", "predators", "--run-dir", str(tmp_path / "bad")]) == 2
    assert "best_group 'predators' is not a group of 'simple_tag'; its groups: adversary, agent" in capsys.readouterr().err
    assert not (tmp_path / "bad" / "config.json").exists()
    assert main(["train", *TINY, "--best-group", "agent", "--run-dir", str(tmp_path / "spread")]) == 2
    assert "best.pt follows the paper's reward" in capsys.readouterr().err
