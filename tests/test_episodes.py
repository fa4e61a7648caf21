"""The one seeded-episode player and the promise it carries: evaluate's first episode for a seed,
explain_episode for that seed and both TensorBoard images for ``eval_seed`` are the same episode."""

import numpy as np
import pytest
import torch
from torchrl.testing.mocking_classes import CountingEnv

from torchrl_actor_attn import make_policy, make_simple_spread_env
from torchrl_actor_attn.evaluation.episodes import play_episode
from torchrl_actor_attn.evaluation.evaluator import evaluate, world_metrics
from torchrl_actor_attn.explain import draw, explain_episode, scene_image
from torchrl_actor_attn.modules.scripted import NoOpPolicy
from torchrl_actor_attn.training import monitoring
from torchrl_actor_attn.training.monitoring import TrainingMonitor, attention_matrix_image


@pytest.fixture(scope="module")
def setup():
    torch.manual_seed(0)
    env = make_simple_spread_env(max_cycles=6)
    return env, make_policy(env, "ac-head", hidden=8)


class _Recorder:
    """Wraps a policy and keeps the observation it saw and the action it wrote at every call."""

    def __init__(self, policy):
        self.policy, self.out_keys = policy, policy.out_keys
        self.obs, self.actions = [], []

    def __call__(self, td):
        td = self.policy(td)
        self.obs.append(td.get(("agent", "observation")).clone())
        self.actions.append(td.get(("agent", "action")).clone())
        return td


class _ImageSink:
    """The part of a TensorboardLogger the monitor's image method uses."""

    def __init__(self):
        self.experiment = self
        self.images = {}

    def add_image(self, tag, image, global_step, dataformats):
        assert dataformats == "HWC"
        self.images[tag] = (image, global_step)


def test_play_episode_reports_every_transition(setup):
    env, policy = setup
    world = env.world
    resets, steps = [], []

    def on_step(td):
        # the world already holds the state after the step: the next observation's positions
        pos = np.array([a.state.p_pos for a in world.agents], dtype=np.float32)
        np.testing.assert_allclose(td.get(("next", "agent", "observation"))[:, 2:4].numpy(), pos, atol=1e-6)
        assert not torch.is_grad_enabled()
        steps.append(td.select(("agent", "action"), ("next", "agent", "reward")).clone())

    n = play_episode(policy, env, 4, on_reset=resets.append, on_step=on_step)
    assert n == 6 and len(steps) == 6 and len(resets) == 1
    assert torch.is_grad_enabled()
    assert resets[0].get(("agent", "observation")).shape == (3, 18)
    again = []
    play_episode(policy, env, 4, on_step=lambda td: again.append(td.get(("agent", "action")).clone()))
    assert all(torch.equal(a, s.get(("agent", "action"))) for a, s in zip(again, steps))
    # an explicit horizon cuts the episode; done ends it before a longer one
    assert play_episode(policy, env, 4, max_steps=2) == 2
    assert play_episode(policy, env, 4, max_steps=50) == 6


def test_play_episode_seeds_and_restores_torch_rng_and_mode(setup):
    env, policy = setup

    def sampled(seed, **kw):
        acts = []
        play_episode(policy, env, seed, deterministic=False,
                     on_step=lambda td: acts.append(td.get(("agent", "action")).clone()), **kw)
        return torch.stack(acts)

    torch.manual_seed(123)
    a = sampled(1)
    after = torch.rand(4)
    torch.manual_seed(123)
    assert torch.equal(sampled(1), a)  # seeded with the reset seed: reproducible...
    assert torch.equal(torch.rand(4), after)  # ...and the caller's RNG untouched
    assert not torch.equal(sampled(2), a)
    # seed_torch=False draws from the caller's RNG: seeding it with the seed gives the same actions
    torch.manual_seed(1)
    assert torch.equal(sampled(1, seed_torch=False), a)
    torch.manual_seed(99)
    assert not torch.equal(sampled(1, seed_torch=False), a)

    policy.train()
    modes = []
    play_episode(policy, env, 0, max_steps=1, on_step=lambda td: modes.append(policy.training))
    assert modes == [False] and policy.training
    policy.eval()
    play_episode(policy, env, 0, max_steps=1)
    assert not policy.training


def test_play_episode_bad_input(setup):
    env, policy = setup
    with pytest.raises(TypeError, match="policy must be callable"):
        play_episode(3, env, 0)
    with pytest.raises(TypeError, match="env must be a torchrl EnvBase"):
        play_episode(policy, "simple_spread", 0)
    with pytest.raises(TypeError, match="seed must be an int"):
        play_episode(policy, env, 1.5)
    with pytest.raises(ValueError, match=r"seed must be an int in \[0, "):
        play_episode(policy, env, -1)
    with pytest.raises(ValueError, match="max_steps must be an int >= 1"):
        play_episode(policy, env, 0, max_steps=0)
    with pytest.raises(TypeError, match="deterministic must be a bool"):
        play_episode(policy, env, 0, deterministic="yes")
    with pytest.raises(TypeError, match="on_step must be callable"):
        play_episode(policy, env, 0, on_step=[])
    with pytest.raises(ValueError, match="pass max_steps="):
        play_episode(policy, CountingEnv(), 0)  # no max_cycles to read
    with pytest.raises(ValueError, match=r"the env expects \['action'\]"):  # a single-agent env without groups
        play_episode(policy, CountingEnv(), 0, max_steps=3)
    with pytest.raises(ValueError, match="expects"):
        play_episode(NoOpPolicy(group="agents"), env, 0)
    with pytest.raises(ValueError, match="did not write"):
        play_episode(lambda td: td, env, 0)


def _paper_reward(ep) -> float:
    """evaluate's per-episode value recomputed from an explanation episode's positions."""
    return float(np.mean([world_metrics(pos, ep.landmark_pos, ep.agent_size)["paper"]
                          for pos in ep.agent_pos[1:]]))


@pytest.mark.parametrize("deterministic", [True, False])
def test_explain_episode_is_evaluates_first_episode(setup, deterministic):
    env, policy = setup
    ep = explain_episode(policy, env, 9, deterministic=deterministic)
    rec = _Recorder(policy)
    r = evaluate(rec, env, episodes=2, seed=9, deterministic=deterministic)
    np.testing.assert_array_equal(torch.stack(rec.actions[:6]).numpy(), ep.actions)
    np.testing.assert_array_equal(torch.stack(rec.obs[:6]).numpy(), ep.observations)
    assert r.episode_paper_mean_reward[0] == pytest.approx(_paper_reward(ep), abs=1e-12)
    # the second episode is another one (seed 10), so the match above is not a coincidence
    assert r.episode_paper_mean_reward[1] != pytest.approx(r.episode_paper_mean_reward[0])
    assert not np.array_equal(torch.stack(rec.obs[6:]).numpy(), ep.observations)


def test_tensorboard_images_show_the_eval_seed_episode(setup, monkeypatch):
    """explain/actor_attention and explain/scene are drawn from explain_episode(policy, env,
    eval_seed), which is evaluate(..., seed=eval_seed)'s first episode."""
    env, policy = setup
    eval_seed = 7
    drawn = {}
    real_matrices, real_scene = monitoring.attention_matrices_image, draw.scene_grid_image

    def matrices(att, importance=None):
        drawn["attention"], drawn["importance"] = np.array(att), importance
        return real_matrices(att, importance=importance)

    def scene(episode, *args, **kwargs):
        drawn["scene"] = episode
        return real_scene(episode, *args, **kwargs)

    monkeypatch.setattr(monitoring, "attention_matrices_image", matrices)
    monkeypatch.setattr(draw, "scene_grid_image", scene)
    sink = _ImageSink()
    TrainingMonitor(sink, "agent").log_attention_image(policy, env, eval_seed, step=3)
    monkeypatch.undo()
    assert set(sink.images) == {"explain/actor_attention", "explain/scene"}
    assert all(step == 3 for _, step in sink.images.values())

    ep = explain_episode(policy, env, eval_seed, importance=True)
    np.testing.assert_array_equal(drawn["attention"], ep.actor_attention)
    np.testing.assert_array_equal(drawn["importance"], monitoring.importance_shares(ep))  # importance beside it
    np.testing.assert_array_equal(drawn["scene"].importance, ep.importance)
    np.testing.assert_array_equal(drawn["scene"].agent_pos, ep.agent_pos)
    np.testing.assert_array_equal(drawn["scene"].actor_attention, ep.actor_attention)
    assert drawn["scene"].seed == eval_seed
    # the public hooks draw that episode too, pixel for pixel
    np.testing.assert_array_equal(sink.images["explain/actor_attention"][0], attention_matrix_image(policy, env, eval_seed))
    np.testing.assert_array_equal(sink.images["explain/scene"][0], scene_image(policy, env, eval_seed))

    rec = _Recorder(policy)
    r = evaluate(rec, env, episodes=1, seed=eval_seed)
    np.testing.assert_array_equal(torch.stack(rec.actions).numpy(), ep.actions)
    assert r.episode_paper_mean_reward[0] == pytest.approx(_paper_reward(ep), abs=1e-12)
    # another seed is another episode: the images are not the same for every seed
    assert not np.array_equal(explain_episode(policy, env, eval_seed + 1).agent_pos[0], ep.agent_pos[0])
