"""Bad input gives a ValueError/TypeError naming the key or parameter and what was expected."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict

from torchrl_actor_attn import (
    ActorAttention,
    ActorAttentionNet,
    AttentionCritic,
    AttentionCriticNet,
    CentralisedMLPCriticNet,
    MAACLoss,
    MLPCritic,
    get_variant,
    make_critic,
    make_policy,
    make_simple_spread_env,
)

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")

N, OBS, A = 3, 18, 5
CRITICS = {
    "attention": lambda: AttentionCritic(N, OBS, A, hidden=8, n_heads=2),
    "mlp": lambda: MLPCritic(N, OBS, A, hidden=8),
}


def _obs_td(obs):
    return TensorDict({("agent", "observation"): obs}, obs.shape[:1])


def _critic_td(obs=None, action=None, batch=4):
    obs = torch.randn(batch, N, OBS) if obs is None else obs
    action = torch.randint(A, (batch, N)) if action is None else action
    return TensorDict({("agent", "observation"): obs, ("agent", "action"): action}, [batch])


def _shape_msg(*parts):
    return ".*".join(re.escape(p) for p in parts)


# -- observations ----------------------------------------------------------------------------------


@pytest.mark.parametrize("shape, why", [
    ((4, N, OBS - 1), "width"),
    ((4, N, OBS + 6), "width"),
    ((4, N - 1, OBS), "n_agents"),
    ((4, N + 1, OBS), "n_agents"),
    ((OBS,), "no agent dim"),
])
def test_actor_rejects_wrong_observation_shape(shape, why):
    msg = _shape_msg("observation", f"n_agents={N}, {OBS}]", str(shape))
    with pytest.raises(ValueError, match=msg):
        ActorAttentionNet(N, OBS, A, hidden=8)(torch.randn(*shape))
    if len(shape) > 1:
        with pytest.raises(ValueError, match=msg):
            ActorAttention(N, OBS, A, hidden=8)(_obs_td(torch.randn(*shape)))


@pytest.mark.parametrize("kind", list(CRITICS))
@pytest.mark.parametrize("shape", [(4, N, OBS - 1), (4, N - 1, OBS)])
def test_critics_reject_wrong_observation_shape(kind, shape):
    with pytest.raises(ValueError, match=_shape_msg("observation", f"n_agents={N}, {OBS}]", str(shape))):
        CRITICS[kind]()(_critic_td(obs=torch.randn(*shape)))


def test_integer_observations_are_rejected():
    with pytest.raises(TypeError, match="observation.*floating-point.*int64"):
        ActorAttentionNet(N, OBS, A, hidden=8)(torch.ones(4, N, OBS, dtype=torch.long))


def test_observation_and_action_batches_must_match():
    with pytest.raises(ValueError, match=_shape_msg("observation batch (4,)", "action batch (5,)")):
        AttentionCriticNet(N, OBS, A, hidden=8, n_heads=2)(torch.randn(4, N, OBS), torch.randint(A, (5, N)))


# -- actions ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", list(CRITICS))
@pytest.mark.parametrize("action", [
    torch.rand(4, N),  # float
    torch.ones(4, N, dtype=torch.bool),
    torch.rand(4, N, A),  # float one-hot / probabilities
])
def test_critics_reject_float_or_bool_actions(kind, action):
    with pytest.raises(TypeError, match=r"action.*integer action indices in \[0, 5\).*got dtype"):
        CRITICS[kind]()(_critic_td(action=action))


@pytest.mark.parametrize("kind", list(CRITICS))
def test_critics_reject_integer_one_hot_actions(kind):
    one_hot = torch.nn.functional.one_hot(torch.randint(A, (4, N)), A)
    with pytest.raises(ValueError, match=_shape_msg("action", f"n_agents={N}]", "(4, 3, 5)")):
        CRITICS[kind]()(_critic_td(action=one_hot))


@pytest.mark.parametrize("kind", list(CRITICS))
@pytest.mark.parametrize("value", [A, A + 3, -1])
def test_critics_reject_out_of_range_actions(kind, value):
    action = torch.randint(A, (4, N))
    action[2, 1] = value
    with pytest.raises(ValueError, match=re.escape("action holds indices outside [0, 5)")):
        CRITICS[kind]()(_critic_td(action=action))


@pytest.mark.parametrize("kind", list(CRITICS))
def test_critics_reject_actions_for_the_wrong_number_of_agents(kind):
    with pytest.raises(ValueError, match=_shape_msg("action", f"n_agents={N}]", "(4, 2)")):
        CRITICS[kind]()(_critic_td(action=torch.randint(A, (4, N - 1))))


# -- missing keys ----------------------------------------------------------------------------------


def test_actor_missing_observation_key_is_named():
    td = TensorDict({("agent", "obs"): torch.randn(4, N, OBS)}, [4])
    with pytest.raises(ValueError, match=re.escape("missing input key ('agent', 'observation')")):
        ActorAttention(N, OBS, A, hidden=8)(td)
    custom = ActorAttention(N, OBS, A, hidden=8, observation_key="pixels")
    with pytest.raises(ValueError, match="missing input key 'pixels'"):
        custom(td)


@pytest.mark.parametrize("kind", list(CRITICS))
@pytest.mark.parametrize("missing", ["observation", "action"])
def test_critic_missing_key_is_named(kind, missing):
    td = _critic_td()
    del td["agent", missing]
    with pytest.raises(ValueError, match=re.escape(f"missing input key ('agent', '{missing}')")):
        CRITICS[kind]()(td)


def test_modules_need_a_tensordict():
    with pytest.raises(TypeError, match="expects a TensorDict, got Tensor"):
        ActorAttention(N, OBS, A, hidden=8)(torch.randn(4, N, OBS))


@pytest.fixture
def loss(make_actor):
    return MAACLoss(make_actor(N, OBS, A, hidden=8), AttentionCritic(N, OBS, A, hidden=8, n_heads=2))


@pytest.mark.parametrize("key", [
    ("next", "agent", "reward"),
    ("next", "agent", "done"),
    ("next", "agent", "terminated"),
    ("next", "agent", "observation"),
    ("agent", "observation"),
    ("agent", "action"),
])
def test_loss_missing_key_is_named(loss, make_batch, key):
    data = make_batch((6,))
    del data[key]
    with pytest.raises(ValueError, match=re.escape(repr(key))):
        loss(data)


def test_loss_missing_next_is_named(loss, make_batch):
    data = make_batch((6,))
    del data["next"]
    with pytest.raises(ValueError, match=re.escape("('next', 'agent', 'reward')")):
        loss(data)


@pytest.mark.parametrize("shape", [(6, 1, 1), (6, N), (6, 1)])
def test_loss_rejects_reward_not_per_agent(loss, make_batch, shape):
    data = make_batch((6,))
    data["next", "agent", "reward"] = torch.randn(shape)
    with pytest.raises(ValueError, match=_shape_msg("('next', 'agent', 'reward')", "(6, 3, 1)", str(shape))):
        loss(data)


def test_loss_rejects_float_and_out_of_range_actions(loss, make_batch):
    data = make_batch((6,))
    data["agent", "action"] = torch.rand(6, N)
    with pytest.raises(TypeError, match="integer action indices"):
        loss(data)
    data["agent", "action"] = torch.full((6, N), A)
    with pytest.raises(ValueError, match="outside"):
        loss(data)


def test_loss_rejects_wrong_observation_width(loss, make_batch):
    data = make_batch((6,))
    data["agent", "observation"] = torch.randn(6, N, OBS + 1)
    with pytest.raises(ValueError, match=_shape_msg("observation", str((6, N, OBS + 1)))):
        loss(data)


# -- constructor arguments -------------------------------------------------------------------------


@pytest.mark.parametrize("n_agents", [1, 0, -2, 2.0, True, "3"])
@pytest.mark.parametrize("cls", [ActorAttentionNet, AttentionCriticNet, CentralisedMLPCriticNet])
def test_n_agents_must_be_an_int_of_at_least_two(cls, n_agents):
    with pytest.raises(ValueError, match=_shape_msg("n_agents", ">= 2", repr(n_agents))):
        cls(n_agents, OBS, A)


@pytest.mark.parametrize("name", ["obs_dim", "n_actions", "hidden"])
def test_sizes_must_be_positive_ints(name):
    kwargs = {"obs_dim": OBS, "n_actions": A, "hidden": 8, name: 0}
    with pytest.raises(ValueError, match=f"{name} must be an int >= 1, got 0"):
        ActorAttentionNet(N, kwargs["obs_dim"], kwargs["n_actions"], hidden=kwargs["hidden"])


def test_env_with_one_agent_is_rejected():
    with pytest.raises(ValueError, match="n_agents"):
        make_simple_spread_env(n_agents=1)


@pytest.fixture(scope="module")
def env():
    return make_simple_spread_env(seed=0)


@pytest.mark.parametrize("name", ["ac_head", "AC-HEAD", "", "maac", None, 3])
def test_invalid_variant_names(env, name):
    msg = re.escape(f"unknown variant {name!r}") + ".*ac-head, c-head, a-head, no-head"
    for build in (get_variant, lambda v: make_policy(env, v, hidden=8), lambda v: make_critic(env, v, hidden=8)):
        with pytest.raises(ValueError, match=msg):
            build(name)


def test_make_policy_needs_a_multi_agent_env():
    with pytest.raises(TypeError, match="group_map"):
        make_policy(object())


def test_make_policy_unknown_group(env):
    with pytest.raises(ValueError, match="unknown group 'robots'"):
        make_policy(env, group="robots")


# -- non-finite observations -----------------------------------------------------------------------


def _with(value, *where, shape=(4, N, OBS)):
    x = torch.randn(*shape)
    for index in where:
        x[index] = value
    return x


@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")])
def test_actor_rejects_non_finite_observation_naming_the_agent(value):
    net = ActorAttentionNet(N, OBS, A, hidden=8)
    with pytest.raises(ValueError, match=r"^observation of agent 1 is not finite \(NaN or inf in 1 of 216 values\)$"):
        net(_with(value, (2, 1, 5)))
    with pytest.raises(ValueError, match=r"observation of agents 0, 2 is not finite"):
        net(_with(value, (0, 0, 0), (3, 2, 17)))
    with pytest.raises(ValueError, match="observation of agent 0 is not finite"):
        ActorAttention(N, OBS, A, hidden=8)(_obs_td(_with(value, (1, 0, 3))))


def test_deterministic_policy_rejects_nan_observation(env):
    # Before the check: arg-max of NaN logits is action 0 for every agent, with NaN attention.
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    policy = make_policy(env, "ac-head", hidden=8)
    td = env.reset()
    td["agent", "observation"][1, 4] = float("nan")
    with set_exploration_type(ExplorationType.DETERMINISTIC), pytest.raises(
        ValueError, match="observation of agent 1 is not finite"
    ):
        policy(td)


@pytest.mark.parametrize("kind", list(CRITICS))
def test_critics_reject_non_finite_observation(kind):
    with pytest.raises(ValueError, match="observation of agent 2 is not finite"):
        CRITICS[kind]()(_critic_td(obs=_with(float("inf"), (0, 2, 1))))


def test_finite_values_whose_sum_overflows_are_accepted():
    # The check's fast path sums the observation; an overflowing sum must fall back, not fail.
    big = torch.full((4, N, OBS), 3e38)
    logits, _ = ActorAttentionNet(N, OBS, A, hidden=8)(big)
    assert logits.shape == (4, N, A)
    from torchrl_actor_attn._validation import check_agent_features

    check_agent_features(torch.full((4, N, OBS), 6e4, dtype=torch.float16), "observation", N, OBS)


def test_masked_input_others_must_be_finite_off_the_diagonal():
    net = ActorAttentionNet(N, OBS, A, hidden=8)
    obs = torch.randn(4, N, OBS)
    others = obs.unsqueeze(-3).expand(4, N, N, OBS).clone()
    others[:, 1, 1] = float("nan")  # agent 1's own slot: ignored (replaced by its observation)
    assert torch.isfinite(net(obs, others)[0]).all()
    others[2, 2, 0, 3] = float("inf")  # what agent 2's head sees of agent 0
    with pytest.raises(ValueError, match="others seen by the attention head of agent 2 is not finite"):
        net(obs, others)


@pytest.mark.parametrize("num_qvalue_nets", [1, 2])
@pytest.mark.parametrize("key", [("agent", "observation"), ("next", "agent", "observation")])
def test_loss_rejects_non_finite_observations_also_under_vmap(make_actor, make_batch, num_qvalue_nets, key):
    # With 2 Q-nets DiscreteSACLoss runs the critic under torch.vmap: the check must not break it.
    loss = MAACLoss(make_actor(N, OBS, A, hidden=8), AttentionCritic(N, OBS, A, hidden=8, n_heads=2),
                    num_qvalue_nets=num_qvalue_nets)
    data = make_batch((6,))
    out = loss(data)
    assert all(torch.isfinite(v).all() for k, v in out.items() if k.startswith("loss_"))
    data[key][3, 1, 0] = float("nan")
    with pytest.raises(ValueError, match="observation of agent 1 is not finite"):
        loss(data)
