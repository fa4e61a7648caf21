"""Entity layouts: each declared observation is rebuilt from the mpe2 world state and checked against mpe2's own."""

from __future__ import annotations

import numpy as np
import pytest

from torchrl_actor_attn.envs import ObservationLayout, make_env
from torchrl_actor_attn.envs.entities import (
    LAYOUT_SCENARIOS,
    EntityLayout,
    Field,
    Token,
    entity_layouts,
    layouts_of_world,
)
from torchrl_actor_attn.envs.scenarios import list_scenarios
from torchrl_actor_attn.envs.utils import base_env
from torchrl_actor_attn.modules.scripted import reference_policy

# Every declared scenario, with full and with partial observability where mpe2 has it (more
# neighbour slots than entities gives padded slots).
CASES = [
    ("simple_spread", {}),
    ("simple_spread", {"N": 5, "num_agent_neighbors": 2, "num_landmark_neighbors": 3}),
    ("simple_spread", {"N": 3, "num_agent_neighbors": 4}),
    ("simple_tag", {}),
    ("simple_tag", {"num_good": 2, "num_adversaries": 2, "num_agent_neighbors": 2, "num_landmark_neighbors": 1}),
    ("simple_adversary", {}),
    ("simple_adversary", {"N": 3, "num_agent_neighbors": 1, "num_landmark_neighbors": 2}),
    ("rover_tower", {}),
    ("collect_treasure", {}),
    ("collect_treasure", {"num_collectors": 3, "num_deposits": 3, "num_treasures": 2}),
    ("simple_formation", {}),
    ("simple_line", {"N": 5}),
    ("simple_push", {}),
    ("simple_reference", {}),
    ("simple_speaker_listener", {}),
    ("simple_crypto", {}),
    ("simple_world_comm", {}),
    ("simple_world_comm", {"num_good": 1, "num_adversaries": 2, "num_obstacles": 2, "num_food": 1, "num_forests": 3}),
]


def _raw(env):
    base = base_env(env)
    return getattr(base, "_raw", None) or base._env.unwrapped


def test_every_declared_scenario_is_tested():
    assert {scenario for scenario, _ in CASES} == set(LAYOUT_SCENARIOS)
    assert set(list_scenarios()) - set(LAYOUT_SCENARIOS) == {"simple"}  # mpe2's one-agent scenario: no others to attend to


@pytest.mark.parametrize("scenario,kwargs", CASES, ids=[f"{s}-{'-'.join(map(str, k.values())) or 'full'}" for s, k in CASES])
def test_the_layout_rebuilds_mpe2s_observation_from_the_world(scenario, kwargs):
    env = make_env(scenario, max_cycles=6, **kwargs)
    layouts = entity_layouts(env)
    raw = _raw(env)
    by_name = {a.name: a for a in raw.world.agents}
    checked = 0
    for seed in range(3):  # random episodes: random resets and random actions
        policy = reference_policy(env, "random", seed=seed)
        td = env.reset(seed=seed)
        for _ in range(6):
            for group, names in env.group_map.items():
                observed = td[group, "observation"].numpy()
                for k, name in enumerate(names):
                    agent = by_name[name]
                    rebuilt = layouts[group].rebuild(agent, raw.world)
                    np.testing.assert_allclose(rebuilt, raw.scenario.observation(agent, raw.world), atol=1e-6)
                    np.testing.assert_allclose(rebuilt, observed[k], atol=1e-5)  # what the TorchRL env gave
                    checked += 1
            td = env.step(policy(td))["next"]
    assert checked == 3 * 6 * sum(len(a) for a in env.group_map.values())


def test_collect_treasures_layout_follows_held_and_dead_treasures():
    # Random episodes rarely pick a treasure up within a few steps: set the state by hand.
    env = make_env("collect_treasure", num_collectors=2, num_deposits=2, num_treasures=3)
    env.reset(seed=0)
    raw, layouts = _raw(env), entity_layouts(env)
    collector = next(a for a in raw.world.agents if a.collector)
    collector.holding = 1
    raw.world.landmarks[0].alive = False
    for group, names in env.group_map.items():
        for name in names:
            agent = next(a for a in raw.world.agents if a.name == name)
            np.testing.assert_allclose(layouts[group].rebuild(agent, raw.world),
                                       raw.scenario.observation(agent, raw.world), atol=1e-6)
            slots = layouts[group].resolve(agent, raw.world)
            assert slots[-1] is None and raw.world.landmarks[0] not in slots  # the dead treasure: last, read as zeros
    assert [t.kind for t in layouts["collectors"].tokens] == ["self"] + ["agent"] * 3 + ["treasure"] * 3
    assert layouts["collectors"].self_token.width == 2 + 2 + 2 and layouts["deposits"].self_token.width == 4


def test_padded_slots_are_marked_and_always_zero():
    env = make_env("simple_spread", N=3, num_agent_neighbors=4)
    layout = entity_layouts(env)["agent"]
    assert layout.partial
    padded = [t for t in layout.entities if t.padding]
    assert [t.ref for t in padded] == [("nearest_other", 2), ("nearest_other", 3)]  # 2 other agents, 4 slots
    obs = env.rollout(5)["agent", "observation"]
    assert not obs[..., [i for t in padded for i in t.index]].any()
    assert not entity_layouts(make_env("simple_spread"))["agent"].partial


def test_simple_spreads_observation_layout_is_its_declared_entity_layout():
    assert ObservationLayout(4).entities() == entity_layouts(make_env("simple_spread", N=4))["agent"]
    names = entity_layouts(make_env("simple_tag"))["adversary"].entity_names(0, ["adversary_0", "adversary_1",
                                                                                 "adversary_2", "agent_0"])
    assert names == ["landmark 0", "landmark 1", "adversary_1", "adversary_2", "agent_0"]


def test_world_comms_forests_hide_agents_and_crypto_maps_its_key_to_a_landmark():
    # Random episodes seldom put agents in forests: set the state by hand.
    env = make_env("simple_world_comm")
    env.reset(seed=0)
    raw, layouts = _raw(env), entity_layouts(env)
    world = raw.world
    leader, adversary, prey = world.agents[0], world.agents[1], world.agents[-1]
    world.forests[0].state.p_pos = np.array([0.5, 0.5])
    world.forests[1].state.p_pos = np.array([-0.5, -0.5])
    for a in world.agents:
        a.state.p_pos = np.array([0.0, 0.9])  # outside both forests
    prey.state.p_pos = np.array([0.5, 0.5])  # hidden in forest 0
    adversary.state.p_pos = np.array([-0.5, -0.5])  # in forest 1
    group_of = {name: g for g, names in env.group_map.items() for name in names}
    for a in world.agents:
        np.testing.assert_allclose(layouts[group_of[a.name]].rebuild(a, world), raw.scenario.observation(a, world), atol=1e-6)
    prey_slot = next(t for t in layouts["adversary"].entities if t.ref == ("other", len(world.agents) - 2))
    obs = layouts["adversary"].rebuild(adversary, world)
    assert not obs[prey_slot.index].any()  # the adversary cannot see the prey in the other forest
    assert layouts["leadadversary"].rebuild(leader, world)[prey_slot.index[:2]].any()  # the leader sees everyone
    assert [t.kind for t in layouts["adversary"].entities][:6] == ["landmark", "food", "food", "forest", "forest", "leader"]

    env = make_env("simple_crypto")
    env.reset(seed=3)
    raw, layouts = _raw(env), entity_layouts(env)
    alice = next(a for a in raw.world.agents if a.speaker)
    key_slot = [t.kind for t in layouts["alice"].entities].index("key")
    key = layouts["alice"].resolve(alice, raw.world)[key_slot]
    assert key in raw.world.landmarks and np.array_equal(key.color, alice.key)
    assert [t.kind for t in layouts["eve"].entities] == ["agent"] and layouts["eve"].self_token is None


def test_an_undeclared_scenario_is_named():
    class Unknown:  # a scenario of a module with no declared layout
        pass

    with pytest.raises(ValueError, match="no entity layout.*declared: collect_treasure, rover_tower, simple_adversary"):
        layouts_of_world(Unknown(), None, {})


@pytest.mark.parametrize("tokens,match", [
    ((Token("self", ("self",), (Field("pos", 0, 2),)),), "cover every observation entry.*\\[2, 3\\]"),
    ((Token("self", ("self",), (Field("pos", 0, 3),)), Token("landmark", ("landmark", 0), (Field("rel_pos", 2, 2),))),
     "cover every observation entry exactly once.*\\[2\\]"),
    ((Token("landmark", ("landmark", 0), (Field("rel_pos", 0, 2),)),
      Token("landmark", ("landmark", 1), (Field("rel_pos", 2, 1), Field("vel", 3, 1))),
      Token("agent", ("other", 0), (Field("rel_pos", 4, 1),))), None),
    ((Token("landmark", ("landmark", 0), (Field("rel_pos", 0, 2),)),
      Token("landmark", ("landmark", 1), (Field("rel_pos", 2, 2), Field("vel", 4, 1)))), "kind 'landmark' differ in width"),
])
def test_impossible_layouts_are_refused(tokens, match):
    dim = max(f.start + f.width for t in tokens for f in t.fields)
    if match is None:
        assert EntityLayout(2, dim, tokens).obs_dim == dim
        return
    with pytest.raises(ValueError, match=match):
        EntityLayout(2, 4 if "cover" in match else dim, tokens)


def test_unknown_quantities_are_refused():
    with pytest.raises(ValueError, match="unknown quantity 'speed'"):
        Field("speed", 0, 2)
