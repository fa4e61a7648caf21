"""TensorBoard monitoring of training: the documented tags and the code that writes them."""

from __future__ import annotations

import os

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.record.loggers.tensorboard import TensorboardLogger as _TorchRLTensorboardLogger

from .._validation import check_int

# Every scalar tag the trainer writes, with its meaning; the README table is generated from it
# and a test reads the tags back from a real run's event file.
SCALAR_TAGS: dict[str, str] = {
    "train/episode_return": "mpe2 episode return (sum over steps), mean over agents, of the episodes finished since the last log",
    "train/team_return": "mpe2 episode return summed over agents",
    "train/paper_mean_reward": "the paper's mean reward, 2 * mean(r) - 1 (logged at local_ratio 0.5 only)",
    "train/alpha": "entropy coefficient",
    "train/entropy": "policy entropy (nats), mean over agents and batch",
    "train/q_value": "mean chosen Q-value of the batch",
    "train/td_error": "mean absolute TD error",
    "train/critic_grad_norm": "critic gradient norm before clipping",
    "train/actor_grad_norm": "actor gradient norm before clipping, mean over agents",
    "loss/critic": "critic loss (MSE summed over agents + attention regulariser)",
    "loss/actor": "actor loss (summed over agents + logit regulariser)",
    "loss/alpha": "alpha loss (zero gradient when alpha is fixed)",
    "attention/actor_entropy": "entropy of the actor-attention rows (log(N-1) = uniform); actor-head variants only",
    "attention/critic_entropy": "entropy of the critic attention rows; critic-head variants only",
    "eval/paper_mean_reward": "the paper's mean reward over the evaluation episodes (deterministic policy)",
    "eval/paper_mean_reward_std": "its standard deviation over episodes",
    "eval/team_return": "mpe2 team return per evaluation episode",
    "eval/collision_episodes": "evaluation episodes with a collision after the first step",
    "eval/spawn_overlap_episodes": "evaluation episodes whose agents spawned overlapping",
    "eval/final_coverage": "fraction of landmarks covered by an agent at the last step",
    "perf/frames_per_s": "joint env steps per second since the run (or resume) started",
    "perf/updates_per_s": "gradient steps per second since the run (or resume) started",
}
#: The tags of a run on another scenario than simple_spread: no paper reward, no world metrics, but
#: every group's return (``<group>`` is a group of the env's ``group_map``; ``group_return`` tags only
#: with several groups). The loss, attention and perf tags of :data:`SCALAR_TAGS` are written too.
SCENARIO_TAGS: dict[str, str] = {
    "train/group_return/<group>": "mean episode return of the group's agents, episodes finished since the last log",
    "eval/mean_return": "mean episode return over all agents of the evaluation episodes (deterministic policy); the best checkpoint's score",
    "eval/mean_return_std": "its standard deviation over episodes",
    "eval/group_return/<group>": "mean episode return of the group's agents over the evaluation episodes",
}
IMAGE_TAGS: dict[str, str] = {
    "explain/actor_attention": "actor-attention matrices (first step and episode mean) of the evaluation episode with reset seed `eval_seed`, the one `explain/scene` shows, and below them the same matrices of each key's share of the row's Shapley importance (baseline `resample`), every `image_every` evaluations",
    "explain/scene": "Fig. 4 grid of one deterministic evaluation episode, reset seed `eval_seed` (rows: target agents, columns: steps 1-4; arrows from the target to each other agent, width proportional to its actor-attention, value written on it; beside each, a dark-brown arrow as wide as the key's share of the Shapley importance, and panels whose most-attended key is not the most important one marked), every `image_every` evaluations",
}

_LOSS_TAGS = {
    "loss_qvalue": "loss/critic", "loss_actor": "loss/actor", "loss_alpha": "loss/alpha",
    "alpha": "train/alpha", "entropy": "train/entropy", "q_value": "train/q_value", "td_error": "train/td_error",
    "critic_grad_norm": "train/critic_grad_norm", "actor_grad_norm": "train/actor_grad_norm",
    "actor_attention_entropy": "attention/actor_entropy", "critic_attention_entropy": "attention/critic_entropy",
}


class TensorboardLogger(_TorchRLTensorboardLogger):
    """TorchRL's :class:`~torchrl.record.loggers.TensorboardLogger` whose ``SummaryWriter`` gets ``purge_step``.

    A resumed run passes the first step it will log again: TensorBoard then hides the points a
    killed run wrote at or after that step, so the curves continue without duplicates.

    Args:
        exp_name: sub-folder of ``log_dir`` that receives the event files.
        log_dir: parent folder of the experiment.
        purge_step: hide earlier events with ``step >= purge_step`` (``None``: hide nothing).

    Example:
        >>> import tempfile
        >>> from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
        >>> run = tempfile.mkdtemp()
        >>> first = TensorboardLogger(exp_name="tb", log_dir=run)
        >>> for step in (1, 2, 3):  # a run that logs step 3, then dies before checkpointing it
        ...     first.log_scalar("train/alpha", 0.1, step=step)
        >>> first.experiment.close()
        >>> resumed = TensorboardLogger(exp_name="tb", log_dir=run, purge_step=3)
        >>> resumed.log_scalar("train/alpha", 0.2, step=3)
        >>> resumed.experiment.close()
        >>> acc = EventAccumulator(resumed.log_dir)
        >>> _ = acc.Reload()
        >>> [(e.step, round(e.value, 1)) for e in acc.Scalars("train/alpha")]
        [(1, 0.1), (2, 0.1), (3, 0.2)]
    """

    def __init__(self, exp_name: str, log_dir: str = "tb_logs", purge_step: int | None = None) -> None:
        # set before super().__init__, which creates the writer
        self.purge_step = None if purge_step is None else check_int(purge_step, "purge_step", 0)
        super().__init__(exp_name=exp_name, log_dir=log_dir)

    def _create_experiment(self):
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(log_dir=os.path.join(self.log_dir, self.exp_name), purge_step=self.purge_step)


class TrainingMonitor:
    """Writes the documented tags through a TorchRL :class:`~torchrl.record.loggers.TensorboardLogger`.

    Steps are training episodes, so a resumed run continues its curves.
    """

    def __init__(self, logger, group: str, groups: dict[str, int] | None = None) -> None:
        self.logger = logger
        self.group = group
        # Several groups: each group's return gets its own tags too (GROUP_TAGS).
        self.groups = dict(groups) if groups and len(groups) > 1 else None

    def log_losses(self, losses: TensorDictBase, step: int) -> None:
        for key, tag in _LOSS_TAGS.items():
            value = losses.get(key, None)
            if value is not None:
                self.logger.log_scalar(tag, float(value), step=step)

    def log_train(self, returns: torch.Tensor, max_cycles: int, local_ratio: float, step: int,
                  frames_per_s: float, updates_per_s: float) -> None:
        """``returns``: ``[episodes, n_agents]`` mpe2 returns of the episodes finished since the last log
        (all groups' agents in order); ``local_ratio=None``: no paper reward (a scenario other than simple_spread)."""
        self.logger.log_scalar("train/episode_return", float(returns.mean()), step=step)
        self.logger.log_scalar("train/team_return", float(returns.sum(-1).mean()), step=step)
        if self.groups:
            for group, part in zip(self.groups, returns.split(list(self.groups.values()), dim=-1)):
                self.logger.log_scalar(f"train/group_return/{group}", float(part.mean()), step=step)
        if local_ratio == 0.5:
            self.logger.log_scalar("train/paper_mean_reward", float(2 * returns.mean() / max_cycles - 1), step=step)
        self.logger.log_scalar("perf/frames_per_s", frames_per_s, step=step)
        self.logger.log_scalar("perf/updates_per_s", updates_per_s, step=step)

    def log_eval(self, result, step: int) -> None:
        if hasattr(result, "group_return"):  # evaluate_returns (a scenario other than simple_spread)
            self.logger.log_scalar("eval/mean_return", float(result.mean_return), step=step)
            self.logger.log_scalar("eval/mean_return_std", float(result.mean_return_std), step=step)
            for group, value in result.group_return.items():
                self.logger.log_scalar(f"eval/group_return/{group}", float(value), step=step)
            return
        for name in ("paper_mean_reward", "paper_mean_reward_std", "collision_episodes",
                     "spawn_overlap_episodes", "final_coverage"):
            self.logger.log_scalar(f"eval/{name}", float(getattr(result, name)), step=step)
        self.logger.log_scalar("eval/team_return", float(result.team_return), step=step)

    def log_attention_image(self, policy, env, seed: int, step: int) -> None:
        """Log ``explain/actor_attention`` and ``explain/scene``, both drawn from the one episode
        ``explain_episode(policy, env, seed, importance=True)``: episode 0 of ``evaluate(policy, env,
        seed=seed)``, each with the Shapley importance beside the attention."""
        from ..explain import explain_episode
        from ..explain.draw import scene_grid_image

        episode = explain_episode(policy, env, seed, importance=True)
        image = attention_matrices_image(episode.actor_attention, importance=importance_shares(episode))
        self.logger.experiment.add_image("explain/actor_attention", image, global_step=step, dataformats="HWC")
        scene = scene_grid_image(episode)
        self.logger.experiment.add_image("explain/scene", scene, global_step=step, dataformats="HWC")


def attention_matrix_image(policy, env, seed: int, group: str = "agent") -> np.ndarray:
    """Play one deterministic episode and draw its actor-attention as ``HxWx3`` uint8 heatmaps, with
    each key's share of the Shapley importance below them (the ``explain/actor_attention`` image).

    The episode is :func:`~torchrl_actor_attn.explain.explain_episode` with ``seed`` and
    ``importance=True``, the one that ``evaluate(policy, env, seed=seed)`` plays first; it lasts the
    env's ``max_cycles`` (or until ``done``). See :func:`attention_matrices_image` for the drawing.
    ``group`` is kept for callers of earlier versions: the episode reads every group of the env.

    Example:
        >>> from torchrl_actor_attn import make_policy, make_simple_spread_env
        >>> env = make_simple_spread_env(max_cycles=3)
        >>> img = attention_matrix_image(make_policy(env, hidden=8), env, seed=0)
        >>> img.dtype.name, img.shape[-1]
        ('uint8', 3)
    """
    from ..explain import explain_episode

    episode = explain_episode(policy, env, seed, (1,), importance=True)
    return attention_matrices_image(episode.actor_attention, importance=importance_shares(episode))


def importance_shares(episode) -> np.ndarray:
    """``[T, N, N]``: each other agent's share of agent ``i``'s ``|Shapley importance|`` at every step
    (over the other agents and, for ac-local, the landmarks too); 0 in a row without importance.

    Example:
        >>> from torchrl_actor_attn.explain import ExplanationEpisode
        >>> ep = ExplanationEpisode(agent_pos=np.zeros((2, 3, 2)), landmark_pos=np.ones((1, 2)),
        ...                         actor_attention=[[[0, .5, .5], [.5, 0, .5], [.5, .5, 0]]],
        ...                         importance=[[[0, 1., -3.], [0, 0, 0], [2., 2., 0]]])
        >>> importance_shares(ep)[0].tolist()
        [[0.0, 0.25, 0.75], [0.0, 0.0, 0.0], [0.5, 0.5, 0.0]]
    """
    share = np.abs(episode.importance)
    total = share.sum(-1, keepdims=True)
    if episode.landmark_importance is not None:  # ac-local: the agents' share of the whole row
        total = total + np.abs(episode.landmark_importance).sum(-1, keepdims=True)
    return np.divide(share, total, out=np.zeros_like(share), where=total > 0)


def attention_matrices_image(attention: np.ndarray, importance: np.ndarray | None = None) -> np.ndarray:
    """Draw ``[T, N, N]`` actor-attention as two ``N x N`` heatmaps, step 1 and the episode mean.

    Row ``i`` is agent ``i``'s attention over the other agents, each cell labelled with its value;
    the result is an ``HxWx3`` uint8 image (Agg canvas, no pyplot state touched). With
    ``importance`` (``[T, N, N]``, each key's share of the row's ``|Shapley importance|``) a second
    row of the same two heatmaps shows it beside the attention.

    Example:
        >>> att = np.full((4, 3, 3), 0.5) * (1 - np.eye(3))
        >>> attention_matrices_image(att).shape
        (320, 640, 3)
    """
    from ..explain.draw import _figure, _render

    att = np.asarray(attention, dtype=np.float64)
    if att.ndim != 3 or att.shape[1] != att.shape[2] or att.shape[0] < 1:
        raise ValueError(f"attention must be [T >= 1, N, N], got shape {list(att.shape)}")
    n = att.shape[-1]
    panels = [(att[0], "step 1"), (att.mean(0), "episode mean")]
    if importance is not None:
        imp = np.asarray(importance, dtype=np.float64)
        if imp.shape != att.shape:
            raise ValueError(f"importance must have the attention's shape {list(att.shape)}, got {list(imp.shape)}")
        panels += [(imp[0], "importance share, step 1"), (imp.mean(0), "importance share, episode mean")]
    fig = _figure(6.4, 3.2 * (len(panels) // 2), dpi=100)
    axes = fig.subplots(len(panels) // 2, 2, squeeze=False).reshape(-1)
    for ax, (mat, title) in zip(axes, panels):
        ax.imshow(mat, vmin=0, vmax=1, cmap="viridis")
        for i in range(n):
            for j in range(n):
                ax.text(j, i, f"{mat[i, j]:.2f}", ha="center", va="center", color="w", fontsize=8)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("attended agent j")
        ax.set_ylabel("agent i")
        ax.set_xticks(range(n))
        ax.set_yticks(range(n))
    fig.tight_layout()
    return _render(fig)
