"""Training with MAAC's schedule on simple_spread (or any mpe2 scenario): collector, replay buffer, MAAC loss, TensorBoard, checkpoints."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType

from ..checkpoint import (
    CheckpointError,
    atomic_write_text,
    backup_previous,
    check_buffer_chunk,
    check_seal,
    clean_stale_temporaries,
    clear_run_files,
    file_sha256,
    load_checkpoint,
    load_state_dict_checked,
    read_buffer_chunk,
    run_files,
    save_checkpoint,
    seal,
    write_buffer_chunk,
)
from ..variants import get_variant
from .allocator import keep_freed_memory
from .bfloat16 import resolve_precision
from .components import (
    RewardNormalizer,
    build_components,
    env_agents,
    make_maac_updater,
    make_training_env,
    resolve_device,
)
from .config import TrainConfig, default_run_dir
from .monitoring import TensorboardLogger, TrainingMonitor
from .preemption import StopRequest, TrainingInterrupted
from .run_lock import RunLock

BUFFER_DIR = "buffer"  # the replay buffer's chunk files, inside the run folder


class TrainingDiverged(RuntimeError):
    """A loss or gradient norm became non-finite; the run stopped before any checkpoint took it in."""


class Trainer:
    """Runs (or resumes) one training run; :meth:`run` returns the final summary dict.

    Args:
        config: the run's settings.
        resume: continue the run in ``config.run_dir`` from its ``last.pt`` (exactly, see
            "Resuming and checkpoints" in the README); a folder with ``config.json`` but no
            ``last.pt`` (killed before its first checkpoint) starts again from the beginning.
        overwrite: replace the run already in ``config.run_dir`` (its own files are deleted when
            :meth:`run` starts). Without it, a folder holding a run is refused.
        modules: ``env -> (policy, critic)`` in place of the variant's
            (:func:`~torchrl_actor_attn.training.build_components`); pass the same one to resume.

    Devices (``config.device``, resolved by :func:`~torchrl_actor_attn.training.components.resolve_device`,
    ``"auto"``: CUDA when present): the envs step on the CPU (mpe2 is numpy); the policy, the
    learner (critic, loss, optimisers) and the replay buffer's storage are on the device. The
    collector (``policy_device``/``env_device``/``storing_device``) moves each step's observations
    to the policy and its actions back, and stores the round on the env's side; one copy per round
    then puts it into the buffer, so that sampling a batch of 1024 is an index on the device, with
    no host-to-device copy per gradient step. Checkpoints are read into host memory and copied
    into the device's tensors, so a run saved on a GPU resumes on a CPU and the other way round.
    Resuming is exact on the CPU; on a GPU it is as exact as its kernels (not checked yet).

    Example:
        >>> import tempfile
        >>> cfg = TrainConfig(episodes=12, batch_size=64, eval_every=6, eval_episodes=1, hidden=16,
        ...                   progress=False, run_dir=tempfile.mkdtemp())
        >>> summary = Trainer(cfg).run()  # 12 envs stepped as one batch: one episode of each
        >>> summary["episodes"], summary["updates"] > 0
        (12, True)
    """

    def __init__(self, config: TrainConfig, *, resume: bool = False, overwrite: bool = False, modules=None) -> None:
        self.config = config.validate()
        for name, value in (("resume", resume), ("overwrite", overwrite)):
            if not isinstance(value, bool):
                raise TypeError(f"{name} must be a bool, got {value!r}")
        if resume and overwrite:
            raise ValueError("resume and overwrite exclude each other: continue the run or replace it")
        torch.set_num_threads(config.threads)
        keep_freed_memory()  # the update's MB-sized activations reuse heap memory (training/allocator.py)
        self.device = resolve_device(config.device)
        if config.precision == "auto":  # saved resolved, so that the run resumes as it started
            self.config = config = dataclasses.replace(config, precision=resolve_precision("auto", self.device))
        self.run_dir = Path(config.run_dir) if config.run_dir else default_run_dir(config)
        if not resume and not overwrite:
            existing = run_files(self.run_dir)
            if existing:
                raise ValueError(
                    f"run folder {str(self.run_dir)!r} already holds a run ({', '.join(p.name for p in existing)}); "
                    f"continue it with --resume {self.run_dir} (Trainer(config, resume=True)) or replace it "
                    "with --overwrite (Trainer(config, overwrite=True))"
                )
        self.resume, self.overwrite = resume, overwrite
        self._seed_everything(config.seed)
        self.env, self.policy, self.critic, self.loss, self.updater = build_components(config, device=self.device,
                                                                                       modules=modules)
        self.groups = list(self.env.group_map)  # simple_spread: ["agent"]
        if config.best_group is not None and config.best_group not in self.groups:
            raise ValueError(f"best_group {config.best_group!r} is not a group of {config.scenario!r}; its groups: "
                             f"{', '.join(self.groups)}")
        self.n_agents = env_agents(self.env)  # of all groups
        self.variant = get_variant(config.variant)
        self.reward_norm = RewardNormalizer(self.n_agents)
        # the gradient step (optimisers, clipping, reward normalisation, precision) shared with the example
        self.maac_updater = make_maac_updater(config, self.loss, self.updater, self.reward_norm, self.n_agents)
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size, device=self.device), batch_size=config.batch_size
        )
        self.episodes = self.frames = self.updates = self.evals = 0
        self.best_eval = -math.inf
        self.history: list[dict[str, float]] = []
        # Training-loop seconds and launches before this one, summed over resumes (None: a
        # checkpoint from before they were recorded); the loop's start once run() has begun.
        self._trained_s: float | None = 0.0
        self._launches: int | None = 0
        self._loop_start: float | None = None
        # Replay-buffer bookkeeping: rows ever stored (global index of the next row), the chunk
        # files (index, first row, rows) that last.pt names, and the next chunk file's index.
        self._rows = 0
        self._chunks: list[list[int]] = []
        self._next_chunk = 0
        # Rollout state between rounds, saved at a boundary and restored by run(): the sub-envs'
        # spawn-RNG states before their last reset, global RNG states, logging accumulators.
        self._env_rng: list[dict] | None = None
        self._restore_rng: dict[str, Any] | None = None
        self._loop: dict[str, Any] = {}
        self._finished_returns: list[torch.Tensor] = []
        self._checkpoint_episodes: int | None = None  # episodes of the last good last.pt
        self._saved_chunks: list[list] = []  # the chunks the last.pt on disk names (prev.pt's after the next save)
        self._loaded_from: tuple[Path, int, int] | None = None  # (file, mtime_ns, size) that resume read
        self._loaded = self._restart = False
        if resume:
            last, prev = self.run_dir / "last.pt", self.run_dir / "prev.pt"
            if last.exists() or prev.exists():
                self._load(self._usable_checkpoint(last, prev))
            elif (self.run_dir / "config.json").is_file():
                self._restart = True  # killed before its first checkpoint: start again with the same config
            else:
                raise CheckpointError(f"{str(self.run_dir)!r} holds no run to resume (no last.pt, no config.json)")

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

    def _weights_state(self) -> dict[str, Any]:
        """What best.pt holds: the model, optimisers and counters (no replay buffer or rollout state)."""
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
            "timing": {"trained_s": self._trained_s_now(), "launches": self._launches},
        }

    def _trained_s_now(self) -> float | None:
        """Training-loop seconds over every launch up to now (work lost to a kill is not counted:
        the resumed launch starts from the checkpoint's sum)."""
        if self._trained_s is None or self._loop_start is None:
            return self._trained_s
        return self._trained_s + time.perf_counter() - self._loop_start

    def state_dict(self) -> dict[str, Any]:
        """Everything last.pt holds: :meth:`_weights_state` plus RNGs, buffer chunk list and rollout state."""
        n = self.n_agents
        returns = torch.stack(self._finished_returns) if self._finished_returns else torch.zeros(0, n)
        rng = {"torch": torch.get_rng_state(), "numpy": _numpy_rng_state(), "python": _python_rng_state()}
        if self.device.type == "cuda":  # the sampled actions and losses on a GPU draw from its generator
            rng["cuda"] = torch.cuda.get_rng_state(self.device)
        return {
            **self._weights_state(),
            "rng": rng,
            "buffer": {"rows": self._rows, "capacity": self.config.buffer_size, "chunks": [list(c) for c in self._chunks],
                       "next_chunk": self._next_chunk},
            # JSON: PCG64 states hold 128-bit ints. None: the envs restart freshly seeded (no exact boundary).
            "env": None if self._env_rng is None else {"spawn_rng": json.dumps(self._env_rng)},
            "loop": {**self._loop, "finished_returns": returns},
        }

    def _verified(self, path: Path) -> dict[str, Any]:
        """``path`` loaded, with its recorded checksums (format 3) verified: its state, and the
        replay-buffer chunks it names; :class:`CheckpointError` names what is damaged."""
        expect = {k: getattr(self.config, k) for k in ("variant", "n_agents", "hidden", "n_heads", "num_qvalue_nets")}
        state = check_seal(load_checkpoint(path, expect=expect), path)
        for index, _start, _rows, *sha in (state.get("buffer") or {}).get("chunks", []):  # format 2: no SHA-256
            check_buffer_chunk(self._chunk_path(index), *sha)
        return state

    def _usable_checkpoint(self, last: Path, prev: Path) -> dict[str, Any]:
        """The state of ``last.pt``, or of ``prev.pt`` if ``last.pt`` is missing or damaged (the
        damaged file is kept beside it, renamed, with a warning): nothing is dropped silently."""
        try:
            if last.exists():
                state = self._verified(last)
                self._note_loaded(last)
                return state
            problem = f"{str(last)!r} does not exist (killed while replacing it?)"
        except CheckpointError as err:
            if not prev.exists():
                raise
            problem = str(err)
        try:
            state = self._verified(prev)
        except CheckpointError as err:
            raise CheckpointError(f"no usable checkpoint in {str(self.run_dir)!r}: {problem}; and the previous "
                                  f"one: {err}") from err
        aside = None
        if last.exists():
            aside = last.with_name(f"last.damaged-{time.strftime('%Y%m%d-%H%M%S')}.pt")
            os.replace(last, aside)
        warnings.warn(f"{problem}; resuming from the previous checkpoint {str(prev)!r} (episode "
                      f"{state['counters']['episodes']})" + (f"; the damaged file is kept as {str(aside)!r}" if aside else ""),
                      RuntimeWarning, stacklevel=3)
        self._note_loaded(prev)
        return state

    def _note_loaded(self, path: Path) -> None:
        st = path.stat()
        self._loaded_from = (path, st.st_mtime_ns, st.st_size)

    def _load(self, state: dict[str, Any]) -> None:
        path = self._loaded_from[0]  # set by _usable_checkpoint, which made ``state``
        try:
            load_state_dict_checked(self.loss, state["loss"], path, "model")
            self.maac_updater.load_state_dict(state)
            self.reward_norm.load_state_dict(state["reward_norm"])
            counters = state["counters"]
            rng = state["rng"]
        except (KeyError, RuntimeError, ValueError, TypeError) as err:
            if isinstance(err, CheckpointError):
                raise
            raise CheckpointError(f"checkpoint {str(path)!r} does not fit this model: {err}") from err
        self.episodes, self.frames = int(counters["episodes"]), int(counters["frames"])
        self.updates, self.evals = int(counters["updates"]), int(counters["evals"])
        self.best_eval = float(state["best_eval"])
        self.history = list(state["history"])
        timing = state.get("timing") or {"trained_s": None, "launches": None}
        self._trained_s, self._launches = timing["trained_s"], timing["launches"]
        self._checkpoint_episodes = self.episodes
        self._loaded = True
        # Global RNGs are restored by run(), once the collector is built (building it may draw).
        self._restore_rng = rng
        torch.set_rng_state(rng["torch"])
        if state.get("buffer") is None:
            warnings.warn(
                f"{str(path)!r} (format {state['format_version']}) holds no replay buffer nor env RNG states: "
                "resuming with an empty buffer and freshly seeded envs, so the run continues but not exactly "
                "as an uninterrupted one would",
                RuntimeWarning,
                stacklevel=3,
            )
            return
        self._load_buffer(state["buffer"], path)
        self._saved_chunks = [list(c) for c in self._chunks]
        self._env_rng = None if state.get("env") is None else json.loads(state["env"]["spawn_rng"])
        loop = dict(state.get("loop") or {})
        returns = loop.pop("finished_returns", None)
        self._finished_returns = list(returns) if returns is not None else []
        self._loop = loop

    def _load_buffer(self, record: dict[str, Any], path: Path) -> None:
        """Refill the ring buffer from the chunk files: each row lands where it was (row % capacity)."""
        cap = self.config.buffer_size
        if record["capacity"] != cap:
            raise CheckpointError(f"checkpoint {str(path)!r} has buffer_size={record['capacity']}, expected {cap}")
        rows = int(record["rows"])
        first = max(0, rows - cap)  # rows before it were overwritten by the ring
        self._chunks = [list(c) for c in record["chunks"]]
        self._next_chunk = int(record["next_chunk"])
        covered = first
        self.buffer._writer._cursor = first % cap  # where row `first` was written
        for index, start, n, *_sha in self._chunks:  # their SHA-256 was checked by _verified
            if start + n <= first:
                continue
            if start > covered:
                raise CheckpointError(f"{str(path)!r}: replay-buffer rows {covered}..{start - 1} are in no chunk")
            data = read_buffer_chunk(self._chunk_path(index), start, n)
            data = data[covered - start:]
            self.buffer.extend(data)
            covered = start + n
        if covered != rows:
            raise CheckpointError(f"{str(path)!r}: its chunks hold {covered} of {rows} replay-buffer rows")
        self._rows = rows

    def _chunk_path(self, index: int) -> Path:
        return self.run_dir / BUFFER_DIR / f"chunk_{index:06d}.pt"

    def save(self, name: str) -> Path:
        """Write ``name`` in the run folder; ``last.pt`` with the buffer rows stored since the last one."""
        if name != "last.pt":
            return save_checkpoint(self.run_dir / name, self._weights_state())
        cap = self.config.buffer_size
        saved = self._chunks[-1][1] + self._chunks[-1][2] if self._chunks else 0
        start = max(saved, self._rows - cap)  # rows older than the ring holds are gone anyway
        if self._rows > start:
            index = self._next_chunk
            positions = torch.arange(start, self._rows) % cap
            chunk = write_buffer_chunk(self._chunk_path(index), start, self.buffer.storage.get(positions))
            self._chunks.append([index, start, self._rows - start, file_sha256(chunk)])
            self._next_chunk = index + 1
        # Chunks wholly overwritten by the ring are no longer named by the new last.pt.
        self._chunks = [c for c in self._chunks if c[1] + c[2] > self._rows - cap]
        state = seal(self.state_dict())
        last = self.run_dir / name
        backup_previous(last, self.run_dir / "prev.pt")  # the checkpoint this one replaces stays usable
        path = save_checkpoint(last, state)
        self._checkpoint_episodes = self.episodes
        # Chunk files go once neither last.pt nor prev.pt (the last.pt before) names them.
        keep = {self._chunk_path(c[0]).name for c in self._chunks + self._saved_chunks}
        self._saved_chunks = [list(c) for c in self._chunks]
        for p in (self.run_dir / BUFFER_DIR).glob("chunk_*.pt"):
            if p.name not in keep:
                p.unlink(missing_ok=True)
        return path

    def _clean_run_folder(self) -> None:
        """Remove what a kill left: temp files, and chunk files neither last.pt nor prev.pt names."""
        clean_stale_temporaries(self.run_dir)
        valid = {self._chunk_path(c[0]).name for c in self._chunks}
        prev = self.run_dir / "prev.pt"
        if prev.is_file():
            try:
                valid |= {self._chunk_path(c[0]).name for c in (load_checkpoint(prev).get("buffer") or {}).get("chunks", [])}
            except CheckpointError:
                pass  # a damaged prev.pt protects nothing
        folder = self.run_dir / BUFFER_DIR
        if folder.is_dir():
            for p in folder.glob("chunk_*.pt"):
                if p.name not in valid:
                    p.unlink()

    # -- one update ----------------------------------------------------------------------------

    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """One gradient step on critic, actor (and alpha), then the soft target update
        (:meth:`MAACUpdater.step <torchrl_actor_attn.training.components.MAACUpdater.step>`)."""
        out = self.maac_updater.step(batch)
        self.updates += 1
        return out

    # -- main loop -------------------------------------------------------------------------------

    def run(self, command: str | None = None) -> dict[str, Any]:
        """Train to the budget; ``command`` (the CLI line) is appended to ``run_dir/command.txt``.

        A resumed run whose budget is already reached changes nothing and returns
        ``{"already_finished": True, ...}`` with the checkpoint's counters.

        The run folder is locked for the whole run (:class:`~torchrl_actor_attn.training.run_lock.RunLock`:
        a second process is refused, naming the holder). SIGTERM, SIGINT or SIGUSR1 make it write
        ``last.pt`` at the next episode boundary and raise
        :class:`~torchrl_actor_attn.training.preemption.TrainingInterrupted` (see that module).
        """
        self.run_dir.mkdir(parents=True, exist_ok=True)
        with RunLock(self.run_dir, command=command), StopRequest() as stop:
            self._check_unchanged()
            return self._run(command, stop)

    def _check_unchanged(self) -> None:
        """Under the lock: refuse if another process changed the folder since this Trainer looked at it."""
        if self._loaded_from is not None:
            path, mtime, size = self._loaded_from
            st = path.stat() if path.exists() else None
            if st is None or (st.st_mtime_ns, st.st_size) != (mtime, size):
                raise CheckpointError(f"{str(path)!r} changed after this run loaded it (another process trained "
                                      "it meanwhile?); resume again to continue from the new checkpoint")
        elif not (self.resume or self.overwrite) and (self.run_dir / "config.json").exists():
            raise ValueError(f"run folder {str(self.run_dir)!r} got a run after this one was set up (another "
                             "process?); continue it with --resume or choose another --run-dir")

    def _run(self, command: str | None, stop: StopRequest) -> dict[str, Any]:
        from ..evaluation.evaluator import evaluate
        from ..evaluation.returns import evaluate_returns

        cfg = self.config
        if not cfg.paper_task:  # no paper metric there: every group's return
            evaluate = evaluate_returns
        if self._loaded and self.episodes >= cfg.episodes:
            summary_file = self.run_dir / "summary.json"
            if not summary_file.exists():  # killed after its final last.pt: complete the run folder
                summary = {**self._summary(time.perf_counter()), "wall_clock_s": None, "frames_per_s": None,
                           "updates_per_s": None, "note": "written on resume: the run was killed after its final checkpoint"}
                atomic_write_text(summary_file, json.dumps(summary, indent=2))
            return {"already_finished": True, "run_dir": str(self.run_dir), "episodes": self.episodes,
                    "frames": self.frames, "updates": self.updates, "budget": cfg.episodes}
        if self.overwrite:
            clear_run_files(self.run_dir)
        elif self._restart:  # killed before its first checkpoint: drop its partial logs and chunks
            keep = {"config.json", "command.txt"}
            for p in run_files(self.run_dir):
                if p.name not in keep:
                    _remove_path(p)
        self._clean_run_folder()
        resumed = self._loaded
        atomic_write_text(self.run_dir / "config.json", json.dumps(cfg.to_dict(), indent=2))
        if command:
            with open(self.run_dir / "command.txt", "a") as f:
                f.write(command + "\n")
        # On resume, purge the points a killed run logged after its last checkpoint (TensorBoard
        # hides events with step >= purge_step written before the restart); steps are episodes.
        logger = TensorboardLogger(
            exp_name="tb", log_dir=str(self.run_dir), purge_step=self.episodes + 1 if resumed else None
        )
        monitor = TrainingMonitor(logger, self.groups[0], groups={g: len(a) for g, a in self.env.group_map.items()})
        if not resumed:
            logger.log_hparams(cfg.hparams())
        eval_env = make_training_env(cfg)
        # The budget is in episodes. With E envs in lockstep, E episodes end together: the budget
        # is rounded up to a multiple of E, and a round collects steps_per_update joint steps
        # rounded to a multiple of E. last.pt is written only after a round whose last step ended
        # every env's episode: there the collector can be rebuilt and its envs reset exactly as
        # the uninterrupted run's were (an old checkpoint cut inside an episode drops and replays it).
        n_envs = cfg.num_envs
        remaining = _round_up(max(cfg.episodes - self.episodes, 0), n_envs) * cfg.max_cycles
        total_frames = self.frames + remaining
        env_seed = cfg.seed + self.episodes  # without saved env RNG states: fresh episodes
        frames_per_batch = max(1, round(cfg.steps_per_update / n_envs)) * n_envs
        # Policy on the learner's device, env on its own (the CPU): across devices the round is
        # stored on the env's side and copied into the buffer's storage once (see the class
        # docstring). On one device nothing is set: given both devices, torchrl also sets the
        # storing device and copies every step, which changes the stored bits (-0.0 becomes 0.0)
        # against the runs made before.
        devices = {} if self.device == self.env.device else {
            "policy_device": self.device, "env_device": self.env.device, "storing_device": self.env.device}
        collector = Collector(
            lambda: _with_episode_returns(make_training_env(cfg, seed=env_seed, num_envs=n_envs if n_envs > 1 else None)),
            self.policy,
            frames_per_batch=frames_per_batch,
            total_frames=_round_up(remaining, frames_per_batch),
            exploration_type=ExplorationType.RANDOM,
            # The policies are not recurrent: they need no InitTracker or primer, so none is added
            # (what torchrl < 0.15 did, now said explicitly instead of warned about).
            auto_register_policy_transforms=False,
            **devices,
        )
        sub_envs = _sub_envs(collector.env.base_env)
        # Exact resume needs each env's spawn-RNG state at a boundary: the lean envs (simple_spread's,
        # LeanMPEWrapper) have it; a stock wrapper resumes with freshly seeded envs (the buffer,
        # weights and RNGs still exact).
        exact_envs = all(hasattr(env, "spawn_rng_state") for env in sub_envs)
        if self._env_rng is not None:
            # Redraw the spawns the uninterrupted run's envs drew at the checkpoint's boundary.
            for env, state in zip(sub_envs, self._env_rng, strict=True):
                env.set_spawn_rng_state(state)
            collector.reset()
        if self._restore_rng is not None:  # after the collector's own construction draws
            torch.set_rng_state(self._restore_rng["torch"])
            _set_numpy_rng_state(self._restore_rng["numpy"])
            _set_python_rng_state(self._restore_rng["python"])
            if self.device.type == "cuda" and "cuda" in self._restore_rng:
                torch.cuda.set_rng_state(self._restore_rng["cuda"], self.device)
            self._restore_rng = None
        keys = [key for g in self.groups for key in ((g, "observation"), (g, "action"), ("next", g, "observation"),
                                                     ("next", g, "reward"), ("next", g, "done"), ("next", g, "terminated"))]
        progress = _progress(cfg, self.episodes)
        start = round_start = self._loop_start = time.perf_counter()
        self._launches = None if self._launches is None else self._launches + 1
        last_save = time.monotonic()
        frames_at_start, updates_at_start = self.frames, self.updates
        # Where the wall-clock goes: env steps + policy + buffer writes (collect), gradient steps, the rest.
        timing = {"collect_s": 0.0, "update_s": 0.0, "eval_and_checkpoint_s": 0.0}
        loop = self._loop
        next_log = loop["next_log"] if loop.get("log_every") == cfg.log_every else (
            (self.episodes // cfg.log_every + 1) * cfg.log_every)
        next_eval = loop["next_eval"] if loop.get("eval_every") == cfg.eval_every else (
            (self.episodes // cfg.eval_every + 1) * cfg.eval_every if cfg.eval_every else None)
        next_ckpt = loop["next_ckpt"] if loop.get("checkpoint_every") == cfg.checkpoint_every else (
            (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every)
        finished_returns = self._finished_returns
        try:
            for data in collector if remaining > 0 else ():
                data = data.reshape(n_envs, -1)  # [E, T]: env-major, time last
                steps = min(data.shape[1], math.ceil((total_frames - self.frames) / n_envs))
                whole_round = steps == data.shape[1]
                data = data[:, :steps]
                self.buffer.extend(data.select(*keys).reshape(-1).clone())
                self._rows += steps * n_envs
                reward = self._per_agent(data, "reward")  # [E, T, N]
                self.reward_norm.update(reward.reshape(-1, self.n_agents, 1))
                done = data.get(("next", "done")).reshape(n_envs, steps)
                # RewardSum's running return at each episode's last step, in time order.
                episode_returns = self._per_agent(data, "episode_reward")  # [E, T, N]
                finished_returns.extend(episode_returns.transpose(0, 1)[done.T].unbind(0))
                new_episodes = int(done.sum())
                self.frames += steps * n_envs
                self.episodes += new_episodes
                losses = None
                tick = time.perf_counter()
                timing["collect_s"] += tick - round_start
                if len(self.buffer) >= cfg.batch_size:
                    for _ in range(cfg.updates_per_round):
                        losses = self.update(self.buffer.sample())
                        self._check_finite(losses)
                    collector.update_policy_weights_()
                timing["update_s"] += time.perf_counter() - tick
                elapsed = time.perf_counter() - start
                if losses is not None and self.episodes >= next_log:
                    monitor.log_losses(losses, self.episodes)
                if finished_returns and self.episodes >= next_log:
                    returns = torch.stack(finished_returns)
                    paper = cfg.paper_task  # the paper's reward exists on simple_spread only
                    monitor.log_train(returns, cfg.max_cycles, cfg.local_ratio if paper else None, self.episodes,
                                      frames_per_s=(self.frames - frames_at_start) / elapsed,
                                      updates_per_s=(self.updates - updates_at_start) / elapsed)
                    shown = returns.mean() / cfg.max_cycles * 2 - 1 if paper else returns.mean()
                    progress.set_postfix(reward=f"{shown.item():.3f}",
                                         fps=f"{(self.frames - frames_at_start) / elapsed:.0f}")
                    finished_returns.clear()
                    next_log = (self.episodes // cfg.log_every + 1) * cfg.log_every
                progress.update(new_episodes)
                tick = time.perf_counter()
                if next_eval is not None and self.episodes >= next_eval:
                    self._evaluate(evaluate, eval_env, monitor)
                    next_eval = (self.episodes // cfg.eval_every + 1) * cfg.eval_every
                # A boundary: every env's episode ended on this round's last step, so its reset
                # (inside the collector) started a new one from the spawn RNG state noted before.
                boundary = whole_round and bool(done[:, -1].all())
                finished = self.frames >= total_frames
                if boundary and not finished and (
                    self.episodes >= next_ckpt or time.monotonic() - last_save >= cfg.checkpoint_minutes * 60
                    or stop.signal_name is not None
                ):
                    if self.episodes >= next_ckpt:
                        next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                    self._env_rng = ([env.spawn_rng_state(before_last_reset=True) for env in sub_envs]
                                     if exact_envs else None)
                    self._loop = {"next_log": next_log, "log_every": cfg.log_every, "next_eval": next_eval,
                                  "eval_every": cfg.eval_every, "next_ckpt": next_ckpt,
                                  "checkpoint_every": cfg.checkpoint_every}
                    if stop.signal_name is not None:  # asked to stop: this boundary's checkpoint is the last
                        logger.experiment.flush()
                        path = self.save("last.pt")
                        logger.experiment.close()
                        raise TrainingInterrupted(stop.signal_name, self.episodes, path)
                    self.save("last.pt")
                    last_save = time.monotonic()
                round_start = time.perf_counter()
                timing["eval_and_checkpoint_s"] += round_start - tick
                if finished:
                    # Exact only if the last round was not cut short (no draws past the budget).
                    self._env_rng = ([env.spawn_rng_state(before_last_reset=True) for env in sub_envs]
                                     if boundary and exact_envs else None)
                    break
        finally:
            collector.shutdown()
            progress.close()
        tick = time.perf_counter()
        if cfg.eval_every and (not self.history or self.history[-1]["episodes"] != self.episodes):
            self._evaluate(evaluate, eval_env, monitor)
        self._loop = {"next_log": next_log, "log_every": cfg.log_every, "next_eval": next_eval,
                      "eval_every": cfg.eval_every, "next_ckpt": next_ckpt, "checkpoint_every": cfg.checkpoint_every}
        logger.experiment.flush()  # before the final last.pt: a kill after it loses no event
        self.save("last.pt")
        timing["eval_and_checkpoint_s"] += time.perf_counter() - tick
        summary = {**self._summary(start, frames_at_start, updates_at_start), "time_split": timing}
        atomic_write_text(self.run_dir / "summary.json", json.dumps(summary, indent=2))
        logger.experiment.close()
        return summary

    def _check_finite(self, losses: TensorDictBase) -> None:
        """Stop on a non-finite loss or gradient norm, before any checkpoint can take it in."""
        names = [k for k in ("loss_qvalue", "loss_actor", "loss_alpha", "critic_grad_norm", "actor_grad_norm")
                 if k in losses.keys()]
        values = torch.stack([losses.get(k).float().reshape(()) for k in names])
        if bool(values.isfinite().all()):
            return
        bad = [f"{k}={v:.4g}" for k, v in zip(names, values.tolist()) if not math.isfinite(v)]
        last = (f"{self.run_dir / 'last.pt'} (episode {self._checkpoint_episodes}) is the last good checkpoint"
                if self._checkpoint_episodes is not None else "no checkpoint was written yet")
        raise TrainingDiverged(
            f"non-finite {', '.join(bad)} at update {self.updates} (episode {self.episodes}): training stopped; {last}"
        )

    def _per_agent(self, data: TensorDictBase, name: str) -> torch.Tensor:
        """``("next", group, name)`` of every group, joined over the agents: ``[*batch, N]``."""
        parts = [data.get(("next", g, name))[..., 0] for g in self.groups]
        return parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)

    def _evaluate(self, evaluate, eval_env, monitor) -> None:
        cfg = self.config
        result = evaluate(self.policy, env=eval_env, episodes=cfg.eval_episodes, seed=cfg.eval_seed)
        self.evals += 1
        groups = {f"group_return_{g}": v for g, v in getattr(result, "group_return", {}).items()}
        record = {**{f"eval_{k}": v for k, v in _scalars({**result.to_dict(), **groups}).items()},
                  "episodes": self.episodes, "frames": self.frames}
        self.history.append(record)
        monitor.log_eval(result, self.episodes)
        if cfg.image_every and self.evals % cfg.image_every == 0 and self.variant.actor_head:
            monitor.log_attention_image(self.policy, eval_env, cfg.eval_seed, self.episodes)
        score = result.score if cfg.best_group is None else result.group_return[cfg.best_group]
        if score > self.best_eval:
            self.best_eval = score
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
            "total_wall_clock_s": self._trained_s_now(),
            "launches": self._launches,
            # This launch's: bfloat16 products in float32 (a CPU without bfloat16 hardware).
            "bfloat16_gemms_in_float32": self.maac_updater.bfloat16_gemms_in_float32,
            "frames_per_s": (self.frames - frames_at_start) / max(elapsed, 1e-9),
            "updates_per_s": (self.updates - updates_at_start) / max(elapsed, 1e-9),
            # simple_spread: the paper's mean reward; another scenario: the mean return over all agents
            ("best_eval_paper_mean_reward" if self.config.paper_task else "best_eval_mean_return"):
                self.best_eval if self.history else None,
            "last_eval": self.history[-1] if self.history else None,
        }


def _with_episode_returns(env):
    """``env`` with TorchRL's :class:`RewardSum`: each agent's running episode return, for the curves."""
    if hasattr(env, "group"):  # simple_spread's env: one group
        return TransformedEnv(env, RewardSum(in_keys=[env.reward_key], out_keys=[(env.group, "episode_reward")],
                                             reset_keys=[(env.group, "_reset")]))
    return TransformedEnv(env, RewardSum(in_keys=list(env.reward_keys),
                                         out_keys=[(*key[:-1], "episode_reward") for key in env.reward_keys]))


def _sub_envs(env) -> list:
    """The single envs behind a collector's env (a BatchedSimpleSpreadEnv's, a SerialEnv's, or the env itself)."""
    from torchrl.envs import SerialEnv

    if isinstance(env, SerialEnv):  # its sub-envs live in this process (a private attribute: tests/test_private_internals.py)
        return list(env._envs)
    return env.envs if hasattr(env, "envs") else [env]


def _remove_path(p: Path) -> None:
    import shutil

    shutil.rmtree(p) if p.is_dir() else p.unlink()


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

