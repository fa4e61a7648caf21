"""Explanations: the Fig. 4 drawing (geometry, colours, arrow widths), GIF, recorded episodes match
the simulator, the cooperative-scene criterion, faithfulness on hand-built actors, the ``others``
hook of the actor net, the trained critic from a checkpoint, and the CLI subcommands.

Everything is headless (matplotlib on an Agg canvas) and small.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from PIL import Image
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn

from torchrl_actor_attn import ActorAttentionNet, make_policy, make_simple_spread_env
from torchrl_actor_attn import explain as E
from torchrl_actor_attn.checkpoint import save_checkpoint
from torchrl_actor_attn.cli import main
from torchrl_actor_attn.modules.scripted import AssignmentPolicy
from torchrl_actor_attn.training.restore import load_critic

SHARING = [{}, {"share_encoder": True}, {"share_head": True}, {"share_encoder": True, "share_head": True}]


def _rgb(hex_color: str) -> np.ndarray:
    return np.array([int(hex_color[k:k + 2], 16) for k in (1, 3, 5)], dtype=float)


def _close(pixel, hex_color: str, tol: float = 40.0) -> bool:
    return float(np.abs(np.asarray(pixel, dtype=float) - _rgb(hex_color)).max()) <= tol


def _episode(n_agents=3, steps=1, attention_row0=None, **kw) -> E.ExplanationEpisode:
    """A static hand-built episode: agents on a circle of radius 1, landmarks below them."""
    angles = np.linspace(0, 2 * np.pi, n_agents, endpoint=False)
    pos = np.stack([np.cos(angles), np.sin(angles)], -1)
    att = np.full((n_agents, n_agents), 1.0 / (n_agents - 1)) * (1 - np.eye(n_agents))
    if attention_row0 is not None:
        att[0] = attention_row0
    landmarks = np.stack([np.linspace(-1, 1, n_agents), np.full(n_agents, -1.5)], -1)
    return E.ExplanationEpisode(agent_pos=np.repeat(pos[None], steps + 1, 0), landmark_pos=landmarks,
                                actor_attention=np.repeat(att[None], steps, 0), **kw)


# -- the actor net's `others` hook -------------------------------------------------------------


@pytest.mark.parametrize("kwargs", SHARING)
def test_others_with_the_true_observations_is_the_default_path(kwargs):
    net = ActorAttentionNet(3, 18, 5, hidden=8, attend_dim=4, **kwargs)
    obs = torch.randn(6, 3, 18)
    others = obs.unsqueeze(-3).expand(6, 3, 3, 18).clone()
    others[:, [0, 1, 2], [0, 1, 2]] = 100.0  # the diagonal is ignored: own views come from `observation`
    with torch.no_grad():
        (l0, a0), (l1, a1) = net(obs), net(obs, others)
    torch.testing.assert_close(l1, l0)
    torch.testing.assert_close(a1, a0)


@pytest.mark.parametrize("kwargs", SHARING)
def test_others_changes_only_the_viewing_agent(kwargs):
    net = ActorAttentionNet(3, 18, 5, hidden=8, attend_dim=4, **kwargs)
    obs = torch.randn(6, 3, 18)
    others = obs.unsqueeze(-3).expand(6, 3, 3, 18).clone()
    others[:, 0, 2] = torch.randn(6, 18)  # what agent 0 sees of agent 2
    with torch.no_grad():
        (l0, a0), (l1, a1) = net(obs), net(obs, others)
    assert not torch.allclose(l1[:, 0], l0[:, 0]) and not torch.allclose(a1[:, 0], a0[:, 0])
    torch.testing.assert_close(l1[:, 1:], l0[:, 1:])
    torch.testing.assert_close(a1[:, 1:], a0[:, 1:])


def test_others_bad_input():
    net = ActorAttentionNet(3, 18, 5, hidden=8)
    obs = torch.randn(2, 3, 18)
    with pytest.raises(ValueError, match="others must have shape"):
        net(obs, torch.randn(2, 3, 18))
    with pytest.raises(TypeError, match="floating-point"):
        net(obs, torch.zeros(2, 3, 3, 18, dtype=torch.long))
    with pytest.raises(ValueError, match="attention head"):
        ActorAttentionNet(3, 18, 5, hidden=8, head=False)(obs, torch.randn(2, 3, 3, 18))


# -- drawing -------------------------------------------------------------------------------------


def test_arrow_widths_are_proportional_and_monotone_in_pixels():
    # Target 0 in the middle, agent 1 left, agent 2 right, agent 3 above: one arrow per direction.
    pos = np.array([[0.0, 0.0], [-1.2, 0.0], [1.2, 0.0], [0.0, 1.2]])
    att = np.full((4, 4), 1 / 3) * (1 - np.eye(4))
    att[0] = [0.0, 0.1, 0.3, 0.6]
    ep = E.ExplanationEpisode(agent_pos=[pos, pos], landmark_pos=[[-1, -1], [0, -1.2], [1, -1], [0.6, -1.4]],
                              actor_attention=[att])
    fig = E.draw_attention_grid(ep, [1], targets=[0], values=False)
    panel = fig.panel(0, 1)
    w = panel.arrow_widths
    assert w[1] < w[2] < w[3]
    assert math.isclose(w[3] / w[1], 6.0) and math.isclose(w[2] / w[1], 3.0)
    assert panel.attention == pytest.approx({1: 0.1, 2: 0.3, 3: 0.6})
    # Count arrow-coloured pixels in the three directions seen from the target's pixel.
    r0, c0 = fig.pixel(panel, pos[0])
    rows, cols = np.nonzero(np.abs(fig.image.astype(float) - _rgb(E.ARROW_COLOR)).max(-1) < 60)
    angle = np.degrees(np.arctan2(r0 - rows, cols - c0)) % 360  # image rows grow downwards
    counts = {1: int(((angle > 150) & (angle < 210)).sum()), 2: int(((angle < 30) | (angle > 330)).sum()),
              3: int(((angle > 60) & (angle < 120)).sum())}
    assert 0 < counts[1] < counts[2] < counts[3], counts
    assert counts[3] > 2.5 * counts[1]


def test_agent_colours_radii_landmarks_and_borders_are_where_the_world_puts_them():
    ep = _episode(n_agents=3, steps=2)
    fig = E.draw_attention_grid(ep, [1, 2])
    assert fig.image.dtype == np.uint8 and fig.image.ndim == 3 and fig.image.shape[2] == 3
    assert len(fig.panels) == 6
    for panel in fig.panels:
        pos = ep.agent_pos[panel.step - 1]
        for i, p in enumerate(pos):
            assert _close(fig.image[fig.pixel(panel, p)], E.AGENT_COLORS[i]), (panel.target, i)
            # the disc has the agent's true radius (0.15): inside at 0.8 r, white beyond 1.3 r
            assert _close(fig.image[fig.pixel(panel, p + [0.0, -0.8 * 0.15])], E.AGENT_COLORS[i])
        for lm in ep.landmark_pos:
            assert _close(fig.image[fig.pixel(panel, lm)], "#000000")
        row0, col0, row1, col1 = panel.bbox
        mid_col, mid_row = (col0 + col1) // 2, (row0 + row1) // 2
        for r, c in ((row0, mid_col), (row1 - 1, mid_col), (mid_row, col0), (mid_row, col1 - 1)):
            assert _close(fig.image[r, c], E.AGENT_COLORS[panel.target]), (panel.target, r, c)
    # the fourth agent gets a colour of its own
    assert len(set(E.AGENT_COLORS[:4])) == 4 and E.ARROW_COLOR not in E.AGENT_COLORS


def test_marked_agent_gets_a_dashed_ring_and_nothing_else_changes():
    ep = _episode(n_agents=3, steps=1)
    plain = E.draw_attention_grid(ep, [1], targets=[0], values=False)
    marked = E.draw_attention_grid(ep, [1], targets=[0], values=False, mark=2)
    panel = marked.panel(0, 1)
    changed = np.argwhere(np.abs(plain.image.astype(int) - marked.image.astype(int)).max(-1) > 0)
    assert len(changed) > 0
    centre = np.array(marked.pixel(panel, ep.agent_pos[0][2]))
    radius_px = np.linalg.norm(changed - centre, axis=1)
    ring = np.linalg.norm(np.array(marked.pixel(panel, ep.agent_pos[0][2] + [1.9 * 0.15, 0.0])) - centre)
    assert np.all(np.abs(radius_px - ring) < 4), (radius_px.min(), radius_px.max(), ring)  # only the ring
    with pytest.raises(ValueError, match="mark must be an agent index"):
        E.draw_attention_grid(ep, [1], mark=7)
    with pytest.raises(ValueError, match="1 marks for 2 episodes"):
        E.draw_agent_across_episodes([ep, ep], 0, [1], marks=[2])


def test_grid_size_grows_by_one_panel_per_row_and_column():
    ep = _episode(steps=4)
    small = E.draw_attention_grid(ep, [1], targets=[0], dpi=50).image.shape
    big = E.draw_attention_grid(ep, [1, 2, 3, 4], dpi=50).image.shape
    step = (2.2 + 0.08) * 50
    assert abs(big[1] - small[1] - 3 * step) <= 2 and abs(big[0] - small[0] - 2 * step) <= 2


def test_gif_has_one_frame_per_step(tmp_path):
    ep = _episode(steps=5)
    ep.agent_pos[:, 0] += np.linspace(0, 0.5, 6)[:, None]  # agent 0 moves
    path = E.save_attention_gif(ep, tmp_path / "ep.gif", dpi=40)
    with Image.open(path) as im:
        assert im.n_frames == 5
        im.seek(4)
        assert im.size[0] > im.size[1]  # the targets side by side


def test_over_time_plot_adds_a_critic_column():
    ep = _episode(steps=3)
    actor_only = E.plot_attention_over_time(ep, dpi=40)
    ep.critic_attention = np.repeat(ep.actor_attention[:, :, None], 2, axis=2)
    both = E.plot_attention_over_time(ep, dpi=40)
    assert both.shape[0] == actor_only.shape[0] and both.shape[1] > 1.8 * actor_only.shape[1]


def test_drawing_bad_input():
    ep = _episode(steps=2)
    with pytest.raises(ValueError, match="steps"):
        E.draw_attention_grid(ep, [3])
    with pytest.raises(ValueError, match="targets"):
        E.draw_attention_grid(ep, [1], targets=[5])
    with pytest.raises(ValueError, match="no critic attention"):
        E.draw_attention_grid(ep, [1], source="critic")
    with pytest.raises(ValueError, match="actor_attention must be"):
        E.ExplanationEpisode(agent_pos=np.zeros((3, 3, 2)), landmark_pos=np.zeros((3, 2)),
                             actor_attention=np.zeros((3, 3, 3)))
    with pytest.raises(ValueError, match="bad step range"):
        E.parse_steps("3-x")
    with pytest.raises(ValueError, match="colors"):
        E.save_attention_gif(ep, "/tmp/never.gif", colors=300)


# -- recording from the simulator ----------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    torch.manual_seed(0)
    env = make_simple_spread_env(max_cycles=6)
    policy = make_policy(env, "ac-head", hidden=8)
    from torchrl_actor_attn import make_critic

    critic = make_critic(env, "ac-head", hidden=8, n_heads=2)
    return env, policy, critic


def test_recorded_positions_are_the_simulators(small):
    env, policy, critic = small
    ep = E.explain_episode(policy, env, seed=11, steps=(1, 2), critic=critic)
    layout = env.observation_layout
    assert ep.agent_pos.shape == (7, 3, 2) and ep.n_steps == 6 and ep.steps == (1, 2)
    # the observation the policy acted on holds the same positions (float32)
    np.testing.assert_allclose(ep.observations[..., layout.position], ep.agent_pos[:-1], atol=1e-6)
    rel = ep.observations[..., layout.landmarks].reshape(6, 3, 3, 2)
    np.testing.assert_allclose(rel + ep.agent_pos[:-1, :, None], np.broadcast_to(ep.landmark_pos, rel.shape), atol=1e-6)
    np.testing.assert_allclose(ep.actor_attention.sum(-1), 1.0, atol=1e-6)
    assert ep.critic_attention.shape == (6, 3, 2, 3)
    np.testing.assert_allclose(ep.critic_attention.sum(-1), 1.0, atol=1e-6)
    assert ep.actions.shape == (6, 3) and ep.rewards.shape == (6, 3)
    again = E.explain_episode(policy, env, seed=11)
    np.testing.assert_array_equal(again.agent_pos, ep.agent_pos)  # seeded: the same episode
    np.testing.assert_allclose(again.actor_attention, ep.actor_attention)


def test_explain_episode_needs_an_actor_head(small):
    env = small[0]
    with pytest.raises(ValueError, match="actor head"):
        E.explain_episode(make_policy(env, "c-head", hidden=8), env, seed=0)
    with pytest.raises(TypeError, match="world"):
        E.explain_episode(small[1], object(), seed=0)


def test_scene_image_for_tensorboard(small):
    env, policy, _ = small
    img = E.scene_image(policy, env, seed=2, steps=range(1, 10), dpi=30)  # steps past the end are dropped
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


# -- cooperative scenes --------------------------------------------------------------------------


def _two_step(start, final, landmarks, seed=0):
    n = len(start)
    return E.ExplanationEpisode(agent_pos=[start, final], landmark_pos=landmarks,
                                actor_attention=np.full((1, n, n), 0.5) * (1 - np.eye(n)), seed=seed)


def test_cooperative_scene_criterion():
    lms = [[0.0, 0.0], [-1.0, 0.0], [3.0, 3.0]]
    start = [[0.1, 0.0], [0.5, 0.0], [3.0, 2.5]]  # agent 0's nearest landmark is 0
    ceded = _two_step(start, [[-1.0, 0.02], [0.05, 0.0], [3.0, 3.0]], lms, seed=4)
    scenes = E.cooperative_scenes(ceded)
    assert [(s.target, s.taker, s.initial_landmark, s.final_landmark, s.seed) for s in scenes] == [(0, 1, 0, 1, 4)]
    s = scenes[0]
    assert s.score == pytest.approx(0.02 + 0.05) and s.detour == pytest.approx(1.1 - 0.1)
    # agent 0 keeps its nearest landmark: then agent 1 (nearest to it as well) is the one that ceded
    kept = E.cooperative_scenes(_two_step(start, [[0.0, 0.0], [-1.0, 0.0], [3.0, 3.0]], lms))
    assert [(s.target, s.taker, s.taker_start_advantage) for s in kept] == [(1, 0, pytest.approx(-0.4))]
    # the target moves on but nobody takes its nearest landmark: wandering, not ceding
    assert E.cooperative_scenes(_two_step(start, [[-1.0, 0.0], [0.6, 0.0], [3.0, 3.0]], lms)) == []
    # the target does not reach the other landmark
    assert E.cooperative_scenes(_two_step(start, [[-0.6, 0.0], [0.0, 0.0], [3.0, 3.0]], lms)) == []
    with pytest.raises(ValueError, match="at_radius"):
        E.cooperative_scenes(ceded, at_radius=0)


class _FixedAttention(nn.Module):
    def forward(self, obs):
        n = obs.shape[-2]
        return (torch.ones(n, n) - torch.eye(n)).expand(*obs.shape[:-1], n) / (n - 1)


def test_find_cooperative_scenes_with_an_assignment_controller():
    # The optimal-assignment controller often sends an agent to a landmark other than its nearest.
    env = make_simple_spread_env(max_cycles=25)
    policy = TensorDictSequential(
        AssignmentPolicy(),
        TensorDictModule(_FixedAttention(), [("agent", "observation")], [("agent", "actor_attention")]),
    )
    scenes = E.find_cooperative_scenes(policy, env, episodes=12, seed=0)
    assert scenes, "the assignment controller cedes landmarks in some of 12 episodes"
    assert [s.score for s in scenes] == sorted(s.score for s in scenes)
    assert len({s.seed for s in scenes}) == len(scenes)  # one per episode
    best = scenes[0]
    replay = E.cooperative_scenes(E.explain_episode(policy, env, best.seed))
    assert replay[0] == best
    assert E.find_cooperative_scenes(policy, env, episodes=12, seed=0, top=1) == [best]


# -- faithfulness --------------------------------------------------------------------------------


def _identity_net(x_matters: bool) -> ActorAttentionNet:
    """Agent i attends (almost only) to agent i+1; the action depends on x_i, or not at all.

    Observations are ``[one-hot identity (3), signal]``: keys come from the identity (constant per
    agent, so the mean baseline leaves the attention unchanged), values from the signal.
    """
    n, d, h, a = 3, 4, 6, 5
    net = ActorAttentionNet(n, d, a, hidden=h, attend_dim=h)
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        for k in range(d):
            net.encoder.weight[:, k, k] = 1.0  # e = [identity, signal, 0, 0]
        for i in range(n):
            net.query.weight[i, i, (i + 1) % n] = 30.0  # q_i points at agent i+1's identity
        for k in range(n):
            net.key.weight[:, k, k] = 1.0
        net.value.weight[:, 3, 0] = 1.0  # v_j = signal_j
        first, last = net.policy.layers
        first.weight[:, 0, 0] = 1.0  # h_i (zero) ...
        if x_matters:
            first.weight[:, h, 0] = 1.0  # ... or x_i drives the hidden unit
        last.weight[:, 0, 0], last.weight[:, 0, 1] = 1.0, -1.0
    return net


def _identity_states(s=256):
    obs = torch.zeros(s, 3, 4)
    obs[:, :, :3] = torch.eye(3)
    obs[:, :, 3] = 0.5 + 1.5 * torch.rand(s, 3)
    return obs


def test_faithfulness_of_an_actor_whose_attention_matters():
    net, states = _identity_net(True), _identity_states()
    with torch.no_grad():
        att = net(states)[1]
    assert float(att[:, 0, 1].min()) > 0.99  # agent 0 gazes at agent 1
    r = E.faithfulness(net, states=states)
    assert r["fraction_most_greater"] > 0.98
    assert r["mean_kl_most"] > 100 * r["mean_kl_least"] and r["median_ratio"] > 100
    assert r["pairs"] == 3 * 256 and r["mean_attention_most"] > 0.99


def test_faithfulness_of_an_actor_that_ignores_attention():
    r = E.faithfulness(_identity_net(False), states=_identity_states())
    assert r["mean_kl_most"] == pytest.approx(0.0, abs=1e-9) and r["mean_kl_least"] == pytest.approx(0.0, abs=1e-9)
    assert r["fraction_most_greater"] == 0.5 and r["ties"] == r["pairs"]


def test_faithfulness_on_env_states_and_a_reinitialised_actor(small):
    env, policy, _ = small
    states = E.sample_states(policy, env, states=20, seed=3)
    assert states.shape == (20, 3, 18)
    for net in (policy, E.reinitialized_actor(policy, seed=1)):
        r = E.faithfulness(net, states=states, baseline="zeros")
        assert 0.0 <= r["fraction_most_greater"] <= 1.0 and r["states"] == 20
    assert E.faithfulness(policy, env, states=8, seed=0)["states"] == 8


def test_faithfulness_bad_input(small):
    env, policy, _ = small
    with pytest.raises(ValueError, match=">= 3 agents"):
        E.faithfulness(ActorAttentionNet(2, 12, 5, hidden=8), states=torch.randn(4, 2, 12))
    with pytest.raises(ValueError, match="baseline"):
        E.faithfulness(policy, states=torch.randn(4, 3, 18), baseline="median")
    with pytest.raises(ValueError, match="states must be"):
        E.faithfulness(policy, states=torch.randn(4, 3, 17))
    with pytest.raises(ValueError, match="env="):
        E.faithfulness(policy, states=10)
    with pytest.raises(ValueError, match="no attention head"):
        E.faithfulness(make_policy(env, "c-head", hidden=8), states=torch.randn(4, 3, 18))


# -- checkpoints and the CLI ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A checkpoint as the trainer writes it (config, policy, MAAC loss state), with a perturbed critic."""
    from torchrl_actor_attn.training import TrainConfig, build_components

    cfg = TrainConfig(hidden=16, n_heads=2, max_cycles=6, batch_size=8, num_envs=1, episodes=1)
    env, policy, critic, loss, _ = build_components(cfg)
    with torch.no_grad():
        for p in loss.qvalue_network_params.values(True, True):
            p.add_(torch.randn_like(p))
    path = tmp_path_factory.mktemp("ck") / "best.pt"
    save_checkpoint(path, {"config": cfg.to_dict(), "policy": policy.state_dict(), "loss": loss.state_dict()})
    return path, loss


def test_load_critic_gets_the_trained_parameters(checkpoint):
    path, loss = checkpoint
    env = make_simple_spread_env(max_cycles=6)
    critic = load_critic(path, env)
    trained = TensorDict.from_module(critic)
    stored = loss.qvalue_network_params[0]
    for key, value in stored.items(True, True):
        torch.testing.assert_close(trained.get(key), value.data)
    td = TensorDict({("agent", "observation"): torch.randn(3, 18), ("agent", "action"): torch.randint(5, (3,))}, [])
    assert critic(td)["agent", "critic_attention"].shape == (3, 2, 3)


def test_cli_explain_scenes_and_faithfulness(checkpoint, tmp_path, capsys):
    path, _ = checkpoint
    assert main(["explain", str(path), "--seed", "5", "--steps", "1-3", "--out", str(tmp_path / "ex")]) == 0
    for name in ("seed5.png", "seed5.gif", "seed5_over_time.png", "seed5_critic.png", "seed5.json"):
        assert (tmp_path / "ex" / name).is_file(), name
    record = json.loads((tmp_path / "ex" / "seed5.json").read_text())
    assert record["command"].startswith("actor-attn explain") and record["episode"]["steps"] == [1, 2, 3]
    with Image.open(tmp_path / "ex" / "seed5.gif") as im:
        assert im.n_frames == 6

    assert main(["scenes", str(path), "--episodes", "3", "--top", "2", "--out", str(tmp_path / "sc")]) == 0
    report = json.loads((tmp_path / "sc" / "scenes.json").read_text())
    assert report["episodes"] == 3 and len(report["scenes"]) <= 2

    out = tmp_path / "f.json"
    assert main(["faithfulness", str(path), "--states", "12", "--n-samples", "4", "--adversarial-states", "4", "--adversarial-steps", "10", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["trained"]["states"] == 12 and "fraction_most_greater" in report["random_actor"]
    assert "random actor:" in capsys.readouterr().out
    ranks, deletion = report["rank_agreement"], report["deletion"]
    assert set(ranks) == {"trained", "random_actor"} and ranks["trained"]["block"] == 6  # episode length
    assert 0.0 <= ranks["trained"]["top1"]["mean"] <= 1.0 and "random_attention" in ranks["trained"]
    assert deletion["plot"] == "f.png" and len(deletion["trained"]["kl_random_order"]) == 3
    with Image.open(tmp_path / "f.png") as im:
        assert im.format == "PNG"
    assert main(["faithfulness", str(path), "--states", "4", "--out", str(tmp_path / "f.png")]) == 2
    assert "give the JSON file another suffix" in capsys.readouterr().err

    assert main(["explain", str(path), "--steps", "0-2", "--out", str(tmp_path / "bad")]) == 2
    assert main(["explain", str(path), "--steps", "1-9", "--out", str(tmp_path / "bad")]) == 2
    assert "error" in capsys.readouterr().err
