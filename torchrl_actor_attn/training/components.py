"""The pieces of a MAAC training run, shared by :class:`~torchrl_actor_attn.training.Trainer` and the example script."""

from __future__ import annotations

from typing import Any

import torch
from torchrl.objectives import SoftUpdate, ValueEstimators

from ..envs import make_simple_spread_env
from ..modules.actor import make_policy
from ..modules.critic import make_critic
from ..objectives import MAACLoss
from .config import TrainConfig


class RewardNormalizer:
    """Running per-agent mean/std of every reward added to the buffer (MAAC standardises rewards
    with the buffer's statistics); applied to sampled batches, never to stored data."""

    def __init__(self, n_agents: int) -> None:
        self.count = 0
        self.sum = torch.zeros(n_agents, dtype=torch.float64)
        self.sum_sq = torch.zeros(n_agents, dtype=torch.float64)

    def update(self, reward: torch.Tensor) -> None:  # [*, N, 1]
        r = reward.reshape(-1, reward.shape[-2]).double()
        self.count += r.shape[0]
        self.sum += r.sum(0)
        self.sum_sq += (r**2).sum(0)

    def __call__(self, reward: torch.Tensor) -> torch.Tensor:
        if self.count < 2:
            return reward
        mean = self.sum / self.count
        std = (self.sum_sq / self.count - mean**2).clamp_min(1e-12).sqrt()
        return ((reward - mean.float().unsqueeze(-1)) / std.float().clamp_min(1e-6).unsqueeze(-1))

    def state_dict(self) -> dict[str, Any]:
        return {"count": self.count, "sum": self.sum, "sum_sq": self.sum_sq}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.count, self.sum, self.sum_sq = int(state["count"]), state["sum"], state["sum_sq"]


def clip_grad_norm_per_agent(params: list[torch.nn.Parameter], max_norm: float, n_agents: int) -> torch.Tensor:
    """Clip each agent's gradient norm separately (MAAC clips each agent's policy on its own).

    Parameters stacked per agent (``p.per_agent``, leading dim ``n_agents``) are clipped row by
    row; shared ones count towards every agent and are scaled by the smallest agent factor.
    Returns the per-agent norms before clipping.
    """
    sq = torch.zeros(n_agents)
    shared_sq = torch.zeros(())
    for p in params:
        if p.grad is None:
            continue
        if getattr(p, "per_agent", False):
            sq = sq + p.grad.pow(2).reshape(n_agents, -1).sum(-1)
        else:
            shared_sq = shared_sq + p.grad.pow(2).sum()
    norms = (sq + shared_sq).sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for p in params:
        if p.grad is None:
            continue
        if getattr(p, "per_agent", False):
            p.grad.mul_(coef.view(n_agents, *([1] * (p.grad.dim() - 1))))
        else:
            p.grad.mul_(coef.min())
    return norms


def build_components(config: TrainConfig, env=None):
    """``(env, policy, critic, loss, target_updater)`` for a config; the pieces a user could build by hand."""
    env = env or make_simple_spread_env(
        n_agents=config.n_agents, max_cycles=config.max_cycles, local_ratio=config.local_ratio, seed=config.seed
    )
    policy = make_policy(env, config.variant, hidden=config.hidden)
    critic = make_critic(env, config.variant, hidden=config.hidden, n_heads=config.n_heads)
    loss = MAACLoss(
        policy,
        critic,
        num_qvalue_nets=config.num_qvalue_nets,
        alpha_init=config.alpha,
        fixed_alpha=not config.learn_alpha,
        target_entropy=config.target_entropy,
        actor_loss_form=config.actor_loss_form,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=config.gamma)
    updater = SoftUpdate(loss, tau=config.tau)
    return env, policy, critic, loss, updater

