"""How much does each key the attention ranks matter to the action? Importance on Captum.

For every state and agent ``i`` the keys are what agent ``i``'s attention ranks: the other agents
(ac-head's :class:`~torchrl_actor_attn.ActorAttentionNet`, whose ``others`` argument is what agent
``i``'s head sees of each of them; also across groups, where the net runs on the block of every
group's agents) or the entity slots of agent ``i``'s own observation (ac-local's
:class:`~torchrl_actor_attn.modules.local_actor.LocalActorAttentionNet`). The importance of key ``k``
is a Captum attribution of ``f = log pi_i(a_i | s)``, the log-probability of the action the policy
takes (its arg-max), to the entries of key ``k`` (grouped into one feature by Captum's
``feature_mask``), against a baseline value of the key:

* ``"shapley"``: :class:`captum.attr.ShapleyValueSampling` (``n_samples`` random key orders); the
  values obey efficiency, they sum over the keys to ``f(x) - f(baseline)``;
* ``"ablation"``: :class:`captum.attr.FeatureAblation`, one key at its baseline at a time,
  ``f(x) - f(x with key k at its baseline)``;
* ``"integrated_gradients"``: :class:`captum.attr.IntegratedGradients` on the path from the
  baseline to ``x``, summed over each key's entries (a third reference, from gradients).

**Baselines** (what a removed key is replaced by):

* ``"resample"`` (default): the same key taken from *another* state of the same rollouts, drawn at
  random for every (state, agent, key): a value the key really takes, so the change measures the
  information carried by this state's key, not the network's reaction to an impossible input;
* ``"mean"``: the key's mean over the states (an "average" key, but often one no state has);
* ``"zeros"``: all-zero entries (an agent at the origin, at rest; off the data distribution).

Attributions are signed (a key can lower the chosen action's probability); rankings use their
absolute value.

**Critics.** :class:`CriticKeyInputs` gives a MAAC attention critic the same treatment: agent
``i``'s keys are the other agents' observations and actions, and the target is ``Q_i`` of the
action agent ``i`` took (:func:`key_importance` takes it as ``states``).
"""

from __future__ import annotations

import contextlib
import math

import torch

from .._validation import check_int
from ..modules.actor import ActorAttentionNet
from ..modules.local_actor import LocalActorAttentionNet

__all__ = ["BASELINES", "METHODS", "CriticKeyInputs", "KeyInputs", "key_importance", "q_given_one_hot"]

BASELINES = ("resample", "mean", "zeros")
METHODS = ("shapley", "ablation", "integrated_gradients")


@contextlib.contextmanager
def eval_mode(net: torch.nn.Module):
    """The net in eval mode inside the block, its previous mode restored after it."""
    was_training = net.training
    net.eval()
    try:
        yield
    finally:
        net.train(was_training)


class KeyInputs:
    """The keys agent ``i``'s attention ranks, laid out as one Captum input row per (state, agent).

    ``x [S * N, C]`` holds, for the pair ``b = s * N + i``, the entries of agent ``i``'s keys as its
    head reads them (ac-head: the other agents' observations in ``others``; ac-local: the entity
    slots' entries of its own observation); ``feature_mask [1, C]`` names the key of every column
    (``0 .. K - 1``), ``baseline [S * N, C]`` the value of every column when its key is removed.
    :meth:`log_prob` is Captum's forward function; :meth:`masked_logits` evaluates a batch of key
    masks in one pass.

    Args:
        net: an :class:`~torchrl_actor_attn.ActorAttentionNet` (with its head) or a
            :class:`~torchrl_actor_attn.modules.local_actor.LocalActorAttentionNet`.
        obs: observations ``[S, N, obs_dim]``.
        baseline: ``"resample"``, ``"mean"``, ``"zeros"`` or a tensor ``[N, obs_dim]`` (a neutral
            observation per agent).
        action_mask: ``[N, A]``, True for the actions an agent has (across groups the net pads
            every agent's logits to the widest group's action count); ``None``: all.
        seed: seed of the resampled baseline's draws.
        continuous: the net's outputs are a ``TanhNormal`` policy's ``2 * action_dim`` parameters
            (:func:`~torchrl_actor_attn.modules.actor.continuous_head`), not logits. The target is
            then the log-density of the policy's deterministic action (its mean before the squash)
            under the Gaussian before the squash: the squash's Jacobian depends on the action only,
            so every difference that Shapley and ablation take is the ``TanhNormal``'s own.

    Example:
        >>> net = ActorAttentionNet(3, 6, 5, hidden=8)
        >>> keys = KeyInputs(net, torch.randn(10, 3, 6))
        >>> keys.x.shape, keys.feature_mask.tolist(), keys.n_keys
        (torch.Size([30, 12]), [[0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1]], 2)
    """

    def __init__(self, net, obs: torch.Tensor, baseline: str | torch.Tensor = "resample", *,
                 action_mask: torch.Tensor | None = None, seed: int = 0, continuous: bool = False) -> None:
        if not isinstance(net, (ActorAttentionNet, LocalActorAttentionNet)):
            raise TypeError(f"net must be an ActorAttentionNet or LocalActorAttentionNet, got {type(net).__name__}")
        if isinstance(net, ActorAttentionNet) and not net.head:
            raise ValueError("the actor has no attention head (variant without actor-attention)")
        if not isinstance(obs, torch.Tensor):
            raise TypeError(f"obs must be a tensor [S, N, obs_dim], got {type(obs).__name__}")
        n, d = net.n_agents, net.obs_dim
        if obs.dim() != 3 or tuple(obs.shape[1:]) != (n, d) or obs.shape[0] < 1:
            raise ValueError(f"states must be [S >= 1, n_agents={n}, obs_dim={d}], got {list(obs.shape)}")
        self.net, self.action_mask, self.continuous = net, action_mask, bool(continuous)
        if self.continuous and action_mask is not None:
            raise ValueError("a continuous policy across groups of different action widths is not supported here")
        self.obs = obs.detach().to(torch.float32).contiguous()
        self.local = isinstance(net, LocalActorAttentionNet)
        s = self.obs.shape[0]
        if self.local:
            entities = net.layout.entities
            slots = [k for k, t in enumerate(entities) if not t.padding]
            self.valid = torch.zeros(n, len(entities), dtype=torch.bool)
            self.valid[:, slots] = True
            self.key_index = torch.tensor(slots).expand(n, -1)  # [N, K]: attention column of key k
            cols = [torch.as_tensor(entities[k].index).reshape(-1) for k in slots]
            self.columns = torch.cat(cols)  # [C]: observation entries of the keys, key by key
            mask = torch.cat([torch.full((len(c),), k) for k, c in enumerate(cols)])
            self.x = self.obs[..., self.columns].reshape(s * n, -1)
        else:
            self.valid = ~torch.eye(n, dtype=torch.bool)
            self.key_index = torch.arange(n).expand(n, n)[self.valid].view(n, n - 1)  # [N(i), K]: j != i
            # x[s * N + i, k * D: (k + 1) * D] = s_j for the k-th other agent j of agent i.
            self.x = self.obs[:, self.key_index].reshape(s * n, -1)
            mask = torch.arange(n - 1).repeat_interleave(d)
        self.n_keys = int(self.key_index.shape[-1])
        self.feature_mask = mask.unsqueeze(0).contiguous()  # Captum: contiguous, [1, C]
        self.first_column = torch.searchsorted(mask, torch.arange(self.n_keys))  # one column per key
        self.rows = self.obs.repeat_interleave(n, dim=0)  # [S * N, N, D]: the joint observation of pair b
        self.agents = torch.arange(n).repeat(s)  # [S * N]: the agent i of pair b
        with torch.no_grad(), eval_mode(net):
            logits = self._pair_logits(self.x, self.rows, self.agents)
            self.attention = net(self.obs)[1]  # [S, N, K_att]: the model's attention
        self.logits = logits.view(s, n, -1)  # [S, N, A]: the unmasked policy (continuous: its parameters)
        self.actions = self.decision(logits)  # [S * N]: the action the deterministic policy takes
        self.baseline_name = baseline if isinstance(baseline, str) else "tensor"
        self.baseline = self._baseline(baseline, seed).contiguous()

    # -- baselines ---------------------------------------------------------------------------------

    def _baseline(self, baseline, seed: int) -> torch.Tensor:
        s, n = self.obs.shape[:2]
        if isinstance(baseline, torch.Tensor):
            if tuple(baseline.shape) != (n, self.net.obs_dim):
                raise ValueError(f"baseline tensor must be [n_agents={n}, obs_dim={self.net.obs_dim}], "
                                 f"got {list(baseline.shape)}")
            return self._keys_of(baseline.to(torch.float32).expand(s, n, -1))
        if not isinstance(baseline, str):
            raise TypeError(f"baseline must be a str or a tensor, got {type(baseline).__name__}")
        if baseline == "zeros":
            return torch.zeros_like(self.x)
        if baseline == "mean":
            return self._keys_of(self.obs.mean(0, keepdim=True).expand(s, n, -1))
        if baseline == "resample":
            if s < 2:
                raise ValueError("baseline 'resample' draws each key from another state: needs >= 2 states")
            g = torch.Generator().manual_seed(check_int(seed, "seed", 0))
            # Another state for every (state, agent, key): s' = s + U{1 .. S-1} (mod S), never s itself.
            self.source = (torch.arange(s).view(s, 1, 1)
                           + torch.randint(1, s, (s, n, self.n_keys), generator=g)) % s  # [S, N, K]
            return self.resampled(self.source)
        raise ValueError(f"baseline must be one of {', '.join(map(repr, BASELINES))} or a tensor [N, obs_dim], "
                         f"got {baseline!r}")

    def _keys_of(self, obs: torch.Tensor) -> torch.Tensor:
        """The key entries ``[S * N, C]`` of observations ``[S, N, D]`` (as :attr:`x` of ``obs``)."""
        s, n = obs.shape[:2]
        if self.local:
            return obs[..., self.columns].reshape(s * n, -1)
        return obs[:, self.key_index].reshape(s * n, -1)

    def resampled(self, source: torch.Tensor) -> torch.Tensor:
        """Key entries ``[S * N, C]`` with key ``k`` of pair ``(s, i)`` taken from state ``source[s, i, k]``."""
        s, n = self.obs.shape[:2]
        x = self.x.view(s, n, -1)
        column_key = self.feature_mask[0]  # [C]
        src = source[..., column_key]  # [S, N, C]: the state each column comes from
        agent = torch.arange(n).view(1, n, 1).expand_as(src)
        col = torch.arange(x.shape[-1]).expand_as(src)
        return x[src, agent, col].reshape(s * n, -1)

    # -- forward functions -------------------------------------------------------------------------

    def _pair_logits(self, x: torch.Tensor, rows: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
        """Logits ``[B, A]`` of agent ``agents[b]`` when its head reads the key entries ``x[b]``."""
        b = x.shape[0]
        pick = torch.arange(b)
        if self.local:  # agent i's own observation holds its keys
            obs = rows.clone()
            row = obs[pick, agents]
            row[:, self.columns] = x
            obs[pick, agents] = row
            logits, _ = self.net(obs)
        else:  # the others argument of ActorAttentionNet: what agent i's head sees of agent j
            n, d = self.net.n_agents, self.net.obs_dim
            others = rows.unsqueeze(1).expand(b, n, n, d).clone()
            seen = others[pick, agents]  # [B, N(j), D]
            seen[torch.arange(b).unsqueeze(-1), self.key_index[agents]] = x.view(b, self.n_keys, d)
            others[pick, agents] = seen
            logits, _ = self.net(rows, others)
        logits = logits[pick, agents]
        if self.action_mask is not None:
            logits = logits.masked_fill(~self.action_mask[agents], -1e4)
        return logits

    def log_prob(self, x: torch.Tensor, rows: torch.Tensor, agents: torch.Tensor,
                 actions: torch.Tensor) -> torch.Tensor:
        """Captum's forward: ``log pi_i(a | keys x)`` ``[B]`` of the pairs' taken actions."""
        return self.log_density(self._pair_logits(x, rows, agents), actions)

    # -- the policy's distribution: categorical logits, or a TanhNormal's parameters ----------------

    def _normal(self, out: torch.Tensor) -> torch.distributions.Normal:
        from tensordict.nn import NormalParamExtractor

        loc, scale = NormalParamExtractor()(out)
        return torch.distributions.Normal(loc, scale)

    def log_density(self, out: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``log pi(actions)`` ``[*B]`` of net outputs ``[*B, A]`` (continuous: before the squash, see the class)."""
        if self.continuous:
            return self._normal(out).log_prob(actions).sum(-1)
        return out.log_softmax(-1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)

    def decision(self, out: torch.Tensor) -> torch.Tensor:
        """The deterministic action of net outputs ``[*B, A]``: the arg-max, or the mean before the squash."""
        return out[..., : out.shape[-1] // 2] if self.continuous else out.argmax(-1)

    def divergence(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """``KL(pi_p || pi_q)`` ``[*B]`` of two policies' net outputs; for ``TanhNormal`` s the KL of the
        Gaussians before the squash, which the same squash of both leaves unchanged."""
        if self.continuous:
            return torch.distributions.kl_divergence(self._normal(p), self._normal(q)).sum(-1).clamp_min(0.0)
        logp, logq = p.log_softmax(-1), q.log_softmax(-1)
        return (logp.exp() * (logp - logq)).sum(-1).clamp_min(0.0)

    def changed(self, p: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """``[*B]``: the decision moved, as 0/1: another arg-max, or (continuous) a squashed mean action
        more than 0.1 of the box's half-width away in some coordinate."""
        if self.continuous:
            return ((torch.tanh(self.decision(p)) - torch.tanh(self.decision(q))).abs().amax(-1) > 0.1).double()
        return (p.argmax(-1) != q.argmax(-1)).double()

    @property
    def forward_args(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The ``additional_forward_args`` of :meth:`log_prob` for the ``S * N`` pairs."""
        return self.rows, self.agents, self.actions

    def masked_logits(self, mask: torch.Tensor) -> torch.Tensor:
        """Logits ``[M, S, N, A]`` for key masks ``[M, S, N, K_att]`` (True: that attention column's key at
        its baseline for agent ``i``); columns that are no key (the diagonal, padding) are ignored."""
        s, n = self.obs.shape[:2]
        m = mask.shape[0]
        key_mask = mask.gather(-1, self.key_index.expand(m, s, n, -1))  # [M, S, N, K]
        col_mask = key_mask[..., self.feature_mask[0]].reshape(m, s * n, -1)  # [M, S * N, C]
        x = torch.where(col_mask, self.baseline, self.x).reshape(m * s * n, -1)
        rep = lambda t: t.repeat(m, *([1] * (t.dim() - 1)))  # noqa: E731
        with torch.no_grad(), eval_mode(self.net):
            logits = self._pair_logits(x, rep(self.rows), rep(self.agents))
        return logits.view(m, s, n, -1)

    def to_attention_shape(self, per_key: torch.Tensor) -> torch.Tensor:
        """``[S * N, K]`` per key -> ``[S, N, K_att]`` on the attention's columns (0 elsewhere)."""
        s, n = self.obs.shape[:2]
        out = per_key.new_zeros(s, n, self.valid.shape[-1])
        return out.scatter(-1, self.key_index.expand(s, n, -1), per_key.view(s, n, -1))


def _as_net(policy):
    from .nets import actor_net

    return actor_net(policy)


def key_importance(
    policy,
    states: torch.Tensor | KeyInputs,
    *,
    method: str = "shapley",
    baseline: str | torch.Tensor = "resample",
    n_samples: int = 25,
    n_steps: int = 32,
    seed: int = 0,
) -> torch.Tensor:
    """Captum importance ``[S, N, K_att]`` of every key of every agent's attention, on the attention's columns.

    ``importance[s, i, k]`` is the attribution of ``log pi_i(a_i | s)`` (the taken, arg-max action)
    to key ``k`` of agent ``i``'s attention (see the module docstring for the methods and
    baselines); 0 where ``k`` is no key of ``i`` (the diagonal of ac-head, padding slots).

    Args:
        policy: the policy, or its attention net (:func:`~torchrl_actor_attn.explain.actor_net`).
        states: observations ``[S, N, obs_dim]``, or a :class:`KeyInputs` built on them (its baseline
            is then used and ``baseline`` is ignored).
        method: ``"shapley"``, ``"ablation"`` or ``"integrated_gradients"``.
        baseline: ``"resample"``, ``"mean"``, ``"zeros"`` or a tensor ``[N, obs_dim]``.
        n_samples: key orders of Shapley value sampling.
        n_steps: integration steps of integrated gradients.
        seed: seed of the resampled baseline and of Shapley's orders.

    Returns:
        the signed attributions ``[S, N, K_att]`` (``K_att``: the attention's last dimension).

    Example:
        >>> net = ActorAttentionNet(3, 6, 5, hidden=8)
        >>> obs = torch.randn(8, 3, 6)
        >>> imp = key_importance(net, obs, n_samples=4)
        >>> imp.shape, bool((imp.diagonal(dim1=-2, dim2=-1) == 0).all())
        (torch.Size([8, 3, 3]), True)
        >>> keys = KeyInputs(net, obs, "zeros")  # efficiency: the values sum to f(x) - f(baseline)
        >>> total = key_importance(net, keys).sum(-1).flatten()
        >>> f = lambda x: keys.log_prob(x, *keys.forward_args)
        >>> bool(torch.allclose(total, f(keys.x) - f(keys.baseline), atol=1e-5))
        True
    """
    from captum.attr import FeatureAblation, IntegratedGradients, ShapleyValueSampling

    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    n_samples = check_int(n_samples, "n_samples", 1)
    n_steps = check_int(n_steps, "n_steps", 1)
    seed = check_int(seed, "seed", 0)
    keys = states if isinstance(states, KeyInputs) else None
    if keys is None:
        if not isinstance(states, torch.Tensor):
            raise TypeError(f"states must be a tensor [S, N, obs_dim] or KeyInputs, got {type(states).__name__}")
        keys = KeyInputs(_as_net(policy), states, baseline, action_mask=_action_mask(policy), seed=seed,
                         continuous=is_continuous(policy))
    common = {"baselines": keys.baseline, "additional_forward_args": keys.forward_args}
    per_eval = max(1, min(16, 4096 // max(1, keys.x.shape[0])))  # perturbations per batched forward
    with eval_mode(keys.net), torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if method == "integrated_gradients":
            attr = IntegratedGradients(keys.log_prob).attribute(keys.x, n_steps=n_steps, **common)
            onehot = torch.nn.functional.one_hot(keys.feature_mask[0], keys.n_keys).to(attr.dtype)
            per_key = attr.detach() @ onehot  # [S * N, K]: summed over each key's entries
        else:
            with torch.no_grad():
                if method == "shapley":
                    attr = ShapleyValueSampling(keys.log_prob).attribute(
                        keys.x, feature_mask=keys.feature_mask, n_samples=n_samples,
                        perturbations_per_eval=per_eval, **common)
                else:
                    attr = FeatureAblation(keys.log_prob).attribute(
                        keys.x, feature_mask=keys.feature_mask, perturbations_per_eval=per_eval, **common)
            per_key = attr[:, keys.first_column]  # a group's attribution sits on each of its columns
    return keys.to_attention_shape(per_key)


def is_continuous(policy) -> bool:
    """Whether ``policy`` is a continuous one (:func:`~torchrl_actor_attn.make_policy` on a
    continuous-action env writes ``(group, "loc")``); a bare net counts as discrete."""
    return any(isinstance(k, tuple) and k[-1] == "loc" for k in getattr(policy, "out_keys", ()))


def _action_mask(policy) -> torch.Tensor | None:
    """``[N, A]`` True for the actions each agent's group has (a discrete policy across groups), else ``None``."""
    groups = getattr(policy, "groups", None)
    if groups is None or len(groups) < 2:
        return None
    if is_continuous(policy):
        if len(set(groups.n_actions)) > 1:
            raise ValueError(f"a continuous policy across groups of action widths {groups.n_actions} is not "
                             "supported by the explanations (its padded parameters split differently per group)")
        return None
    sizes, counts = torch.tensor(groups.sizes), torch.tensor(groups.n_actions)
    return torch.arange(groups.max_actions) < counts.repeat_interleave(sizes).unsqueeze(-1)


def check_baseline(baseline) -> None:
    """Raise a clear error unless ``baseline`` is one of :data:`BASELINES` or a tensor."""
    if isinstance(baseline, torch.Tensor):
        return
    if not isinstance(baseline, str):
        raise TypeError(f"baseline must be a str or a tensor, got {type(baseline).__name__}")
    if baseline not in BASELINES:
        raise ValueError(f"baseline must be one of {', '.join(map(repr, BASELINES))} or a tensor [N, obs_dim], "
                         f"got {baseline!r}")



# ---------------------------------------------------------------------------------------- critics


def q_given_one_hot(net, observation: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Q-values ``[*B, N, A]`` of an :class:`~torchrl_actor_attn.modules.critic.AttentionCriticNet` whose
    actions come as (possibly fractional) vectors ``[*B, N, A]``; with one-hot rows it equals the
    net's own forward pass. Lets Captum move the other agents' actions with their observations.

    Example:
        >>> from torchrl_actor_attn.modules.critic import AttentionCriticNet, one_hot
        >>> net = AttentionCriticNet(3, 6, 5, hidden=16, n_heads=2)
        >>> obs, act = torch.randn(4, 3, 6), torch.randint(5, (4, 3))
        >>> bool(torch.allclose(q_given_one_hot(net, obs, one_hot(act, 5, obs.dtype)), net(obs, act)[0], atol=1e-6))
        True
    """
    import math

    from ..modules.agent_layers import masked_softmax_over_others

    act = torch.nn.functional.leaky_relu
    n_heads, d = net.n_heads, net.attend_dim
    obs = observation.movedim(-2, 0)
    sa_enc = act(net.state_action_encoder.forward_agent_major(torch.cat([obs, actions.movedim(-2, 0)], dim=-1)))
    s_enc = act(net.state_encoder.forward_agent_major(obs))
    wq, wk, wv = (w.movedim(0, 1).flatten(1) for w in (net.head_query, net.head_key, net.head_value))
    q = (s_enc @ wq).unflatten(-1, (n_heads, d)) * (0.0 if net.uniform else 1.0)
    k = (sa_enc @ wk).unflatten(-1, (n_heads, d))
    v = act(sa_enc @ wv + net.head_value_bias.flatten()).unflatten(-1, (n_heads, d))
    q, k, v = (t.movedim(0, -2) for t in (q, k, v))  # [*B, H, N, d]
    attention = masked_softmax_over_others((q @ k.transpose(-1, -2)) / math.sqrt(d))
    heads = (attention @ v).movedim(-2, 0)  # [N, *B, H, d]
    return net.q_head.forward_agent_major(torch.cat([s_enc, heads.flatten(-2)], dim=-1)).movedim(0, -2)


class CriticKeyInputs(KeyInputs):
    """The keys of a MAAC critic's attention: for agent ``i``, every other agent ``j``'s observation and
    action (``[o_j, a_j]`` as the critic's state-action encoder reads them), one Captum feature each.

    The target is ``Q_i(o, a)[a_i]``, the value of the action agent ``i`` took (a continuous
    critic's ``Q_i(o, a)``, its one value, with ``a_j`` the action vector). ``o_j`` and ``a_j``
    reach ``Q_i`` only through ``i``'s attention over ``j`` (the state encoding of ``o_j`` feeds
    agent ``j``'s own query and Q), so replacing them everywhere removes key ``j`` from ``i``'s
    attention alone. :attr:`attention` is the critic's attention, mean over heads. Baselines as
    :class:`KeyInputs`; ``resample`` takes ``(o_j, a_j)`` together from another state.

    Args:
        net: an :class:`~torchrl_actor_attn.modules.critic.AttentionCriticNet`.
        obs: observations ``[S, N, obs_dim]``.
        actions: the actions taken ``[S, N]`` (int; a continuous critic's ``[S, N, action_dim]``).
        baseline, seed: as :class:`KeyInputs`.

    Example:
        >>> from torchrl_actor_attn.modules.critic import AttentionCriticNet
        >>> net = AttentionCriticNet(3, 6, 5, hidden=16, n_heads=2)
        >>> keys = CriticKeyInputs(net, torch.randn(8, 3, 6), torch.randint(5, (8, 3)))
        >>> key_importance(None, keys, n_samples=2).shape, keys.attention.shape
        (torch.Size([8, 3, 3]), torch.Size([8, 3, 3]))
    """

    def __init__(self, net, obs: torch.Tensor, actions: torch.Tensor, baseline: str | torch.Tensor = "resample", *,
                 seed: int = 0) -> None:
        from ..modules.critic import AttentionCriticNet, one_hot

        if not isinstance(net, AttentionCriticNet):
            raise TypeError(f"net must be an AttentionCriticNet (a critic with attention), got {type(net).__name__}")
        n, d, a = net.n_agents, net.obs_dim, net.n_actions
        if not isinstance(obs, torch.Tensor) or obs.dim() != 3 or tuple(obs.shape[1:]) != (n, d) or obs.shape[0] < 1:
            raise ValueError(f"obs must be a tensor [S >= 1, n_agents={n}, obs_dim={d}]")
        shape = (*obs.shape[:2], a) if net.continuous else tuple(obs.shape[:2])
        if not isinstance(actions, torch.Tensor) or tuple(actions.shape) != shape:
            raise ValueError(f"actions must be a tensor {'[S, n_agents, action_dim]' if net.continuous else '[S, n_agents]'}"
                             f" = {list(shape)}")
        s = obs.shape[0]
        self.net, self.action_mask, self.local, self.continuous = net, None, False, False
        self.obs_dim = d
        vectors = actions.to(torch.float32) if net.continuous else one_hot(actions.long(), a, torch.float32)
        self.obs = torch.cat([obs.detach().to(torch.float32), vectors], -1)
        self.valid = ~torch.eye(n, dtype=torch.bool)
        self.key_index = torch.arange(n).expand(n, n)[self.valid].view(n, n - 1)
        self.x = self.obs[:, self.key_index].reshape(s * n, -1).contiguous()
        self.n_keys = n - 1
        mask = torch.arange(n - 1).repeat_interleave(d + a)
        self.feature_mask = mask.unsqueeze(0).contiguous()
        self.first_column = torch.searchsorted(mask, torch.arange(self.n_keys))
        self.rows = self.obs.repeat_interleave(n, dim=0)
        self.agents = torch.arange(n).repeat(s)
        # The Q-value to attribute: of the action taken, or a continuous critic's one value.
        self.actions = torch.zeros(s * n, dtype=torch.long) if net.continuous else actions.long().reshape(-1)
        with torch.no_grad(), eval_mode(net):
            q, attention, _ = net(obs.to(torch.float32), vectors if net.continuous else actions.long())
        self.logits = q  # [S, N, A]: Q-values, in the place of the actor's logits
        self.attention = attention.mean(-2)  # [S, N, N]: mean over heads
        self.baseline_name = baseline if isinstance(baseline, str) else "tensor"
        if isinstance(baseline, torch.Tensor):
            if tuple(baseline.shape) != (n, d + a):
                raise ValueError(f"baseline tensor must be [n_agents={n}, obs_dim + n_actions={d + a}]")
        self.baseline = self._baseline(baseline, seed).contiguous()

    def _baseline(self, baseline, seed: int) -> torch.Tensor:
        if isinstance(baseline, torch.Tensor):
            s, n = self.obs.shape[:2]
            return self._keys_of(baseline.to(torch.float32).expand(s, n, -1))
        return super()._baseline(baseline, seed)

    def _pair_logits(self, x: torch.Tensor, rows: torch.Tensor, agents: torch.Tensor) -> torch.Tensor:
        """Q-values ``[B, A]`` of agent ``agents[b]`` with its keys' ``(o_j, a_j)`` set to ``x[b]``."""
        b = x.shape[0]
        pick = torch.arange(b)
        joint = rows.clone()
        joint[pick.unsqueeze(-1), self.key_index[agents]] = x.view(b, self.n_keys, -1)
        if self.net.continuous:
            q = self.net._compute(joint[..., : self.obs_dim], joint[..., self.obs_dim:])[0]
        else:
            q = q_given_one_hot(self.net, joint[..., : self.obs_dim], joint[..., self.obs_dim:])
        return q[pick, agents]

    def log_prob(self, x: torch.Tensor, rows: torch.Tensor, agents: torch.Tensor,
                 actions: torch.Tensor) -> torch.Tensor:
        """Captum's forward for a critic: ``Q_i(o, a)[a_i]`` ``[B]`` (the value, not a log-probability)."""
        return self._pair_logits(x, rows, agents).gather(-1, actions.unsqueeze(-1)).squeeze(-1)


def _attention_order(att: torch.Tensor, valid: torch.Tensor, g: torch.Generator) -> torch.Tensor:
    """``[*B, N, K]``: the keys by decreasing attention, invalid keys last, keys of exactly equal
    attention in a random order (from ``g``). Uniform attention ties every key: ranked by index,
    its "most-attended" key would be key 0, a choice the attention never made."""
    x = att.masked_fill(~valid, -math.inf)
    perm = torch.rand(x.shape, generator=g).argsort(-1)
    return perm.gather(-1, torch.argsort(x.gather(-1, perm), dim=-1, descending=True, stable=True))
