"""The actor-attention policy: per-agent attention over the other agents, whose weights explain the action."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import torch
from tensordict.nn import ProbabilisticTensorDictModule, ProbabilisticTensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import ProbabilisticActor

from .._validation import (
    CheckedModule,
    check_agent_features,
    check_finite_per_agent,
    check_n_agents,
    check_positive_int,
)
from ..envs.specs import EntityLayoutError
from ..variants import Variant, get_variant
from .agent_layers import AgentLinear, AgentMLP, key_value_agent_major, others_index
from .attention_maps import attention_weights, check_attention_map
from .groups import AgentGroups, AgentGroupSpec, CrossGroupModule, GroupSpecs, group_specs


class ActorAttentionNet(nn.Module):
    """Per-agent actor with an attention head over the other agents (Itaya et al., Fig. 1-2).

    For every agent ``i`` (own parameters unless shared):

    * encoder ``E_i`` turns every agent's observation into a feature, ``e_ij = E_i(s_j)``;
    * attention head: query ``q_i = W^q_i e_ii``, keys ``k_ij = W^k_i e_ij`` and values
      ``v_ij = LeakyReLU(W^v_i e_ij)`` for ``j != i``;
      ``att_ij = softmax_j(q_i . k_ij / sqrt(d))`` (the actor-attention), ``x_i = sum_j att_ij v_ij``;
    * MLP actor ``h_i = LeakyReLU(M_i(s_i))``;
    * policy net ``logits_i = P_i([h_i, x_i])``.

    Agent ``i``'s parameters touch only agent ``i``'s outputs. With ``head=False`` it is MAAC's
    actor (an MLP of the agent's own observation) and no attention is returned. All agents run in
    one batched call.

    Args:
        n_agents: number of agents (>= 2).
        obs_dim: width of one agent's observation.
        n_actions: number of discrete actions.
        hidden: hidden width (MAAC: 128).
        attend_dim: width of the attention head's query, key and value (as one MAAC critic head:
            32). The projections run on all ``N^2`` agent pairs, so this sets most of the actor's cost.
        head: whether the actor has an attention head.
        share_encoder: one encoder ``E`` for all agents ("mlp-share").
        share_head: one attention head (``W^q, W^k, W^v``) for all agents ("head-share").
        uniform: fix the attention at ``1/(N-1)`` on every other agent (the uniform control): the
            query is multiplied by zero, so the parameters and the code path stay the same.
        attention: the mapping from scores to weights, ``"softmax"`` (the paper's), ``"sparsemax"``
            or ``"entmax15"`` (:mod:`~torchrl_actor_attn.modules.attention_maps`: exact zeros, so an
            agent with weight 0 has no local influence on the action).

    Forward:
        ``observation [*B, n_agents, obs_dim]`` -> ``(logits [*B, n_agents, n_actions],
        attention [*B, n_agents, n_agents])``; ``attention`` is ``None`` when ``head=False``.

        Optional ``attention [*B, n_agents, n_agents]`` replaces the head's weights by the given
        ones (its ``j != i`` entries; the values and policy net stay the model's), e.g. to search for
        other weights with the same action (:func:`~torchrl_actor_attn.explain.sanity.adversarial_attention`).

        Optional ``others [*B, n_agents(i), n_agents(j), obs_dim]`` overrides what each agent's
        attention head sees of the other agents: agent ``i`` encodes ``others[..., i, j, :]``
        instead of ``s_j`` (keys and values of ``j`` in ``i``'s head). The diagonal is ignored:
        agent ``i``'s query and MLP actor always read its own observation. Used to mask one
        agent's input to another agent's head (:mod:`torchrl_actor_attn.explain`); ``None``
        (the default) is the ordinary forward pass.

    Example:
        >>> net = ActorAttentionNet(3, 18, 5, hidden=16)
        >>> logits, att = net(torch.randn(4, 3, 18))
        >>> logits.shape, att.shape
        (torch.Size([4, 3, 5]), torch.Size([4, 3, 3]))
        >>> bool(torch.allclose(att.sum(-1), torch.ones(4, 3))), att.diagonal(dim1=-2, dim2=-1).abs().max().item()
        (True, 0.0)
        >>> obs = torch.randn(4, 3, 18)
        >>> others = obs.unsqueeze(-3).expand(4, 3, 3, 18)  # every agent sees the true s_j
        >>> bool(torch.allclose(net(obs, others)[0], net(obs)[0]))
        True
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        *,
        hidden: int = 128,
        attend_dim: int = 32,
        head: bool = True,
        share_encoder: bool = False,
        share_head: bool = False,
        uniform: bool = False,
        attention: str = "softmax",
    ) -> None:
        super().__init__()
        check_n_agents(n_agents)
        self.attention = check_attention_map(attention, "attention")
        for value, name in (
            (obs_dim, "obs_dim"), (n_actions, "n_actions"), (hidden, "hidden"), (attend_dim, "attend_dim")
        ):
            check_positive_int(value, name)
        if not head and (share_encoder or share_head or uniform or attention != "softmax"):
            raise ValueError("share_encoder/share_head/uniform/attention need the attention head (head=True)")
        self.n_agents, self.obs_dim, self.n_actions, self.hidden = n_agents, obs_dim, n_actions, hidden
        self.attend_dim = attend_dim
        self.head, self.share_encoder, self.share_head = head, share_encoder, share_head
        self.uniform = bool(uniform)
        if not head:
            self.policy = AgentMLP(n_agents, [obs_dim, hidden, hidden, n_actions])
            return
        self.encoder = AgentLinear(n_agents, obs_dim, hidden, shared=share_encoder)
        self.query = AgentLinear(n_agents, hidden, attend_dim, shared=share_head, bias=False)
        self.key = AgentLinear(n_agents, hidden, attend_dim, shared=share_head, bias=False)
        self.value = AgentLinear(n_agents, hidden, attend_dim, shared=share_head)
        self.mlp_actor = AgentLinear(n_agents, obs_dim, hidden)
        self.policy = AgentMLP(n_agents, [hidden + attend_dim, hidden, n_actions])

    def forward(
        self, observation: torch.Tensor, others: torch.Tensor | None = None, *, attention: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        check_agent_features(observation, "observation", self.n_agents, self.obs_dim)
        if (others is not None or attention is not None) and not self.head:
            raise ValueError("others= and attention= need the attention head (head=True)")
        if others is not None:
            others = self._check_others(others, observation)
        if attention is not None:
            n, lead = self.n_agents, tuple(observation.shape[:-2])
            if not isinstance(attention, torch.Tensor) or tuple(attention.shape) != (*lead, n, n):
                raise ValueError(f"attention must be a tensor of shape [*batch, n_agents, n_agents] = {[*lead, n, n]}, "
                                 f"got {list(getattr(attention, 'shape', [type(attention).__name__]))}")
        if attention is None:
            return self._compute(observation, others)
        return self._compute(observation, others, attention)

    def _compute(
        self, observation: torch.Tensor, others: torch.Tensor | None, weights: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        # The arithmetic of forward() on validated inputs: tensor ops only, no checks.
        if not self.head:
            return self.policy.forward_agent_major(observation.movedim(-2, 0)).movedim(0, -2), None
        act = nn.functional.leaky_relu
        n, d = self.n_agents, self.attend_dim
        # Agent-major throughout ([N, ...]): every per-agent layer is one baddbmm on contiguous
        # memory. Agent i's head only needs the N-1 *other* agents, so keys and values are computed
        # for the pairs (i, j != i) alone, ordered by ``idx[i] = [j for j != i]``.
        idx = others_index(n, observation.device)  # [N, N-1]
        obs = observation.movedim(-2, 0)  # [N, *B, F]
        if others is None and self.share_encoder:
            # One encoder: e_j = E(s_j) is the same for every i, so encode N rows, not N^2.
            e_own = act(self.encoder.forward_agent_major(obs))  # [N, *B, H]
            e_oth = e_own[idx]  # [N(i), N-1, *B, H]
        else:
            if others is None:
                seen = obs[idx]  # [N(i), N-1, *B, F]: s_j for j != i
            else:
                seen = others.movedim(-3, 0).movedim(-2, 1)
                seen = seen[torch.arange(n, device=idx.device).unsqueeze(-1), idx]  # others[..., i, j != i, :]
            # e_ij = E_i(s_j): agent i's encoder on what it sees of agent j; e_ii = E_i(s_i).
            e_own = act(self.encoder.forward_agent_major(obs))
            e_oth = act(self.encoder.forward_agent_major(seen))
        q = self.query.forward_agent_major(e_own)  # [N, *B, d]
        if self.uniform:  # zero scores: softmax gives exactly 1/(N-1), with the same graph
            q = q * 0.0
        k, v = key_value_agent_major(self.key, self.value, e_oth)  # [N, N-1, *B, d] each
        v = act(v)
        scores = (k * q.unsqueeze(1)).sum(-1) / math.sqrt(d)  # [N(i), N-1, *B]
        if weights is None:
            att = attention_weights(scores, self.attention, dim=1)
        else:  # given weights [*B, N, N] (explain's adversarial search): their j != i entries, as att's layout
            w = weights.movedim(-2, 0)  # [N, *B, N]
            att = w.gather(-1, idx.view(n, *(1,) * (w.dim() - 2), n - 1).expand(*w.shape[:-1], n - 1)).movedim(-1, 1)
        x = (att.unsqueeze(-1).to(v.dtype) * v).sum(1)  # [N, *B, d]
        h = act(self.mlp_actor.forward_agent_major(obs))
        logits = self.policy.forward_agent_major(torch.cat([h, x], dim=-1)).movedim(0, -2)
        # [*B, N, N] with an exact zero diagonal: row i holds att_ij at the columns j != i.
        att = att.movedim(1, -1).movedim(0, -2)  # [*B, N(i), N-1]
        attention = att.new_zeros(*att.shape[:-1], n).scatter(-1, idx.expand(*att.shape[:-2], n, n - 1), att)
        return logits, attention

    def _check_others(self, others: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        """Validate ``others`` and put each agent's own observation on its diagonal."""
        if not isinstance(others, torch.Tensor):
            raise TypeError(f"others must be a tensor or None, got {type(others).__name__}")
        if not others.is_floating_point():
            raise TypeError(f"others must be a floating-point tensor, got dtype {others.dtype}")
        n, lead = self.n_agents, tuple(observation.shape[:-2])
        if tuple(others.shape) != (*lead, n, n, self.obs_dim):
            raise ValueError(
                f"others must have shape [*batch, n_agents, n_agents, obs_dim] = "
                f"{[*lead, n, n, self.obs_dim]} (batch of the observation), got {list(others.shape)}"
            )
        eye = torch.eye(n, dtype=torch.bool, device=observation.device).unsqueeze(-1)
        own = observation.unsqueeze(-3).expand(*lead, n, n, self.obs_dim)
        others = torch.where(eye, own, others.to(observation.dtype))
        # Checked after the diagonal is replaced: a NaN there is never read.
        check_finite_per_agent(others, "others seen by the attention head", agent_dim=-3)
        return others


class ActorAttention(CheckedModule):
    """TensorDict wrapper of :class:`ActorAttentionNet`: observation in, logits and actor-attention out.

    Args:
        n_agents: number of agents.
        obs_dim: width of one agent's observation.
        n_actions: number of discrete actions.
        group: the agent group of the env (``"agent"`` for PettingZoo's simple_spread).
        observation_key: input key; defaults to ``(group, "observation")``.
        logits_key: output key of the action logits; defaults to ``(group, "logits")``.
        attention_key: output key of the actor-attention; defaults to ``(group, "actor_attention")``.
            Not written when ``head=False``.
        **net_kwargs: ``hidden``, ``attend_dim``, ``head``, ``share_encoder``, ``share_head``, ``uniform``,
            ``attention`` of the network.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = ActorAttention(3, 18, 5, hidden=16)
        >>> td = actor(TensorDict({("agent", "observation"): torch.randn(2, 3, 18)}, [2]))
        >>> td["agent", "logits"].shape, td["agent", "actor_attention"].shape
        (torch.Size([2, 3, 5]), torch.Size([2, 3, 3]))
    """

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        n_actions: int,
        *,
        group: str = "agent",
        observation_key: NestedKey | None = None,
        logits_key: NestedKey | None = None,
        attention_key: NestedKey | None = None,
        **net_kwargs,
    ) -> None:
        net = ActorAttentionNet(n_agents, obs_dim, n_actions, **net_kwargs)
        out_keys = [logits_key or (group, "logits")]
        if net.head:
            out_keys.append(attention_key or (group, "actor_attention"))
        super().__init__(
            _DropNone(net), in_keys=[observation_key or (group, "observation")], out_keys=out_keys
        )

    @property
    def net(self) -> ActorAttentionNet:
        """The wrapped plain network (registered once, under ``module``)."""
        return self.module.net


class _DropNone(nn.Module):
    """Returns only the non-``None`` outputs so that a head-less actor has one out_key."""

    def __init__(self, net: ActorAttentionNet) -> None:
        super().__init__()
        self.net = net

    def forward(self, observation):
        logits, attention = self.net(observation)
        return logits if attention is None else (logits, attention)


class CrossGroupActorAttentionNet(nn.Module):
    """:class:`~torchrl_actor_attn.modules.ActorAttentionNet` over the agents of every group.

    Forward:
        one observation ``[*B, n_g, obs_dim_g]`` per group -> the logits ``[*B, n_g, n_actions_g]``
        of every group, then (with a head) the actor-attention ``[*B, n_g, N]`` of every group.

    Args:
        group_map: group name -> :class:`~torchrl_actor_attn.envs.specs.AgentGroupSpec`.
        **net_kwargs: ``hidden``, ``attend_dim``, ``head``, ``share_encoder``, ``share_head``,
            ``uniform``, ``attention`` of :class:`~torchrl_actor_attn.modules.ActorAttentionNet`.

    Example:
        >>> net = CrossGroupActorAttentionNet({"adversary": AgentGroupSpec(3, 16, 5),
        ...                                    "agent": AgentGroupSpec(1, 14, 5)}, hidden=16)
        >>> logits_adv, logits_prey, att_adv, att_prey = net(torch.randn(2, 3, 16), torch.randn(2, 1, 14))
        >>> att_prey.shape, att_prey[:, 0, 3].tolist()  # the prey ranks the 3 adversaries, not itself
        (torch.Size([2, 1, 4]), [0.0, 0.0])
    """

    def __init__(self, group_map: Mapping[str, AgentGroupSpec], **net_kwargs) -> None:
        super().__init__()
        self.groups = AgentGroups(group_map)
        g = self.groups
        self.net = ActorAttentionNet(g.n_agents, g.block_width, g.max_actions, **net_kwargs)

    @property
    def head(self) -> bool:
        """Whether the actor has an attention head (and returns the actor-attention)."""
        return self.net.head

    def forward(self, *observations: torch.Tensor) -> tuple[torch.Tensor, ...]:
        self.groups.check_observations(observations)
        logits, attention = self.net._compute(self.groups.block(observations), None)
        logits = [part[..., :n] for part, n in zip(self.groups.split(logits, -2), self.groups.n_actions)]
        if attention is None:
            return tuple(logits)
        return (*logits, *self.groups.split(attention, -2))


class CrossGroupActorAttention(CrossGroupModule):
    """TensorDict wrapper of :class:`CrossGroupActorAttentionNet`: every group's observation in,
    every group's ``(group, "logits")`` (``(group, output)``) and ``(group, "actor_attention")`` out.

    Example:
        >>> from tensordict import TensorDict
        >>> actor = CrossGroupActorAttention({"adversary": AgentGroupSpec(3, 16, 5),
        ...                                   "agent": AgentGroupSpec(1, 14, 5)}, hidden=16)
        >>> td = actor(TensorDict({("adversary", "observation"): torch.randn(2, 3, 16),
        ...                        ("agent", "observation"): torch.randn(2, 1, 14)}, [2]))
        >>> td["agent", "actor_attention"].shape, actor.groups.agents()[3]
        (torch.Size([2, 1, 4]), ('agent', 0))
    """

    def __init__(self, group_map: Mapping[str, AgentGroupSpec], *, output: str = "logits", **net_kwargs) -> None:
        net = CrossGroupActorAttentionNet(group_map, **net_kwargs)
        names = net.groups.names
        out_keys = [(g, output) for g in names]
        if net.head:
            out_keys += [(g, "actor_attention") for g in names]
        super().__init__(net, in_keys=[net.groups.obs_key(g) for g in names], out_keys=out_keys)


def make_cross_group_policy(module: CrossGroupActorAttention, specs: GroupSpecs | None = None
                            ) -> ProbabilisticTensorDictSequential:
    """The probabilistic policy of a :class:`CrossGroupActorAttention`: a categorical over each group's
    logits (continuous ``specs``: a ``TanhNormal`` over its ``loc`` and ``scale``, :func:`continuous_head`),
    writing ``(group, "action")`` and ``(group, "action_log_prob")`` for every group.

    Its ``get_dist`` is a :class:`~tensordict.nn.CompositeDistribution` with one distribution per
    ``(group, "action")`` (``return_composite=True``); ``module.groups`` is the agent order.
    """
    names = module.groups.names
    if specs is not None and specs.continuous:
        extractors = [continuous_head(g) for g in names]
        samplers = [ProbabilisticTensorDictModule(**_tanh_normal_kwargs(specs, g)) for g in names]
        policy = ProbabilisticTensorDictSequential(module, *extractors, *samplers, return_composite=True)
        policy.groups = module.groups
        return policy
    samplers = [
        ProbabilisticTensorDictModule(
            in_keys={"logits": (g, "logits")},
            out_keys=[module.groups.action_key(g)],
            distribution_class=torch.distributions.Categorical,
            return_log_prob=True,
            log_prob_key=(g, "action_log_prob"),
        )
        for g in names
    ]
    policy = ProbabilisticTensorDictSequential(module, *samplers, return_composite=True)
    policy.groups = module.groups
    return policy


def make_policy(env, variant: str | Variant = "ac-head", *, hidden: int = 128, group: str | None = None,
                actor_attention: str = "softmax") -> ProbabilisticActor:
    """Build the actor of a paper variant for a TorchRL multi-agent env with discrete actions.

    Sizes and keys come from the env's specs, read once
    (:func:`~torchrl_actor_attn.envs.specs.group_specs`, whose
    :class:`~torchrl_actor_attn.envs.specs.GroupSpecs` the builders below take): the group from
    ``env.group_map`` (the only group, or ``group``), the observation width from
    ``(group, "observation")``, the number of actions from ``(group, "action")``. The result is a :class:`~torchrl.modules.ProbabilisticActor`
    (categorical over the logits; ``action`` sampled in ``RANDOM`` exploration, arg-max in
    ``DETERMINISTIC``) that writes ``(group, "action")``, ``(group, "action_log_prob")``,
    ``(group, "logits")`` and, with an actor head, ``(group, "actor_attention")``.

    **Continuous actions** (a bounded box, e.g. ``make_env(..., continuous_actions=True)``): the
    same networks output ``2 * action_dim`` numbers per agent at ``(group, "params")``, split by
    :func:`continuous_head` into ``(group, "loc")`` and ``(group, "scale")``, and a ``TanhNormal``
    bounded by the action spec samples ``(group, "action")`` (its deterministic mode: the
    squashed mean), as TorchRL's multi-agent SAC does. Every variant applies: the heads attend over
    observations, which do not depend on the kind of action.

    An env with several groups and no ``group`` gets one actor across them all
    (:class:`CrossGroupActorAttention` in :func:`make_cross_group_policy`): it writes those keys
    for every group, and each agent attends over every agent of every group.

    Args:
        env: a TorchRL env, e.g. :func:`torchrl_actor_attn.make_simple_spread_env`.
        variant: a name from :data:`torchrl_actor_attn.VARIANTS` or a :class:`Variant`.
        hidden: hidden width of every layer.
        group: the one agent group to control; ``None`` for the env's only group or, in an env with
            several, all of them (each agent attends over every agent of every group).
        actor_attention: the actor head's mapping from scores to weights: ``"softmax"`` (the
            paper's), ``"sparsemax"`` or ``"entmax15"`` (exact zeros); needs an actor head.

    Example:
        >>> from torchrl_actor_attn import make_simple_spread_env
        >>> env = make_simple_spread_env(seed=0)
        >>> policy = make_policy(env, "ac-head", hidden=16)
        >>> td = policy(env.reset())
        >>> td["agent", "action"].shape, td["agent", "actor_attention"].shape
        (torch.Size([3]), torch.Size([3, 3]))
        >>> from torchrl_actor_attn.envs import make_env
        >>> td = make_policy(make_env("simple_tag", seed=0), hidden=16)(make_env("simple_tag", seed=0).reset())
        >>> td["adversary", "action"].shape, td["agent", "actor_attention"].shape
        (torch.Size([3]), torch.Size([1, 4]))
    """
    v = get_variant(variant)
    check_attention_map(actor_attention)
    if actor_attention != "softmax" and (not v.actor_head or v.uniform_actor):
        raise ValueError(f"actor_attention={actor_attention!r} needs a learned actor head; variant {v.name!r} has "
                         f"{'uniform attention' if v.uniform_actor else 'none'}")
    net_kwargs = dict(hidden=hidden, head=v.actor_head, share_encoder=v.share_encoder, share_head=v.share_head,
                      uniform=v.uniform_actor, attention=actor_attention)
    try:  # the one read of the env: everything below takes `specs`
        specs = group_specs(env, group, layouts=v.local_actor)
    except EntityLayoutError as err:
        raise ValueError(f"variant {v.name!r} needs the entity layout of the observation: {err}") from None
    if v.local_actor:
        return _make_local_policy(specs, hidden, actor_attention)
    out = "params" if specs.continuous else "logits"
    if len(specs) > 1:
        return make_cross_group_policy(CrossGroupActorAttention(_output_specs(specs), output=out, **net_kwargs), specs)
    (group, spec), = specs.items()
    check_n_agents(spec.n_agents)
    width = 2 * spec.n_actions if spec.continuous else spec.n_actions
    module = ActorAttention(spec.n_agents, spec.obs_dim, width, group=group, logits_key=(group, out), **net_kwargs)
    return _actor(module, specs, group)


def _output_specs(specs: GroupSpecs) -> GroupSpecs:
    """``specs`` with each group's output width: ``2 * action_dim`` (loc and scale) when continuous."""
    if not specs.continuous:
        return specs
    return GroupSpecs({g: dataclasses.replace(s, n_actions=2 * s.n_actions) for g, s in specs.items()},
                      specs.action_specs, specs.layouts)


def continuous_head(group: str):
    """``(group, "params")`` ``[*B, n, 2 * action_dim]`` -> ``(group, "loc")`` and ``(group, "scale")``
    (TorchRL's ``NormalParamExtractor``: the scale through a biased softplus, so it starts near 1).

    Example:
        >>> from tensordict import TensorDict
        >>> td = continuous_head("agent")(TensorDict({("agent", "params"): torch.zeros(2, 3, 10)}, [2]))
        >>> td["agent", "loc"].shape, round(float(td["agent", "scale"][0, 0, 0]), 3)
        (torch.Size([2, 3, 5]), 1.0)
    """
    from tensordict.nn import NormalParamExtractor, TensorDictModule

    return TensorDictModule(NormalParamExtractor(), in_keys=[(group, "params")],
                            out_keys=[(group, "loc"), (group, "scale")])


def _tanh_normal_kwargs(specs: GroupSpecs, group: str) -> dict:
    """The sampler of one continuous group: a ``TanhNormal`` inside the box of its action spec."""
    from torchrl.modules import TanhNormal

    spec = specs.action_specs[group]
    n, d = specs[group].n_agents, specs[group].n_actions
    # The per-agent bounds [n, d] of one joint step (a batched env's spec has leading env dims).
    low, high = (bound.reshape(-1, n, d)[0].clone() for bound in (spec.space.low, spec.space.high))
    return dict(in_keys=[(group, "loc"), (group, "scale")], out_keys=[specs[group].action_key or (group, "action")],
                distribution_class=TanhNormal, distribution_kwargs={"low": low, "high": high},
                return_log_prob=True, log_prob_key=(group, "action_log_prob"))


def _actor(module, specs: GroupSpecs, group: str) -> ProbabilisticActor:
    """The policy of one group: a categorical over its logits or, continuous, a ``TanhNormal``."""
    if not specs.continuous:
        return _categorical_actor(module, specs, group)
    from tensordict.nn import TensorDictSequential

    return ProbabilisticActor(TensorDictSequential(module, continuous_head(group)), spec=specs.action_specs[group],
                              **_tanh_normal_kwargs(specs, group))


def _categorical_actor(module, specs: GroupSpecs, group: str) -> ProbabilisticActor:
    """A categorical over ``(group, "logits")`` writing ``(group, "action")`` and its log-probability."""
    return ProbabilisticActor(
        module,
        in_keys={"logits": (group, "logits")},
        out_keys=[(group, "action")],
        distribution_class=torch.distributions.Categorical,
        return_log_prob=True,
        log_prob_key=(group, "action_log_prob"),
        spec=specs.action_specs[group],
    )


def _make_local_policy(specs: GroupSpecs, hidden: int, attention: str):
    """The ac-local policy: one :class:`~torchrl_actor_attn.modules.local_actor.LocalActorAttention`
    per group of ``specs`` on its declared entity layout (``specs.layouts``); several groups are
    sampled together as :func:`make_cross_group_policy` does."""
    from tensordict.nn import TensorDictSequential

    from .local_actor import LocalActorAttention

    continuous = specs.continuous
    actors = {g: LocalActorAttention(specs.layouts[g], 2 * spec.n_actions if continuous else spec.n_actions, group=g,
                                     logits_key=(g, "params" if continuous else "logits"), hidden=hidden,
                                     attention=attention)
              for g, spec in specs.items()}
    if len(actors) == 1:
        (g,) = actors
        return _actor(actors[g], specs, g)
    module = TensorDictSequential(*actors.values())
    module.groups = AgentGroups(specs)
    for g, actor in actors.items():  # per-agent clipping: where this group's agents sit among all
        offset = module.groups.names.index(g)
        for p in actor.parameters():
            p.agent_offset = sum(module.groups.sizes[:offset])
    return make_cross_group_policy(module, specs)
