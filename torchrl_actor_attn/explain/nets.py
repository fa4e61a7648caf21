"""Which attention nets a policy holds: the one the explanation suites work on."""

from __future__ import annotations

import torch

from .._validation import check_int
from ..modules.actor import ActorAttentionNet
from ..modules.local_actor import LocalActorAttention, LocalActorAttentionNet

__all__ = ["actor_net", "reinitialized_actor"]


def actor_net(policy) -> ActorAttentionNet | LocalActorAttentionNet:
    """The attention actor net inside a policy (or the net itself): an
    :class:`~torchrl_actor_attn.ActorAttentionNet` (attention over the other agents) or ac-local's
    :class:`~torchrl_actor_attn.modules.local_actor.LocalActorAttentionNet` (over the entity slots of
    each agent's own observation).

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> type(actor_net(make_policy(make_simple_spread_env(), hidden=8))).__name__
        'ActorAttentionNet'
        >>> type(actor_net(make_policy(make_simple_spread_env(), "ac-local", hidden=8))).__name__
        'LocalActorAttentionNet'
    """
    # A policy across groups holds one ActorAttentionNet over the block of all agents' observations
    # (CrossGroupActorAttentionNet): the suite works on that net and on block observations.
    kinds = (ActorAttentionNet, LocalActorAttentionNet)
    if isinstance(policy, kinds):
        net = policy
    elif isinstance(policy, torch.nn.Module):
        nets = [m for m in policy.modules() if isinstance(m, kinds)]
        if len(nets) != 1:
            raise TypeError(f"expected one ActorAttentionNet (or LocalActorAttentionNet) inside the policy, found "
                            f"{len(nets)} (the suite takes a policy of one agent group)")
        net = nets[0]
    else:
        raise TypeError(f"expected a policy module or an ActorAttentionNet, got {type(policy).__name__}")
    if isinstance(net, ActorAttentionNet) and not net.head:
        raise ValueError("the actor has no attention head (variant without actor-attention)")
    return net


def _local_actors(policy) -> dict[str, LocalActorAttentionNet] | None:
    """``{group: net}`` of an ac-local policy across several groups, else ``None``."""
    if not isinstance(policy, torch.nn.Module):
        return None
    actors = [m for m in policy.modules() if isinstance(m, LocalActorAttention)]
    return {a.in_keys[0][0]: a.module for a in actors} if len(actors) > 1 else None


def _cross_groups(policy):
    """The :class:`~torchrl_actor_attn.modules.groups.AgentGroups` of a policy across groups, else ``None``."""
    groups = getattr(policy, "groups", None)
    return groups if groups is not None and len(groups) > 1 else None


def reinitialized_actor(policy, seed: int = 0) -> ActorAttentionNet | LocalActorAttentionNet:
    """A freshly initialised copy of the policy's actor net (same architecture, new weights).

    The sanity check of :func:`~torchrl_actor_attn.explain.faithfulness.faithfulness`: an untrained actor's attention carries no learned
    meaning, so masking its most-attended agent should not matter systematically more.

    Example:
        >>> net = ActorAttentionNet(3, 18, 5, hidden=8)
        >>> fresh = reinitialized_actor(net, seed=1)
        >>> bool(torch.equal(fresh.encoder.weight, net.encoder.weight)), fresh.hidden
        (False, 8)
    """
    net = actor_net(policy)
    seed = check_int(seed, "seed", 0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if isinstance(net, LocalActorAttentionNet):
            return LocalActorAttentionNet(net.layout, net.n_actions, hidden=net.hidden, attend_dim=net.attend_dim,
                                          self_only=net.self_only, attention=net.attention)
        fresh = ActorAttentionNet(net.n_agents, net.obs_dim, net.n_actions, hidden=net.hidden, head=True,
                                  share_encoder=net.share_encoder, share_head=net.share_head, uniform=net.uniform,
                                  attention=net.attention)
    if _cross_groups(policy) is not None:
        fresh.groups = policy.groups  # the agents' groups and action counts, for the suite
    return fresh
