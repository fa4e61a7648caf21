"""MAAC's discrete soft actor-critic loss as a TorchRL loss module (a ``DiscreteSACLoss`` subclass)."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import DiscreteSACLoss
from torchrl.objectives.utils import distance_loss

from .._validation import check_positive, get_entry
from .recipe import ACTOR_LOSS_FORM, ALPHA_INIT, FIXED_ALPHA, MAAC_RECIPE, TARGET_ENTROPY

_ACTOR_LOSS_FORMS = ("sample", "expectation")
# The keys every agent group has its own of.
_GROUP_KEYS = ("action", "action_value", "reward", "done", "terminated", "logits", "actor_attention",
               "critic_attention", "critic_attention_logits")
_TD_ENTRIES = ("reward", "done", "terminated")
_REDUCTIONS = ("mean", "sum", "none")

# Always in the output; the two attention entropies only when the modules write attention.
_ALWAYS_OUT = (
    "loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy", "td_error", "q_value",
    "critic_attention_reg", "actor_logits_reg",
)


class MAACLoss(DiscreteSACLoss):
    """Multi-actor-attention-critic loss (Iqbal & Sha, 2019) with TorchRL's SAC machinery.

    Differences from :class:`~torchrl.objectives.DiscreteSACLoss`, all needed by a critic that
    reads the other agents' actions:

    * **critic target** ``y_i = r_i + gamma (1 - terminated) [Qbar_i(o', a') - alpha log pi_i(a'_i|o')]``
      with the next actions ``a'`` *sampled* for all agents (from the target policy when
      ``delay_actor=True``, as in MAAC's code) and evaluated by the target critic (the minimum
      over ``num_qvalue_nets``). Only ``terminated`` stops bootstrapping, so truncated episodes
      (all of simple_spread's) bootstrap. The TD(0) target comes from TorchRL's value estimator.
    * **actor**: fresh actions sampled for all agents; counterfactual baseline
      ``b_i = sum_a pi_i(a) Q_i(o, a, a_-i)``; ``actor_loss_form="sample"`` (MAAC) minimises
      ``log pi(a_i) * (alpha log pi(a_i) - (Q_i - b_i)).detach()``, ``"expectation"`` the exact
      ``sum_a pi(a) (alpha log pi(a) - Q_i(a))``.
    * **regularisers**: ``attention_reg * mean(critic attention logits**2)`` per head and agent
      is added to ``loss_qvalue``; ``logits_reg * mean(policy logits**2)`` per agent to ``loss_actor``.

    **Defaults: the recipe that learns, not MAAC's exact setting.** By default alpha is learned from
    ``alpha_init=0.1`` towards ``target_entropy=1.2`` nats and the actor loss is the exact
    expectation (the module constants ``ALPHA_INIT``, ``FIXED_ALPHA``, ``TARGET_ENTROPY``,
    ``ACTOR_LOSS_FORM``, which :class:`~torchrl_actor_attn.training.TrainConfig`'s defaults read).
    MAAC's exact setting (fixed alpha 0.01, sampled actor loss; ``MAAC_RECIPE``) kept the policy
    from learning on simple_spread in our runs (results/learning/early_recipe_check.json); it is
    one call away: ``MAACLoss.maac(policy, critic)``.

    **Reduction.** Every loss term is summed over agents (``loss_alpha``: averaged over agents, as the
    target entropy is per agent), then reduced over the batch by ``reduction`` (TorchRL's
    convention): ``"mean"`` (default) and ``"sum"`` give scalars, ``"none"`` one value per sample
    ``[*B]``. The regularisers (``critic_attention_reg`` in ``loss_qvalue``, ``actor_logits_reg`` in
    ``loss_actor``) are reduced the same way, so ``loss_qvalue - critic_attention_reg`` is the TD
    term under every reduction. Priority weights (prioritised replay) weight the TD, actor and
    alpha terms, not the regularisers. The diagnostics stay scalar under every reduction (the
    output's batch size is always ``[]``).

    **Output** (:attr:`out_keys`, exactly the keys :meth:`forward` writes): ``loss_qvalue``,
    ``loss_actor``, ``loss_alpha``; detached diagnostics ``alpha``, ``entropy`` (policy, mean over
    agents), ``td_error`` (mean), ``q_value`` (mean of the chosen Q), ``critic_attention_reg``,
    ``actor_logits_reg``, and ``actor_attention_entropy`` / ``critic_attention_entropy`` when the
    actor / critic lists the attention key among its out_keys (an actor that writes
    ``(group, "entity_attention")`` instead, as ``ac-local``'s, gets that one's entropy). The per-sample ``td_error`` is
    also written into the input under the priority key. Target networks are updated with
    TorchRL's :class:`~torchrl.objectives.SoftUpdate`.

    Args:
        actor_network: a probabilistic actor over categorical actions, e.g. :func:`make_policy`.
        qvalue_network: a critic writing ``action_value`` ``[*B, N, n_actions]`` from observations and
            *all* agents' actions, e.g. :func:`make_critic`.
        num_actions: number of actions (read from the critic when it has ``net.n_actions``).
        num_qvalue_nets: 1 (MAAC) or 2 (clipped double Q).
        alpha_init: initial entropy coefficient (MAAC: fixed ``1/reward_scale = 0.01``).
        fixed_alpha: keep alpha fixed (MAAC) or learn it towards ``target_entropy`` (default).
        target_entropy: target policy entropy in nats when alpha is learned (``"auto"``:
            ``0.98 log n_actions``, which kept simple_spread's policy near uniform).
        loss_function: critic regression loss (``"l2"``: MSE, as MAAC).
        delay_actor: sample next actions from a target copy of the policy (MAAC) or the current one.
        actor_loss_form: ``"expectation"`` (default) or ``"sample"`` (MAAC).
        attention_reg: weight of the critic attention-logit regulariser (MAAC: 1e-3).
        logits_reg: weight of the policy-logit regulariser (MAAC: 1e-3).
        group: the agent group; ``None`` reads it from the critic's ``action_value`` out-key.
        reduction: ``"mean"``, ``"sum"`` or ``"none"`` over the batch (see above).
        deactivate_vmap: replace the vmap over Q-nets by a loop.
        **kwargs: further keywords of :class:`~torchrl.objectives.DiscreteSACLoss` (e.g.
            ``min_alpha``, ``max_alpha``, ``use_prioritized_weights``).

    Example:
        >>> import torch
        >>> from torchrl_actor_attn import make_simple_spread_env, make_policy, make_critic
        >>> env = make_simple_spread_env(seed=0)
        >>> policy, critic = make_policy(env, hidden=16), make_critic(env, hidden=16)
        >>> loss = MAACLoss(policy, critic)  # learned alpha, expectation actor loss
        >>> data = env.rollout(4)
        >>> out = loss(data)
        >>> sorted(out.keys()) == sorted(loss.out_keys)
        True
        >>> (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
        >>> maac = MAACLoss.maac(policy, critic)  # MAAC's exact setting
        >>> round(float(maac(data)["alpha"]), 6), maac.actor_loss_form
        (0.01, 'sample')
        >>> MAACLoss(policy, critic, reduction="none")(data)["loss_qvalue"].shape
        torch.Size([4])
    """

    @dataclass
    class _AcceptedKeys(DiscreteSACLoss._AcceptedKeys):
        """Keys of :class:`DiscreteSACLoss` plus the attention and logit outputs of the modules.

        Attributes:
            logits: raw policy logits written by the actor (for the logit regulariser).
            actor_attention: actor-attention ``[*B, N, N]`` (diagnostics only).
            critic_attention: critic attention ``[*B, N, heads, N]`` (diagnostics only).
            critic_attention_logits: critic attention logits (for the attention regulariser).
        """

        logits: NestedKey = "logits"
        actor_attention: NestedKey = "actor_attention"
        critic_attention: NestedKey = "critic_attention"
        critic_attention_logits: NestedKey = "critic_attention_logits"

    default_keys = _AcceptedKeys
    # Replaced per instance in __init__ (the attention entropies depend on the modules).
    out_keys = list(_ALWAYS_OUT)

    def __init__(
        self,
        actor_network,
        qvalue_network,
        *,
        num_actions: int | None = None,
        num_qvalue_nets: int = 1,
        alpha_init: float = ALPHA_INIT,
        fixed_alpha: bool = FIXED_ALPHA,
        target_entropy: str | float = TARGET_ENTROPY,
        loss_function: str = "l2",
        delay_actor: bool = True,
        actor_loss_form: str = ACTOR_LOSS_FORM,
        attention_reg: float = 1e-3,
        logits_reg: float = 1e-3,
        group: str | None = None,
        reduction: str = "mean",
        deactivate_vmap: bool = False,
        **kwargs,
    ) -> None:
        if actor_loss_form not in _ACTOR_LOSS_FORMS:
            raise ValueError(f"actor_loss_form must be one of {_ACTOR_LOSS_FORMS}, got {actor_loss_form!r}")
        if reduction not in _REDUCTIONS:
            raise ValueError(f"reduction must be one of {_REDUCTIONS}, got {reduction!r}")
        if kwargs.get("scalar_output_mode") is not None:
            raise ValueError("scalar_output_mode is not used: MAACLoss keeps its diagnostics scalar under every reduction")
        if num_qvalue_nets not in (1, 2):
            raise ValueError(f"num_qvalue_nets must be 1 or 2, got {num_qvalue_nets!r}")
        check_positive(alpha_init, "alpha_init")
        for value, name in ((attention_reg, "attention_reg"), (logits_reg, "logits_reg")):
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if getattr(getattr(qvalue_network, "net", None), "continuous", False):
            raise ValueError("the critic is for continuous actions (Q(o, a)); MAACLoss is discrete SAC: train it with "
                             "TorchRL's SACLoss (torchrl_actor_attn.objectives.continuous_sac_loss)")
        if num_actions is None:
            num_actions = getattr(getattr(qvalue_network, "net", None), "n_actions", None)
        if num_actions is None:
            raise ValueError("num_actions is required when the critic does not expose net.n_actions")
        # Read by DiscreteSACLoss.__init__ (create_target_params for the actor).
        self.delay_actor = delay_actor
        super().__init__(
            actor_network,
            qvalue_network,
            action_space="categorical",
            num_actions=num_actions,
            num_qvalue_nets=num_qvalue_nets,
            loss_function=loss_function,
            alpha_init=alpha_init,
            fixed_alpha=fixed_alpha,
            target_entropy=target_entropy,
            reduction=reduction,
            # DiscreteSACLoss drops its scalars under reduction="none" unless told; ours stay scalar.
            scalar_output_mode="exclude" if reduction == "none" else None,
            deactivate_vmap=deactivate_vmap,
            **kwargs,
        )
        self.actor_loss_form = actor_loss_form
        self.attention_reg = attention_reg
        self.logits_reg = logits_reg
        # Modules across several agent groups (CrossGroup* in modules/actor.py, modules/critic.py) name their groups; the loss
        # then reads and writes (group, key) for each, with the tensor keys as the leaf names.
        cross = getattr(qvalue_network, "groups", None)
        self._groups = None if cross is None else list(cross.names)
        if self._groups is not None:
            if group is not None:
                raise ValueError(f"group={group!r} given, but the critic spans the groups {self._groups}")
            if list(getattr(getattr(actor_network, "groups", None), "names", [])) != self._groups:
                raise ValueError(f"the critic spans the groups {self._groups}; the actor must span the same "
                                 "groups in the same order (make_policy(env) on the same env)")
            if all((g, "actor_attention") not in actor_network.out_keys and (g, "entity_attention") in actor_network.out_keys
                   for g in self._groups):
                self.set_keys(actor_attention="entity_attention")  # ac-local's attention, over entities
        elif group is None:
            out_key = qvalue_network.out_keys[0]
            group = out_key[0] if isinstance(out_key, tuple) and len(out_key) > 1 else None
        if group is not None:
            keys = {name: (group, name) for name in _GROUP_KEYS + ("value", "log_prob")}
            if (group, "actor_attention") not in actor_network.out_keys and (group, "entity_attention") in actor_network.out_keys:
                keys["actor_attention"] = (group, "entity_attention")  # ac-local's attention, over entities
            self.set_keys(**keys)
        self._set_out_keys()

    @classmethod
    def maac(cls, actor_network, qvalue_network, **kwargs) -> MAACLoss:
        """The loss with MAAC's exact entropy setting (``MAAC_RECIPE``): alpha fixed at 0.01, sampled actor loss.

        Every other keyword is passed on; the three that the recipe fixes are refused.

        Example:
            >>> from torchrl_actor_attn import make_simple_spread_env, make_policy, make_critic
            >>> env = make_simple_spread_env(seed=0)
            >>> loss = MAACLoss.maac(make_policy(env, hidden=16), make_critic(env, hidden=16), num_qvalue_nets=2)
            >>> loss.actor_loss_form, round(float(loss._alpha), 6), loss.log_alpha.requires_grad
            ('sample', 0.01, False)
        """
        clash = sorted(set(kwargs) & set(MAAC_RECIPE))
        if clash:
            raise TypeError(
                f"MAACLoss.maac fixes {', '.join(clash)} (MAAC's exact setting {dict(MAAC_RECIPE)}); "
                "call MAACLoss(...) to choose them"
            )
        return cls(actor_network, qvalue_network, **MAAC_RECIPE, **kwargs)

    # -- keys ----------------------------------------------------------------------------------

    @property
    def group_keys(self) -> list:
        """The keys of each agent group (``action``, ``reward``, ``action_value``, ... as attributes):
        the tensor keys themselves for one group; ``(group, leaf)`` per group for modules across groups."""
        return list(self._group_keys)

    def _writes(self, module, name: str) -> bool:
        return all(getattr(keys, name) in module.out_keys for keys in self._group_keys)

    def _set_out_keys(self) -> None:
        """``out_keys`` = exactly what :meth:`forward` writes (it depends on the modules' out_keys)."""
        if getattr(self, "_groups", None) is None:  # one group: the tensor keys themselves
            self._group_keys = [self.tensor_keys]
        else:
            for name in _GROUP_KEYS:
                if not isinstance(getattr(self.tensor_keys, name), str):
                    raise ValueError(f"with modules across agent groups the loss reads (group, {name}) of every "
                                     f"group: set_keys({name}=...) takes a leaf name, got "
                                     f"{getattr(self.tensor_keys, name)!r}")
            self._group_keys = [SimpleNamespace(**{name: (g, getattr(self.tensor_keys, name)) for name in _GROUP_KEYS})
                                for g in self._groups]
        keys = list(_ALWAYS_OUT)
        if self._writes(self.actor_network, "actor_attention"):
            keys.append("actor_attention_entropy")
        if self._writes(self.qvalue_network, "critic_attention"):
            keys.append("critic_attention_entropy")
        self.out_keys = keys

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        # set_keys lands here: renamed attention keys change what forward writes.
        super()._forward_value_estimator_keys(**kwargs)
        if "_out_keys" in self.__dict__:  # not during DiscreteSACLoss.__init__
            self._set_out_keys()

    # -- helpers -------------------------------------------------------------------------------

    def _policy(self, tensordict: TensorDictBase, params) -> tuple[list, list, TensorDictBase]:
        """Run the actor on a copy: per group ``(action samples, log-probs [*B, n, A])``, and its outputs."""
        td = tensordict.select(*self.actor_network.in_keys, strict=False).clone(False)
        missing = [k for k in self.actor_network.in_keys if k not in td.keys(True)]
        if missing:
            raise ValueError(f"MAACLoss: the batch lacks the actor's input keys {missing}")
        with params.to_module(self.actor_network, preserve_module_state=False):
            if self._groups is None:
                dists = [self.actor_network.get_dist(td)]
            else:  # the cross-group module writes every group's logits, then one categorical per group
                self.actor_network.module[0](td)
                dists = [sampler.get_dist(td) for sampler in self.actor_network.module[1:]]
        # Losses reduce in float32 even when the modules run under bfloat16 autocast.
        log_probs = [torch.log_softmax(dist.logits.float(), dim=-1) for dist in dists]
        with torch.no_grad():
            actions = [dist.sample() for dist in dists]
        return actions, log_probs, td

    def _critic(self, tensordict: TensorDictBase, actions: list | None, params) -> TensorDictBase:
        """All Q-nets on (observations, actions): outputs with a leading ``num_qvalue_nets`` dim."""
        td = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        if actions is not None:
            td = td.clone(False)
            for keys, action in zip(self._group_keys, actions):
                td.set(keys.action, action)
        missing = [k for k in self.qvalue_network.in_keys if k not in td.keys(True)]
        if missing:
            raise ValueError(f"MAACLoss: the batch lacks the critic's input keys {missing}")
        if self.num_qvalue_nets == 1:
            # One Q-net (MAAC): vmap over a dim of size 1 only adds batching-rule overhead and
            # copies; call the critic once with the single parameter set (same values).
            with params[0].to_module(self.qvalue_network, preserve_module_state=False):
                out = self.qvalue_network(td).unsqueeze(0)
        else:
            out = self._vmap_qnetworkN0(td, params)
        # Float32 Q-values, so that the losses reduce in float32 under bfloat16 autocast too. The
        # attention outputs are cast where they are used (most calls do not use them, and casting
        # their strided views costs more than the products that made them).
        for keys in self._group_keys:
            out.set(keys.action_value, out.get(keys.action_value).float())
        return out

    @staticmethod
    def _gather(values: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``values[..., a]`` for ``values [*K, *B, N, A]`` and ``action [*B, N]`` -> ``[*K, *B, N]``."""
        index = action.unsqueeze(-1).expand(*values.shape[:-1], 1)
        return values.gather(-1, index).squeeze(-1)

    @staticmethod
    def _row_entropy(attentions: list[torch.Tensor]) -> torch.Tensor:
        """Mean entropy of the attention rows of every group (``0 log 0 = 0``; the zero diagonal adds nothing)."""
        rows = [-(a.float() * a.float().clamp_min(1e-12).log()).sum(-1) for a in attentions]
        return rows[0].mean() if len(rows) == 1 else torch.cat([r.flatten() for r in rows]).mean()

    def _reduce(self, per_sample: torch.Tensor, tensordict: TensorDictBase | None = None) -> torch.Tensor:
        """``reduction`` over the batch of a ``[*B]`` term; priority weights when ``tensordict`` is given."""
        weights = None if tensordict is None else self._maybe_get_priority_weight(tensordict)
        return self._reduce_loss(per_sample, weights=weights)

    # -- losses --------------------------------------------------------------------------------

    def _compute_target(self, tensordict: TensorDictBase) -> torch.Tensor:
        """TD(0) target ``[*B, N, 1]`` with sampled next actions for all agents (all groups' agents in order)."""
        return _cat(self._compute_targets(tensordict), -2)

    def _compute_targets(self, tensordict: TensorDictBase) -> list[torch.Tensor]:
        """Per group, the TD(0) target ``[*B, n, 1]`` with sampled next actions for all agents."""
        # TorchRL's value estimator would fail deep inside (reward) or silently fall back from a
        # missing terminated to done, which would stop bootstrapping at truncation: named here.
        entries = [{_next(getattr(keys, name)): get_entry(tensordict, _next(getattr(keys, name)), "MAACLoss")
                    for name in _TD_ENTRIES} for keys in self._group_keys]
        for key in self.actor_network.in_keys:  # the next observations (named with "next")
            get_entry(tensordict, _next(key), "MAACLoss")
        with torch.no_grad():
            next_td = tensordict.get("next")
            actor_params = self.target_actor_network_params if self.delay_actor else self.actor_network_params
            next_actions, next_log_probs, _ = self._policy(next_td, actor_params)
            next_q_td = self._critic(next_td, next_actions, self.target_qvalue_network_params)
            targets = []
            for keys, group_entries, next_action, next_log_prob in zip(
                self._group_keys, entries, next_actions, next_log_probs
            ):
                next_q = self._gather(next_q_td.get(keys.action_value), next_action).min(0).values
                next_value = (next_q - self._alpha * self._gather(next_log_prob, next_action)).unsqueeze(-1)
                for key, entry in group_entries.items():
                    if tuple(entry.shape) != tuple(next_value.shape):
                        raise ValueError(
                            f"MAACLoss: {key!r} must have shape [*batch, n_agents, 1] = {tuple(next_value.shape)}, "
                            f"got {tuple(entry.shape)}"
                        )
                if self._groups is None:
                    td = tensordict.clone(False)
                    td.set(("next", self.tensor_keys.value), next_value)
                    targets.append(self.value_estimator.value_estimate(td))
                else:  # the estimator reads its own keys: this group's entries under them
                    own = self.value_estimator.tensor_keys
                    td = TensorDict({_next(getattr(own, name)): entry for name, entry in
                                     zip(_TD_ENTRIES, group_entries.values())}, batch_size=tensordict.batch_size)
                    targets.append(self.value_estimator.value_estimate(td, next_value=next_value))
            return targets

    def qvalue_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        targets = self._compute_targets(tensordict)
        out = self._critic(tensordict, None, self.qvalue_network_params)
        td_losses, td_errors, chosen_values, regs, attentions = [], [], [], [], []
        for keys, target in zip(self._group_keys, targets):
            target = target.squeeze(-1)  # [*B, n]
            action = tensordict.get(keys.action)
            if action.shape != target.shape:
                raise ValueError(
                    f"MAACLoss: action {keys.action!r} has shape {tuple(action.shape)}, expected "
                    f"{tuple(target.shape)} (one index per agent)"
                )
            chosen = self._gather(out.get(keys.action_value), action)  # [K, *B, n]
            td_loss = distance_loss(chosen, target.expand_as(chosen), loss_function=self.loss_function)
            td_losses.append(td_loss.sum(0).sum(-1))  # summed over Q-nets and agents: [*B]
            td_errors.append((chosen - target).abs().detach().max(0).values)
            chosen_values.append(chosen.detach())
            logits = out.get(keys.critic_attention_logits, None)
            if logits is not None and self.attention_reg:
                logits = logits.float()
                n_others = logits.shape[-1] - 1
                # MAAC: 1e-3 * mean over batch and the other agents of logit**2, per head and agent;
                # per sample: summed over Q-nets, agents and heads, so that the batch mean is MAAC's.
                per_head = (logits**2).sum(-1) / n_others  # [K, *B, n, heads]
                regs.append(self.attention_reg * per_head.sum((-1, -2)).sum(0))
            if self._writes(self.qvalue_network, "critic_attention"):
                attentions.append(get_entry(out, keys.critic_attention, "MAACLoss (critic output)").detach())
        td_loss = _sum(td_losses)
        reg = self._reduce(_sum(regs) if regs else torch.zeros_like(td_loss))
        loss = self._reduce(td_loss, tensordict) + reg
        metadata = {"td_error": _cat(td_errors, -1), "q_value": _cat(chosen_values, -1).mean(),
                    "critic_attention_reg": reg.detach()}
        if attentions:
            metadata["critic_attention_entropy"] = self._row_entropy(attentions)
        return loss, metadata

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        actions, log_probs, actor_out = self._policy(tensordict, self.actor_network_params)
        with torch.no_grad():
            q_td = self._critic(tensordict, actions, self._cached_detached_qvalue_params)
        alpha = self._alpha
        per_agent, neg_entropy, regs, attentions = [], [], [], []
        for keys, action, log_prob in zip(self._group_keys, actions, log_probs):
            probs = log_prob.exp()
            q_all = q_td.get(keys.action_value).min(0).values  # [*B, n, A]
            if self.actor_loss_form == "sample":
                log_pi = self._gather(log_prob, action)
                baseline = (probs.detach() * q_all).sum(-1)
                advantage = self._gather(q_all, action) - baseline
                per_agent.append(log_pi * (alpha * log_pi - advantage).detach())
            else:
                per_agent.append((probs * (alpha * log_prob - q_all)).sum(-1))
            neg_entropy.append((probs * log_prob).sum(-1).detach())
            raw_logits = actor_out.get(keys.logits, None)
            if raw_logits is not None and self.logits_reg:
                # MAAC: 1e-3 * mean of logits**2 per agent; per sample: mean over actions, sum over agents.
                regs.append(self.logits_reg * (raw_logits.float() ** 2).mean(-1).sum(-1))
            if self._writes(self.actor_network, "actor_attention"):
                attentions.append(get_entry(actor_out, keys.actor_attention, "MAACLoss (actor output)").detach())
        per_sample = _cat(per_agent, -1).sum(-1)  # [*B]
        reg = self._reduce(_sum(regs) if regs else torch.zeros_like(per_sample))
        loss = self._reduce(per_sample, tensordict) + reg
        metadata = {"log_prob": _cat(neg_entropy, -1), "actor_logits_reg": reg.detach()}
        if attentions:
            metadata["actor_attention_entropy"] = self._row_entropy(attentions)
        return loss, metadata

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        loss_qvalue, meta_q = self.qvalue_loss(tensordict)
        loss_actor, meta_a = self.actor_loss(tensordict)
        log_prob = meta_a.pop("log_prob")  # sum_a pi log pi, [*B, N]
        # Averaged over agents: the target entropy is each agent's.
        loss_alpha = self._reduce(self._alpha_loss(log_prob).mean(-1), tensordict)
        tensordict.set(self.tensor_keys.priority, meta_q.pop("td_error").unsqueeze(-1))
        out = {
            "loss_qvalue": loss_qvalue,
            "loss_actor": loss_actor,
            "loss_alpha": loss_alpha,
            "alpha": self._alpha,
            "entropy": -log_prob.mean(),
            "td_error": tensordict.get(self.tensor_keys.priority).mean(),
            **meta_q,
            **meta_a,
        }
        td_out = TensorDict(out, batch_size=[])
        self._clear_weakrefs(
            tensordict, td_out, "actor_network_params", "qvalue_network_params",
            "target_actor_network_params", "target_qvalue_network_params",
        )
        return td_out


def _cat(parts: list[torch.Tensor], dim: int) -> torch.Tensor:
    """``parts`` joined along the agent dim ``dim`` (the one part of a single group as it is)."""
    return parts[0] if len(parts) == 1 else torch.cat(parts, dim=dim)


def _sum(parts: list[torch.Tensor]) -> torch.Tensor:
    """The groups' terms added in order (the one term of a single group as it is)."""
    total = parts[0]
    for part in parts[1:]:
        total = total + part
    return total


def _next(key: NestedKey) -> tuple:
    """``key`` under ``"next"``."""
    return ("next", *key) if isinstance(key, tuple) else ("next", key)
