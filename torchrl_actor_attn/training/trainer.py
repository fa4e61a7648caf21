"""Training on simple_spread with MAAC's schedule: collector, replay buffer, MAAC loss, TensorBoard, checkpoints."""

from __future__ import annotations

import json
import math
import random
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType

from ..checkpoint import CheckpointError, atomic_write_text, load_checkpoint, save_checkpoint
from ..envs import make_simple_spread_env
from ..variants import get_variant
from .components import RewardNormalizer, build_components, make_maac_updater
from .config import TrainConfig, default_run_dir
from .monitoring import TensorboardLogger, TrainingMonitor


class Trainer:
    """Runs (or resumes) one training run; :meth:`run` returns the final summary dict.

    Example:
        >>> import tempfile
        >>> cfg = TrainConfig(episodes=8, batch_size=64, eval_every=4, eval_episodes=1, hidden=16,
        ...                   progress=False, run_dir=tempfile.mkdtemp())
        >>> summary = Trainer(cfg).run()
        >>> summary["episodes"], summary["updates"] > 0
        (8, True)
    """

    def __init__(self, config: TrainConfig, *, resume: bool = False) -> None:
        self.config = config.validate()
        torch.set_num_threads(config.threads)
        self.run_dir = Path(config.run_dir) if config.run_dir else default_run_dir(config)
        self.resume = resume
        self._seed_everything(config.seed)
        self.env, self.policy, self.critic, self.loss, self.updater = build_components(config)
        self.group = self.env.group
        self.variant = get_variant(config.variant)
        self.reward_norm = RewardNormalizer(config.n_agents)
        # the gradient step (optimisers, clipping, reward normalisation, precision) shared with the example
        self.maac_updater = make_maac_updater(config, self.loss, self.updater, self.reward_norm)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size), batch_size=config.batch_size
        )
        self.episodes = self.frames = self.updates = self.evals = 0
        self.best_eval = -math.inf
        self.history: list[dict[str, float]] = []
        if resume:
            self._load(self.run_dir / "last.pt")

    # The optimisers and parameters live in the updater; these names stay for checkpoints and tests.
    @property
    def critic_optim(self) -> torch.optim.Optimizer:
        return self.maac_updater.critic_optim

    @property
    def actor_optim(self) -> torch.optim.Optimizer:
        return self.maac_updater.actor_optim

    @property
    def alpha_optim(self) -> torch.optim.Optimizer | None:
        return self.maac_updater.alpha_optim

    @property
    def critic_params(self) -> list[torch.nn.Parameter]:
        return self.maac_updater.critic_params

    @property
    def actor_params(self) -> list[torch.nn.Parameter]:
        return self.maac_updater.actor_params

    @property
    def critic_clip(self) -> float:
        return self.maac_updater.critic_grad_clip

    # -- state -----------------------------------------------------------------------------------

    @staticmethod
    def _seed_everything(seed: int) -> None:
        torch.manual_seed(seed)
        np.random.seed(seed)
        random.seed(seed)

    def state_dict(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "policy": self.policy.state_dict(),
            "loss": self.loss.state_dict(),  # actor, critic, their targets and log_alpha
            **self.maac_updater.state_dict(),  # critic_optim, actor_optim, alpha_optim
            "reward_norm": self.reward_norm.state_dict(),
            "counters": {"episodes": self.episodes, "frames": self.frames, "updates": self.updates,
                         "evals": self.evals},
            "best_eval": self.best_eval,
            "history": self.history,
            "rng": {"torch": torch.get_rng_state(), "numpy": _numpy_rng_state(), "python": _python_rng_state()},
        }

    def _load(self, path: Path) -> None:
        expect = {k: getattr(self.config, k) for k in ("variant", "n_agents", "hidden", "n_heads", "num_qvalue_nets")}
        state = load_checkpoint(path, expect=expect)
        try:
            self.loss.load_state_dict(state["loss"])
            self.maac_updater.load_state_dict(state)
            self.reward_norm.load_state_dict(state["reward_norm"])
            counters = state["counters"]
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            raise CheckpointError(f"checkpoint {str(path)!r} does not fit this model: {err}") from err
        self.episodes, self.frames = int(counters["episodes"]), int(counters["frames"])
        self.updates, self.evals = int(counters["updates"]), int(counters["evals"])
        self.best_eval = float(state["best_eval"])
        self.history = list(state["history"])
        torch.set_rng_state(state["rng"]["torch"])
        _set_numpy_rng_state(state["rng"]["numpy"])
        _set_python_rng_state(state["rng"]["python"])

    def save(self, name: str) -> Path:
        return save_checkpoint(self.run_dir / name, self.state_dict())

    # -- one update ----------------------------------------------------------------------------

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on critic, actor (and alpha), then the soft target update
        (:meth:`MAACUpdater.step <torchrl_actor_attn.training.components.MAACUpdater.step>`)."""
        out = self.maac_updater.step(batch)
        self.updates += 1
        return out

    # -- main loop -------------------------------------------------------------------------------

    def run(self, command: str | None = None) -> dict[str, Any]:
        """Train to the budget; ``command`` (the CLI line) is appended to ``run_dir/command.txt``."""
        from ..evaluation import evaluate

        cfg = self.config
        self.run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(self.run_dir / "config.json", json.dumps(cfg.to_dict(), indent=2))
        if command:
            with open(self.run_dir / "command.txt", "a") as f:
                f.write(command + "\n")
        # On resume, purge the points a killed run logged after its last checkpoint (TensorBoard
        # hides events with step >= purge_step written before the restart); steps are episodes.
        logger = TensorboardLogger(
            exp_name="tb", log_dir=str(self.run_dir), purge_step=self.episodes + 1 if self.resume else None
        )
        monitor = TrainingMonitor(logger, self.group)
        if not self.resume:
            logger.log_hparams({k: (str(v) if v is None else v) for k, v in cfg.to_dict().items()})
        eval_env = make_simple_spread_env(n_agents=cfg.n_agents, max_cycles=cfg.max_cycles, local_ratio=cfg.local_ratio)
        # The budget is in episodes. A resumed run restarts its envs, so an episode a checkpoint cut
        # in the middle (steps_per_update not a multiple of max_cycles) is dropped and replayed.
        # With E envs in lockstep, E episodes end together: the budget is rounded up to a multiple
        # of E, and a round collects steps_per_update joint steps rounded to a multiple of E.
        n_envs = cfg.num_envs
        remaining = _round_up(max(cfg.episodes - self.episodes, 0), n_envs) * cfg.max_cycles
        total_frames = self.frames + remaining
        if remaining <= 0:
            logger.experiment.close()
            return self._summary(time.perf_counter())
        env_seed = cfg.seed + self.episodes  # a resumed run continues with fresh episodes
        frames_per_batch = max(1, round(cfg.steps_per_update / n_envs)) * n_envs
        collector = Collector(
            lambda: make_simple_spread_env(
                n_agents=cfg.n_agents, max_cycles=cfg.max_cycles, local_ratio=cfg.local_ratio, seed=env_seed,
                num_envs=n_envs if n_envs > 1 else None,
            ),
            self.policy,
            frames_per_batch=frames_per_batch,
            total_frames=_round_up(remaining, frames_per_batch),
            exploration_type=ExplorationType.RANDOM,
        )
        keys = [(self.group, "observation"), (self.group, "action"), ("next", self.group, "observation"),
                ("next", self.group, "reward"), ("next", self.group, "done"), ("next", self.group, "terminated")]
        progress = _progress(cfg, self.episodes)
        episode_return = torch.zeros(n_envs, cfg.n_agents)
        start = round_start = time.perf_counter()
        frames_at_start, updates_at_start = self.frames, self.updates
        # Where the wall-clock goes: env steps + policy + buffer writes (collect), gradient steps, the rest.
        timing = {"collect_s": 0.0, "update_s": 0.0, "eval_and_checkpoint_s": 0.0}
        next_log = (self.episodes // cfg.log_every + 1) * cfg.log_every
        next_eval = (self.episodes // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None
        next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        finished_returns: list[torch.Tensor] = []
        try:
            for data in collector:
                data = data.reshape(n_envs, -1)  # [E, T]: env-major, time last
                steps = min(data.shape[1], math.ceil((total_frames - self.frames) / n_envs))
                data = data[:, :steps]
                self.buffer.extend(data.select(*keys).reshape(-1).clone())
                reward = data.get(("next", self.group, "reward"))[..., 0]  # [E, T, N]
                self.reward_norm.update(reward.reshape(-1, cfg.n_agents, 1))
                done = data.get(("next", "done")).reshape(n_envs, steps)
                new_episodes = 0
                for t in range(steps):  # episode bookkeeping only: cheap, steps_per_update / E rows
                    episode_return += reward[:, t]
                    if done[:, t].any():
                        finished_returns.extend(episode_return[done[:, t]].clone())
                        episode_return[done[:, t]] = 0.0
                        new_episodes += int(done[:, t].sum())
                self.frames += steps * n_envs
                self.episodes += new_episodes
                losses = None
                tick = time.perf_counter()
                timing["collect_s"] += tick - round_start
                if len(self.buffer) >= cfg.batch_size:
                    for _ in range(cfg.updates_per_round):
                        losses = self.update(self.buffer.sample())
                    collector.update_policy_weights_()
                timing["update_s"] += time.perf_counter() - tick
                elapsed = time.perf_counter() - start
                if losses is not None and self.episodes >= next_log:
                    monitor.log_losses(losses, self.episodes)
                if finished_returns and self.episodes >= next_log:
                    returns = torch.stack(finished_returns)
                    monitor.log_train(returns, cfg.max_cycles, cfg.local_ratio, self.episodes,
                                      frames_per_s=(self.frames - frames_at_start) / elapsed,
                                      updates_per_s=(self.updates - updates_at_start) / elapsed)
                    progress.set_postfix(reward=f"{(returns.mean() / cfg.max_cycles * 2 - 1).item():.3f}",
                                         fps=f"{(self.frames - frames_at_start) / elapsed:.0f}")
                    finished_returns.clear()
                    next_log = (self.episodes // cfg.log_every + 1) * cfg.log_every
                progress.update(new_episodes)
                tick = time.perf_counter()
                if next_eval is not None and self.episodes >= next_eval:
                    self._evaluate(evaluate, eval_env, monitor)
                    next_eval = (self.episodes // cfg.eval_every + 1) * cfg.eval_every
                if self.episodes >= next_ckpt:
                    self.save("last.pt")
                    next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                round_start = time.perf_counter()
                timing["eval_and_checkpoint_s"] += round_start - tick
                if self.frames >= total_frames:
                    break
        finally:
            collector.shutdown()
            progress.close()
        if cfg.eval_every and (not self.history or self.history[-1]["episodes"] != self.episodes):
            self._evaluate(evaluate, eval_env, monitor)
        self.save("last.pt")
        logger.experiment.flush()
        summary = {**self._summary(start, frames_at_start, updates_at_start), "time_split": timing}
        atomic_write_text(self.run_dir / "summary.json", json.dumps(summary, indent=2))
        logger.experiment.close()
        return summary

    def _evaluate(self, evaluate, eval_env, monitor) -> None:
        cfg = self.config
        result = evaluate(self.policy, env=eval_env, episodes=cfg.eval_episodes, seed=cfg.eval_seed)
        self.evals += 1
        record = {**{f"eval_{k}": v for k, v in _scalars(result.to_dict()).items()},
                  "episodes": self.episodes, "frames": self.frames}
        self.history.append(record)
        monitor.log_eval(result, self.episodes)
        if cfg.image_every and self.evals % cfg.image_every == 0 and self.variant.actor_head:
            monitor.log_attention_image(self.policy, eval_env, cfg.eval_seed, self.episodes)
        if result.paper_mean_reward > self.best_eval:
            self.best_eval = result.paper_mean_reward
            self.save("best.pt")

    def _summary(self, start: float, frames_at_start: int = 0, updates_at_start: int = 0) -> dict[str, Any]:
        elapsed = time.perf_counter() - start
        return {
            "run_dir": str(self.run_dir),
            "variant": self.config.variant,
            "seed": self.config.seed,
            "episodes": self.episodes,
            "frames": self.frames,
            "updates": self.updates,
            "wall_clock_s": elapsed,
            "frames_per_s": (self.frames - frames_at_start) / max(elapsed, 1e-9),
            "updates_per_s": (self.updates - updates_at_start) / max(elapsed, 1e-9),
            "best_eval_paper_mean_reward": self.best_eval if self.history else None,
            "last_eval": self.history[-1] if self.history else None,
        }


def _scalars(d: dict[str, Any]) -> dict[str, float]:
    return {k: float(v) for k, v in d.items() if isinstance(v, (int, float)) and not isinstance(v, bool)}


def _round_up(x: int, m: int) -> int:
    return -(-x // m) * m


def _progress(cfg: TrainConfig, initial: int):
    from tqdm.auto import tqdm

    return tqdm(total=cfg.episodes, initial=initial, unit="ep", disable=not cfg.progress, dynamic_ncols=True)


def _numpy_rng_state() -> dict[str, Any]:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    return {"name": name, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
            "has_gauss": int(has_gauss), "cached": float(cached)}


def _set_numpy_rng_state(s: dict[str, Any]) -> None:
    np.random.set_state((s["name"], s["keys"].numpy().astype(np.uint32), s["pos"], s["has_gauss"], s["cached"]))


def _python_rng_state() -> list[int]:
    version, internal, gauss = random.getstate()
    return [version, list(internal), gauss]


def _set_python_rng_state(s) -> None:
    random.setstate((s[0], tuple(s[1]), s[2]))

