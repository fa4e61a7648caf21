"""Rule-based policies: steering on mpe2 physics, target choice, batching, assignment, mixing."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_actor_attn.envs import ObservationLayout, make_simple_spread_env
from torchrl_actor_attn.modules.actor import make_policy
from torchrl_actor_attn.modules.scripted import (
    AssignmentPolicy,
    NearestLandmarkPolicy,
    NoOpPolicy,
    RandomPolicy,
    TargetAgentPolicy,
    steer,
)
from torchrl_actor_attn.modules.scripted import _assign as assign

KEY = ("agent", "action")


def _td(obs: torch.Tensor) -> TensorDict:
    return TensorDict({("agent", "observation"): obs}, obs.shape[:-2])


def _random_obs(batch=(), n_agents=3, scale=1.0):
    """Observations in the simple_spread layout with consistent world positions."""
    g = torch.Generator().manual_seed(1)
    agents = (torch.rand(*batch, n_agents, 2, generator=g) * 2 - 1) * scale
    landmarks = (torch.rand(*batch, n_agents, 2, generator=g) * 2 - 1) * scale
    vel = torch.randn(*batch, n_agents, 2, generator=g) * 0.3
    layout = ObservationLayout(n_agents)
    obs = torch.zeros(*batch, n_agents, layout.obs_dim)
    obs[..., layout.velocity] = vel
    obs[..., layout.position] = agents
    obs[..., layout.landmarks] = (landmarks.unsqueeze(-3) - agents.unsqueeze(-2)).flatten(-2)
    others = torch.stack(
        [torch.cat([agents[..., :i, :], agents[..., i + 1 :, :]], -2) - agents[..., i : i + 1, :]
         for i in range(n_agents)], -3)
    obs[..., layout.other_agents] = others.flatten(-2)
    return obs, agents, landmarks, vel


def _simulate(p, v, target, steps=25, **kw):
    """Point-mass mpe2 physics (no collisions); returns distances to the target per step."""
    dirs = torch.tensor([[0.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0]])
    dists = []
    for _ in range(steps):
        a = steer(target - p, v, **kw)
        p = p + 0.1 * v
        v = 0.75 * v + 0.5 * dirs[a]
        dists.append((target - p).norm(dim=-1))
    return torch.stack(dists)


class TestSteer:
    def test_directions_from_rest(self):
        targets = torch.tensor([[0.0, 0.0], [-1.0, 0.1], [1.0, -0.1], [0.1, -1.0], [-0.1, 1.0]])
        for braking in (True, False):
            assert steer(targets, torch.zeros(5, 2), braking=braking).tolist() == [0, 1, 2, 3, 4]

    def test_brakes_before_target(self):
        # target 0.1 ahead, moving at 1.0 toward it: coasting overshoots, so thrust backwards
        assert steer(torch.tensor([0.1, 0.0]), torch.tensor([1.0, 0.0])).item() == 1
        # the naive rule keeps thrusting
        assert steer(torch.tensor([0.1, 0.0]), torch.tensor([1.0, 0.0]), braking=False).item() == 2

    def test_lookahead_beats_naive_on_mpe2_physics(self):
        g = torch.Generator().manual_seed(0)
        p = torch.rand(2000, 2, generator=g) * 2 - 1
        t = torch.rand(2000, 2, generator=g) * 2 - 1
        look = _simulate(p, torch.zeros_like(p), t)
        naive = _simulate(p, torch.zeros_like(p), t, braking=False)
        assert look.mean() < 0.31 and naive.mean() > 0.4
        assert look[-1].mean() < 0.03 < 0.15 < naive[-1].mean()  # settles vs. oscillates

    def test_naive_tolerance(self):
        t = torch.tensor([[0.04, 0.0], [0.06, 0.0]])
        assert steer(t, torch.zeros(2, 2), braking=False, tolerance=0.05).tolist() == [0, 2]

    def test_bad_shapes(self):
        with pytest.raises(ValueError, match="shape"):
            steer(torch.zeros(3, 2), torch.zeros(2, 2))
        with pytest.raises(ValueError, match="shape"):
            steer(torch.zeros(3), torch.zeros(3))


class TestRandomAndNoOp:
    def test_random_range_shape_and_seed(self):
        obs = torch.zeros(2, 500, 3, 18)
        a = RandomPolicy(seed=3)(_td(obs))[KEY]
        assert a.shape == (2, 500, 3) and a.dtype == torch.long
        assert a.min() == 0 and a.max() == 4
        counts = torch.bincount(a.flatten(), minlength=5).float() / a.numel()
        assert torch.allclose(counts, torch.full((5,), 0.2), atol=0.02)
        assert torch.equal(a, RandomPolicy(seed=3)(_td(obs))[KEY])
        assert not torch.equal(a, RandomPolicy(seed=4)(_td(obs))[KEY])
        gen = torch.Generator().manual_seed(3)
        assert torch.equal(a, RandomPolicy(generator=gen)(_td(obs))[KEY])

    def test_noop(self):
        a = NoOpPolicy()(_td(torch.randn(4, 5, 30)))[KEY]
        assert a.shape == (4, 5) and not a.any()

    def test_bad_arguments(self):
        with pytest.raises(TypeError, match="group"):
            NoOpPolicy(group="")
        with pytest.raises(ValueError, match="n_actions"):
            RandomPolicy(n_actions=0)
        with pytest.raises(TypeError, match="generator"):
            RandomPolicy(generator=3)
        with pytest.raises(TypeError, match="seed"):
            RandomPolicy(seed="0")

    def test_custom_keys(self):
        td = TensorDict({("team", "obs"): torch.zeros(3, 18)}, [])
        out = NoOpPolicy(in_key=("team", "obs"), out_key=("team", "act"))(td)
        assert out["team", "act"].tolist() == [0, 0, 0]


class TestNearestLandmark:
    @pytest.mark.parametrize("n_agents", [2, 3, 5])
    def test_targets_nearest_landmark(self, n_agents):
        obs, agents, landmarks, vel = _random_obs((64,), n_agents)
        actions = NearestLandmarkPolicy()(_td(obs))[KEY]
        rel = landmarks.unsqueeze(-3) - agents.unsqueeze(-2)  # [B, N, L, 2]
        nearest = rel.norm(dim=-1).argmin(-1)
        target = rel.gather(-2, nearest[..., None, None].expand(-1, -1, 1, 2)).squeeze(-2)
        assert torch.equal(actions, steer(target, vel))

    def test_any_batch_shape_matches_unbatched(self):
        obs, *_ = _random_obs((2, 3), 4)
        policy = NearestLandmarkPolicy()
        batched = policy(_td(obs))[KEY]
        assert batched.shape == (2, 3, 4)  # [*B, N]
        assert torch.equal(batched[1, 2], policy(_td(obs[1, 2]))[KEY])

    def test_decentralised(self):
        obs, *_ = _random_obs((256,), 3)
        policy = NearestLandmarkPolicy()
        before = policy(_td(obs))[KEY]
        obs2 = obs.clone()
        obs2[:, 0] = torch.randn_like(obs2[:, 0])
        after = policy(_td(obs2))[KEY]
        assert (after[:, 0] != before[:, 0]).any()
        assert torch.equal(after[:, 1:], before[:, 1:])

    def test_layout_argument_and_inference_error(self):
        obs, *_ = _random_obs((8,), 3)
        layout = ObservationLayout(3)
        assert torch.equal(
            NearestLandmarkPolicy(layout=layout)(_td(obs))[KEY], NearestLandmarkPolicy()(_td(obs))[KEY]
        )
        with pytest.raises(ValueError, match="layout"):
            NearestLandmarkPolicy()(_td(torch.zeros(3, 17)))
        with pytest.raises(TypeError, match="slice"):
            NearestLandmarkPolicy(layout=object())

    def test_bad_inputs(self):
        with pytest.raises(TypeError, match="floating"):
            NearestLandmarkPolicy()(_td(torch.zeros(3, 18, dtype=torch.long)))
        with pytest.raises(TypeError, match="braking"):
            NearestLandmarkPolicy(braking=1)
        with pytest.raises(ValueError, match="damping"):
            NearestLandmarkPolicy(damping=1.0)
        with pytest.raises(ValueError, match="dt"):
            NearestLandmarkPolicy(dt=0)
        with pytest.raises(ValueError, match="tolerance"):
            NearestLandmarkPolicy(tolerance=-1)

    def test_reaches_landmarks_in_env(self):
        env = make_simple_spread_env(n_agents=2, seed=0)
        td = env.set_state([[-0.8, -0.8], [0.8, 0.8]], [[0.2, -0.7], [0.1, 0.9]])
        policy = NearestLandmarkPolicy()
        for _ in range(25):
            td = env.step(policy(td))["next"]
        world = env.world
        for agent, landmark in zip(world.agents, world.landmarks):
            assert np.linalg.norm(agent.state.p_pos - landmark.state.p_pos) < 0.05


class TestAssignment:
    @pytest.mark.parametrize("n", [1, 2, 3, 5, 6])
    def test_brute_force_is_optimal(self, n):
        from scipy.optimize import linear_sum_assignment

        cost = torch.rand(40, n, n, generator=torch.Generator().manual_seed(n))
        cols = assign(cost, brute_force_max=8)
        assert cols.shape == (40, n)
        for c, col in zip(cost, cols):
            assert sorted(col.tolist()) == list(range(n))
            best = c.numpy()[linear_sum_assignment(c.numpy())].sum()
            assert c[torch.arange(n), col].sum().item() == pytest.approx(best, abs=1e-5)

    def test_scipy_path_matches_brute_force(self):
        cost = torch.rand(2, 3, 4, 4, generator=torch.Generator().manual_seed(0))
        assert torch.equal(assign(cost, brute_force_max=8), assign(cost, brute_force_max=1))

    def test_resolves_conflict_nearest_does_not(self):
        # landmark 0 is nearest to both agents (0.5 and 0.3 away); the min-total-distance
        # assignment (0.5 + 1.2 < 2.0 + 0.3) sends agent 1 on to landmark 1 instead
        obs = torch.zeros(2, 12)
        obs[0, 4:8] = torch.tensor([0.5, 0.0, 2.0, 0.0])
        obs[1, 4:8] = torch.tensor([-0.3, 0.0, 1.2, 0.0])
        assert NearestLandmarkPolicy()(_td(obs))[KEY].tolist() == [2, 1]
        assert AssignmentPolicy()(_td(obs))[KEY].tolist() == [2, 2]

    def test_centralised_and_batched(self):
        obs, agents, landmarks, vel = _random_obs((128,), 3)
        policy = AssignmentPolicy()
        actions = policy(_td(obs))[KEY]
        # reference: brute force over permutations per element, then steer
        rel = landmarks.unsqueeze(-3) - agents.unsqueeze(-2)
        dist = rel.norm(dim=-1)
        for b in range(128):
            perm = min(itertools.permutations(range(3)), key=lambda p: sum(dist[b, i, p[i]] for i in range(3)))
            target = rel[b, torch.arange(3), torch.tensor(perm)]
            assert torch.equal(actions[b], steer(target, vel[b]))
        # moving agent 0 can change another agent's action (it reads every agent's observation)
        obs2 = obs.clone()
        obs2[:, 0, 4:10] = obs2[:, 0, 4:10].roll(2, dims=-1)
        assert (policy(_td(obs2))[KEY][:, 1:] != actions[:, 1:]).any()

    def test_unequal_counts_raise(self):
        obs = torch.zeros(2, 14)  # 2 agents, 3 landmarks
        with pytest.raises(ValueError, match="as many landmarks"):
            AssignmentPolicy()(_td(obs))
        assert NearestLandmarkPolicy()(_td(obs))[KEY].shape == (2,)
        with pytest.raises(ValueError, match="brute_force_max"):
            AssignmentPolicy(brute_force_max=0)


class TestTargetAgentPolicy:
    def test_mixes_learned_and_rule_actions(self):
        env = make_simple_spread_env(seed=0)
        learned = make_policy(env, "ac-head", hidden=16)
        rule = NearestLandmarkPolicy()
        td = env.reset(seed=3)
        for target in range(3):
            mixed = TargetAgentPolicy(learned, rule, target)
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                out = mixed(td.clone())
            action = out[KEY]
            logits = out["agent", "logits"]
            expected = rule(td.clone())[KEY].clone()
            expected[target] = logits[target].argmax()
            assert torch.equal(action, expected)
            assert torch.equal(out["agent", "learned_action"], logits.argmax(-1))
            assert out["agent", "actor_attention"].shape == (3, 3)

    def test_batched(self):
        obs, *_ = _random_obs((5, 2), 3)
        out = TargetAgentPolicy(NoOpPolicy(), NearestLandmarkPolicy(), 2)(_td(obs))
        rule = NearestLandmarkPolicy()(_td(obs))[KEY]
        assert torch.equal(out[KEY][..., :2], rule[..., :2]) and not out[KEY][..., 2].any()

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="target_agent"):
            TargetAgentPolicy(NoOpPolicy(), NoOpPolicy(), -1)
        with pytest.raises(ValueError, match="target_agent"):
            TargetAgentPolicy(NoOpPolicy(), NoOpPolicy(), True)
        with pytest.raises(TypeError, match="learned_policy"):
            TargetAgentPolicy(3, NoOpPolicy(), 0)
        with pytest.raises(ValueError, match="does not write"):
            TargetAgentPolicy(NoOpPolicy(group="team"), NoOpPolicy(), 0)
        with pytest.raises(ValueError, match="out of range"):
            TargetAgentPolicy(NoOpPolicy(), NoOpPolicy(), 3)(_td(torch.zeros(3, 18)))
