"""Shared test setup: one thread (the CI machine has two cores), seeded RNGs, tiny builders."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.modules import ProbabilisticActor

torch.set_num_threads(1)


@pytest.fixture(autouse=True)
def seed_rngs():
    """Seed torch, numpy and random for every test and restore their states afterwards."""
    torch_state = torch.random.get_rng_state()
    np_state = np.random.get_state()
    py_state = random.getstate()
    torch.manual_seed(0)
    np.random.seed(0)
    random.seed(0)
    yield
    torch.random.set_rng_state(torch_state)
    np.random.set_state(np_state)
    random.setstate(py_state)


def _make_actor(n_agents=3, obs_dim=18, n_actions=5, *, group="agent", **net_kwargs) -> ProbabilisticActor:
    """A categorical :class:`ProbabilisticActor` around :class:`ActorAttention`, without an env."""
    from torchrl_actor_attn import ActorAttention

    module = ActorAttention(n_agents, obs_dim, n_actions, group=group, **net_kwargs)
    return ProbabilisticActor(
        module,
        in_keys={"logits": (group, "logits")},
        out_keys=[(group, "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=(group, "action_log_prob"),
    )


def _make_batch(
    batch=(8,), n_agents=3, obs_dim=18, n_actions=5, *, group="agent", terminated=None
) -> TensorDict:
    """A replay-buffer-like transition batch in the PettingZoo wrapper's layout."""
    batch = tuple(batch)
    if terminated is None:
        terminated = torch.zeros(*batch, n_agents, 1, dtype=torch.bool)
    return TensorDict(
        {
            group: {
                "observation": torch.randn(*batch, n_agents, obs_dim),
                "action": torch.randint(n_actions, (*batch, n_agents)),
            },
            "next": {
                group: {
                    "observation": torch.randn(*batch, n_agents, obs_dim),
                    "reward": torch.randn(*batch, n_agents, 1),
                    "done": terminated.clone(),
                    "terminated": terminated.clone(),
                    "truncated": torch.zeros_like(terminated),
                }
            },
        },
        batch_size=batch,
    )


@pytest.fixture
def make_actor():
    """Factory fixture: ``make_actor(n_agents, obs_dim, n_actions, group=..., **net_kwargs)``."""
    return _make_actor


@pytest.fixture
def make_batch():
    """Factory fixture: ``make_batch(batch, n_agents, obs_dim, n_actions, group=..., terminated=...)``."""
    return _make_batch
