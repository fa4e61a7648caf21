"""Tests of BatchedSimpleSpreadEnv (make_simple_spread_env(num_envs=E)): specs, sub-env k == stock
PettingZooWrapper seeded with seed + k, partial resets, the Collector, bad arguments."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _helpers import assert_identical, replay_policy, stock_env
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs.utils import check_env_specs, step_mdp

from torchrl_actor_attn.envs import BatchedSimpleSpreadEnv, SimpleSpreadEnv, make_simple_spread_env

torch.set_num_threads(1)




def draw_actions(steps: int, *shape: int, seed: int = 0) -> torch.Tensor:
    return torch.randint(0, 5, (steps, *shape), generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("n, num_envs", [(3, 1), (3, 4), (5, 2)])
def test_check_env_specs(n, num_envs):
    env = make_simple_spread_env(n_agents=n, num_envs=num_envs, seed=0)
    assert isinstance(env, BatchedSimpleSpreadEnv)
    assert env.batch_size == torch.Size([num_envs]) and env.num_envs == num_envs
    assert (env.group, env.n_agents, env.n_actions) == ("agent", n, 5)
    assert env.observation_spec["agent", "observation"].shape == (num_envs, n, 6 * n)
    check_env_specs(env)


def test_num_envs_none_is_the_single_env():
    env = make_simple_spread_env(seed=0, num_envs=None)
    assert type(env) is SimpleSpreadEnv and env.batch_size == torch.Size([])


@pytest.mark.parametrize("n", [3, 4])
def test_sub_env_k_identical_to_stock_seeded_seed_plus_k(n):
    """A seeded rollout with pre-drawn actions through two auto-resets (max_cycles=10)."""
    steps, seed, num_envs = 25, 11, 3
    actions = draw_actions(steps, num_envs, n, seed=n)
    env = make_simple_spread_env(n_agents=n, max_cycles=10, seed=seed, num_envs=num_envs)
    batched = env.rollout(steps, replay_policy(actions), break_when_any_done=False)
    assert batched.batch_size == (num_envs, steps)
    assert batched["next", "truncated"].sum() == 2 * num_envs  # crossed episode ends
    for k in range(num_envs):
        stock = stock_env(n, 10, seed + k)
        ref = stock.rollout(steps, replay_policy(actions[:, k]), break_when_any_done=False)
        assert_identical(batched[k], ref)
        world = env.envs[k].world
        ref_world = stock._env.unwrapped.world
        for a, b in zip(world.agents + world.landmarks, ref_world.agents + ref_world.landmarks):
            np.testing.assert_array_equal(a.state.p_pos, b.state.p_pos)
    # The sub-envs really differ (different seeds).
    assert not torch.equal(
        batched[0, 0]["agent", "observation"], batched[1, 0]["agent", "observation"]
    )


def test_partial_reset_and_desynchronised_auto_resets():
    """Reset only sub-env 1 mid-episode, then step through each sub-env's own episode end."""
    n, seed, num_envs, max_cycles = 3, 5, 3, 6
    env = make_simple_spread_env(n_agents=n, max_cycles=max_cycles, seed=seed, num_envs=num_envs)
    stocks = [stock_env(n, max_cycles, seed + k) for k in range(num_envs)]
    actions = draw_actions(20, num_envs, n, seed=1)

    td = env.reset()
    refs = [s.reset() for s in stocks]
    for k in range(num_envs):
        assert_identical(td[k], refs[k])
    for t in range(2):
        td["agent", "action"] = actions[t]
        td = step_mdp(env.step(td))
        for k in range(num_envs):
            refs[k]["agent", "action"] = actions[t, k]
            refs[k] = step_mdp(stocks[k].step(refs[k]))
    before = td.apply(torch.clone)  # (TensorDict.clone turns -0.0 into 0.0)
    td["_reset"] = torch.tensor([[False], [True], [False]])
    out = env.reset(td)
    assert "_reset" not in out.keys()
    # Only sub-env 1 started a new episode; the others keep their entries and their step count.
    assert [e.pettingzoo_env.unwrapped.steps for e in env.envs] == [2, 0, 2]
    for k in (0, 2):
        assert_identical(out[k], before[k])
    refs[1] = stocks[1].reset()
    assert_identical(out[1].select(*refs[1].keys(True, True)), refs[1])
    assert not torch.equal(out[1]["agent", "observation"], before[1]["agent", "observation"])

    # Now sub-env 1 is 2 steps behind: the auto-resets of step_and_maybe_reset come apart.
    drop = (("agent", "reward"), ("agent", "action"))  # kept by step_mdp (nested) above
    out = out.exclude(*drop)
    refs = [r.exclude(*drop) for r in refs]
    resets_seen = set()
    for t in range(2, 20):
        out["agent", "action"] = actions[t]
        step_td, out = env.step_and_maybe_reset(out)
        done = step_td["next", "done"].view(-1)
        if done.any():
            resets_seen.add(tuple(done.tolist()))
        for k in range(num_envs):
            refs[k]["agent", "action"] = actions[t, k]
            ref_step, refs[k] = stocks[k].step_and_maybe_reset(refs[k])
            assert_identical(step_td[k], ref_step)
            # The carried-over action (an input, overwritten next step) is padded with 0 where
            # TorchRL's partial reset merges a reset sub-env back in; compare the env's outputs.
            assert_identical(
                out[k].exclude(("agent", "action")), refs[k].exclude(("agent", "action"))
            )
    assert (True, False, True) in resets_seen and (False, True, False) in resets_seen


def test_partial_reset_with_group_level_mask():
    env = make_simple_spread_env(num_envs=2, seed=0)
    td = env.reset()
    td["agent", "action"] = torch.ones(2, 3, dtype=torch.int64)
    td = step_mdp(env.step(td))
    mask = torch.zeros(2, 3, 1, dtype=torch.bool)
    mask[0, 1] = True  # any agent of sub-env 0 marks sub-env 0
    td["agent", "_reset"] = mask
    env.reset(td)
    assert [e.pettingzoo_env.unwrapped.steps for e in env.envs] == [0, 1]


def test_collector_identical_to_stock_per_sub_env():
    """A deterministic policy through torchrl's Collector: row k == the stock collector, seed + k."""

    class Greedy(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer(
                "w", torch.randn(18, 5, generator=torch.Generator().manual_seed(0))
            )

        def forward(self, obs):
            return (obs @ self.w).argmax(-1)

    def policy():
        return TensorDictModule(
            Greedy(), in_keys=[("agent", "observation")], out_keys=[("agent", "action")]
        )

    num_envs, steps, seed = 3, 24, 2
    env = make_simple_spread_env(seed=seed, max_cycles=10, num_envs=num_envs)
    collector = Collector(
        env, policy(), frames_per_batch=num_envs * steps, total_frames=-1, device=env.device
    )
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (num_envs, steps)
    assert batch["next", "done"].sum() == 2 * num_envs
    for k in range(num_envs):
        ref_collector = Collector(
            stock_env(3, 10, seed + k),
            policy(),
            frames_per_batch=steps,
            total_frames=-1,
            device="cpu",
        )
        ref = next(iter(ref_collector))
        ref_collector.shutdown()
        assert_identical(batch[k].exclude("collector"), ref.exclude("collector"))


def test_collector_with_actor_attention_policy():
    from torchrl_actor_attn.modules.actor import make_policy

    env = make_simple_spread_env(num_envs=4, seed=0)
    # make_policy reads per-agent sizes from an unbatched env's specs; the policy itself takes
    # any batch shape.
    collector = Collector(
        env,
        make_policy(env.envs[0], "ac-head"),
        frames_per_batch=4 * 30,
        total_frames=-1,
        device=env.device,
    )
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.batch_size == (4, 30)
    assert batch["agent", "action"].shape == (4, 30, 3)
    assert batch["next", "agent", "reward"].shape == (4, 30, 3, 1)
    assert batch["next", "done"].sum() == 4  # every sub-env crossed one episode end
    # The trajectory ids change at the auto-resets, per sub-env.
    assert batch["collector", "traj_ids"].unique().numel() == 8


def test_set_seed_seeds_sub_env_k_with_seed_plus_k():
    env = make_simple_spread_env(num_envs=3)
    env.set_seed(4)
    td = env.reset()
    for k in range(3):
        assert_identical(td[k], make_simple_spread_env(seed=4 + k).reset())


@pytest.mark.parametrize("num_envs", [0, -1, 1.5, "2", True])
def test_bad_num_envs(num_envs):
    with pytest.raises(ValueError, match="num_envs"):
        make_simple_spread_env(num_envs=num_envs)


def test_num_envs_needs_lean_and_no_render():
    with pytest.raises(ValueError, match="lean"):
        make_simple_spread_env(num_envs=2, lean=False)
    with pytest.raises(ValueError, match="render"):
        make_simple_spread_env(num_envs=2, render=True)


def test_constructor_bad_arguments():
    with pytest.raises(ValueError, match="non-empty"):
        BatchedSimpleSpreadEnv([])
    with pytest.raises(TypeError, match="SimpleSpreadEnv"):
        BatchedSimpleSpreadEnv([object()])
    with pytest.raises(ValueError, match="lean"):
        BatchedSimpleSpreadEnv([make_simple_spread_env(lean=False)])
    with pytest.raises(ValueError, match="specs"):
        BatchedSimpleSpreadEnv(
            [make_simple_spread_env(n_agents=3), make_simple_spread_env(n_agents=4)]
        )


def test_step_validates_actions():
    env = make_simple_spread_env(num_envs=2, seed=0)
    td = env.reset()
    bad = {
        "shape": (torch.zeros(3, dtype=torch.int64), ValueError),
        "range": (torch.full((2, 3), 5, dtype=torch.int64), ValueError),
        "dtype": (torch.zeros(2, 3), TypeError),
    }
    for action, err in bad.values():
        with pytest.raises(err):
            env._step(TensorDict({"agent": {"action": action}}, batch_size=[]))
    td["agent", "action"] = torch.full((2, 3), -1, dtype=torch.int64)
    with pytest.raises(ValueError, match="in \\[0, 5\\)"):
        env.step(td)


def test_serial_env_of_lean_envs_matches_the_batched_env():
    """bench_collection's SerialEnv contender plays the same episodes as the batched env."""
    import functools

    from torchrl.envs import SerialEnv

    n, num_envs, steps = 3, 2, 30  # past the 25-step truncation: auto-reset included
    serial = SerialEnv(
        num_envs,
        [functools.partial(make_simple_spread_env, n_agents=n, seed=k) for k in range(num_envs)],
    )
    batched = make_simple_spread_env(n_agents=n, num_envs=num_envs, seed=0)
    actions = draw_actions(steps, num_envs, n)
    out = {}
    for name, env in (("serial", serial), ("batched", batched)):
        td = env.rollout(steps, replay_policy(actions), break_when_any_done=False)
        out[name] = td.select(*[k for k in td.keys(True, True) if k[0] in ("agent", "next")])
        env.close()
    keys = [("next", "agent", k) for k in ("observation", "reward", "done", "truncated")]
    keys += [("agent", "observation"), ("next", "done")]
    for key in keys:
        x, y = out["serial"][key], out["batched"][key]
        assert x.shape == y.shape and x.dtype == y.dtype, key
        assert torch.equal(x, y), key
    assert bool(out["batched"]["next", "truncated"][:, 24].all())


def test_single_and_batched_env_reject_bad_actions_alike():
    """One set of action checks (envs/_lean.py): same exception and message shape for both."""
    single = make_simple_spread_env(seed=0)
    batched = make_simple_spread_env(num_envs=2, seed=0)
    cases = {
        "missing": (lambda shape: None, ValueError, "needs an action tensor at \\('agent', 'action'\\)"),
        "shape": (lambda shape: torch.zeros(7, dtype=torch.int64), ValueError,
                  "expected categorical actions of shape \\("),
        "dtype": (lambda shape: torch.zeros(shape), TypeError, "integer indices, got dtype torch.float32"),
        "range": (lambda shape: torch.full(shape, 5), ValueError, "actions must be in \\[0, 5\\), got \\["),
    }
    for env, shape in ((single, (3,)), (batched, (2, 3))):
        env.reset()
        for make, err, match in cases.values():
            action = make(shape)
            td = TensorDict({} if action is None else {"agent": {"action": action}}, batch_size=[])
            with pytest.raises(err, match=match):
                env._step(td)
