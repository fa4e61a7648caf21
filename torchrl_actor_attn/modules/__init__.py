"""The policy and critic modules: plain ``nn.Module`` networks on ``[*batch, n_agents, features]``
tensors and their thin ``TensorDictModule`` wrappers."""

from .actor import ActorAttention, ActorAttentionNet, make_policy
from .agent_layers import AgentLinear, AgentMLP
from .critic import (
    AttentionCritic,
    AttentionCriticNet,
    CentralisedMLPCriticNet,
    MLPCritic,
    make_critic,
)

__all__ = [
    "ActorAttention",
    "ActorAttentionNet",
    "AgentLinear",
    "AgentMLP",
    "AttentionCritic",
    "AttentionCriticNet",
    "CentralisedMLPCriticNet",
    "MLPCritic",
    "make_critic",
    "make_policy",
]
