"""The report of a sweep: every finished run evaluated, means over seeds with t intervals, paired differences.

:func:`build_report` evaluates each finished run's ``best.pt`` and ``last.pt`` with
:func:`~torchrl_actor_attn.evaluation.evaluate` on the same seeded episodes as the reference
controllers (``seed`` 0, 100 episodes), caching each result beside its checkpoint
(``best.eval.json``, reused while the checkpoint's hash, episodes and seed match).
:func:`write_report` writes ``report.json``, ``report.md``, an interval plot per paper table and the
learning curves (from each run's ``last.pt`` history of evaluations during training).
A run restored from committed evidence (``actor-attn sweep --restore``) has no checkpoints: its
recorded evaluations and ``curve.csv`` stand in for them.

Statistics are over seeds (one value per training run), from
:mod:`~torchrl_actor_attn.evaluation.statistics`: the mean with a 95% t-interval
(``mean +- t(0.975, n-1) * sd / sqrt(n)``), and for the paper's comparisons the per-seed paired
difference with its t-interval. :func:`add_statistics` adds what Agarwal et al. (2021) and Colas
et al. (2018) ask for, from the per-seed values alone: the interquartile mean and bootstrap
intervals, a bootstrap interval of each paired difference, Welch's test, the probability of
improvement, and the power of the paired test (the smallest difference it detects at the seeds
present, and the seeds it needs for the paper's difference).

Importing this module does not import torch (``scripts/readme_tables.py`` renders the tables).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from ..evaluation.statistics import (
    bootstrap_ci,
    iqm,
    mean_ci,
    min_detectable_difference,
    paired_difference,
    probability_of_improvement,
    seeds_needed,
    welch_test,
)

_FORMAT = "torchrl_actor_attn.sweep_report.1"

#: The paper's tables: (title, [(variant, label)]); Table II's "no-share" is ac-head.
TABLES = {
    "table_i": ("Table I: where the attention heads are", [
        ("no-head", "no-head"), ("a-head", "a-head"), ("c-head", "c-head (MAAC)"), ("ac-head", "ac-head (ours)")]),
    "table_ii": ("Table II: what the actor shares", [
        ("ac-head", "no-share (= ac-head)"), ("mlp-share", "mlp-share"), ("head-share", "head-share"),
        ("mlp-head-share", "mlp-head-share")]),
}

#: The paired differences the paper's claims rest on: (a, b, claim), difference a - b.
DIFFERENCES = (
    ("ac-head", "c-head", "the actor head, with the critic head"),
    ("ac-head", "a-head", "the critic head, with the actor head"),
    ("a-head", "no-head", "the actor head, without the critic head"),
    ("mlp-share", "ac-head", "sharing the actor's encoder"),
    ("head-share", "ac-head", "sharing the actor's attention head"),
    ("mlp-head-share", "ac-head", "sharing both"),
    ("ac-head", "no-head", "both heads, against neither"),
    ("ac-local", "ac-head", "decentralising the actor-attention (beyond the paper)"),
)
#: The steps of each paper table's order that are its claims: Table I ranks all four placements
#: of the heads (each adjacent pair of its order); Table II claims only that not sharing is best
#: (its sharing variants are within 0.03 of each other, far inside seed noise).
CLAIMED_STEPS = {"table_i": "adjacent", "table_ii": "best"}

METRICS = ("paper_mean_reward", "collision_episodes", "final_coverage")
#: Ours, MAAC and the decentralised actor: each plays Tables III-IV, and every seed's policy is kept.
ALL_SEED_POLICIES = ("ac-head", "c-head", "ac-local")
#: Tables III-IV's comparison over seeds (the paper's): ours - MAAC.
COOPERATION_PAIR = ("ac-head", "c-head")
#: The paper's task (DESIGN.md): its Tables I-IV are compared only with sweeps of this setting.
PAPER_SETTING = {"n_agents": 3, "max_cycles": 25, "local_ratio": 0.5}
#: The total-row counts of Tables III-IV that the report compares over seeds.
COOPERATION_METRICS = ("cooperative_actions", "collision_episodes", "conflicts", "cedes", "cede_rate")
CHECKPOINTS = ("best", "last")


def verdict(difference: dict[str, Any], paper: float | None) -> str:
    """Whether the paper's sign of a difference holds on these seeds, judged by the 95% interval alone.

    ``"holds"``: the interval excludes 0 on the paper's side; ``"reversed"``: it excludes 0 on the
    other side; ``"not resolved"``: it contains 0; ``"one seed"``: no interval yet; ``"-"``: no paper value.

    Example:
        >>> verdict({"ci95": [0.1, 0.3]}, -0.07), verdict({"ci95": [-0.2, 0.1]}, 0.4), verdict({"ci95": None}, 1.0)
        ('reversed', 'not resolved', 'one seed')
        >>> verdict({"ci95": [-0.9, -0.5]}, -0.95)
        'holds'
    """
    if paper is None or paper == 0:
        return "-"
    if difference.get("ci95") is None:
        return "one seed"
    lo, hi = difference["ci95"]
    if lo <= 0 <= hi:
        return "not resolved"
    return "holds" if (lo > 0) == (paper > 0) else "reversed"


#: The power the report's seed counts are for (Colas et al. 2018 use 0.8), at the 95% level.
POWER = 0.8


def robust_summary(per_seed: dict[str, float]) -> dict[str, Any]:
    """IQM and percentile-bootstrap intervals over seeds of one variant (``None`` below 2 seeds).

    With one task the stratified bootstrap of rliable is the plain bootstrap over runs.

    Example:
        >>> r = robust_summary({"0": -1.8, "1": -1.7, "2": -1.9, "3": -1.75})
        >>> round(r["iqm"], 3), r["n"], all(lo < hi for lo, hi in (r["iqm_ci95"], r["mean_bootstrap_ci95"]))
        (-1.775, 4, True)
    """
    x = list(per_seed.values())
    return {"n": len(x), "iqm": iqm(x), "iqm_ci95": _listed(bootstrap_ci(x, iqm)),
            "mean_bootstrap_ci95": _listed(bootstrap_ci(x))}


def _listed(ci: tuple[float, float] | None) -> list[float] | None:
    return None if ci is None else list(ci)  # as JSON reads it back, so a rebuilt report compares equal


def difference_statistics(a: dict[str, float], b: dict[str, float], paper: float | None) -> dict[str, Any]:
    """Beside a paired difference ``a - b`` (per-seed values of two variants): its bootstrap
    interval, Welch's unpaired test, P(a > b) over runs, and the paired test's power.

    ``power``: ``mde`` is the smallest true difference detected with probability :data:`POWER` at
    the seeds both have (from the sd of the per-seed differences); ``seeds_for_paper`` and
    ``seeds_for_observed`` the seeds the test needs for the paper's difference and for the mean
    seen here (``None``: no such difference, or more than 10,000 seeds).

    Example:
        >>> d = difference_statistics({"0": -1.7, "1": -1.6, "2": -1.8}, {"0": -1.8, "1": -1.8, "2": -1.85}, 0.1)
        >>> d["p_improvement"], d["power"]["seeds_for_paper"] > 3
        (0.8888888888888888, True)
    """
    paired = paired_difference({int(s): v for s, v in a.items()}, {int(s): v for s, v in b.items()})
    diffs, sd, mean = list(paired["per_seed"].values()), paired["sd"], paired["mean"]
    power = {"power": POWER, "mde": None, "seeds_for_paper": None, "seeds_for_observed": None}
    if sd is not None:
        power.update(mde=min_detectable_difference(sd, len(diffs), POWER),
                     seeds_for_paper=None if paper is None else seeds_needed(sd, paper, POWER),
                     seeds_for_observed=seeds_needed(sd, mean, POWER))
    return {"bootstrap_ci95": _listed(bootstrap_ci(diffs)),
            "welch": welch_test(list(a.values()), list(b.values())),
            "p_improvement": probability_of_improvement(list(a.values()), list(b.values())),
            "power": power}


def add_statistics(report: dict[str, Any]) -> dict[str, Any]:
    """Add :func:`robust_summary` to every variant's best.pt reward and :func:`difference_statistics`
    to every paired difference (of rewards, and of Tables III-IV's counts), in place; returns ``report``.

    It reads only the per-seed values already in the report, so a committed report can be brought
    up to date without evaluating anything again.
    """
    v = report["variants"]
    for entry in v.values():
        entry["best"]["paper_mean_reward"]["robust"] = robust_summary(entry["best"]["paper_mean_reward"]["per_seed"])
    for d in report["differences"]:
        d.update(difference_statistics(v[d["a"]]["best"]["paper_mean_reward"]["per_seed"],
                                       v[d["b"]]["best"]["paper_mean_reward"]["per_seed"], d["paper"]))
    coop = report.get("cooperation") or {}
    for m, d in coop.get("difference", {}).items():
        a, b = (coop["variants"][name][m]["per_seed"] for name in COOPERATION_PAIR)
        d.update(difference_statistics(a, b, d.get("paper")))
    report["statistics"] = _STATISTICS
    return report


_STATISTICS = ("per variant: mean over seeds with a 95% t-interval (n - 1 degrees of freedom), and the "
               "interquartile mean (IQM) with 95% percentile-bootstrap intervals of IQM and mean; "
               "differences: a - b per seed (paired), mean with a 95% t-interval and a bootstrap interval, "
               "Welch's unpaired test, P(a > b) over runs, and the paired t-test's power "
               f"(the difference it detects with probability {POWER} at the seeds present, the seeds it needs)")


# -- evaluation with a cache beside the checkpoint -------------------------------------------


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cached_beside(checkpoint: str | Path, suffix: str, episodes: int, seed: int, compute) -> dict[str, Any]:
    """``compute(policy, env, config)``'s record for a checkpoint's policy, cached as ``<stem><suffix>``.

    The cache holds the checkpoint's SHA-256 and is reused while the hash, ``episodes`` and ``seed``
    match and the record was deterministic; otherwise the policy is loaded and the record remade.
    A run restored without its checkpoints (``sweep --restore``) has only the record: it is used
    if ``episodes`` and ``seed`` match (there is no hash to check, nothing to evaluate again).

    Raises:
        ValueError: the checkpoint is missing and its record is too, or is for other episodes.
    """
    checkpoint = Path(checkpoint)
    cache = checkpoint.with_suffix(suffix)
    digest = _sha256(checkpoint) if checkpoint.is_file() else None
    old = None
    try:
        old = json.loads(cache.read_text())
    except (OSError, ValueError) as err:  # missing or unreadable: recompute
        if digest is None:
            raise ValueError(f"run {checkpoint.parent.name!r} has no {checkpoint.name} and no readable record "
                             f"{str(cache)!r}: {err}") from err
    same = old is not None and (old.get("episodes"), old.get("seed"), old.get("deterministic")) == (episodes, seed, True)
    if same and (digest is None or old.get("checkpoint_sha256") == digest):
        return {**old, "cached": True}
    if digest is None:
        raise ValueError(f"run {checkpoint.parent.name!r} was restored without its checkpoints; its {cache.name} "
                         f"holds {old.get('episodes')} episodes from seed {old.get('seed')}, not {episodes} from "
                         f"{seed}: report it with those, or retrain it")
    from ..checkpoint import atomic_write_text
    from ..training.restore import load_policy

    policy, env, config = load_policy(checkpoint)
    record = {"checkpoint": checkpoint.as_posix(), "checkpoint_sha256": digest, "variant": config.variant,
              **compute(policy, env, config)}
    atomic_write_text(cache, json.dumps(record, indent=2))
    return {**record, "cached": False}


def evaluate_checkpoint(checkpoint: str | Path, episodes: int = 100, seed: int = 0) -> dict[str, Any]:
    """:func:`~torchrl_actor_attn.evaluation.evaluate` of a checkpoint's policy, cached beside it.

    The result goes to ``<checkpoint stem>.eval.json`` (the file ``actor-attn eval`` writes) with
    the checkpoint's SHA-256; it is reused when the hash, ``episodes`` and ``seed`` match (and the
    evaluation was deterministic), and recomputed otherwise.
    """
    def compute(policy, env, config):
        from ..evaluation.evaluator import evaluate

        result = evaluate(policy, env=env, episodes=episodes, seed=seed, deterministic=True)
        return {"command": f"actor-attn report (evaluate {Path(checkpoint).name}, {episodes} episodes from seed {seed})",
                **result.to_dict()}

    return _cached_beside(checkpoint, ".eval.json", episodes, seed, compute)


def cooperate_checkpoint(checkpoint: str | Path, episodes: int = 100, seed: int = 0) -> dict[str, Any]:
    """Tables III-IV of a checkpoint's policy (every agent as the target in turn, the default
    landmark spacing, arg-max actions), cached beside it as ``<stem>.cooperate.json``.

    Returns the rows of :func:`~torchrl_actor_attn.evaluation.cooperation.summary_rows` (per target and
    total) with the checkpoint's SHA-256; the cache is reused while hash, ``episodes`` and
    ``seed`` match.
    """
    def compute(policy, env, config):
        from ..evaluation.cooperation import LANDMARK_SPACING, cooperative_behaviour, summary_rows

        results = [cooperative_behaviour(policy, target_agent=t, episodes=episodes, seed=seed, env=env)
                   for t in range(config.n_agents)]
        return {"episodes": episodes, "seed": seed, "landmark_spacing": LANDMARK_SPACING, "deterministic": True,
                "command": f"actor-attn cooperate {Path(checkpoint).name} --episodes {episodes} --seeds {seed}",
                "rows": summary_rows(results)}

    return _cached_beside(checkpoint, ".cooperate.json", episodes, seed, compute)


def _history(run_dir: Path) -> list[dict[str, float]]:
    """The evaluations during training (episodes, eval_paper_mean_reward) that ``last.pt``
    records, else (a restored run) its ``curve.csv``."""
    from ..checkpoint import load_checkpoint

    if not (run_dir / "last.pt").is_file():
        rows = (run_dir / "curve.csv").read_text().splitlines()[1:]
        return [{"episodes": int(e), "paper_mean_reward": float(r)} for e, r in (row.split(",") for row in rows)]
    return [{"episodes": int(h["episodes"]), "paper_mean_reward": float(h["eval_paper_mean_reward"])}
            for h in load_checkpoint(run_dir / "last.pt").get("history", []) if "eval_paper_mean_reward" in h]


# -- the report ------------------------------------------------------------------------------


def training_minutes(run_dir: Path) -> float | None:
    """A finished run's training loop in minutes, summed over its launches (``summary.json``'s
    ``total_wall_clock_s``); for a run from before that record, its ``wall_clock_s`` if it was
    launched once (``command.txt`` gets a line per launch), else ``None``."""
    summary = json.loads((run_dir / "summary.json").read_text())
    seconds = summary.get("total_wall_clock_s")
    if seconds is None and "launches" not in summary and (run_dir / "command.txt").is_file():
        if len((run_dir / "command.txt").read_text().splitlines()) == 1:
            seconds = summary.get("wall_clock_s")
    return None if seconds is None else seconds / 60


def paper_reference() -> dict[str, Any]:
    """The paper's published values (Tables I-IV), shipped as package data (``paper_reference.json``)."""
    from importlib import resources

    return json.loads(resources.files(__package__).joinpath("paper_reference.json").read_text())


def paper_values() -> dict[str, dict[str, float]]:
    """The paper's Tables I and II by variant."""
    return paper_reference()["tables_i_ii"]


def paper_cooperation() -> dict[str, float]:
    """The paper's Tables III-IV as ac-head - c-head differences of the totals over the three targets;
    only the counts it reports (no conflicts or cedes)."""
    data = paper_reference()["tables_iii_iv"]
    ours, maac = "ac-head (ours)", "c-head (MAAC)"
    return {m: float(sum(data[m][ours]) - sum(data[m][maac])) for m in ("cooperative_actions", "collision_episodes")}


#: The reference controllers of a report: (name in the report, controller class name, its kwargs).
REFERENCE_CONTROLLERS = (("random", "RandomPolicy", {"seed": True}), ("nearest landmark", "NearestLandmarkPolicy", {}),
                         ("assignment", "AssignmentPolicy", {}))


def reference_values(n_agents: int = 3, max_cycles: int = 25, local_ratio: float = 0.5, episodes: int = 100,
                     seed: int = 0) -> dict[str, float]:
    """The reference controllers' paper_mean_reward on the report's own seeded episodes.

    Played here (a few seconds), so that a report needs no file of the repository: the same
    evaluator and episodes as every checkpoint (``benchmarks/reference_policies.py`` writes the
    full table of them, ``results/reference_policies.json``).
    """
    from ..envs import make_simple_spread_env
    from ..evaluation import evaluate
    from ..modules import scripted

    env = make_simple_spread_env(n_agents=n_agents, max_cycles=max_cycles, local_ratio=local_ratio)
    values = {}
    for name, cls, kwargs in REFERENCE_CONTROLLERS:
        policy = getattr(scripted, cls)(**{k: seed for k in kwargs})
        values[name] = evaluate(policy, env, episodes=episodes, seed=seed).paper_mean_reward
    return values


def build_report(sweep_dir: str | Path, episodes: int = 100, seed: int = 0, command: str | None = None,
                 progress: bool = False, cooperation: bool = True) -> dict[str, Any]:
    """Evaluate a sweep's finished runs and gather the statistics (see the module docstring).

    With ``cooperation``, the ``best.pt`` of every finished run of :data:`ALL_SEED_POLICIES`
    (ac-head and c-head: ours and MAAC) also plays Tables III-IV (:func:`cooperate_checkpoint`,
    ``episodes`` per target from ``seed``), summarised over seeds with the paired difference. A sweep
    whose ``TrainConfig.paper_task`` is false (mpe2's partial observability) skips them: the counts
    place agents and landmarks by hand, which only the full-observation simple_spread env can.
    """
    from tqdm.auto import tqdm

    from ..training.config import TrainConfig
    from .sweep import MANIFEST, SweepRun, run_status

    sweep_dir = Path(sweep_dir)
    manifest = json.loads((sweep_dir / MANIFEST).read_text())
    budget = manifest["config"]["episodes"]
    runs = [SweepRun(r["variant"], int(r["seed"]), sweep_dir / r["dir"]) for r in manifest["runs"]]
    finished = [r for r in runs if run_status(r, budget) == "finished" and any(
        (r.run_dir / f).is_file() for f in ("best.pt", "best.eval.json"))]  # trained here, or restored
    pending = [r.name for r in runs if r not in finished]
    values: dict[str, dict[str, dict[str, dict[int, float]]]] = {}
    curves: dict[str, dict[str, list]] = {}
    minutes: dict[str, dict[str, float | None]] = {}
    bar = tqdm(total=len(finished) * len(CHECKPOINTS), unit="ckpt", desc="evaluating", disable=not progress)
    for run in finished:
        per_ckpt = values.setdefault(run.variant, {c: {m: {} for m in METRICS} for c in CHECKPOINTS})
        for ckpt in CHECKPOINTS:
            result = evaluate_checkpoint(run.run_dir / f"{ckpt}.pt", episodes, seed)
            for m in METRICS:
                per_ckpt[ckpt][m][run.seed] = float(result[m])
            bar.update(1)
        curves.setdefault(run.variant, {})[str(run.seed)] = _history(run.run_dir)
        minutes.setdefault(run.variant, {})[str(run.seed)] = training_minutes(run.run_dir)
    bar.close()
    together = {}
    if cooperation and TrainConfig.from_dict(manifest["config"], strict=False).paper_task:
        for run in finished:
            if run.variant in ALL_SEED_POLICIES:
                total = cooperate_checkpoint(run.run_dir / "best.pt", episodes, seed)["rows"][-1]
                per = together.setdefault(run.variant, {m: {} for m in COOPERATION_METRICS})
                for m in COOPERATION_METRICS:
                    if total[m] is not None:
                        per[m][run.seed] = float(total[m])
    # Another N, episode length or reward mix is another task: the paper's numbers say nothing about it.
    setting = {k: manifest["config"].get(k) for k in PAPER_SETTING}
    paper_setting = setting == PAPER_SETTING
    paper = paper_values() if paper_setting else {}
    variants = {}
    for variant in manifest["grid"]["variants"]:
        if variant not in values:
            continue
        entry = {"seeds": sorted(values[variant]["best"]["paper_mean_reward"])}
        for ckpt in CHECKPOINTS:
            entry[ckpt] = {m: {"per_seed": {str(s): v for s, v in sorted(values[variant][ckpt][m].items())},
                               **mean_ci(list(values[variant][ckpt][m].values()))} for m in METRICS}
        entry["paper"] = {t: paper[t][variant] for t in ("table_i", "table_ii") if variant in paper.get(t, {})}
        entry["training_minutes"] = {"per_seed": minutes[variant],
                                     **mean_ci([m for m in minutes[variant].values() if m is not None])}
        variants[variant] = entry
    differences = []
    for a, b, claim in DIFFERENCES:
        if a in values and b in values:
            d = paired_difference(values[a]["best"]["paper_mean_reward"], values[b]["best"]["paper_mean_reward"])
            pa, pb = _paper_of(paper, a), _paper_of(paper, b)
            paper_diff = None if pa is None or pb is None else pa - pb
            differences.append({"a": a, "b": b, "claim": claim, **d, "paper": paper_diff,
                                "verdict": verdict(d, paper_diff)})
    coop = {}
    if together:
        coop = {"episodes_per_target": episodes, "seed": seed,
                "note": "best.pt as the target among nearest-landmark agents, every agent in turn; counts are "
                        "the total row (all targets), cede_rate = cedes / conflicts; mean over training seeds "
                        "with a 95% t-interval; difference: ac-head - c-head per seed",
                "variants": {v: {m: {"per_seed": {str(k): x for k, x in sorted(per[m].items())},
                                     **mean_ci(list(per[m].values()))} for m in COOPERATION_METRICS}
                             for v, per in together.items()}}
        if set(COOPERATION_PAIR) <= set(together):
            a, b = (together[v] for v in COOPERATION_PAIR)
            paper_coop = paper_cooperation() if paper_setting else {}
            coop["difference"] = {}
            for m in COOPERATION_METRICS:
                d = paired_difference(a[m], b[m])
                coop["difference"][m] = {**d, "paper": paper_coop.get(m), "verdict": verdict(d, paper_coop.get(m))}
    return add_statistics({
        "format": _FORMAT,
        "sweep": manifest["name"],
        "command": command,
        "grid": manifest["grid"],
        "budget_episodes": budget,
        "setting": setting,
        "paper_setting": paper_setting,
        "actor_attention": manifest["config"].get("actor_attention", "softmax"),
        "evaluation": {"episodes": episodes, "seed": seed, "deterministic": True,
                       "note": "the same seeded episodes as results/reference_policies.json when seed is 0 "
                               "and episodes 100; 'best' is best.pt, the paper's choice (the best evaluation "
                               "during training), 'last' is last.pt"},
        "statistics": _STATISTICS,
        "finished": len(finished),
        "pending": pending,
        "variants": variants,
        "differences": differences,
        "references": reference_values(manifest["config"]["n_agents"], manifest["config"]["max_cycles"],
                                       manifest["config"]["local_ratio"], episodes, seed),
        "curves": curves,
        "cooperation": coop,
    })


def _setting(setting: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in setting.items())


def _paper_of(paper: dict, variant: str) -> float | None:
    for table in ("table_i", "table_ii"):
        if variant in paper.get(table, {}):
            return paper[table][variant]
    return None


def _present(key: str, rows: list, variants: dict) -> list:
    """The table's rows the sweep has; Table II only with a sharing variant (ac-head alone is Table I's)."""
    present = [(name, label) for name, label in rows if name in variants]
    if key == "table_ii" and all(name == "ac-head" for name, _ in present):
        return []
    return present


def _f(x, digits: int = 3) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _ci(stat: dict, digits: int = 3) -> str:
    return "–" if stat.get("ci95") is None else f"[{_f(stat['ci95'][0], digits)}, {_f(stat['ci95'][1], digits)}]"


def _order(values: dict[str, float], labels: dict[str, str]) -> str:
    ranked = sorted(values, key=values.get, reverse=True)
    return labels[ranked[0]] + "".join((" = " if f"{values[a]:.3f}" == f"{values[b]:.3f}" else " > ") + labels[b]
                                       for a, b in zip(ranked, ranked[1:]))


def ordering_lines(report: dict[str, Any]) -> list[str]:
    """Each paper table's order of the variants beside ours (by mean over seeds), and for every step
    the paper claims (:data:`CLAIMED_STEPS`), the verdict of its paired difference.

    Example:
        >>> best = lambda m: {"best": {"paper_mean_reward": {"mean": m}}}
        >>> r = {"variants": {"c-head": {"paper": {"table_i": -1.59}, **best(-1.8)},
        ...                   "ac-head": {"paper": {"table_i": -1.66}, **best(-1.7)}},
        ...      "differences": [{"a": "ac-head", "b": "c-head", "ci95": [0.05, 0.15], "mean": 0.1,
        ...                       "verdict": "reversed"}]}
        >>> orders, steps = ordering_lines(r)[2].split(". ")
        >>> print(orders)
        - Table I — paper: c-head (MAAC) > ac-head (ours); ours: ac-head (ours) > c-head (MAAC)
        >>> print(steps)
        c-head (MAAC) > ac-head (ours): reversed (c-head - ac-head -0.100 [-0.150, -0.050]).
    """
    v = report["variants"]
    diffs = {(d["a"], d["b"]): d for d in report["differences"]}
    lines = []
    for key, (title, rows) in TABLES.items():
        labels = dict(_present(key, rows, v))
        paper = {n: v[n]["paper"][key] for n in labels if key in v[n].get("paper", {})}
        if len(paper) < 2:
            continue
        ours = {n: v[n]["best"]["paper_mean_reward"]["mean"] for n in paper}
        ranked = sorted(paper, key=paper.get, reverse=True)
        steps = zip(ranked, ranked[1:]) if CLAIMED_STEPS[key] == "adjacent" else ((ranked[0], n) for n in ranked[1:])
        said = []
        for hi, lo in steps:
            d, sign = (diffs[(hi, lo)], 1) if (hi, lo) in diffs else (diffs.get((lo, hi)), -1)
            if d is None or d.get("mean") is None:  # not in DIFFERENCES, or no seed in common
                said.append(f"{labels[hi]} > {labels[lo]}: no paired difference")
                continue
            ci = "" if d.get("ci95") is None else " [{:.3f}, {:.3f}]".format(*sorted(sign * x for x in d["ci95"]))
            said.append(f"{labels[hi]} > {labels[lo]}: {d['verdict']} ({hi} - {lo} {sign * d['mean']:+.3f}{ci})")
        lines.append(f"- {title.split(':')[0]} — paper: {_order(paper, labels)}; ours: {_order(ours, labels)}. "
                     + "; ".join(said) + ".")
    if lines:
        lines = ["**The paper's orderings** (variants by mean over seeds; a step of the paper's order holds only "
                 "where the 95% interval of its paired difference excludes 0 on the paper's side)", ""] + lines + [""]
    return lines


def _interval(ci, digits: int = 3) -> str:
    return "–" if ci is None else f"[{_f(ci[0], digits)}, {_f(ci[1], digits)}]"


def _seeds(n: int | None, paper: float | None) -> str:
    return "–" if paper is None else (f"{n}" if n is not None else "> 10,000")


def _comparison_row(name: str, d: dict, digits: int = 3) -> str:
    power, welch = d.get("power", {}), d.get("welch", {})
    return (f"| {name} | {d['n']} | {_f(d['mean'], digits)} | {_ci(d, digits)} | "
            f"{_interval(d.get('bootstrap_ci95'), digits)} | {_f(welch.get('p'), 3)} | {_f(d.get('p_improvement'), 2)} | "
            f"{_f(power.get('mde'), digits)} | {_f(d.get('paper'), 2)} | {_seeds(power.get('seeds_for_paper'), d.get('paper'))} | "
            f"{d.get('verdict', '-')} |")


_COMPARISON_HEADER = ["| a - b | seeds | mean | 95% t-CI | 95% bootstrap CI | Welch p | P(a > b) | detectable (power 0.8) "
                      "| paper | seeds for the paper's difference | paper's sign |",
                      "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]


def robust_lines(report: dict[str, Any]) -> list[str]:
    """The tables of :func:`add_statistics` (empty for a report without them) and one plain
    sentence per paper comparison: what it claims, what the seeds say, and what more seeds would do.

    Example:
        >>> r = {"variants": {}, "differences": [{"a": "x", "b": "y", "claim": "c", "n": 3, "mean": 0.06,
        ...      "ci95": [-0.08, 0.2], "bootstrap_ci95": [0.03, 0.12], "welch": {"p": 0.2}, "p_improvement": 0.8,
        ...      "power": {"mde": 0.25, "seeds_for_paper": 14, "seeds_for_observed": 17}, "paper": -0.07,
        ...      "verdict": "not resolved"}]}
        >>> print(robust_lines(r)[-2])  # doctest: +NORMALIZE_WHITESPACE
        - x - y (c): the paper has -0.07; here +0.060 [-0.080, 0.200] over 3 seeds: not resolved. At 3 seeds the
        paired t-test detects a true difference of 0.250 with power 0.8; with that power it needs 17 seeds to
        find the difference seen here, 14 to find the paper's (at the spread of these seeds).
    """
    v, lines = report["variants"], []
    robust = {n: e["best"]["paper_mean_reward"].get("robust") for n, e in v.items()}
    if any(robust.values()):
        lines += ["**Robust statistics over seeds** (best.pt paper_mean_reward; bootstrap: 5,000 percentile "
                  "resamples of the runs; with 3 seeds a bootstrap interval is narrower than it should be)", "",
                  "| variant | seeds | mean | 95% t-CI | 95% bootstrap CI of the mean | IQM | 95% bootstrap CI of the IQM |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for name, r in robust.items():
            stat = v[name]["best"]["paper_mean_reward"]
            lines.append(f"| {name} | {stat['n']} | {_f(stat['mean'])} | {_ci(stat)} | "
                         f"{_interval(r['mean_bootstrap_ci95'])} | {_f(r['iqm'])} | {_interval(r['iqm_ci95'])} |")
        lines.append("")
    diffs = [d for d in report["differences"] if "power" in d]
    coop = {m: d for m, d in ((report.get("cooperation") or {}).get("difference") or {}).items() if "power" in d}
    if diffs:
        lines += ["**The paper's comparisons, re-judged** (best.pt paper_mean_reward, a - b per seed; "
                  "*detectable*: the smallest true difference the paired t-test finds with probability 0.8 at "
                  "these seeds; the verdict is the t-interval's)", "", *_COMPARISON_HEADER]
        lines += [_comparison_row(f"{d['a']} - {d['b']}", d) for d in diffs] + [""]
    if coop:
        pair = " - ".join(COOPERATION_PAIR)
        lines += [f"**Tables III-IV's comparisons, re-judged** ({pair} per seed, totals over the target agents)",
                  "", *(h.replace("a - b", "count") for h in _COMPARISON_HEADER)]
        lines += [_comparison_row(m.replace("_", " "), d, 2 if m == "cede_rate" else 1) for m, d in coop.items()] + [""]
    if diffs:
        lines += ["**Verdicts**", ""] + [_verdict_sentence(d) for d in diffs] + [""]
    return lines


def _verdict_sentence(d: dict[str, Any]) -> str:
    """One comparison in words: the paper's value, ours with its t-interval and verdict, whether the
    interval rules out the paper's size of effect, and the seeds a power-0.8 test would need."""
    power, paper = d["power"], d.get("paper")
    if paper is None:  # a comparison beyond the paper
        said = f"- {d['a']} - {d['b']} ({d['claim']}): not in the paper; here {d['mean']:+.3f} {_ci(d)} over {d['n']} seeds."
    else:
        said = (f"- {d['a']} - {d['b']} ({d['claim']}): the paper has {_f(paper, 2)}; here {d['mean']:+.3f} {_ci(d)} "
                f"over {d['n']} seeds: {d['verdict']}.")
    if paper is not None and d.get("ci95") is not None and not d["ci95"][0] <= paper <= d["ci95"][1]:
        said += f" The interval excludes the paper's {paper:+.2f}: these seeds rule out an effect that large."
    if power.get("mde") is not None:
        said += f" At {d['n']} seeds the paired t-test detects a true difference of {power['mde']:.3f} with power {POWER}"
        # Seeds for power 0.8, not "to be resolved": a difference already resolved can still need more.
        observed = power.get("seeds_for_observed")
        said += ("; with that power it needs "
                 + (f"{observed} seeds" if observed is not None else "more than 10,000 seeds") + " to find the difference seen here")
        if paper is not None and power.get("seeds_for_paper") is not None:
            said += f", {power['seeds_for_paper']} to find the paper's"
        said += " (at the spread of these seeds)."
    return said


def markdown_tables(report: dict[str, Any]) -> str:
    """Tables I and II, the paired differences, the paper's orderings and the per-seed values, as Markdown.

    Example:
        >>> r = {"sweep": "x", "budget_episodes": 8, "evaluation": {"episodes": 2, "seed": 0}, "pending": [],
        ...      "variants": {}, "differences": [], "finished": 0}
        >>> print(markdown_tables(r).splitlines()[0])
        Sweep `x`: 0 finished runs of 8 episodes, evaluated on 2 seeded episodes from seed 0.
    """
    ev = report["evaluation"]
    lines = [f"Sweep `{report['sweep']}`: {report['finished']} finished runs of {report['budget_episodes']} "
             f"episodes, evaluated on {ev['episodes']} seeded episodes from seed {ev['seed']}."
             + (f" Not finished: {', '.join(report['pending'])}." if report["pending"] else "")
             + ("" if report.get("paper_setting", True) else
                f" Setting {_setting(report['setting'])}, not the paper's {_setting(PAPER_SETTING)}: "
                "the paper's values are not shown."), ""]
    v = report["variants"]
    for key, (title, rows) in TABLES.items():
        present = _present(key, rows, v)
        if not present:
            continue
        lines += [f"**{title}** (best.pt, mean over seeds, 95% t-interval)", "",
                  "| variant | seeds | paper_mean_reward | 95% CI | last.pt | collision episodes | final coverage | paper |",
                  "| --- | --- | --- | --- | --- | --- | --- | --- |"]
        for name, label in present:
            best, last = v[name]["best"], v[name]["last"]
            lines.append(f"| {label} | {best['paper_mean_reward']['n']} | **{_f(best['paper_mean_reward']['mean'])}** | "
                         f"{_ci(best['paper_mean_reward'])} | {_f(last['paper_mean_reward']['mean'])} | "
                         f"{_f(best['collision_episodes']['mean'], 1)} | {_f(best['final_coverage']['mean'], 2)} | "
                         f"{_f(v[name]['paper'].get(key), 2)} |")
        lines.append("")
    if report["differences"]:
        lines += ["**Paired differences** (best.pt paper_mean_reward, a - b per seed)", "",
                  "| a - b | what it measures | seeds | mean | 95% CI | paper | paper's sign |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for d in report["differences"]:
            lines.append(f"| {d['a']} - {d['b']} | {d['claim']} | {d['n']} | {_f(d['mean'])} | {_ci(d)} | "
                         f"{_f(d['paper'], 2)} | {d.get('verdict', '-')} |")
        lines.append("")
    lines += robust_lines(report)
    lines += ordering_lines(report)
    coop = report.get("cooperation") or {}
    if coop.get("variants"):
        diff = coop.get("difference", {})
        lines += [f"**Tables III-IV over seeds** (best.pt as the target, {coop['episodes_per_target']} episodes "
                  "per target agent, totals over the targets; mean over seeds [95% t-interval])", "",
                  "| variant | seeds | " + " | ".join(m.replace("_", " ") for m in COOPERATION_METRICS) + " |",
                  "| --- | --- |" + " --- |" * len(COOPERATION_METRICS)]
        rows = [(name, {m: coop["variants"][name][m] for m in COOPERATION_METRICS}) for name in ALL_SEED_POLICIES
                if name in coop["variants"]]
        if diff:
            rows.append((" - ".join(COOPERATION_PAIR), diff))
        for name, stats in rows:
            digits = {m: 2 if m == "cede_rate" else 1 for m in COOPERATION_METRICS}
            lines.append(f"| {name} | {stats['cooperative_actions']['n']} | " + " | ".join(
                f"{_f(stats[m]['mean'], digits[m])} {_ci(stats[m], digits[m])}" for m in COOPERATION_METRICS) + " |")
        if diff:
            pair = " - ".join(COOPERATION_PAIR)
            lines.append(f"| paper: {pair} | 1 | " + " | ".join(
                _f(diff[m].get("paper"), 1) for m in COOPERATION_METRICS) + " |")
            lines.append("| paper's sign | | " + " | ".join(diff[m].get("verdict", "-") for m in COOPERATION_METRICS) + " |")
        lines.append("")
    if v:
        lines += ["**Per seed** (best.pt paper_mean_reward; in brackets the run's training minutes, summed over "
                  "its launches, where recorded)", "", "| variant | " + " | ".join(
            f"seed {s}" for s in report["grid"]["seeds"]) + " |", "| --- |" + " --- |" * len(report["grid"]["seeds"])]
        for name, entry in v.items():
            per = entry["best"]["paper_mean_reward"]["per_seed"]
            mins = {k: m for k, m in entry.get("training_minutes", {}).get("per_seed", {}).items() if m is not None}
            lines.append(f"| {name} | " + " | ".join(
                _f(per.get(str(s))) + (f" ({mins[str(s)]:.0f} min)" if str(s) in mins else "")
                for s in report["grid"]["seeds"]) + " |")
        lines.append("")
    return "\n".join(lines)


def write_report(report: dict[str, Any], out: str | Path) -> dict[str, Path]:
    """Write ``report.json``, ``report.md`` and the PNGs into ``out``; returns the files by kind."""
    from ..checkpoint import atomic_write_text
    out = Path(out)
    files = {"json": atomic_write_text(out / "report.json", json.dumps(report, indent=2) + "\n")}
    md = [f"# Sweep `{report['sweep']}`", "", f"Command: `{report['command']}`", "", report["statistics"] + ".", "",
          markdown_tables(report)]
    for key in TABLES:
        path = _interval_plot(report, key, out / f"report_{key}.png")
        if path is not None:
            files[f"{key}_png"] = path
            md += [f"![{key}]({path.name})", ""]
    path = _profile(report, out / "report_profile.png")
    if path is not None:
        files["profile_png"] = path
        md += ["![performance profile](report_profile.png)", ""]
    path = _curves(report, out / "report_curves.png")
    if path is not None:
        files["curves_png"] = path
        md += ["![learning curves](report_curves.png)", ""]
    files["md"] = atomic_write_text(out / "report.md", "\n".join(md))
    return files


#: The small files of a run folder that are its evidence (not checkpoints, buffer or TensorBoard events).
RUN_EVIDENCE = ("config.json", "summary.json", "command.txt", "best.eval.json", "last.eval.json",
                "best.cooperate.json")


def kept_policies(report: dict[str, Any]) -> list[str]:
    """The runs whose best policy :func:`write_run_evidence` exports: every seed of
    :data:`ALL_SEED_POLICIES`, and the best seed (by ``best.pt``'s evaluation) of each other variant.

    Example:
        >>> per_seed = lambda d: {"best": {"paper_mean_reward": {"per_seed": d}}}
        >>> kept_policies({"variants": {"c-head": per_seed({"0": -1.9, "1": -1.8}),
        ...                             "no-head": per_seed({"0": -1.9, "2": -1.7})}})
        ['c-head__s0', 'c-head__s1', 'no-head__s2']
    """
    from .sweep import run_name

    kept = []
    for variant, entry in report["variants"].items():
        per_seed = entry["best"]["paper_mean_reward"]["per_seed"]
        seeds = sorted(per_seed, key=int) if variant in ALL_SEED_POLICIES else [max(per_seed, key=per_seed.get)]
        kept += [run_name(variant, int(seed)) for seed in seeds]
    return kept


def write_run_evidence(sweep_dir: str | Path, report: dict[str, Any], out: str | Path, *,
                       columns: dict[str, str] | None = None, keep: set[str] | None = None) -> list[Path]:
    """Copy what a committed sweep needs beside its report into ``out``; returns the files written.

    ``out/sweep.json`` (the manifest), and for every finished run ``out/runs/<name>/``: its
    :data:`RUN_EVIDENCE` files, ``curve.csv`` (the evaluations during training: ``columns`` maps
    each column to its key in ``report["curves"]``, by default the paper's metric) and, for the
    runs in ``keep`` (by default :func:`kept_policies`), ``policy.pt``: the policy of its
    ``best.pt`` alone (a pretrained export, a few hundred kB), which ``actor-attn eval`` /
    ``cooperate`` / ``explain`` accept as CHECKPOINT; a ``policy.pt`` of a run no longer kept
    (another seed became its variant's best) is removed. Every file is written atomically; the run
    folders are only read.
    """
    from ..checkpoint import atomic_write_bytes, atomic_write_text
    from ..pretrained import export_policy
    from .sweep import MANIFEST, run_name

    sweep_dir, out = Path(sweep_dir), Path(out)
    written = [atomic_write_text(out / MANIFEST, (sweep_dir / MANIFEST).read_text())]
    columns = columns or {"eval_paper_mean_reward": "paper_mean_reward"}
    keep = set(kept_policies(report)) if keep is None else keep
    for variant, by_seed in report["curves"].items():
        for seed, history in by_seed.items():
            name = run_name(variant, int(seed))
            src, dst = sweep_dir / name, out / "runs" / name
            for file in RUN_EVIDENCE:
                if (src / file).is_file():
                    written.append(atomic_write_text(dst / file, (src / file).read_text()))
            rows = [",".join(["episodes", *columns])]
            rows += [",".join([str(h["episodes"]), *(repr(h[k]) for k in columns.values())]) for h in history]
            written.append(atomic_write_text(dst / "curve.csv", "\n".join(rows) + "\n"))
            if name in keep and (src / "best.pt").is_file():
                export_policy(src / "best.pt", dst / "policy.pt", name)
                written.append(dst / "policy.pt")
            elif name in keep and (src / "policy.pt").is_file():
                data = (src / "policy.pt").read_bytes()  # a restored run's export
                written.append(atomic_write_bytes(dst / "policy.pt", lambda f, data=data: f.write(data)))
    for stale in (out / "runs").glob("*/policy.pt"):  # a variant's best seed changed: keep results/ small
        if stale.parent.name not in keep:
            stale.unlink()
    return written


def _save(fig, path: Path) -> Path:
    import io

    import matplotlib.pyplot as plt

    from ..checkpoint import atomic_write_bytes

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return atomic_write_bytes(path, lambda f: f.write(buf.getvalue()))


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: One colour per variant in every figure (matplotlib's tab10), so a variant is recognised across plots.
VARIANT_COLORS = {"ac-head": "tab:blue", "c-head": "tab:orange", "a-head": "tab:green", "no-head": "tab:red",
                  "mlp-share": "tab:purple", "head-share": "tab:brown", "mlp-head-share": "tab:pink"}
#: The reference controllers' lines: grey, told apart by their dashes (colours belong to the variants).
_REFERENCE_STYLES = ((0, (1, 1)), "--", "-.")


def _references(ax, report: dict[str, Any], span: tuple[float, float] | None = None) -> None:
    """The controllers' lines; with ``span`` (the data's y-range), one far outside it is named in
    the legend only, so that it does not squash the differences the figure is about."""
    for (name, value), ls in zip(report["references"].items(), _REFERENCE_STYLES):
        if span is not None and not span[0] - 0.5 * (span[1] - span[0]) <= value <= span[1] + 0.5 * (span[1] - span[0]):
            ax.plot([], [], ls=ls, lw=0.9, color="0.45", label=f"{name} ({value:.2f}, off the axis)")
        else:
            ax.axhline(value, ls=ls, lw=0.9, color="0.45", label=f"{name} ({value:.2f})")


def _interval_plot(report: dict[str, Any], key: str, path: Path) -> Path | None:
    """Per variant: the mean over seeds with its 95% t-interval, each seed as a dot, the paper's
    value as a black cross; the reference controllers as grey lines. The axis spans the data, not
    zero: the differences between variants are what the figure is for."""
    title, rows = TABLES[key]
    v = report["variants"]
    present = _present(key, rows, v)
    if not present:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    shown: list[float] = []
    for i, (name, _label) in enumerate(present):
        stat = v[name]["best"]["paper_mean_reward"]
        shown += [stat["mean"], *(stat["ci95"] or []), *stat["per_seed"].values()]
        shown += [v[name]["paper"][key]] if key in v[name]["paper"] else []
        color = VARIANT_COLORS.get(name, "tab:gray")
        err = None if stat["ci95"] is None else [[stat["mean"] - stat["ci95"][0]], [stat["ci95"][1] - stat["mean"]]]
        ax.errorbar(i, stat["mean"], yerr=err, fmt="o", ms=7, capsize=5, lw=1.6, color=color)
        seeds = list(stat["per_seed"].values())
        ax.plot([i + 0.18] * len(seeds), seeds, "o", color=color, ms=3, alpha=0.6)
        if key in v[name]["paper"]:
            ax.plot(i, v[name]["paper"][key], "x", color="k", ms=8, mew=1.5, label="paper" if i == 0 else None)
    _references(ax, report, (min(shown), max(shown)))
    ax.set_xticks(range(len(present)), [label for _, label in present], fontsize=8)
    ax.set_xlim(-0.5, len(present) - 0.5)
    ax.set_ylabel("paper_mean_reward (best.pt)")
    ax.set_title(f"{title}: mean over seeds with 95% t-interval, seeds as dots", fontsize=9)
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    return _save(fig, path)


def _profile(report: dict[str, Any], path: Path) -> Path | None:
    """The performance profile of rliable (Agarwal et al. 2021): per variant, the fraction of its
    runs whose best.pt reward exceeds each threshold tau, with the reference controllers' values
    as vertical lines. A curve above another everywhere is better at every quantile."""
    import numpy as np

    per = {n: np.asarray(list(e["best"]["paper_mean_reward"]["per_seed"].values())) for n, e in report["variants"].items()}
    if not per:
        return None
    everything = np.concatenate(list(per.values()))
    pad = 0.05 * (everything.max() - everything.min() or 1.0)
    tau = np.linspace(everything.min() - pad, everything.max() + pad, 400)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for name, x in per.items():
        ax.step(tau, (x[None, :] > tau[:, None]).mean(axis=1), where="post", color=VARIANT_COLORS.get(name, "tab:gray"),
                label=f"{name} ({len(x)} seeds)")
    for (name, value), ls in zip(report["references"].items(), _REFERENCE_STYLES):
        if tau[0] <= value <= tau[-1]:
            ax.axvline(value, ls=ls, lw=0.9, color="0.45", label=f"{name} ({value:.2f})")
    ax.set_xlabel("tau: best.pt paper_mean_reward")
    ax.set_ylabel("fraction of runs with reward > tau")
    ax.set_ylim(-0.03, 1.03)
    ax.set_title("performance profile over seeds (rliable's run-score distribution)", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)


def _curves(report: dict[str, Any], path: Path) -> Path | None:
    """Evaluation during training per variant: the mean over seeds and the band from min to max."""
    curves = {k: c for k, c in report["curves"].items() if any(c.values())}
    if not curves:
        return None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    for variant, per_seed in curves.items():
        # Seeds share the evaluation schedule; keep the points every seed has.
        common = sorted(set.intersection(*({h["episodes"] for h in hist} for hist in per_seed.values())))
        if not common:
            continue
        table = [[next(h["paper_mean_reward"] for h in hist if h["episodes"] == e) for hist in per_seed.values()]
                 for e in common]
        mean = [sum(row) / len(row) for row in table]
        color = VARIANT_COLORS.get(variant, "tab:gray")
        ax.plot(common, mean, color=color, label=f"{variant} ({len(per_seed)} seeds)")
        ax.fill_between(common, [min(r) for r in table], [max(r) for r in table], color=color, alpha=0.2)
    _references(ax, report)
    ax.set_xlabel("training episodes")
    ax.set_ylabel("eval paper_mean_reward during training")
    ax.set_title("learning curves: mean over seeds, band = min..max", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)
