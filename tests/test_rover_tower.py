"""Rover-Tower (MAAC's ground-truth attention task): pairing, observations, rewards, and the oracle controls."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs import check_env_specs

from torchrl_actor_attn.envs import make_env
from torchrl_actor_attn.envs.rover_tower import RoverTowerScenario, true_partners
from torchrl_actor_attn.envs.utils import env_world
from torchrl_actor_attn.evaluation.returns import evaluate_returns
from torchrl_actor_attn.modules.scripted import RoverTowerOracle, reference_policy


def _pairing(env, seed):
    env.reset(seed=seed)
    return true_partners(env_world(env))


def test_specs_groups_and_sizes():
    env = make_env("rover_tower", seed=0)
    check_env_specs(env)
    assert {g: len(a) for g, a in env.group_map.items()} == {"rover": 4, "tower": 4}
    assert env.observation_spec["rover", "observation"].shape == (4, 13)
    assert env.observation_spec["tower", "observation"].shape == (4, 8)
    assert env.full_action_spec["tower", "action"].space.n == 5  # the messages
    small = make_env("rover_tower", n_pairs=2, n_landmarks=3)
    assert small.observation_spec["rover", "observation"].shape == (2, 11)
    assert len(env_world(small).landmarks) == 3


def test_pairing_changes_between_episodes_and_is_reproducible_per_seed():
    env = make_env("rover_tower")
    pairings = [_pairing(env, seed) for seed in range(12)]
    assert len({tuple(sorted(p.items())) for p in pairings}) > 3  # 24 possible pairings
    assert all(p == _pairing(make_env("rover_tower"), seed) for seed, p in enumerate(pairings))
    for p in pairings:  # a bijection: every rover has one tower and the other way round
        assert all(p[p[name]] == name for name in p)


def test_observations_and_rewards_follow_the_pairing():
    env = make_env("rover_tower")
    td = env.reset(seed=5)
    world = env_world(env)
    td = env.step(td.set(("rover", "action"), torch.zeros(4, dtype=torch.long))
                    .set(("tower", "action"), torch.arange(4) % 5))
    rover_obs, reward = td["next", "rover", "observation"], td["next", "rover", "reward"][:, 0]
    for i, rover in enumerate(world.rovers):
        tower = rover.tower
        assert int(rover_obs[i, :4].argmax()) == tower.i
        assert int(rover_obs[i, 4:9].argmax()) == tower.i % 5  # the message its tower just sent
        d2 = float(np.sum((rover.state.p_pos - tower.goal.state.p_pos) ** 2))
        expected = -d2 + (10.0 if d2 < 1.5 * (0.075 + 0.04) else 0.0)
        assert float(reward[i]) == pytest.approx(expected, abs=1e-5)
        assert float(td["next", "tower", "reward"][tower.i, 0]) == pytest.approx(expected, abs=1e-5)
    tower_obs = td["next", "tower", "observation"]
    for tower in world.towers:
        assert int(tower_obs[tower.i, :4].argmax()) == tower.rover.i
        assert np.allclose(tower_obs[tower.i, 4:6].numpy(), tower.rover.state.p_pos, atol=1e-6)
        assert np.allclose(tower_obs[tower.i, 6:8].numpy(), tower.goal.state.p_pos, atol=1e-6)


def test_the_oracle_beats_random_play_and_the_wrong_tower_does_not():
    env = make_env("rover_tower")
    score = {name: evaluate_returns(policy, env, episodes=30, seed=100) for name, policy in (
        ("oracle", RoverTowerOracle()), ("wrong", RoverTowerOracle(wrong_tower=True)),
        ("random", reference_policy(env, "random", seed=0)))}
    oracle, wrong, rand = (score[k].mean_return for k in ("oracle", "wrong", "random"))
    assert score["oracle"].group_return_ci95["rover"][0] > score["random"].group_return_ci95["rover"][1] + 20
    assert oracle > rand + 50
    assert wrong < rand + 10  # following another pair's tower is no better than random play


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="n_pairs must be an int >= 1"):
        RoverTowerScenario(n_pairs=0)
    with pytest.raises(ValueError, match="n_landmarks must be an int >= 1"):
        make_env("rover_tower", n_landmarks=0)
    with pytest.raises(ValueError, match="takes no argument 'num_pairs'"):
        make_env("rover_tower", num_pairs=3)
