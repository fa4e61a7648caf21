"""The policy and critic modules: plain ``nn.Module`` networks on ``[*batch, n_agents, features]``
tensors and their thin ``TensorDictModule`` wrappers.

* the actor-attention policy (:mod:`.actor`) and MAAC's attention critic or the centralised MLP
  critic (:mod:`.critic`), for one agent group or across several (``CrossGroup*``: every agent
  attends over every agent of every group, :mod:`.groups`);
* ``ac-local``'s actor over the entities of each agent's own observation (:mod:`.local_actor`);
* the attention maps (softmax, sparsemax, entmax15: :mod:`.attention_maps`), per-agent layers
  (:mod:`.agent_layers`) and reference controllers (:mod:`.scripted`).

:func:`make_policy` and :func:`make_critic` build any variant for any env of
:func:`~torchrl_actor_attn.envs.make_env`, reading its specs once
(:func:`~torchrl_actor_attn.envs.specs.group_specs`).
"""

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
