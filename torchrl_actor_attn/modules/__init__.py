"""The policy and critic modules: plain ``nn.Module`` networks on ``[*batch, n_agents, features]``
tensors and their thin ``TensorDictModule`` wrappers."""

from .actor import ActorAttention, ActorAttentionNet, CrossGroupActorAttention, make_policy
from .agent_layers import AgentLinear, AgentMLP
from .critic import (
    AttentionCritic,
    AttentionCriticNet,
    CentralisedMLPCriticNet,
    CrossGroupAttentionCritic,
    CrossGroupMLPCritic,
    MLPCritic,
    make_critic,
)
from .groups import AgentGroupSpec

__all__ = [
    "ActorAttention",
    "ActorAttentionNet",
    "AgentGroupSpec",
    "AgentLinear",
    "AgentMLP",
    "AttentionCritic",
    "AttentionCriticNet",
    "CentralisedMLPCriticNet",
    "CrossGroupActorAttention",
    "CrossGroupAttentionCritic",
    "CrossGroupMLPCritic",
    "MLPCritic",
    "make_critic",
    "make_policy",
]
