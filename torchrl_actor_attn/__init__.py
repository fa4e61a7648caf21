"""torchrl_actor_attn: explainable attention-based multi-agent RL (Itaya et al.) as TorchRL components."""

from .actor import ActorAttention, ActorAttentionNet, make_policy
from .critic import (
    AttentionCritic,
    AttentionCriticNet,
    CentralisedMLPCriticNet,
    MLPCritic,
    make_critic,
)
from .env import BatchedSimpleSpreadEnv, ObservationLayout, SimpleSpreadEnv, make_simple_spread_env
from .loss import MAACLoss
from .variants import VARIANTS, Variant, get_variant

__all__ = [
    "ActorAttention",
    "ActorAttentionNet",
    "AttentionCritic",
    "BatchedSimpleSpreadEnv",
    "AttentionCriticNet",
    "CentralisedMLPCriticNet",
    "MAACLoss",
    "MLPCritic",
    "ObservationLayout",
    "SimpleSpreadEnv",
    "VARIANTS",
    "Variant",
    "get_variant",
    "make_critic",
    "make_policy",
    "make_simple_spread_env",
]
