"""Tests of torchrl_actor_attn.envs: specs, layout against the world state, lean == stock."""

from __future__ import annotations

import dataclasses
import functools
import pickle

import numpy as np
import pytest
import torch
from _helpers import assert_identical, replay_policy, stock_env
from mpe2 import simple_spread_v3
from pettingzoo.test import parallel_api_test
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import PettingZooWrapper
from torchrl.envs.utils import check_env_specs

from torchrl_actor_attn.envs import ObservationLayout, SimpleSpreadEnv, make_simple_spread_env

torch.set_num_threads(1)


# ---------------------------------------------------------------------------------- helpers


def world_state(env) -> dict:
    world = env._env.unwrapped.world  # works for the stock wrapper and SimpleSpreadEnv
    return {
        "agent_pos": np.array([a.state.p_pos for a in world.agents]),
        "agent_vel": np.array([a.state.p_vel for a in world.agents]),
        "landmark_pos": np.array([lm.state.p_pos for lm in world.landmarks]),
    }


# ---------------------------------------------------------------------------------- layout
def test_layout_n3_matches_design():
    layout = ObservationLayout(3)
    assert (layout.n_agents, layout.n_landmarks, layout.obs_dim) == (3, 3, 18)
    assert layout.velocity == slice(0, 2)
    assert layout.position == slice(2, 4)
    assert layout.landmarks == slice(4, 10)
    assert layout.other_agents == slice(10, 14)
    assert layout.communication == slice(14, 18)
    assert [layout.other_agent_index(i) for i in range(3)] == [[1, 2], [0, 2], [0, 1]]
    assert layout.other_agent_slice(1, 2) == slice(12, 14)
    with pytest.raises(dataclasses.FrozenInstanceError):
        layout.n_agents = 4


@pytest.mark.parametrize("n", [2, 5, 10])
def test_layout_tiles_observation(n):
    layout = ObservationLayout(n)
    parts = [layout.velocity, layout.position, layout.landmarks, layout.other_agents]
    parts.append(layout.communication)
    assert parts[0].start == 0 and parts[-1].stop == layout.obs_dim == 6 * n
    assert all(p.stop == q.start for p, q in zip(parts, parts[1:]))
    split = layout.split(torch.zeros(4, n, layout.obs_dim))
    assert split["landmarks"].shape == (4, n, n, 2)
    assert split["other_agents"].shape == (4, n, n - 1, 2)
    assert split["communication"].shape == (4, n, n - 1, 2)


def test_layout_bad_arguments():
    with pytest.raises(ValueError, match="n_agents"):
        ObservationLayout(0)
    with pytest.raises(ValueError, match="n_agents"):
        ObservationLayout(2.5)
    layout = ObservationLayout(3)
    with pytest.raises(ValueError, match="agent"):
        layout.other_agent_index(3)
    with pytest.raises(ValueError, match="itself"):
        layout.other_agent_slice(1, 1)
    with pytest.raises(ValueError, match="obs_dim"):
        layout.split(torch.zeros(3, 17))


@pytest.mark.parametrize("lean", [False, True])
@pytest.mark.parametrize("n", [2, 3, 6])
def test_layout_against_world_state(n, lean):
    """Every block of every agent's observation equals what the world state says it should."""
    env = make_simple_spread_env(n_agents=n, seed=n, lean=lean)
    td = env.reset()
    torch.manual_seed(0)
    for _ in range(3):  # move so that velocities are non-zero
        td = env.step(env.rand_action(td))["next"]
    obs = td[env.group, "observation"].numpy()
    state = world_state(env)
    pos, vel, lm = state["agent_pos"], state["agent_vel"], state["landmark_pos"]
    layout = env.observation_layout
    assert layout.obs_dim == obs.shape[-1]
    f32 = np.float32
    for i in range(n):
        np.testing.assert_array_equal(obs[i, layout.velocity], vel[i].astype(f32))
        np.testing.assert_array_equal(obs[i, layout.position], pos[i].astype(f32))
        for k in range(n):
            np.testing.assert_array_equal(
                obs[i, layout.landmark_slice(k)], (lm[k] - pos[i]).astype(f32)
            )
        for j in layout.other_agent_index(i):
            np.testing.assert_array_equal(
                obs[i, layout.other_agent_slice(i, j)], (pos[j] - pos[i]).astype(f32)
            )
        np.testing.assert_array_equal(obs[i, layout.communication], 0.0)
    assert np.abs(vel).sum() > 0


# ---------------------------------------------------------------------------------- specs / API
@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_check_env_specs(n):
    env = make_simple_spread_env(n_agents=n, seed=0)
    assert env.lean
    check_env_specs(env)


def test_check_env_specs_stock_path():
    env = make_simple_spread_env(n_agents=3, seed=0, lean=False)
    assert not env.lean
    check_env_specs(env)


def test_pettingzoo_parallel_api():
    env = make_simple_spread_env(n_agents=3, seed=0)
    parallel_api_test(env.pettingzoo_env, num_cycles=60)


def test_properties():
    env = make_simple_spread_env(n_agents=4, seed=0)
    assert isinstance(env, SimpleSpreadEnv) and isinstance(env, PettingZooWrapper)
    assert env.group == "agent" and list(env.group_map) == ["agent"]
    assert env.n_agents == 4 and env.agent_names == [f"agent_{i}" for i in range(4)]
    assert env.n_actions == 5 == env.full_action_spec["agent", "action"].space.n
    assert env.observation_layout == ObservationLayout(4)
    assert env.observation_spec["agent", "observation"].shape == (4, 24)
    assert env.world is env.pettingzoo_env.unwrapped.world
    assert [a.name for a in env.world.agents] == env.agent_names
    assert len(env.world.landmarks) == 4


# ---------------------------------------------------------------------------------- lean == stock
@pytest.mark.parametrize("n, device", [(2, "cpu"), (3, "cpu"), (3, None), (10, "cpu")])
def test_lean_rollout_identical_to_stock(n, device):
    """Seeded episode with pre-drawn actions, through two auto-resets (max_cycles=10)."""
    steps, seed = 25, 7
    actions = torch.randint(0, 5, (steps, n), generator=torch.Generator().manual_seed(n))
    lean = make_simple_spread_env(n_agents=n, max_cycles=10, seed=seed, device=device)
    stock = stock_env(n, 10, seed, device=device)
    assert lean.lean
    a = lean.rollout(steps, replay_policy(actions), break_when_any_done=False)
    b = stock.rollout(steps, replay_policy(actions), break_when_any_done=False)
    assert a["next", "truncated"].sum() == 2  # the run did cross episode ends
    assert_identical(a, b)
    for key, value in world_state(lean).items():
        np.testing.assert_array_equal(value, world_state(stock)[key], err_msg=key)
    # The first reset of each is identical too (structure and values).
    lean.set_seed(seed + 1)
    stock.set_seed(seed + 1)
    assert_identical(lean.reset(), stock.reset())


def test_lean_keeps_pettingzoo_state_in_sync():
    """Step by step, the wrapped PettingZoo env's bookkeeping matches the stock path's."""
    n, seed = 3, 3
    lean = make_simple_spread_env(n_agents=n, max_cycles=4, seed=seed)
    stock = stock_env(n, 4, seed)
    actions = torch.randint(0, 5, (10, n), generator=torch.Generator().manual_seed(1))
    td_l, td_s = lean.reset(), stock.reset()
    for action in actions:
        td_l.set(("agent", "action"), action.clone())
        td_s.set(("agent", "action"), action.clone())
        out_l, td_l = lean.step_and_maybe_reset(td_l)
        out_s, td_s = stock.step_and_maybe_reset(td_s)
        assert_identical(out_l, out_s)
        assert_identical(td_l, td_s)
        pz_l, pz_s = lean.pettingzoo_env, stock._env
        assert pz_l.agents == pz_s.agents
        raw_l, raw_s = pz_l.unwrapped, pz_s.unwrapped
        assert raw_l.steps == raw_s.steps
        assert raw_l.agent_selection == raw_s.agent_selection
        assert raw_l.rewards == raw_s.rewards
        assert raw_l._cumulative_rewards == raw_s._cumulative_rewards
        assert raw_l.truncations == raw_s.truncations
        for key, value in world_state(lean).items():
            np.testing.assert_array_equal(value, world_state(stock)[key], err_msg=key)


def test_termination_path_identical():
    """terminate_on_success: agents placed on the landmarks terminate at once, lean == stock."""
    landmarks = [[0.5, 0.5], [-0.5, 0.5], [0.0, -0.5]]
    outs = []
    for lean in (True, False):
        env = make_simple_spread_env(seed=0, lean=lean, terminate_on_success=True)
        td = env.set_state(landmarks, landmarks)
        td.set(("agent", "action"), torch.zeros(3, dtype=torch.int64))
        outs.append(env.step(td))
        assert env.pettingzoo_env.agents == []
    assert_identical(*outs)
    assert outs[0]["next", "terminated"].item() and not outs[0]["next", "truncated"].item()
    assert outs[0]["next", "agent", "terminated"].all()


@pytest.mark.parametrize("kwargs", [{"use_mask": True}, {"return_state": True}, {"lean": False}])
def test_stock_code_path_where_lean_does_not_apply(kwargs):
    """Options the lean step does not implement fall back to the stock wrapper's code."""
    env = SimpleSpreadEnv(simple_spread_v3.parallel_env(N=3), seed=0, **kwargs)
    assert not env.lean
    check_env_specs(env)
    assert env.rollout(30, break_when_any_done=False)["next", "agent", "reward"].shape == (30, 3, 1)


def test_rand_action_identical_to_stock():
    lean, stock = make_simple_spread_env(seed=0), stock_env(3, 25, 0)
    torch.manual_seed(5)
    a = lean.rand_action(lean.reset())
    b_none = lean.rand_action()
    torch.manual_seed(5)
    b = stock.rand_action(stock.reset())
    s_none = stock.rand_action()
    assert_identical(a, b)
    assert_identical(b_none, s_none)


def test_collector_identical_to_stock():
    """A deterministic policy through torchrl's Collector gives the same batch with both envs."""

    class Greedy(torch.nn.Module):  # a fixed linear map of the observation, arg-max
        def __init__(self):
            super().__init__()
            self.register_buffer(
                "w", torch.randn(18, 5, generator=torch.Generator().manual_seed(0))
            )

        def forward(self, obs):
            return (obs @ self.w).argmax(-1)

    batches = []
    for env in (make_simple_spread_env(seed=2, max_cycles=10), stock_env(3, 10, 2)):
        policy = TensorDictModule(
            Greedy(), in_keys=[("agent", "observation")], out_keys=[("agent", "action")]
        )
        collector = Collector(env, policy, frames_per_batch=30, total_frames=30, device="cpu")
        batches.append(next(iter(collector)))
        collector.shutdown()
    assert batches[0]["next", "done"].sum() == 3
    assert_identical(*batches)


# ---------------------------------------------------------------------------------- set_state
@pytest.mark.parametrize("lean", [True, False])
def test_set_state_recomputes_observations(lean):
    env = make_simple_spread_env(n_agents=3, seed=0, lean=lean)
    agent_pos = np.array([[0.1, 0.2], [-0.3, 0.4], [0.5, -0.6]])
    landmark_pos = np.array([[0.0, 0.9], [-0.8, 0.0], [0.7, 0.7]])
    agent_vel = np.array([[0.01, 0.0], [0.0, -0.02], [0.03, 0.04]])
    td = env.set_state(agent_pos, landmark_pos, agent_vel)
    assert not td["done"].any() and not td["agent", "done"].any()
    obs = td["agent", "observation"].numpy()
    layout = env.observation_layout
    # What mpe2 itself observes from the placed world, and what the positions imply.
    raw = env.pettingzoo_env.unwrapped
    np.testing.assert_array_equal(obs, np.stack([raw.observe(a) for a in env.agent_names]))
    np.testing.assert_array_equal(obs[:, layout.position], agent_pos.astype(np.float32))
    np.testing.assert_array_equal(obs[:, layout.velocity], agent_vel.astype(np.float32))
    np.testing.assert_array_equal(
        obs[2, layout.landmarks].reshape(3, 2), (landmark_pos - agent_pos[2]).astype(np.float32)
    )
    np.testing.assert_array_equal(world_state(env)["landmark_pos"], landmark_pos)
    # A fresh episode starts from the placed scene: it runs max_cycles steps from here.
    policy = replay_policy(torch.zeros(25, 3, dtype=torch.int64))
    rollout = env.rollout(25, policy, auto_reset=False, tensordict=td)
    assert rollout.shape == (25,) and rollout["next", "truncated"][-1].item()
    assert not rollout["next", "truncated"][:-1].any()
    np.testing.assert_array_equal(rollout["agent", "observation"][0].numpy(), obs)


def test_set_state_lean_equals_stock_and_keeps_episode():
    act = torch.tensor([2, 3])
    outs = []
    for lean in (True, False):
        env = make_simple_spread_env(n_agents=2, seed=1, max_cycles=5, lean=lean)
        td = env.reset()
        for _ in range(3):
            td = env.step(td.set(("agent", "action"), act))["next"]
        placed = env.set_state([[0.0, 0.0], [0.2, 0.1]], [[0.5, 0.5], [-0.5, 0.5]], reset=False)
        first = env.step(placed.clone().set(("agent", "action"), act))["next"]
        second = env.step(first.clone().set(("agent", "action"), act))["next"]
        # reset=False kept the step counter: steps 4 and 5 of a 5-step episode.
        assert not first["truncated"].item() and second["truncated"].item()
        outs.append((placed, first, second))
    for a, b in zip(*outs):
        assert_identical(a, b)


def test_set_state_bad_arguments():
    env = make_simple_spread_env(n_agents=3, seed=0)
    good = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]])
    with pytest.raises(ValueError, match="agent_pos"):
        env.set_state(np.zeros((2, 2)), good)
    with pytest.raises(ValueError, match="landmark_pos"):
        env.set_state(good, np.zeros((3, 3)))
    with pytest.raises(ValueError, match="finite"):
        env.set_state(good, np.full((3, 2), np.inf))
    with pytest.raises(ValueError, match="finite"):
        env.set_state([[0.0, np.nan], [0, 0], [0, 0]], good)
    with pytest.raises(ValueError, match="agent_vel"):
        env.set_state(good, good, agent_vel=np.zeros(3))
    with pytest.raises(TypeError, match="agent_pos"):
        env.set_state("abc", good)
    td = env.set_state(good, good, reset=False)  # a running episode is fine
    while not td["done"].item():  # run the episode to its end, without auto-reset
        td = env.step(env.rand_action(td))["next"]
    with pytest.raises(ValueError, match="running episode"):
        env.set_state(good, good, reset=False)
    env.set_state(good, good)  # reset=True starts a new one


# ---------------------------------------------------------------------------------- actions
def test_step_validates_actions():
    env = make_simple_spread_env(seed=0)
    td = env.reset()
    with pytest.raises(ValueError, match="action"):
        env.step(td.clone())
    with pytest.raises(ValueError, match=r"\[0, 5\)"):
        env.step(td.clone().set(("agent", "action"), torch.tensor([0, 5, 1])))
    with pytest.raises(ValueError, match="shape"):
        env.step(td.clone().set(("agent", "action"), torch.zeros(3, 5, dtype=torch.int64)))
    with pytest.raises(TypeError, match="integer"):
        env.step(td.clone().set(("agent", "action"), torch.zeros(3)))
    # A rejected action leaves the env untouched: stepping still works.
    env.step(td.set(("agent", "action"), torch.tensor([0, 4, 1])))


# ---------------------------------------------------------------------------------- factory
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_agents": 1}, "n_agents"),
        ({"n_agents": 11}, "n_agents"),
        ({"n_agents": 3.0}, "n_agents"),
        ({"n_agents": "3"}, "n_agents"),
        ({"n_agents": True}, "n_agents"),
        ({"max_cycles": 0}, "max_cycles"),
        ({"local_ratio": -0.1}, "local_ratio"),
        ({"local_ratio": 1.5}, "local_ratio"),
        ({"local_ratio": "0.5"}, "local_ratio"),
        ({"seed": -1}, "seed"),
        ({"N": 4}, "N"),
        ({"num_agent_neighbors": 1}, "full observability"),
    ],
)
def test_factory_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_simple_spread_env(**kwargs)


def test_wrapper_rejects_other_envs():
    from mpe2 import simple_v3

    with pytest.raises(TypeError, match="simple_spread"):
        SimpleSpreadEnv(simple_v3.parallel_env())
    with pytest.raises(TypeError, match="parallel"):
        SimpleSpreadEnv(simple_spread_v3.env(), use_mask=True)
    with pytest.raises(ValueError, match="discrete"):
        SimpleSpreadEnv(simple_spread_v3.parallel_env(continuous_actions=True))


def test_factory_arguments_reach_mpe2():
    env = make_simple_spread_env(n_agents=5, max_cycles=7, local_ratio=0.25, seed=3)
    raw = env.pettingzoo_env.unwrapped
    assert (raw.max_cycles, raw.local_ratio, raw.continuous_actions) == (7, 0.25, False)
    assert env.rollout(20, break_when_any_done=True).shape == (7,)
    # Same seed, same first observation.
    obs = [make_simple_spread_env(seed=11).reset()["agent", "observation"] for _ in range(2)]
    assert torch.equal(*obs)
    assert not torch.equal(obs[0], make_simple_spread_env(seed=12).reset()["agent", "observation"])


def test_factory_picklable():
    factory = pickle.loads(
        pickle.dumps(functools.partial(make_simple_spread_env, n_agents=2, seed=0))
    )
    env = factory()
    assert env.n_agents == 2 and env.rollout(3).shape == (3,)


def test_render_rgb():
    env = make_simple_spread_env(render=True, seed=0)
    frame = env.render_rgb()
    assert frame.shape == (700, 700, 3) and frame.dtype == np.uint8
    assert frame.min() < 255  # something is drawn on the white background
    with pytest.raises(RuntimeError, match="render=True"):
        make_simple_spread_env(seed=0).render_rgb()


class _NoOp(torch.nn.Module):  # module level: spawned collector workers unpickle it
    def forward(self, obs):
        return torch.zeros(obs.shape[:-1], dtype=torch.int64)


@pytest.mark.slow
def test_multiprocess_collector_with_factory():
    from torchrl.collectors import MultiSyncCollector

    policy = TensorDictModule(
        _NoOp(), in_keys=[("agent", "observation")], out_keys=[("agent", "action")]
    )
    factory = functools.partial(make_simple_spread_env, n_agents=3, seed=0)
    collector = MultiSyncCollector([factory], policy, frames_per_batch=50, total_frames=100)
    try:
        shapes = [batch["next", "agent", "reward"].shape for batch in collector]
    finally:
        collector.shutdown()
    assert shapes == [torch.Size([1, 50, 3, 1])] * 2


# ---------------------------------------------------------------------------------- upstream fact
def test_pettingzoo_env_task_lookup_still_fails():
    """docs/environment.md, "why PettingZooWrapper": torchrl's PettingZooEnv cannot find mpe2's simple_spread.

    torchrl 0.14's lookup falls back to importing ``pettingzoo.mpe``, whose stub raises a plain
    ImportError that the fallback (catching ModuleNotFoundError only) lets through; with every
    PettingZoo extra installed the registry loads without MPE (RuntimeError). When this test
    fails, the lookup works upstream: revisit docs/environment.md and envs/simple_spread.py.
    """
    import warnings

    from torchrl.envs import PettingZooEnv

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # torchrl warns about the failed registry import
        try:
            env = PettingZooEnv(task="simple_spread_v3", parallel=True)
        except ImportError as err:
            assert type(err) is ImportError, f"expected a plain ImportError, got {type(err).__name__}: {err}"
            assert "MPE2" in str(err), str(err)
            return
        except RuntimeError as err:
            assert "not in available environments" in str(err), str(err)
            return
    env.close()
    pytest.fail(
        'PettingZooEnv(task="simple_spread_v3") works now: torchrl fixed its MPE task lookup '
        "upstream. Update the manual's page docs/environment.md ('why PettingZooWrapper, not PettingZooEnv') and the "
        "docstring of torchrl_actor_attn/envs/simple_spread.py (and consider the stock path)."
    )
