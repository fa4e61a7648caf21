"""Continuous actions in TorchRL's stock :class:`~torchrl.objectives.SACLoss`: :func:`continuous_sac_loss`.

MAAC's discrete loss (:class:`~torchrl_actor_attn.objectives.MAACLoss`) takes the expectation over
each agent's actions; with continuous actions there is none to take, and the stock ``SACLoss``
(reparameterised sample, clipped double Q, learned alpha) already does what a continuous MAAC
needs once its keys name the group's entries. No subclass: the per-agent details live in the
modules (the critic's per-agent ``Q_i(o, a)`` ``[*B, N, 1]``, the policy's per-agent log-density
``[*B, N]``), whose shapes the stock loss reduces as it does for TorchRL's multi-agent SAC. Left
out: MAAC's regularisers of the critic's attention logits and the policy's logits (``MAACLoss``'s
``critic_attention_reg`` and ``actor_logits_reg``).
"""

from __future__ import annotations

from torchrl.objectives import SACLoss

from ..envs.specs import group_specs

__all__ = ["continuous_sac_loss"]


def continuous_sac_loss(env, policy, critic, **sac_kwargs) -> SACLoss:
    """TorchRL's stock :class:`~torchrl.objectives.SACLoss` on a continuous-action env's one group,
    with its keys set as TorchRL's multi-agent SAC sets them (``set_keys``) and SAC's target entropy
    of ``-action_dim`` per agent (``"auto"`` would take the whole group's ``-n_agents * action_dim``
    against one agent's log-density).

    Args:
        env: the env (its one group's keys and action width are read).
        policy, critic: :func:`~torchrl_actor_attn.make_policy` and
            :func:`~torchrl_actor_attn.make_critic` of that env (or any modules with these keys).
        **sac_kwargs: more keywords of ``SACLoss`` (``num_qvalue_nets``, ``alpha_init``, ...).

    Raises:
        ValueError: the env has several groups (one ``SACLoss`` reads one group's keys: build one
            per group with ``set_keys``, as ``tests/test_continuous.py`` does) or discrete actions.

    Example:
        >>> from torchrl_actor_attn import make_critic, make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_spread", continuous_actions=True)
        >>> loss = continuous_sac_loss(env, make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2))
        >>> loss.tensor_keys.state_action_value, float(loss.target_entropy)
        (('agent', 'state_action_value'), -5.0)
    """
    specs = group_specs(env)
    if not specs.continuous:
        raise ValueError(f"continuous_sac_loss needs one group of continuous actions, got {specs!r}")
    if len(specs) != 1:
        raise ValueError(f"continuous_sac_loss needs one group of continuous actions, got {specs!r}: one SACLoss "
                         "reads one group's keys (across groups, build a SACLoss per group with set_keys, "
                         "docs/continuous.md)")
    (group, spec), = specs.items()
    sac_kwargs.setdefault("target_entropy", -float(spec.n_actions))
    loss = SACLoss(policy, critic, **sac_kwargs)
    loss.set_keys(action=(group, "action"), state_action_value=(group, "state_action_value"),
                  reward=(group, "reward"), done=(group, "done"), terminated=(group, "terminated"),
                  log_prob=(group, "action_log_prob"))
    return loss
