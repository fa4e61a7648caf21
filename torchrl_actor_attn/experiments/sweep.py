"""A grid of training runs (variants x seeds) in one folder, launched locally or on Ray; idempotent and crash-safe.

``actor-attn sweep --name NAME --variants ac-head c-head --seeds 0 1 2 [train flags]`` makes
``sweeps/NAME/`` with a manifest (``sweep.json``: the grid, the shared flags, the resolved config,
the package version and git commit) and one ordinary run folder per (variant, seed), named
``<variant>__s<seed>``. Each is trained by ``actor-attn train`` in its own process, so each can
also be resumed by hand (``actor-attn train --resume sweeps/NAME/ac-head__s0``).

Running the same command again skips the finished runs (``summary.json`` at the budget), resumes
the others from their ``last.pt`` (exactly, see the Trainer) and starts the missing ones: a sweep
killed at any moment loses at most one checkpoint interval per run. Another grid or other shared
flags under an existing NAME are refused (:func:`check_manifest`). Where the folder is gone, the
committed evidence that ``actor-attn report --out`` wrote restores its finished runs
(``--restore``, :func:`check_restorable`).

This module is torch-free: the launching process only schedules; the workers import torch.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._checks import check_int, check_output_dir, check_seed
from ..training.config import TrainConfig, check_device_spec
from ..training.preemption import INTERRUPTED_EXIT_CODE, StopRequest, TrainingInterrupted
from ..variants import VARIANTS

MANIFEST = "sweep.json"
LOG = "train.log"  # each run's stdout and stderr, appended by every launch
#: A worker preempted by a stop signal (it checkpointed) is started again, at most this many times in one launch.
REQUEUES = 3
#: Ray starts a run's task again (it resumes from its last.pt) when its worker process dies, this many times.
RAY_RETRIES = 3
LAUNCHERS = ("local", "ray")
_FORMAT = "torchrl_actor_attn.sweep.1"  # a file format: kept when the module moved
# Set per run by the sweep, never shared.
PER_RUN = ("variant", "seed", "run_dir")
# Per-launch knobs: a rerun may change them (as ``train --resume`` may), so they are no part of
# the sweep's identity.
RUNTIME = ("threads", "progress")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_name(variant: str, seed: int) -> str:
    """The run folder's name inside the sweep folder.

    Example:
        >>> run_name("ac-head", 3)
        'ac-head__s3'
    """
    return f"{variant}__s{seed}"


@dataclass(frozen=True)
class SweepRun:
    """One (variant, seed) of a sweep and its run folder."""

    variant: str
    seed: int
    run_dir: Path

    @property
    def name(self) -> str:
        return self.run_dir.name


@dataclass
class Sweep:
    """A named grid of runs: every variant with every seed, sharing the ``shared`` train settings.

    Args:
        name: the sweep's folder name under ``root`` (letters, digits, ``.``, ``_``, ``-``).
        variants: variant names (see :data:`~torchrl_actor_attn.variants.VARIANTS`).
        seeds: training seeds.
        shared: :class:`~torchrl_actor_attn.training.TrainConfig` settings applied to every run
            (not ``variant``, ``seed``, ``run_dir``: the sweep sets them per run).
        root: the folder holding sweeps.

    Example:
        >>> s = Sweep("demo", ["ac-head", "c-head"], [0, 1], {"episodes": 200}).validate()
        >>> [r.name for r in s.runs()]
        ['ac-head__s0', 'ac-head__s1', 'c-head__s0', 'c-head__s1']
        >>> Sweep("demo", ["ac-head", "d-head"], [0]).validate()
        Traceback (most recent call last):
        ...
        ValueError: unknown variant 'd-head' in --variants; expected one of ac-head, c-head, a-head, no-head, mlp-share, head-share, mlp-head-share, c-uniform, ac-uniform, ac-local
    """

    name: str
    variants: list[str]
    seeds: list[int]
    shared: dict[str, Any] = field(default_factory=dict)
    root: Path = Path("sweeps")

    def validate(self) -> Sweep:
        """Raise ``ValueError`` on a bad name, an empty or bad grid, or bad shared settings."""
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise ValueError(f"--name must be a folder name of letters, digits, '.', '_', '-' "
                             f"(not starting with '.', '_' or '-'), got {self.name!r}")
        self.variants, self.seeds = list(self.variants), list(self.seeds)
        if not self.variants or not self.seeds:
            raise ValueError(f"empty grid: {len(self.variants)} variants x {len(self.seeds)} seeds; give at "
                             "least one of each (--variants ac-head c-head --seeds 0 1 2)")
        for v in self.variants:
            if v not in VARIANTS:
                raise ValueError(f"unknown variant {v!r} in --variants; expected one of {', '.join(VARIANTS)}")
        for s in self.seeds:
            check_seed(s, "--seeds")
        for what, values in (("--variants", self.variants), ("--seeds", self.seeds)):
            repeated = sorted({str(x) for x in values if values.count(x) > 1})
            if repeated:
                raise ValueError(f"{what} lists {', '.join(repeated)} more than once")
        fields = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(self.shared) - fields)
        if unknown:
            raise ValueError(f"unknown train settings {unknown}")
        per_run = sorted(set(self.shared) & set(PER_RUN))
        if per_run:
            raise ValueError(f"the sweep sets {per_run} per run; use --variants/--seeds (and --name for the folder)")
        if self.shared.get("precision", "auto") == "auto":
            # One arithmetic for every run of the grid, whichever machine trains it: the launcher's.
            from ..training.bfloat16 import resolve_precision
            from ..training.components import resolve_device

            device = resolve_device(check_device_spec(self.shared.get("device", "auto"), "--device"))
            self._precision = resolve_precision("auto", device)
        # Settings that hold for every run; the variant and seed are the grid's own and valid.
        TrainConfig.from_dict({**self.settings, "variant": self.variants[0], "seed": self.seeds[0]}).validate()
        self.root = Path(self.root)
        return self

    @property
    def settings(self) -> dict[str, Any]:
        """The shared settings every run trains with: ``shared``, with ``precision="auto"`` resolved
        (by :meth:`validate`) on the launching machine, so that the grid has one arithmetic."""
        precision = getattr(self, "_precision", None)
        return {**self.shared, "precision": precision} if precision else dict(self.shared)

    @property
    def folder(self) -> Path:
        return self.root / self.name

    def runs(self) -> list[SweepRun]:
        """Every (variant, seed) with its run folder, variant-major."""
        return [SweepRun(v, s, self.folder / run_name(v, s)) for v in self.variants for s in self.seeds]

    def identity(self) -> dict[str, Any]:
        """What a rerun under the same name must match: the grid and the resolved shared config."""
        resolved = TrainConfig.from_dict(self.settings).to_dict()
        config = {k: v for k, v in resolved.items() if k not in PER_RUN + RUNTIME}
        return {"grid": {"variants": list(self.variants), "seeds": list(self.seeds)}, "config": config}

    def worker_task(self, run: SweepRun, threads: int) -> dict[str, Any]:
        """What a worker needs to train ``run``: the new run's full config (a run with a
        ``config.json`` resumes from its own instead), the runtime knobs and, for ``command.txt``,
        the ``actor-attn train`` command that does the same by hand."""
        config = TrainConfig.from_dict({**self.settings, "variant": run.variant, "seed": run.seed,
                                        "run_dir": str(run.run_dir), "threads": threads, "progress": False})
        return {"config": config.to_dict(), "runtime": {"threads": threads, "progress": False},
                "command": shlex.join(["actor-attn", *self.train_argv(run, threads)])}

    def train_argv(self, run: SweepRun, threads: int) -> list[str]:
        """The ``actor-attn train`` arguments that start ``run``, or resume it if it has a config."""
        runtime = ["--threads", str(threads), "--progress", "false"]
        if (run.run_dir / "config.json").is_file():
            return ["train", "--resume", str(run.run_dir), *runtime]
        flags = [a for k, v in sorted(self.settings.items()) if k not in RUNTIME for a in _flag(k, v)]
        return ["train", "--run-dir", str(run.run_dir), "--variant", run.variant, "--seed", str(run.seed),
                *flags, *runtime]


def _flag(name: str, value: Any) -> list[str]:
    text = ("true" if value else "false") if isinstance(value, bool) else "none" if value is None else repr(value) \
        if isinstance(value, float) else str(value)
    return ["--" + name.replace("_", "-"), text]


def check_manifest(sweep: Sweep) -> dict[str, Any] | None:
    """The existing manifest of ``sweep``'s folder, after checking it has the same grid and config.

    Returns ``None`` for a new sweep. Raises ``ValueError`` naming the differences otherwise: a
    sweep is never silently mixed with another grid or other settings.
    """
    path = sweep.folder / MANIFEST
    if not path.is_file():
        if sweep.folder.is_dir() and any(sweep.folder.iterdir()):
            raise ValueError(f"{str(sweep.folder)!r} exists and is not a sweep (no {MANIFEST}); choose another --name")
        return None
    try:
        old = json.loads(path.read_text())
        if old.get("format") != _FORMAT:
            raise ValueError(f"format {old.get('format')!r}")
    except ValueError as err:
        raise ValueError(f"{str(path)!r} is not a sweep manifest ({_FORMAT}): {err}") from err
    problems = _differences(old, sweep)
    if problems:
        raise ValueError(f"sweep {sweep.name!r} in {str(sweep.folder)!r} was made with other settings: "
                         f"{'; '.join(problems)}. Rerun it with its own settings (see {MANIFEST}), or "
                         "choose another --name")
    return old


def _differences(manifest: dict[str, Any], sweep: Sweep) -> list[str]:
    """What ``manifest`` (a sweep's ``sweep.json``) has other than ``sweep``: grid and config."""
    new = sweep.identity()
    problems = []
    for what in ("variants", "seeds"):
        if sorted(map(str, manifest["grid"][what])) != sorted(map(str, new["grid"][what])):
            problems.append(f"{what} {manifest['grid'][what]} (this command: {new['grid'][what]})")
    old, now = manifest["config"], new["config"]
    keys = sorted(set(old) | set(now))
    return problems + [f"{k}={_setting(old, k)!r} (this command: {_setting(now, k)!r})" for k in keys
                       if _setting(old, k) != _setting(now, k)]


def _setting(config: dict[str, Any], key: str) -> Any:
    """``config[key]``; a setting added to :class:`TrainConfig` after ``config`` was saved has its default."""
    if key in config:
        return config[key]
    field = TrainConfig.__dataclass_fields__.get(key)
    if field is None:
        return None
    return field.default_factory() if field.default is dataclasses.MISSING else field.default


def provenance() -> dict[str, Any]:
    """The package version and the git commit of the code (``None`` outside a git checkout)."""
    try:
        from importlib.metadata import version

        pkg = version("torchrl-actor-attn")
    except Exception:  # not installed (run from a checkout via PYTHONPATH)
        pkg = None
    here = Path(__file__).resolve().parent
    commit = dirty = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=here.parent,
                                    capture_output=True, text=True, timeout=10, check=True).stdout.strip())
    except (OSError, subprocess.SubprocessError):
        pass
    return {"package_version": pkg, "git_commit": commit, "git_dirty": dirty}


def write_manifest(sweep: Sweep, old: dict[str, Any] | None, launch: dict[str, Any]) -> Path:
    """Write (or extend with one more launch) the sweep's ``sweep.json``, atomically."""
    from ..checkpoint import atomic_write_text

    info = {**provenance(), "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **launch}
    if old is None:
        manifest = {
            "format": _FORMAT, "name": sweep.name, **sweep.identity(),
            "shared": {k: v for k, v in sorted(sweep.shared.items())},
            "runs": [{"variant": r.variant, "seed": r.seed, "dir": r.name} for r in sweep.runs()],
            "created": info, "launches": [],
        }
    else:
        manifest = old
    manifest["launches"].append(info)
    return atomic_write_text(sweep.folder / MANIFEST, json.dumps(manifest, indent=2) + "\n")


def _host_arithmetic(config: TrainConfig) -> dict[str, Any]:
    """What this machine's runs compute with: its CPU kernels, and whether bfloat16 products run in
    float32 here (training/bfloat16.py), so that the manifest tells which launch trained how."""
    import torch

    from ..training.bfloat16 import computes_bfloat16_in_float32
    from ..training.components import resolve_device

    return {"cpu_capability": torch.backends.cpu.get_cpu_capability(),
            "bfloat16_gemms_in_float32": computes_bfloat16_in_float32(config.precision, resolve_device(config.device))}


def run_status(run: SweepRun, episodes: int) -> str:
    """``"finished"`` (``summary.json`` at the budget), ``"running"`` (another live process holds
    the run's lock: e.g. a second launch of the sweep), ``"partial"`` (a config, maybe ``last.pt``)
    or ``"missing"``."""
    from ..training.run_lock import live_holder

    summary = run.run_dir / "summary.json"
    if summary.is_file():
        try:
            if json.loads(summary.read_text()).get("episodes", -1) >= episodes:
                return "finished"
        except ValueError:  # summary.json is written atomically; a bad one is not ours to trust
            pass
    if live_holder(run.run_dir) is not None:
        return "running"
    return "partial" if (run.run_dir / "config.json").is_file() else "missing"


def check_adoptable(sweep: Sweep, source: str | Path, flag: str = "--adopt") -> SweepRun | None:
    """The slot that the finished run in ``source`` (trained outside the sweep) may fill, or
    ``None`` where that slot already holds this very run (an earlier launch of the same command
    adopted it, so relaunching the command goes on with the sweep).

    A run counts as one of the sweep's only if it was trained with the sweep's settings: its
    ``config.json`` must equal the sweep's resolved config in every setting but the per-run ones
    (variant, seed, folder) and the runtime knobs (threads, progress), its (variant, seed) must be
    in the grid, it must be finished, and the slot must be empty or hold the same run, judged by
    a byte-equal ``summary.json`` (see :func:`adopt_run`).

    Raises:
        ValueError: naming what does not match (a setting, the grid, an unfinished run, a taken slot).
    """
    source = Path(source)
    try:
        config = json.loads((source / "config.json").read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{flag} {str(source)!r} is not a run folder (no readable config.json: {err})") from err
    variant, seed = config.get("variant"), config.get("seed")
    if variant not in sweep.variants or seed not in sweep.seeds:
        raise ValueError(f"{flag} {str(source)!r} is {variant} seed {seed}, not in the grid "
                         f"(variants {sweep.variants}, seeds {sweep.seeds})")
    want = sweep.identity()["config"]
    differ = [f"{k}={_setting(config, k)!r} (sweep: {_setting(want, k)!r})" for k in sorted(set(want) | set(config))
              if k not in PER_RUN + RUNTIME and _setting(config, k) != _setting(want, k)]
    if differ:
        raise ValueError(f"{flag} {str(source)!r} was trained with other settings: {'; '.join(differ)}")
    run = SweepRun(variant, seed, sweep.folder / run_name(variant, seed))
    if run_status(SweepRun(variant, seed, source), want["episodes"]) != "finished":
        raise ValueError(f"{flag} {str(source)!r} has not finished its {want['episodes']} episodes; "
                         "finish it first (actor-attn train --resume) or let the sweep train the slot")
    if run.run_dir.exists():
        if _read_bytes(run.run_dir / "summary.json") == _read_bytes(source / "summary.json"):
            return None
        raise ValueError(f"{flag} {str(source)!r}: the sweep's slot {str(run.run_dir)!r} already exists "
                         "and holds another run")
    return run


def _read_bytes(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None


def adopt_run(run: SweepRun, source: str | Path) -> None:
    """Copy the run folder ``source`` into ``run``'s slot (checked by :func:`check_adoptable`).

    The copy is made under a temporary name and renamed into place, and its ``config.json``
    names the new folder, so ``train --resume`` and ``report`` treat it as any other run; the
    source is left as it was.
    """
    import shutil

    from ..checkpoint import atomic_write_text

    config = json.loads((Path(source) / "config.json").read_text())
    tmp = run.run_dir.with_name(f".{run.name}.adopting")
    shutil.rmtree(tmp, ignore_errors=True)  # left by an adoption killed part-way
    shutil.copytree(source, tmp)
    atomic_write_text(tmp / "config.json", json.dumps({**config, "run_dir": str(run.run_dir)}, indent=2))
    os.replace(tmp, run.run_dir)


def check_restorable(sweep: Sweep, evidence: str | Path) -> tuple[dict[str, Any], dict[SweepRun, Path]]:
    """The committed evidence of ``sweep``'s earlier sittings, and the finished runs it restores.

    ``evidence`` is the folder that ``actor-attn report --out`` fills (``results/sweeps/NAME``):
    the sweep's manifest and, under ``runs/``, every finished run's small files (config, summary,
    evaluations, curve, maybe its best policy), never its checkpoints. Restoring copies each of
    those runs into its empty slot (as :func:`adopt_run` does), so that a sweep goes on where the
    earlier run folders are gone (a fresh machine, a scratch disk wiped between jobs): the
    restored runs count as finished and ``report`` reads their recorded evaluations instead of
    re-evaluating checkpoints. Slots that already exist in the sweep folder are left alone.

    Returns:
        The evidence's manifest and the runs to restore, by slot.

    Raises:
        ValueError: no readable manifest, another grid or other settings (:func:`check_manifest`'s
            check), or a run that :func:`check_adoptable` refuses.
    """
    evidence = Path(evidence)
    try:
        manifest = json.loads((evidence / MANIFEST).read_text())
        if manifest.get("format") != _FORMAT:
            raise ValueError(f"format {manifest.get('format')!r}, expected {_FORMAT}")
    except (OSError, ValueError) as err:
        raise ValueError(f"--restore {str(evidence)!r} is not a sweep's evidence (the --out folder of "
                         f"actor-attn report, with its {MANIFEST}): {err}") from err
    problems = _differences(manifest, sweep)
    if problems:
        raise ValueError(f"--restore {str(evidence)!r} is the evidence of a sweep with other settings: "
                         f"{'; '.join(problems)}")
    runs = {}
    for source in sorted(p for p in (evidence / "runs").glob("*") if p.is_dir()):
        if not (sweep.folder / source.name).exists():
            runs[check_adoptable(sweep, source, "--restore")] = source
    return manifest, runs


def training_order(runs: list[SweepRun], status: dict[str, str]) -> list[SweepRun]:
    """The runs left to train, in the order they are trained: partial runs first, then seed-major;
    not those finished or running in another process.

    Seed-major (every variant's first seed before any second seed) keeps the variants at about
    the same number of finished seeds when a long sweep stops part-way, so a report is balanced.

    Example:
        >>> s = Sweep("demo", ["ac-head", "c-head"], [0, 1]).validate()
        >>> [r.name for r in training_order(s.runs(), {"ac-head__s0": "finished", "c-head__s1": "partial"})]
        ['c-head__s1', 'c-head__s0', 'ac-head__s1']
    """
    seed_rank = {s: i for i, s in enumerate(dict.fromkeys(r.seed for r in runs))}
    variant_rank = {v: i for i, v in enumerate(dict.fromkeys(r.variant for r in runs))}
    todo = [r for r in runs if status.get(r.name) not in ("finished", "running")]
    return sorted(todo, key=lambda r: (status.get(r.name) != "partial", seed_rank[r.seed], variant_rank[r.variant]))


@dataclass
class SweepResult:
    """What :func:`launch` did: each run's status before it, the runs it trained (in order), and
    those that failed (with their exit code)."""

    folder: Path
    before: dict[str, str]
    failed: dict[str, int]
    threads: int
    jobs: int
    trained: list[str] = field(default_factory=list)
    #: The stop signal that ended the launch early (its workers checkpointed), or None.
    interrupted: str | None = None
    #: Runs whose worker was preempted by a signal and started again (resuming), with how often.
    requeued: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed


def launch(
    sweep: Sweep,
    *,
    jobs: int | None = None,
    launcher: str = "local",
    ray_address: str | None = None,
    progress: bool = True,
    command: str | None = None,
    adopt: list[str | Path] = (),
    restore: str | Path | None = None,
    max_runs: int | None = None,
) -> SweepResult:
    """Train every unfinished run of ``sweep``, ``jobs`` at a time; returns a :class:`SweepResult`.

    Args:
        sweep: the grid (validated here).
        jobs: runs trained at the same time (default: the cores divided by the threads per run,
            ``threads`` in the shared settings, else one thread per run and one run per core).
        launcher: ``"local"``: worker processes on this machine; ``"ray"``: one Ray task per run
            (``num_cpus`` = threads per run) on the cluster at ``ray_address`` or a local one.
        ray_address: a running Ray cluster (``host:port``, ``auto``, ``ray://host:port``).
        progress: show a tqdm bar of finished runs.
        adopt: finished run folders trained outside the sweep with its settings, copied into
            their slots first (see :func:`adopt_run`).
        restore: the committed evidence of this sweep's earlier sittings (``actor-attn report
            --out``'s folder); its finished runs fill their empty slots first (see
            :func:`check_restorable`), and a new sweep folder takes over its manifest's history.
        max_runs: train at most this many of the unfinished runs (the first in training order),
            e.g. what fits in a time-limited job or sitting; a later launch goes on with the rest.
            ``0`` trains nothing: the launch only adopts and restores, e.g. a grid whose last
            slots are left empty on purpose.
        command: the command line, recorded in the manifest.

    Every check (grid, settings, folder, manifest, Ray connection) runs before any run starts.
    """
    sweep.validate()
    cores = available_cores()
    if jobs is not None:
        check_int(jobs, "--jobs", 1)
    if max_runs is not None:
        check_int(max_runs, "--max-runs", 0)
    if launcher not in LAUNCHERS:
        raise ValueError(f"launcher must be one of {', '.join(LAUNCHERS)}, got {launcher!r}")
    if ray_address is not None and launcher != "ray":
        raise ValueError("--ray-address needs --launcher ray")
    threads = sweep.shared.get("threads")
    if threads is None:
        threads = max(1, cores // (jobs or cores))
    jobs = jobs or max(1, cores // threads)
    old, adopted, restored = _check_folder(sweep, adopt, restore)
    ray = _connect_ray(ray_address, cores) if launcher == "ray" else None

    config = TrainConfig.from_dict(sweep.settings)
    sweep.folder.mkdir(parents=True, exist_ok=True)
    write_manifest(sweep, old, {"command": command, "launcher": launcher, "jobs": jobs, "threads": threads,
                                "ray_address": ray_address,
                                "adopted": {r.name: str(src) for r, src in adopted.items()},
                                "restored": sorted(r.name for r in restored), "max_runs": max_runs,
                                **(_host_arithmetic(config) if launcher == "local" else {})})
    for run, source in {**adopted, **restored}.items():
        adopt_run(run, source)
    runs = sweep.runs()
    before = {r.name: run_status(r, config.episodes) for r in runs}
    todo = training_order(runs, before)
    bar = _bar(len(runs), len(runs) - len(todo), sweep.name, progress)
    todo = todo[:max_runs]
    result = SweepResult(sweep.folder, before, {}, threads, jobs, [r.name for r in todo])
    try:
        with StopRequest() as stop:
            if ray is not None:
                _run_ray(ray, sweep, todo, jobs, threads, bar, result, stop)
            else:
                _run_local(sweep, todo, jobs, threads, bar, result, stop)
    finally:
        bar.close()
    return result


def _check_folder(sweep: Sweep, adopt, restore) -> tuple[dict[str, Any] | None, dict[SweepRun, str | Path],
                                                         dict[SweepRun, Path]]:
    """The existing manifest (else the restored one), the runs to adopt and those to restore,
    checked; nothing is written."""
    check_output_dir(sweep.folder, "the sweep folder (--root/--name)")
    old = check_manifest(sweep)
    adopted = {}
    for source in adopt:
        run = check_adoptable(sweep, source)  # None: an earlier launch adopted it already
        if run in adopted:
            raise ValueError("--adopt names two runs for the same (variant, seed)")
        if run is not None:
            adopted[run] = source
    restored = {}
    if restore is not None:
        manifest, restored = check_restorable(sweep, restore)
        both = sorted(r.name for r in set(adopted) & set(restored))
        if both:
            raise ValueError(f"--adopt and --restore both fill {', '.join(both)}; give one source per slot")
        old = old or manifest
    return old, adopted, restored


def plan(sweep: Sweep, adopt: list[str | Path] = (), restore: str | Path | None = None
         ) -> list[tuple[SweepRun, str]]:
    """What :func:`launch` would do, without doing it: every run with its status, in training
    order (finished runs last), after the same checks as ``launch``; nothing is written.

    A status is ``"finished"``, ``"running"`` (in another process: skipped), ``"partial"`` (resumed from its ``last.pt``), ``"missing"``
    (started), ``"adopt"`` (copied from ``adopt``) or ``"restore"`` (copied from ``restore``).

    Example:
        >>> import tempfile
        >>> s = Sweep("demo", ["ac-head", "c-head"], [0], root=tempfile.mkdtemp())
        >>> [(r.name, status) for r, status in plan(s)]
        [('ac-head__s0', 'missing'), ('c-head__s0', 'missing')]
    """
    sweep.validate()
    _, adopted, restored = _check_folder(sweep, adopt, restore)
    budget = TrainConfig.from_dict(sweep.settings).episodes
    runs = sweep.runs()
    copied = {**{r: "adopt" for r in adopted}, **{r: "restore" for r in restored}}
    status = {r.name: "finished" if r in copied else run_status(r, budget) for r in runs}
    order = training_order(runs, status)
    order += [r for r in runs if r not in order]  # the finished ones
    return [(r, copied.get(r, status[r.name])) for r in order]


def _bar(total: int, done: int, name: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, unit="run", desc=f"sweep {name}", disable=not enabled,
                dynamic_ncols=True)


def _worker_command(sweep: Sweep, run: SweepRun, threads: int) -> list[str]:
    """``python -m torchrl_actor_attn.experiments.sweep RUN_DIR TASK``: TASK is the run as JSON
    (the new run's config, the runtime knobs, the equivalent ``actor-attn train`` command)."""
    return [sys.executable, "-m", "torchrl_actor_attn.experiments.sweep", str(run.run_dir),
            json.dumps(sweep.worker_task(run, threads))]


def _thread_env(threads: int) -> dict[str, str]:
    # Keep OpenMP/MKL pools of a worker at its share of the cores, like torch.set_num_threads.
    return {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}


def _start(cmd: list[str], log_path: Path, threads: int) -> subprocess.Popen:
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as log:
        log.write(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} {shlex.join(cmd[3:])}\n")
        log.flush()
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env={**os.environ, **_thread_env(threads), "_ACTOR_ATTN_SWEEP_PARENT": str(os.getpid())})


def _die_with_parent() -> None:
    """In the worker: be killed when the launching process dies (even by kill -9).

    Otherwise an orphaned worker would go on training while a rerun of the sweep resumes the same
    run (the run lock would make the rerun's worker wait, but the orphan is still wasted work).
    """
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the run lock still prevents two trainers
        return
    if os.environ.get("_ACTOR_ATTN_SWEEP_PARENT") not in (None, str(os.getppid())):
        os._exit(1)  # the launcher died before the line above took effect


#: Worker exits that mean "preempted": checkpointed on a signal, or killed by one before its trainer ran.
PREEMPTED = (INTERRUPTED_EXIT_CODE, -signal.SIGTERM, -signal.SIGINT, -signal.SIGUSR1)


def _finished(run: SweepRun, code: int, result: SweepResult, pending: list[SweepRun], stop: StopRequest, bar) -> None:
    """A worker's exit: done, failed, or preempted by a signal (requeued unless the sweep itself is stopping)."""
    if code in PREEMPTED and stop.signal_name is None and result.requeued.get(run.name, 0) < REQUEUES:
        result.requeued[run.name] = result.requeued.get(run.name, 0) + 1
        pending.insert(0, run)  # it checkpointed: the same worker command resumes it
        return
    if code != 0 and stop.signal_name is not None:
        return  # stopped with the sweep (checkpointed, or killed before its trainer started): a later launch resumes it
    if code != 0:
        result.failed[run.name] = code
        bar.set_postfix(failed=len(result.failed))
    bar.update(1)


def _run_local(sweep: Sweep, todo: list[SweepRun], jobs: int, threads: int, bar, result: SweepResult,
               stop: StopRequest) -> None:
    """Worker processes, ``jobs`` at a time. A stop signal to the sweep is passed on to its workers
    as SIGUSR1 (they checkpoint at their next episode boundary and exit); none is started after it.

    SIGUSR1, not the signal itself: a scheduler's SIGTERM or a terminal's Ctrl-C often reaches the
    workers too, and a second signal of the same kind would stop a worker at once, unsaved."""
    pending, active, forwarded = list(todo), {}, False
    try:
        while pending or active:
            while pending and len(active) < jobs and stop.signal_name is None:
                run = pending.pop(0)
                active[run.name] = (run, _start(_worker_command(sweep, run, threads), run.run_dir / LOG, threads))
            if stop.signal_name is not None and not forwarded:
                result.interrupted, forwarded = stop.signal_name, True
                pending.clear()
                for _run, proc in active.values():
                    proc.send_signal(signal.SIGUSR1)
            if not active:
                break
            time.sleep(0.2)
            for name, (run, proc) in list(active.items()):
                code = proc.poll()
                if code is not None:
                    del active[name]
                    _finished(run, code, result, pending, stop, bar)
    finally:
        for _run, proc in active.values():  # an error here: stop the workers; they resume later
            proc.terminate()
        for _run, proc in active.values():
            proc.wait()


# -- Ray ---------------------------------------------------------------------------------------


def _connect_ray(address: str | None, cores: int):
    """``ray``, connected to the cluster at ``address`` or to a new local one; clear errors otherwise."""
    if address is not None and address != "auto":
        _check_reachable(address)
    try:
        import ray
    except ImportError as err:
        raise ValueError("--launcher ray needs Ray: pip install 'torchrl-actor-attn[ray]'") from err
    if ray.is_initialized():  # a driver that already connected (a notebook, the tests)
        return ray
    try:
        if address is None:
            ray.init(num_cpus=cores, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(address=address, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise ValueError(f"--ray-address {address!r}: cannot connect to a Ray cluster: "
                         f"{str(err).splitlines()[0] if str(err) else type(err).__name__}") from err
    return ray


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail in seconds on an address nothing listens at (``ray.init`` would retry for a minute).

    Example:
        >>> _check_reachable("127.0.0.1:1")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: --ray-address '127.0.0.1:1': cannot reach a Ray cluster there (...)
    """
    import socket

    hostport = address.split("://", 1)[-1]
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        raise ValueError(f"--ray-address must be host:port, ray://host:port or auto, got {address!r}")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout).close()
    except OSError as err:
        raise ValueError(f"--ray-address {address!r}: cannot reach a Ray cluster there "
                         f"({err.strerror or type(err).__name__})") from err


def _ray_train(cmd: list[str], log_path: str, cwd: str, env: dict[str, str]) -> int:
    """One run as a Ray task: the same worker process as the local launcher, on the task's node.

    ``cmd[0]`` (this machine's Python) is replaced by the node's own; the sweep folder must be on a
    file system every node sees at the same path (see the README's SLURM/cluster notes).
    """
    cmd = [sys.executable, *cmd[1:]]
    os.chdir(cwd)
    proc = _start(cmd, Path(log_path), int(env["OMP_NUM_THREADS"]))
    return proc.wait()


def _run_ray(ray, sweep: Sweep, todo: list[SweepRun], jobs: int, threads: int, bar, result: SweepResult,
             stop: StopRequest) -> None:
    """One Ray task per run. A task whose worker process dies (killed, node lost) is retried by Ray
    up to :data:`RAY_RETRIES` times, and the new attempt resumes the run from its ``last.pt``."""
    task = ray.remote(num_cpus=threads, max_retries=RAY_RETRIES)(_ray_train)
    pending, active = list(todo), {}
    cwd = os.getcwd()
    try:
        while pending or active:
            if stop.signal_name is not None:  # the tasks' own workers get no signal: cancel (they resume later)
                result.interrupted = stop.signal_name
                break
            while pending and len(active) < jobs:
                run = pending.pop(0)
                ref = task.remote(_worker_command(sweep, run, threads), str(run.run_dir / LOG), cwd,
                                  _thread_env(threads))
                active[ref] = run
            done, _ = ray.wait(list(active), num_returns=1, timeout=1.0)
            for ref in done:
                run = active.pop(ref)
                try:
                    code = ray.get(ref)
                except Exception:  # retries spent (or the task could not run): the run resumes on a rerun
                    code = -1
                _finished(run, code, result, pending, stop, bar)
    finally:
        for ref in active:
            ray.cancel(ref, force=True)


# -- the worker process --------------------------------------------------------------------------


def _worker(argv: list[str]) -> int:
    """``python -m torchrl_actor_attn.experiments.sweep RUN_DIR TASK``: lock RUN_DIR (waiting up
    to a minute for a previous holder to let go), then train the run of TASK
    (:meth:`Sweep.worker_task`) with the training API, or resume it from its own ``config.json``.
    Exit status as ``actor-attn train``: 0 done, 2 bad input, 3 diverged, 75 stopped by a signal
    (checkpointed)."""
    _die_with_parent()
    with StopRequest() as early:  # a signal before the trainer takes over: stop before training
        code = _worker_run(Path(argv[0]), json.loads(argv[1]), early)
    return code


def _worker_run(run_dir: Path, task: dict[str, Any], early: StopRequest) -> int:
    from ..training.run_lock import RunLock, RunLocked

    try:
        lock = RunLock(run_dir, wait=60, command=task["command"])
        lock.acquire()
    except RunLocked as err:
        print(f"actor-attn sweep: error: {err}", file=sys.stderr)
        return 2
    # The lock is held; a crash or kill releases it with the file descriptor.
    try:
        from ..training import Trainer
        from ..training.config import resumed_config
        from ..training.trainer import TrainingDiverged

        try:
            if (run_dir / "config.json").is_file():
                trainer = Trainer(resumed_config(run_dir, task["runtime"]), resume=True)
            else:
                trainer = Trainer(TrainConfig.from_dict(task["config"]))
            if early.signal_name is not None:
                print(f"actor-attn train: {early.signal_name} received before training; nothing changed", file=sys.stderr)
                return INTERRUPTED_EXIT_CODE
            print(f"run folder: {trainer.run_dir}", flush=True)
            print(json.dumps(trainer.run(command=task["command"]), indent=2))
        except TrainingDiverged as err:
            print(f"actor-attn train: error: {err}", file=sys.stderr)
            return 3
        except TrainingInterrupted as err:
            print(f"actor-attn train: {err}", file=sys.stderr)
            return INTERRUPTED_EXIT_CODE
        except ValueError as err:
            print(f"actor-attn train: error: {err}", file=sys.stderr)
            return 2
        return 0
    finally:
        lock.release()


if __name__ == "__main__":
    from .._console import quiet_upstream

    quiet_upstream()  # a worker of `actor-attn sweep` is a command-line process too
    sys.exit(_worker(sys.argv[1:]))
