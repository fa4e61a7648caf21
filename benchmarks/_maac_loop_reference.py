"""A per-agent-Python-loop implementation of the same networks and loss, in the style of the original MAAC code.

This is the *baseline* of ``benchmarks/bench_update.py``: what a straightforward port of
github.com/shariqiqbal2810/MAAC (``utils/critics.py::AttentionCritic``, ``algorithms/attention_sac.py``)
with the actor-attention policy of Itaya et al. looks like. One ``nn.Module`` per agent for every
per-agent part (``nn.ModuleList``), Python loops over agents and heads, losses accumulated agent by
agent, one ``backward`` per loss term, MAAC's ``scale_shared_grads``/``soft_update`` helpers.

It computes exactly what this package computes (``ActorAttentionNet`` + ``AttentionCriticNet`` +
``MAACLoss`` + ``Trainer.update``) with the same widths; :func:`load_from_package` copies a package
model's weights in, and ``bench_update.py --check`` verifies that both give the same logits, Q-values
and losses. Differences from MAAC's code, all to make it the *same* computation as the package:

* no ``BatchNorm1d`` on the critic inputs (the package has none; it cannot run under ``vmap``);
* the attention regulariser uses the *scaled* logits ``q.k/sqrt(d)`` (as :class:`MAACLoss` does;
  MAAC's code squares the unscaled ones);
* the target is ``r + gamma (1 - terminated) [Qbar(o', a') - alpha log pi(a'|o')]`` (MAAC's code
  subtracts the entropy term outside the discount);
* both losses are computed from the same (pre-step) parameters, then both optimisers step, then
  the targets are soft-updated (MAAC steps the critic before computing the policy loss);
* the critic evaluation inside the policy loss runs under ``no_grad`` (MAAC builds a graph it
  never uses); actions are sampled with :class:`torch.distributions.Categorical` (MAAC: ``multinomial``).

The actor (one :class:`LoopActorAttention` per agent): agent ``i``'s encoder is applied to every
agent's observation, query from its own encoding, keys/values from the others', softmax over the
others, an MLP actor on its own observation, and a policy MLP on ``[h_i, x_i]``.
"""

from __future__ import annotations

import copy
import math

import torch
from torch import nn
from torch.nn import functional as F


class LoopActorAttention(nn.Module):
    """One agent's actor-attention policy (Itaya et al.), written for a single agent ``i``."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: int = 128, attend_dim: int = 32) -> None:
        super().__init__()
        self.attend_dim = attend_dim
        self.encoder = nn.Linear(obs_dim, hidden)
        self.query = nn.Linear(hidden, attend_dim, bias=False)
        self.key = nn.Linear(hidden, attend_dim, bias=False)
        self.value = nn.Linear(hidden, attend_dim)
        self.mlp_actor = nn.Linear(obs_dim, hidden)
        self.fc1 = nn.Linear(hidden + attend_dim, hidden)
        self.fc2 = nn.Linear(hidden, n_actions)

    def forward(self, i: int, obs: list[torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs``: one ``[B, obs_dim]`` tensor per agent -> ``(logits [B, A], attention [B, N-1])``."""
        own = F.leaky_relu(self.encoder(obs[i]))
        selector = self.query(own)
        keys, values = [], []
        for j, o in enumerate(obs):
            if j == i:
                continue
            e = F.leaky_relu(self.encoder(o))
            keys.append(self.key(e))
            values.append(F.leaky_relu(self.value(e)))
        logits = torch.matmul(selector.view(selector.shape[0], 1, -1), torch.stack(keys).permute(1, 2, 0))
        weights = F.softmax(logits / math.sqrt(self.attend_dim), dim=2)  # [B, 1, N-1]
        x = (torch.stack(values).permute(1, 2, 0) * weights).sum(dim=2)
        h = F.leaky_relu(self.mlp_actor(obs[i]))
        return self.fc2(F.leaky_relu(self.fc1(torch.cat((h, x), dim=1)))), weights.squeeze(1)


class LoopAttentionCritic(nn.Module):
    """MAAC's ``AttentionCritic`` (no BatchNorm): ModuleLists per agent and per head, loops over both."""

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, hidden: int = 128, n_heads: int = 4) -> None:
        super().__init__()
        attend_dim = hidden // n_heads
        self.n_agents, self.n_actions, self.attend_dim = n_agents, n_actions, attend_dim
        self.critic_encoders = nn.ModuleList(nn.Linear(obs_dim + n_actions, hidden) for _ in range(n_agents))
        self.state_encoders = nn.ModuleList(nn.Linear(obs_dim, hidden) for _ in range(n_agents))
        self.critics = nn.ModuleList(
            nn.Sequential(nn.Linear(2 * hidden, hidden), nn.LeakyReLU(), nn.Linear(hidden, n_actions))
            for _ in range(n_agents)
        )
        self.key_extractors = nn.ModuleList(nn.Linear(hidden, attend_dim, bias=False) for _ in range(n_heads))
        self.selector_extractors = nn.ModuleList(nn.Linear(hidden, attend_dim, bias=False) for _ in range(n_heads))
        self.value_extractors = nn.ModuleList(
            nn.Sequential(nn.Linear(hidden, attend_dim), nn.LeakyReLU()) for _ in range(n_heads)
        )
        self.shared_modules = [self.key_extractors, self.selector_extractors, self.value_extractors,
                               self.critic_encoders]

    def shared_parameters(self):
        for m in self.shared_modules:
            yield from m.parameters()

    def scale_shared_grads(self) -> None:
        """MAAC: the shared modules accumulate every agent's gradient; scale it by 1/N."""
        for p in self.shared_parameters():
            if p.grad is not None:
                p.grad.data.mul_(1.0 / self.n_agents)

    def forward(self, obs: list[torch.Tensor], actions: list[torch.Tensor]):
        """Per agent: ``(all_q [B, A], scaled attention logits per head [B, 1, N-1])``."""
        agents = range(self.n_agents)
        inps = [torch.cat((o, F.one_hot(a, self.n_actions).to(o.dtype)), dim=1) for o, a in zip(obs, actions)]
        sa_encodings = [F.leaky_relu(enc(inp)) for enc, inp in zip(self.critic_encoders, inps)]
        s_encodings = [F.leaky_relu(self.state_encoders[a_i](obs[a_i])) for a_i in agents]
        all_head_keys = [[k_ext(enc) for enc in sa_encodings] for k_ext in self.key_extractors]
        all_head_values = [[v_ext(enc) for enc in sa_encodings] for v_ext in self.value_extractors]
        all_head_selectors = [[sel_ext(enc) for enc in s_encodings] for sel_ext in self.selector_extractors]
        other_all_values = [[] for _ in agents]
        all_attend_logits = [[] for _ in agents]
        for curr_head_keys, curr_head_values, curr_head_selectors in zip(
            all_head_keys, all_head_values, all_head_selectors
        ):
            for i, a_i, selector in zip(range(len(agents)), agents, curr_head_selectors):
                keys = [k for j, k in enumerate(curr_head_keys) if j != a_i]
                values = [v for j, v in enumerate(curr_head_values) if j != a_i]
                attend_logits = torch.matmul(selector.view(selector.shape[0], 1, -1),
                                             torch.stack(keys).permute(1, 2, 0))
                scaled_attend_logits = attend_logits / math.sqrt(keys[0].shape[1])
                attend_weights = F.softmax(scaled_attend_logits, dim=2)
                other_values = (torch.stack(values).permute(1, 2, 0) * attend_weights).sum(dim=2)
                other_all_values[i].append(other_values)
                all_attend_logits[i].append(scaled_attend_logits)
        all_rets = []
        for i, a_i in enumerate(agents):
            critic_in = torch.cat((s_encodings[i], *other_all_values[i]), dim=1)
            all_rets.append((self.critics[a_i](critic_in), all_attend_logits[i]))
        return all_rets


def _sample(logits: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(action [B], log_pi [B, 1], log_probs [B, A])`` for one agent."""
    log_probs = F.log_softmax(logits, dim=1)
    with torch.no_grad():
        action = torch.distributions.Categorical(logits=logits).sample()
    return action, log_probs.gather(1, action.unsqueeze(1)), log_probs


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """MAAC's ``misc.soft_update``."""
    for target_param, param in zip(target.parameters(), source.parameters()):
        target_param.data.copy_(target_param.data * (1.0 - tau) + param.data * tau)


class LoopMAAC:
    """MAAC's ``AttentionSAC`` update with actor-attention policies, agent by agent.

    Hyper-parameters are those of ``TrainConfig`` (MAAC's): lr 1e-3 for both, critic weight decay
    1e-3, tau 1e-3, gamma 0.99, alpha 0.01, grad clip 10 N (critic) and 0.5 per policy,
    1e-3 regularisers on the attention logits and the policy logits.
    """

    def __init__(self, n_agents: int, obs_dim: int, n_actions: int, *, hidden: int = 128, n_heads: int = 4,
                 attend_dim: int = 32, lr: float = 1e-3, critic_weight_decay: float = 1e-3, tau: float = 1e-3,
                 gamma: float = 0.99, alpha: float = 0.01, attention_reg: float = 1e-3,
                 logits_reg: float = 1e-3, actor_clip: float = 0.5) -> None:
        self.n_agents, self.tau, self.gamma, self.alpha = n_agents, tau, gamma, alpha
        self.attention_reg, self.logits_reg, self.actor_clip = attention_reg, logits_reg, actor_clip
        self.policies = [LoopActorAttention(obs_dim, n_actions, hidden, attend_dim) for _ in range(n_agents)]
        self.critic = LoopAttentionCritic(n_agents, obs_dim, n_actions, hidden, n_heads)
        self.sync_targets()
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=lr, weight_decay=critic_weight_decay)
        self.policy_optimizers = [torch.optim.Adam(p.parameters(), lr=lr) for p in self.policies]

    def sync_targets(self) -> None:
        self.target_policies = [copy.deepcopy(p) for p in self.policies]
        self.target_critic = copy.deepcopy(self.critic)
        for m in (*self.target_policies, self.target_critic):
            m.requires_grad_(False)

    def losses(self, obs, acs, rews, next_obs, terminated):
        """``(q_loss, [pol_loss_i])``; inputs are lists with one ``[B, ...]`` tensor per agent."""
        # -- critic (MAAC update_critic) --
        with torch.no_grad():
            next_acs, next_log_pis = [], []
            for a_i, pi in enumerate(self.target_policies):
                curr_next_ac, curr_next_log_pi, _ = _sample(pi(a_i, next_obs)[0])
                next_acs.append(curr_next_ac)
                next_log_pis.append(curr_next_log_pi)
            next_qs = self.target_critic(next_obs, next_acs)
        critic_rets = self.critic(obs, acs)
        q_loss = 0
        for a_i, (nq_all, _), log_pi, (pq_all, logits) in zip(range(self.n_agents), next_qs, next_log_pis, critic_rets):
            nq = nq_all.gather(1, next_acs[a_i].unsqueeze(1))
            target_q = rews[a_i].view(-1, 1) + self.gamma * (1 - terminated[a_i].view(-1, 1).float()) * (
                nq - self.alpha * log_pi)
            pq = pq_all.gather(1, acs[a_i].unsqueeze(1))
            q_loss = q_loss + F.mse_loss(pq, target_q.detach())
            for logit in logits:  # regularise the attention logits, per head
                q_loss = q_loss + self.attention_reg * (logit**2).mean()
        # -- policies (MAAC update_policies) --
        samp_acs, all_probs, all_log_pis, all_pol_regs = [], [], [], []
        for a_i, pi in enumerate(self.policies):
            logits = pi(a_i, obs)[0]
            curr_ac, log_pi, log_probs = _sample(logits)
            samp_acs.append(curr_ac)
            all_probs.append(log_probs.exp())
            all_log_pis.append(log_pi)
            all_pol_regs.append((logits**2).mean())
        with torch.no_grad():
            critic_rets = self.critic(obs, samp_acs)
        pol_losses = []
        for a_i, probs, log_pi, pol_reg, (all_q, _) in zip(range(self.n_agents), all_probs, all_log_pis,
                                                            all_pol_regs, critic_rets):
            q = all_q.gather(1, samp_acs[a_i].unsqueeze(1))
            v = (all_q * probs.detach()).sum(dim=1, keepdim=True)
            pol_target = q - v
            pol_loss = (log_pi * (self.alpha * log_pi - pol_target).detach()).mean()
            pol_losses.append(pol_loss + self.logits_reg * pol_reg)
        return q_loss, pol_losses

    def update(self, obs, acs, rews, next_obs, terminated) -> tuple[float, list[float]]:
        """One full update: both losses, backward agent by agent, clipping, Adam steps, soft target update.

        Returns the losses ``(q_loss, [pol_loss_i])`` as floats (taken before the step).
        """
        q_loss, pol_losses = self.losses(obs, acs, rews, next_obs, terminated)
        self.critic_optimizer.zero_grad()
        q_loss.backward()
        self.critic.scale_shared_grads()
        torch.nn.utils.clip_grad_norm_(self.critic.parameters(), 10 * self.n_agents)
        for policy, optimizer, pol_loss in zip(self.policies, self.policy_optimizers, pol_losses):
            optimizer.zero_grad()
            pol_loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), self.actor_clip)
        self.critic_optimizer.step()
        for optimizer in self.policy_optimizers:
            optimizer.step()
        soft_update(self.target_critic, self.critic, self.tau)
        for target, policy in zip(self.target_policies, self.policies):
            soft_update(target, policy, self.tau)
        return q_loss.detach(), [p.detach() for p in pol_losses]


def split_batch(batch, group: str = "agent"):
    """A package-layout transition TensorDict -> ``(obs, acs, rews, next_obs, terminated)``, lists of
    one contiguous ``[B, ...]`` tensor per agent (the layout of MAAC's replay buffer)."""

    def per_agent(key, dim, squeeze=False):
        parts = batch.get(key).unbind(dim)
        return [(p.squeeze(-1) if squeeze else p).contiguous() for p in parts]

    return (
        per_agent((group, "observation"), -2),
        per_agent((group, "action"), -1),
        per_agent(("next", group, "reward"), -2, squeeze=True),
        per_agent(("next", group, "observation"), -2),
        per_agent(("next", group, "terminated"), -2, squeeze=True),
    )


@torch.no_grad()
def load_from_package(ref: LoopMAAC, actor_net, critic_net) -> None:
    """Copy an ``ActorAttentionNet`` and an ``AttentionCriticNet`` (stacked weights) into ``ref``, then sync targets."""

    def put(linear: nn.Linear, weight, bias=None):  # package weights are [in, out]
        linear.weight.copy_(weight.t())
        if bias is not None:
            linear.bias.copy_(bias)

    for i, pi in enumerate(ref.policies):
        put(pi.encoder, actor_net.encoder.weight[i], actor_net.encoder.bias[i])
        put(pi.query, actor_net.query.weight[i])
        put(pi.key, actor_net.key.weight[i])
        put(pi.value, actor_net.value.weight[i], actor_net.value.bias[i])
        put(pi.mlp_actor, actor_net.mlp_actor.weight[i], actor_net.mlp_actor.bias[i])
        l0, l1 = actor_net.policy.layers
        put(pi.fc1, l0.weight[i], l0.bias[i])
        put(pi.fc2, l1.weight[i], l1.bias[i])
    c = ref.critic
    for i in range(ref.n_agents):
        put(c.critic_encoders[i], critic_net.state_action_encoder.weight[i], critic_net.state_action_encoder.bias[i])
        put(c.state_encoders[i], critic_net.state_encoder.weight[i], critic_net.state_encoder.bias[i])
        l0, l1 = critic_net.q_head.layers
        put(c.critics[i][0], l0.weight[i], l0.bias[i])
        put(c.critics[i][2], l1.weight[i], l1.bias[i])
    for h in range(len(c.key_extractors)):
        put(c.key_extractors[h], critic_net.head_key[h])
        put(c.selector_extractors[h], critic_net.head_query[h])
        put(c.value_extractors[h][0], critic_net.head_value[h], critic_net.head_value_bias[h])
    ref.sync_targets()
