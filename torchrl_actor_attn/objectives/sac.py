"""Continuous actions in TorchRL's stock :class:`~torchrl.objectives.SACLoss`: :func:`continuous_sac_loss`.

MAAC's discrete loss (:class:`~torchrl_actor_attn.objectives.MAACLoss`) takes the expectation over
each agent's actions; with continuous actions there is none to take, and the stock ``SACLoss``
(reparameterised sample, clipped double Q, learned alpha) already does what a continuous MAAC
needs once its keys name the group's entries. For one agent group no subclass is needed: the
per-agent details live in the modules (the critic's per-agent ``Q_i(o, a)`` ``[*B, N, 1]``, the
policy's per-agent log-density ``[*B, N]``), whose shapes the stock loss reduces as it does for
TorchRL's multi-agent SAC. Across groups, :class:`CrossGroupSACLoss` (a small subclass, for the
reason in its docstring). Left out: MAAC's regularisers of the critic's attention logits and the
policy's logits (``MAACLoss``'s ``critic_attention_reg`` and ``actor_logits_reg``).
"""

from __future__ import annotations

from types import SimpleNamespace

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import set_composite_lp_aggregate
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, ValueEstimators
from torchrl.objectives.utils import distance_loss

from ..envs.specs import group_specs

__all__ = ["CrossGroupSACLoss", "continuous_sac_loss"]


def continuous_sac_loss(env, policy, critic, **sac_kwargs) -> SACLoss:
    """TorchRL's stock :class:`~torchrl.objectives.SACLoss` on a continuous-action env's one group,
    with its keys set as TorchRL's multi-agent SAC sets them (``set_keys``) and SAC's target entropy
    of ``-action_dim`` per agent (``"auto"`` would take the whole group's ``-n_agents * action_dim``
    against one agent's log-density); on an env of several groups, :class:`CrossGroupSACLoss`.

    Args:
        env: the env (its one group's keys and action width are read).
        policy, critic: :func:`~torchrl_actor_attn.make_policy` and
            :func:`~torchrl_actor_attn.make_critic` of that env (or any modules with these keys).
        **sac_kwargs: more keywords of ``SACLoss`` (``num_qvalue_nets``, ``alpha_init``, ...).

    Raises:
        ValueError: the env has discrete actions, or several groups and modules that do not span them.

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
        raise ValueError(f"continuous_sac_loss needs continuous actions, got {specs!r}")
    if len(specs) > 1:
        groups = list(specs)
        for what, module in (("critic", critic), ("policy", policy)):
            if list(getattr(getattr(module, "groups", None), "names", [])) != groups:
                raise ValueError(f"the env has the groups {groups}: the {what} must span them in this order "
                                 "(make_policy(env) and make_critic(env), without group=)")
        return CrossGroupSACLoss(policy, critic, groups=groups, action_dims=[s.n_actions for s in specs.values()],
                                 **sac_kwargs)
    (group, spec), = specs.items()
    sac_kwargs.setdefault("target_entropy", -float(spec.n_actions))
    loss = SACLoss(policy, critic, **sac_kwargs)
    loss.set_keys(action=(group, "action"), state_action_value=(group, "state_action_value"),
                  reward=(group, "reward"), done=(group, "done"), terminated=(group, "terminated"),
                  log_prob=(group, "action_log_prob"))
    return loss


class CrossGroupSACLoss(SACLoss):
    """TorchRL's ``SACLoss`` across agent groups, for the continuous modules across groups.

    Why a subclass: one stock ``SACLoss`` reads one group's action, value, reward and done keys, and
    samples that group's action alone, in the actor loss and in the target. A critic across groups
    (:class:`~torchrl_actor_attn.modules.critic.CrossGroupAttentionCritic`) reads every group's
    action, so both need every group's action drawn from the current policy, as MAAC draws every
    agent's. This class does that with the policy's composite distribution and reduces over all
    agents of all groups. Everything else is ``SACLoss``'s: the Q ensemble under ``torch.vmap``,
    the target and detached parameters, alpha.

    Per agent ``i`` of group ``g`` (``N`` agents in all), with actions ``a ~ pi(.|o)`` of every group:

    * ``loss_actor = mean_i(alpha * log pi_i(a_i) - min_k Q_k,i(o, a))``;
    * ``loss_qvalue = mean_i sum_k (Q_k,i(o, a_data) - y_i)^2`` with the TD(0) target
      ``y_i = r_i + gamma * (1 - terminated_i) * min_k (Q'_k,i(o', a') - alpha * log pi_i(a'_i))``,
      ``a' ~ pi(.|o')`` (written out: the stock value estimators read one group's keys);
    * ``loss_alpha = -log(alpha) * mean_i(log pi_i(a_i) + target_entropy_i)``, with SAC's
      ``-action_dim`` of the agent's group.

    Args:
        actor_network: the continuous policy across groups (:func:`~torchrl_actor_attn.make_policy`).
        qvalue_network: the continuous critic across groups (:func:`~torchrl_actor_attn.make_critic`).
        groups: the group names, in the critic's order.
        action_dims: each group's action width.
        gamma: the discount (:meth:`make_value_estimator` sets it too).
        **kwargs: ``SACLoss``'s (``num_qvalue_nets``, ``alpha_init``, ``fixed_alpha``, ...).

    Example:
        >>> from torchrl_actor_attn import make_critic, make_policy
        >>> from torchrl_actor_attn.envs import make_env
        >>> env = make_env("simple_tag", seed=0, continuous_actions=True)
        >>> loss = continuous_sac_loss(env, make_policy(env, hidden=16), make_critic(env, hidden=16, n_heads=2))
        >>> with torch.no_grad():
        ...     batch = env.rollout(4, loss.actor_network)
        >>> sorted(loss(batch).keys())
        ['alpha', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue']
    """

    def __init__(self, actor_network, qvalue_network, *, groups: list[str], action_dims: list[int],
                 gamma: float = 0.99, **kwargs) -> None:
        kwargs.pop("target_entropy", None)  # per agent here: -action_dim of its group
        super().__init__(actor_network, qvalue_network, target_entropy=0.0, **kwargs)
        self.groups, self.gamma = list(groups), float(gamma)
        sizes = qvalue_network.groups.sizes
        per_agent = torch.cat([torch.full((n,), -float(d)) for n, d in zip(sizes, action_dims)])
        self.register_buffer("agent_target_entropy", per_agent)

    def _set_in_keys(self):
        # The stock one hashes its action key, a list for a composite policy (every group's action).
        nets = (self.actor_network, self.qvalue_network)
        groups = [k[0] for k in self.qvalue_network.out_keys if k[-1] == "state_action_value"]
        keys = [*(k for net in nets for k in net.in_keys), *(("next", *(k if isinstance(k, tuple) else (k,))) for k in self.actor_network.in_keys),
                *(("next", g, name) for g in groups for name in ("reward", "done", "terminated"))]
        self._in_keys = list(dict.fromkeys(keys))

    @property
    def group_keys(self) -> list[SimpleNamespace]:
        """Each group's reward key (read by :class:`~torchrl_actor_attn.training.MAACUpdater`)."""
        return [SimpleNamespace(reward=(g, "reward")) for g in self.groups]

    def make_value_estimator(self, value_type=None, **hyperparams):
        """Only TD(0), written out in the target; ``gamma`` is kept."""
        if value_type not in (None, ValueEstimators.TD0):
            raise ValueError(f"CrossGroupSACLoss computes TD(0) targets; got {value_type}")
        self.gamma = float(hyperparams.get("gamma", self.gamma))
        return self

    def _joint(self, td: TensorDictBase, name: str) -> torch.Tensor:
        """Every group's ``(group, name)`` joined on the agent dim: ``[*B, N, ...]``."""
        return torch.cat([td.get((g, name)) for g in self.groups], dim=-2)

    def _sample(self, td: TensorDictBase) -> tuple[TensorDictBase, torch.Tensor]:
        """Every group's reparameterised action and the joint log-density ``[*B, N]``."""
        with set_exploration_type(ExplorationType.RANDOM), set_composite_lp_aggregate(False), \
                self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            dist = self.actor_network.get_dist(td)
            action = dist.rsample()
            log_prob = dist.log_prob(action)
        return action, torch.cat([log_prob.get((g, "action_log_prob")) for g in self.groups], dim=-1)

    def _q(self, td: TensorDictBase, actions: TensorDictBase | None, params) -> torch.Tensor:
        """``Q_k,i`` ``[num_qvalue_nets, *B, N]`` of ``td``'s observations and ``actions`` (None: ``td``'s)."""
        td_q = td.select(*self.qvalue_network.in_keys, strict=False)
        if actions is not None:
            td_q.update(actions)
        out = self._vmap_qnetworkN0(td_q, params)
        return self._joint(out, "state_action_value").squeeze(-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        alpha = self._alpha
        with torch.no_grad():
            nxt = tensordict.get("next").copy()
            next_action, next_log_prob = self._sample(nxt)
            next_value = (self._q(nxt, next_action, self.target_qvalue_network_params) - alpha * next_log_prob).min(0)[0]
            reward = self._joint(tensordict.get("next"), "reward").squeeze(-1)
            terminated = self._joint(tensordict.get("next"), "terminated").squeeze(-1)
            target = reward + self.gamma * (~terminated).to(reward.dtype) * next_value
        pred = self._q(tensordict, None, self.qvalue_network_params)
        loss_qvalue = distance_loss(pred, target.expand_as(pred), loss_function=self.loss_function).sum(0).mean()
        action, log_prob = self._sample(tensordict)
        min_q = self._q(tensordict, action, self._cached_detached_qvalue_params).min(0)[0]
        loss_actor = (alpha * log_prob - min_q).mean()
        loss_alpha = (-self.log_alpha * (log_prob.detach() + self.agent_target_entropy)).mean()
        return TensorDict({"loss_actor": loss_actor, "loss_qvalue": loss_qvalue, "loss_alpha": loss_alpha,
                           "alpha": alpha, "entropy": -log_prob.detach().mean()}, [])
