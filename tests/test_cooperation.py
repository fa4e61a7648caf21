"""Tables III/IV (cooperation.cooperative_behaviour): the protocol's start states, conflicts, cedes and
collisions, checked against scripted targets whose answer is known, and the ``cooperate`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_actor_attn import (
    CooperationResult,
    cli,
    cooperative_behaviour,
    make_policy,
    make_simple_spread_env,
)
from torchrl_actor_attn.evaluation.cooperation import (
    AT_RADIUS,
    LANDMARK_SPACING,
    markdown_table,
    spaced_start,
    summary_rows,
    wilson_interval,
)
from torchrl_actor_attn.explain.scenes import AT_RADIUS as SCENES_AT_RADIUS
from torchrl_actor_attn.modules.scripted import (
    NearestLandmarkPolicy,
    NoOpPolicy,
    RandomPolicy,
    RankedLandmarkPolicy,
)

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

ROOT = Path(__file__).resolve().parents[1]
C_HEAD = ROOT / "results" / "learning" / "c-head__s0__16k-episodes" / "best.pt"


@pytest.fixture(scope="module")
def env():
    return make_simple_spread_env()


@pytest.fixture(scope="module")
def ghost_env():
    """Agents pass through each other (no contact forces): where every agent ends is its own doing,
    so the scripted targets' counts are exact. Collisions are still *counted* (from positions)."""
    env = make_simple_spread_env()
    for agent in env.world.agents:
        agent.collide = False
    return env


def _pairwise_min(points: np.ndarray) -> float:
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    return float(d[np.triu_indices(len(points), 1)].min())


# -- scripted targets with a known answer ----------------------------------------------------------


def test_nearest_landmark_target_never_cedes_and_second_nearest_always_does(ghost_env):
    nearest = cooperative_behaviour(NearestLandmarkPolicy(), target_agent=1, episodes=30, env=ghost_env)
    second = cooperative_behaviour(RankedLandmarkPolicy(rank=1), target_agent=1, episodes=30, env=ghost_env)
    # Same start states for both, with conflicts and non-conflicts among them.
    assert nearest.conflicts == second.conflicts and 5 <= nearest.conflicts <= 25
    assert [r["agent_start"] for r in nearest.records] == [r["agent_start"] for r in second.records]
    # The rule itself holds its nearest landmark: no cooperative action, no cede, every conflict held.
    assert nearest.cooperative_actions == 0 and nearest.cedes == 0 and nearest.cede_rate == 0.0
    assert nearest.held == nearest.conflicts and nearest.at_nearest == 30
    # Going to the second-nearest landmark is a cooperative action in every episode, but a cede only
    # in the conflicts: the others are cooperative actions with no one to make room for.
    assert second.cooperative_actions == 30
    assert second.cedes == second.conflicts and second.cede_rate == 1.0
    for rec in second.records:
        assert rec["cede"] == rec["conflict"]
        if rec["cede"]:
            assert rec["taker"] in rec["conflicting_agents"] and rec["taker"] != 1
    assert second.cede_rate_ci95[0] > nearest.cede_rate_ci95[1]  # the CIs tell them apart


def test_ceding_is_told_apart_from_holding_under_mpe2_contact_physics(env):
    # With contacts, two agents racing for one landmark push each other, so the nearest rule as the
    # target sometimes ends up elsewhere; still its cede rate stays far below the deliberate ceder's.
    nearest = cooperative_behaviour(NearestLandmarkPolicy(), target_agent=0, episodes=40, env=env)
    second = cooperative_behaviour(RankedLandmarkPolicy(rank=1), target_agent=0, episodes=40, env=env)
    assert nearest.cede_rate < 0.3 < second.cede_rate
    assert nearest.cede_rate_ci95[1] < second.cede_rate_ci95[0]
    assert second.cooperative_actions > 2 * max(nearest.cooperative_actions, 1)


def test_noop_target_makes_no_cooperative_action(env):
    r = cooperative_behaviour(NoOpPolicy(), target_agent=2, episodes=10, env=env)
    assert r.cooperative_actions == 0 and r.cedes == 0
    assert r.at_no_landmark + r.at_nearest == 10  # it stays where it spawned


# -- the counts follow from the records ------------------------------------------------------------


def test_counts_match_an_independent_recount_of_the_records(env):
    r = cooperative_behaviour(RankedLandmarkPolicy(rank=1), target_agent=0, episodes=25, env=env)
    target = 0
    conflicts = cooperative = cedes = collisions = 0
    for rec in r.records:
        start, final, lms = (np.array(rec[k]) for k in ("agent_start", "agent_final", "landmarks"))
        near0 = np.linalg.norm(start[:, None] - lms[None], axis=-1).argmin(1)
        d_final = np.linalg.norm(final[:, None] - lms[None], axis=-1)
        conflict = bool((near0[1:] == near0[target]).any())
        end = int(d_final[target].argmin())
        coop = bool(d_final[target, end] < AT_RADIUS and end != near0[target])
        taken = any(near0[j] == near0[target] and d_final[j].argmin() == near0[target]
                    and d_final[j, near0[target]] < AT_RADIUS for j in (1, 2))
        assert rec["conflict"] == conflict and rec["cooperative_action"] == coop, rec["seed"]
        assert rec["cede"] == (conflict and coop and taken), rec["seed"]
        conflicts += conflict
        cooperative += coop
        cedes += rec["cede"]
        collisions += rec["collision"]
    assert (r.conflicts, r.cooperative_actions, r.cedes, r.collision_episodes) == (
        conflicts, cooperative, cedes, collisions)
    assert r.cede_rate == pytest.approx(cedes / conflicts)
    assert r.held + r.cedes <= r.conflicts


def test_collisions_are_counted_like_evaluate_with_spawn_overlaps_apart(env):
    # The no-op target stays put: with the same start states evaluate's accounting applies, and an
    # episode whose agents spawn overlapping is a spawn overlap, not a collision, unless agents
    # collide again later.
    r = cooperative_behaviour(NoOpPolicy(), target_agent=0, episodes=25, env=env)
    assert r.spawn_overlap_episodes > 0
    for rec in r.records:
        start = np.array(rec["agent_start"])
        gaps = np.linalg.norm(start[:, None] - start[None], axis=-1)[np.triu_indices(3, 1)]
        assert rec["spawn_overlap"] == bool((gaps < 0.3).any())
    assert r.target_collision_episodes <= r.collision_episodes


# -- start states --------------------------------------------------------------------------------


@pytest.mark.parametrize("spacing", [LANDMARK_SPACING, 1.0])
def test_landmark_spacing_is_respected_on_every_episode(env, spacing):
    r = cooperative_behaviour(NoOpPolicy(), target_agent=0, episodes=20, landmark_spacing=spacing, env=env)
    # The landmarks recorded are read from the env's world after the episode.
    assert all(_pairwise_min(np.array(rec["landmarks"])) >= spacing for rec in r.records)
    assert any(rec["layout_draws"] > 1 for rec in r.records)  # the constraint did reject layouts
    assert r.landmark_spacing == spacing and 0 < r.layout_acceptance < 1


def test_default_spacing_rejects_about_half_of_uniform_layouts():
    draws = [spaced_start(s, 3, 3)[2] for s in range(2000)]
    acceptance = len(draws) / sum(draws)
    assert 0.40 < acceptance < 0.55  # measured 0.47 on 200,000 uniform layouts


def test_the_policy_sees_the_placed_start_state(env):
    seen = []

    class Recorder(torch.nn.Module):
        def forward(self, obs):
            seen.append(obs.clone())
            return torch.zeros(obs.shape[:-1], dtype=torch.long)

    policy = TensorDictModule(Recorder(), in_keys=[("agent", "observation")], out_keys=[("agent", "action")])
    r = cooperative_behaviour(policy, target_agent=0, episodes=3, seed=10, env=env)
    firsts = seen[:: r.max_cycles]
    layout = env.observation_layout
    for rec, obs in zip(r.records, firsts, strict=True):
        agents, landmarks, draws = spaced_start(rec["seed"], 3, 3)
        assert draws == rec["layout_draws"]
        assert torch.allclose(obs[:, layout.position], torch.as_tensor(agents, dtype=torch.float32))
        rel = (landmarks[None] - agents[:, None]).reshape(3, -1)
        assert torch.allclose(obs[:, layout.landmarks], torch.as_tensor(rel, dtype=torch.float32), atol=1e-6)


def test_an_accepted_first_layout_is_mpe2s_own_spawn_for_that_seed(env):
    # default_rng(seed) draws what mpe2's reset(seed=seed) draws, so episodes agree with evaluate's.
    checked = 0
    for seed in range(12):
        agents, landmarks, draws = spaced_start(seed, 3, 3)
        if draws > 1:
            continue
        env.reset(seed=seed)
        assert np.array_equal(np.stack([a.state.p_pos for a in env.world.agents]), agents)
        assert np.array_equal(np.stack([lm.state.p_pos for lm in env.world.landmarks]), landmarks)
        checked += 1
    assert checked >= 3


def test_same_seed_same_result_and_another_seed_another(env):
    def run(policy_factory, seed, deterministic=True):
        return cooperative_behaviour(policy_factory(), target_agent=1, episodes=4, seed=seed, env=env,
                                     deterministic=deterministic).to_dict()

    assert run(RandomPolicy, 3) == run(RandomPolicy, 3)  # torch's RNG, seeded per episode
    torch.manual_seed(1)
    learned = make_policy(env, hidden=8)
    sampled = [cooperative_behaviour(learned, target_agent=0, episodes=3, seed=5, env=env,
                                     deterministic=False).to_dict() for _ in range(2)]
    assert sampled[0] == sampled[1]
    assert run(RandomPolicy, 3)["records"] != run(RandomPolicy, 4)["records"]


# -- the pieces -----------------------------------------------------------------------------------


def test_wilson_interval():
    lo, hi = wilson_interval(63, 63)
    assert hi == 1.0 and 0.94 < lo < 0.95
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(30, 100)
    assert lo < 0.3 < hi and hi - lo == pytest.approx(2 * 1.96 * np.sqrt(0.3 * 0.7 / 100), rel=0.05)
    with pytest.raises(ValueError, match="successes=3 exceeds trials=2"):
        wilson_interval(3, 2)


def test_summary_rows_add_up_over_targets(env):
    results = [cooperative_behaviour(NearestLandmarkPolicy(), target_agent=t, episodes=3, env=env) for t in (0, 2)]
    rows = summary_rows(results)
    assert [r["target"] for r in rows] == ["red (agent_0)", "blue (agent_2)", "total"]
    for key in ("episodes", "cooperative_actions", "collision_episodes", "conflicts", "cedes"):
        assert rows[-1][key] == sum(getattr(r, key) for r in results)
    table = markdown_table(rows)
    assert table.splitlines()[0].startswith("| target agent | episodes | cooperative actions | collision episodes")
    assert len(table.splitlines()) == 2 + 3


def test_ranked_landmark_policy_latches_its_goal_per_episode(ghost_env):
    # rank=0 latches the nearest landmark at the start: like the nearest rule, it never cedes.
    r = cooperative_behaviour(RankedLandmarkPolicy(rank=0), target_agent=0, episodes=10, env=ghost_env)
    assert r.cooperative_actions == 0 and r.at_nearest == 10
    with pytest.raises(ValueError, match="rank=3 needs more than 3 landmarks"):
        cooperative_behaviour(RankedLandmarkPolicy(rank=3), target_agent=0, episodes=1, env=ghost_env)


def test_result_is_exported_and_serialisable(env):
    r = cooperative_behaviour(NoOpPolicy(), target_agent=0, episodes=2, env=env)
    assert isinstance(r, CooperationResult)
    d = json.loads(json.dumps(r.to_dict()))
    assert len(d["records"]) == 2 and d["landmark_spacing"] == LANDMARK_SPACING
    assert "records" not in r.to_dict(records=False)


def test_defaults_agree_with_the_cli_and_the_scene_finder():
    assert cli.evaluate.COOPERATE_SPACING == LANDMARK_SPACING and cli.evaluate.COOPERATE_AT_RADIUS == AT_RADIUS == SCENES_AT_RADIUS


# -- the command ----------------------------------------------------------------------------------


def test_cooperate_command_with_a_scripted_target(tmp_path, capsys):
    out = tmp_path / "coop.json"
    assert cli.main(["cooperate", "--scripted", "second-nearest", "--targets", "0", "2", "--episodes", "3",
                     "--seeds", "0", "100", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["policy"] == {"label": "scripted second-nearest", "scripted": "second-nearest"}
    assert report["settings"]["seeds"] == [0, 100] and report["settings"]["targets"] == [0, 2]
    assert [(r["target_agent"], r["seed"]) for r in report["results"]] == [(0, 0), (0, 100), (2, 0), (2, 100)]
    assert [r["episodes"] for r in report["rows"]] == [6, 6, 12]
    total = report["rows"][-1]
    assert total["cooperative_actions"] == sum(r["cooperative_actions"] for r in report["results"])
    table = (tmp_path / "coop.md").read_text()
    assert "| blue (agent_2) | 6 |" in table and "`actor-attn cooperate --scripted second-nearest" in table
    assert "written:" in capsys.readouterr().out


@pytest.mark.skipif(not C_HEAD.is_file(), reason="committed c-head checkpoint not present")
def test_cooperate_command_with_a_checkpoint(tmp_path):
    out = tmp_path / "c.json"
    assert cli.main(["cooperate", str(C_HEAD), "--targets", "1", "--episodes", "2", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["policy"]["variant"] == "c-head" and report["rows"][0]["target"] == "green (agent_1)"
    assert report["results"][0]["episodes"] == 2
