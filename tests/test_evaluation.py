"""The seeded evaluator: metrics checked against independent computations, reproducibility, errors."""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
import torch
from scipy import stats
from tensordict.nn import TensorDictModule
from torchrl.envs import StepCounter, TransformedEnv

from torchrl_actor_attn.envs import make_simple_spread_env
from torchrl_actor_attn.evaluation.evaluator import EvaluationResult, evaluate, world_metrics
from torchrl_actor_attn.modules.actor import make_policy
from torchrl_actor_attn.modules.scripted import (
    AssignmentPolicy,
    NearestLandmarkPolicy,
    NoOpPolicy,
    RandomPolicy,
)


def _spawn(seed, n_agents=3):
    """Spawn positions of the episode reset with ``seed`` (read back from the world)."""
    env = make_simple_spread_env(n_agents=n_agents)
    env.reset(seed=seed)
    w = env.world
    return [a.state.p_pos.copy() for a in w.agents], [lm.state.p_pos.copy() for lm in w.landmarks]


def _hand_paper_reward(agents, landmarks):
    """-D - C_i - 1 averaged over agents, with plain Python loops."""
    d = sum(min(math.dist(a, lm) for a in agents) for lm in landmarks)
    per_agent = []
    for i, a in enumerate(agents):
        c = sum(1 for j, b in enumerate(agents) if j != i and math.dist(a, b) < 0.3)
        per_agent.append(-d - c - 1)
    return sum(per_agent) / len(per_agent)


@pytest.fixture(scope="module")
def env():
    return make_simple_spread_env(n_agents=3)


def test_noop_matches_hand_computation(env):
    seeds = range(10, 30)
    r = evaluate(NoOpPolicy(), env, episodes=20, seed=10)
    overlaps = 0
    checked = 0
    for k, s in enumerate(seeds):
        agents, landmarks = _spawn(s)
        overlap = any(math.dist(a, b) < 0.3 for a, b in itertools.combinations(agents, 2))
        overlaps += overlap
        if not overlap:  # nothing moves: the per-step value is the spawn value at every step
            assert r.episode_paper_mean_reward[k] == pytest.approx(
                _hand_paper_reward(agents, landmarks), abs=1e-6
            )
            checked += 1
    assert checked >= 15
    assert r.spawn_overlap_episodes == overlaps > 0
    assert r.collision_episodes == 0  # a do-nothing policy causes no collision after step 1
    assert r.paper_mean_reward == pytest.approx(np.mean(r.episode_paper_mean_reward))


def test_paper_metric_is_two_mean_reward_minus_one(env):
    r = evaluate(NearestLandmarkPolicy(), env, episodes=10, seed=0)
    assert r.collision_episodes > 0  # collisions contribute, so the identity is non-trivial
    assert r.paper_mean_reward == pytest.approx(2 * r.mpe2_mean_reward - 1, abs=1e-5)
    assert sum(r.return_per_agent) == pytest.approx(r.team_return)
    assert r.mpe2_mean_reward == pytest.approx(r.team_return / (3 * 25), abs=1e-9)


def test_paper_metric_does_not_depend_on_local_ratio(env):
    other = make_simple_spread_env(n_agents=3, local_ratio=0.2)
    a = evaluate(NearestLandmarkPolicy(), env, episodes=5, seed=0)
    b = evaluate(NearestLandmarkPolicy(), other, episodes=5, seed=0)
    assert b.paper_mean_reward == pytest.approx(a.paper_mean_reward, abs=1e-9)
    assert b.mpe2_mean_reward != pytest.approx(a.mpe2_mean_reward)


def test_returns_match_an_independent_rollout(env):
    r = evaluate(AssignmentPolicy(), env, episodes=1, seed=7)
    td = env.rollout(25, AssignmentPolicy(), auto_reset=False, tensordict=env.reset(seed=7))
    returns = td["next", "agent", "reward"].sum(0).squeeze(-1)
    assert r.return_per_agent == pytest.approx(returns.tolist(), abs=1e-4)


def test_policy_ranking(env):
    kw = dict(env=env, episodes=20, seed=0)
    random = evaluate(RandomPolicy(seed=0), **kw).paper_mean_reward
    nearest = evaluate(NearestLandmarkPolicy(), **kw).paper_mean_reward
    assignment = evaluate(AssignmentPolicy(), **kw)
    assert random < nearest < assignment.paper_mean_reward
    assert assignment.final_coverage > 0.8 and assignment.final_distance < 0.3


def test_reproducible_and_seed_dependent(env):
    a = evaluate(NearestLandmarkPolicy(), env, episodes=5, seed=3)
    b = evaluate(NearestLandmarkPolicy(), make_simple_spread_env(), episodes=5, seed=3)
    assert a == b
    assert evaluate(NearestLandmarkPolicy(), env, episodes=5, seed=4) != a
    # a fresh random policy with the same seed repeats its episodes
    assert evaluate(RandomPolicy(seed=1), env, episodes=3) == evaluate(RandomPolicy(seed=1), env, episodes=3)


def test_learned_policy_modes_and_rng(env):
    policy = make_policy(env, "ac-head", hidden=16)
    policy.train()
    state = torch.random.get_rng_state()
    det = evaluate(policy, env, episodes=2, seed=0)
    sampled = evaluate(policy, env, episodes=2, seed=0, deterministic=False)
    assert policy.training  # mode restored
    assert torch.equal(torch.random.get_rng_state(), state)  # caller's RNG untouched
    assert det == evaluate(policy, env, episodes=2, seed=0)
    assert sampled == evaluate(policy, env, episodes=2, seed=0, deterministic=False)
    assert sampled.episode_paper_mean_reward != det.episode_paper_mean_reward


def test_runs_in_eval_mode_without_grad(env):
    seen = []

    class Probe(torch.nn.Module):
        def forward(self, obs):
            seen.append((self.training, torch.is_grad_enabled()))
            return torch.zeros(obs.shape[:-1], dtype=torch.long)

    module = TensorDictModule(Probe(), in_keys=[("agent", "observation")], out_keys=[("agent", "action")])
    evaluate(module, env, episodes=1)
    assert set(seen) == {(False, False)}
    assert module.training


def test_transformed_env_and_default_env():
    env = TransformedEnv(make_simple_spread_env(n_agents=4, max_cycles=10), StepCounter())
    r = evaluate(NoOpPolicy(), env, episodes=2, seed=0)
    assert r.n_agents == 4 and r.max_cycles == 10 and r.steps_per_episode == 10
    d = evaluate(NoOpPolicy(), episodes=2, seed=0, n_agents=4, max_cycles=10)
    assert d.paper_mean_reward == pytest.approx(r.paper_mean_reward)


def test_result_statistics_and_json(env):
    r = evaluate(NearestLandmarkPolicy(), env, episodes=4, seed=0)
    assert isinstance(r, EvaluationResult)
    x = np.array(r.episode_paper_mean_reward)
    assert r.paper_mean_reward_std == pytest.approx(x.std(ddof=1))
    half = stats.t.ppf(0.975, 3) * x.std(ddof=1) / 2  # the t-interval over 4 episodes
    assert r.paper_mean_reward_ci95 == pytest.approx((x.mean() - half, x.mean() + half))
    d = json.loads(json.dumps(r.to_dict()))
    assert d["paper_mean_reward"] == r.paper_mean_reward and len(d["episode_paper_mean_reward"]) == 4
    one = evaluate(NoOpPolicy(), env, episodes=1)
    assert one.paper_mean_reward_std == 0.0


def test_world_metrics():
    agents = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 1.0]])
    landmarks = np.array([[0.0, 0.05], [2.0, 1.0], [1.0, 1.0]])
    m = world_metrics(agents, landmarks, np.full(3, 0.15))
    assert float(m["D"]) == pytest.approx(0.05 + 1.0 + 0.0)
    assert m["C"].tolist() == [1, 1, 0] and int(m["pairs"]) == 1
    assert m["covered"].tolist() == [True, False, True]
    assert m["paper"].tolist() == pytest.approx([-3.05, -3.05, -2.05])


def test_bad_inputs(env):
    with pytest.raises(TypeError, match="callable"):
        evaluate(3, env)
    with pytest.raises(ValueError, match="episodes"):
        evaluate(NoOpPolicy(), env, episodes=0)
    with pytest.raises(ValueError, match="episodes"):
        evaluate(NoOpPolicy(), env, episodes=2.0)
    with pytest.raises(TypeError, match="seed"):
        evaluate(NoOpPolicy(), env, seed=None)
    with pytest.raises(TypeError, match="deterministic"):
        evaluate(NoOpPolicy(), env, deterministic="yes")
    with pytest.raises(TypeError, match="env"):
        evaluate(NoOpPolicy(), env="simple_spread")
    with pytest.raises(ValueError, match="n_agents"):
        evaluate(NoOpPolicy(), env, n_agents=4)
    with pytest.raises(ValueError, match="max_cycles"):
        evaluate(NoOpPolicy(), env, max_cycles=10)
    with pytest.raises(ValueError, match="expects"):
        evaluate(NoOpPolicy(group="agents"), env, episodes=1)
    with pytest.raises(ValueError, match="did not write"):
        evaluate(lambda td: td, env, episodes=1)
    with pytest.raises(ValueError, match="coverage_radius"):
        evaluate(NoOpPolicy(), env, coverage_radius=0)
