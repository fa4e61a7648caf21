"""The paper's model variants (Tables I and II) as named, validated configurations."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Variant:
    """Which attention heads a model has and which actor parts all agents share.

    Attributes:
        name: the variant's name, as used on the command line.
        actor_head: the actor has a per-agent attention head (actor-attention).
        critic_head: the critic is MAAC's attention critic (otherwise a centralised MLP).
        share_encoder: all agents share the actor's observation encoder ("MLP").
        share_head: all agents share the actor's attention head.
        uniform_actor: the actor-attention is fixed at ``1/(N-1)`` on every other agent (MAAC's
            "uniform" ablation applied to the actor), with the same parameters and code path.
        uniform_critic: the critic's attention is fixed at ``1/(N-1)`` ("MAAC (Uniform)").
        local_actor: the actor's head attends over the entities of the agent's *own* observation
            (landmarks and other agents; :mod:`~torchrl_actor_attn.modules.local_actor`), so the
            policy needs no other agent's state (decentralised execution).
    """

    name: str
    actor_head: bool
    critic_head: bool
    share_encoder: bool = False
    share_head: bool = False
    uniform_actor: bool = False
    uniform_critic: bool = False
    local_actor: bool = False


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        # Table I: where the attention heads are.
        Variant("ac-head", actor_head=True, critic_head=True),
        Variant("c-head", actor_head=False, critic_head=True),
        Variant("a-head", actor_head=True, critic_head=False),
        Variant("no-head", actor_head=False, critic_head=False),
        # Table II: what the actor shares between agents (both heads present).
        Variant("mlp-share", actor_head=True, critic_head=True, share_encoder=True),
        Variant("head-share", actor_head=True, critic_head=True, share_head=True),
        Variant("mlp-head-share", actor_head=True, critic_head=True, share_encoder=True, share_head=True),
        # MAAC's uniform-attention control (Iqbal & Sha 2019): every weight 1/(N-1).
        Variant("c-uniform", actor_head=False, critic_head=True, uniform_critic=True),
        Variant("ac-uniform", actor_head=True, critic_head=True, uniform_actor=True, uniform_critic=True),
        # Beyond the paper: actor-attention over each agent's own observation (its conclusion's next step).
        Variant("ac-local", actor_head=True, critic_head=True, local_actor=True),
    )
}


def get_variant(variant: str | Variant) -> Variant:
    """Look a variant up by name.

    Example:
        >>> get_variant("c-head").actor_head
        False
        >>> get_variant("nope")
        Traceback (most recent call last):
        ...
        ValueError: unknown variant 'nope'; expected one of ac-head, c-head, a-head, no-head, mlp-share, head-share, mlp-head-share, c-uniform, ac-uniform, ac-local
    """
    if isinstance(variant, Variant):
        return variant
    if not isinstance(variant, str) or variant not in VARIANTS:
        raise ValueError(f"unknown variant {variant!r}; expected one of {', '.join(VARIANTS)}")
    return VARIANTS[variant]
