"""The report of a sweep on a scenario other than simple_spread: every group's return, over seeds.

simple_spread's report (:mod:`~torchrl_actor_attn.experiments.report`) is the paper's Tables I-IV.
Other scenarios have no paper metric and several are competitive, so this report measures what
:func:`~torchrl_actor_attn.evaluation.evaluate_returns` does: each group's mean episode return
and the mean over all agents (what training keeps ``best.pt`` by). For every finished run,
``best.pt`` and ``last.pt`` are evaluated on the same seeded episodes (cached beside each
checkpoint as ``<stem>.eval.json``, as in the paper's report), and so are the reference
controllers: random and no-op play on every scenario, and on Rover-Tower its scripted oracle and
the oracle listening to the wrong tower. Per variant it gives the mean over seeds with a 95%
t-interval, per pair of variants the per-seed paired difference, and the learning curves (the
evaluations during training) beside the references.

Importing this module does not import torch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ..evaluation.statistics import mean_ci, paired_difference
from .report import (
    _REFERENCE_STYLES,
    CHECKPOINTS,
    VARIANT_COLORS,
    _cached_beside,
    _pyplot,
    _save,
    training_minutes,
    write_run_evidence,
)

__all__ = ["build_scenario_report", "scenario_references", "write_scenario_report"]

_FORMAT = "torchrl_actor_attn.scenario_report.1"
#: The score of a run: the mean over all agents; each group's return is reported beside it.
TOTAL = "mean_return"


def evaluate_returns_checkpoint(checkpoint: str | Path, episodes: int = 100, seed: int = 0) -> dict[str, Any]:
    """:func:`~torchrl_actor_attn.evaluation.evaluate_returns` of a checkpoint's policy, cached
    beside it as ``<stem>.eval.json`` (reused while its hash, ``episodes`` and ``seed`` match)."""
    def compute(policy, env, config):
        from ..evaluation.returns import evaluate_returns

        result = evaluate_returns(policy, env, episodes=episodes, seed=seed, deterministic=True)
        return {"command": f"actor-attn report (evaluate {Path(checkpoint).name}, {episodes} episodes from seed {seed})",
                "scenario": config.scenario, **result.to_dict()}

    return _cached_beside(checkpoint, ".eval.json", episodes, seed, compute)


def scenario_references(settings: dict[str, Any], episodes: int = 100, seed: int = 0) -> dict[str, dict[str, float]]:
    """The reference controllers' returns on a sweep's scenario (``settings``: its config), on the
    report's own seeded episodes: name -> ``{"mean_return": ..., group: ...}``."""
    from ..evaluation.returns import evaluate_returns
    from ..modules.scripted import RoverTowerOracle, reference_policy
    from ..training.components import make_training_env
    from ..training.config import TrainConfig

    config = TrainConfig.from_dict(settings)
    env = make_training_env(config)
    policies = {"random": reference_policy(env, "random", seed=seed), "no-op": reference_policy(env, "noop")}
    if config.scenario == "rover_tower":
        n_pairs = len(env.group_map["rover"])
        policies["oracle"] = RoverTowerOracle(n_pairs)
        policies["oracle, wrong tower"] = RoverTowerOracle(n_pairs, wrong_tower=True)
    out = {}
    for name, policy in policies.items():
        r = evaluate_returns(policy, env, episodes=episodes, seed=seed)
        out[name] = {TOTAL: r.mean_return, **r.group_return}
    return out


def _history(run_dir: Path, groups: list[str]) -> list[dict[str, float]]:
    """The evaluations during training that ``last.pt`` records, else (a restored run) ``curve.csv``."""
    from ..checkpoint import load_checkpoint

    if not (run_dir / "last.pt").is_file():
        header, *rows = (run_dir / "curve.csv").read_text().splitlines()
        names = header.split(",")
        return [{k: (int(v) if k == "episodes" else float(v)) for k, v in zip(names, row.split(","))} for row in rows]
    keys = {TOTAL: "eval_mean_return", **{g: f"eval_group_return_{g}" for g in groups}}
    return [{"episodes": int(h["episodes"]), **{k: float(h[src]) for k, src in keys.items() if src in h}}
            for h in load_checkpoint(run_dir / "last.pt").get("history", []) if "eval_mean_return" in h]


def build_scenario_report(sweep_dir: str | Path, episodes: int = 100, seed: int = 0, command: str | None = None,
                          progress: bool = False) -> dict[str, Any]:
    """Evaluate a scenario sweep's finished runs and gather the statistics (see the module docstring).

    Raises:
        ValueError: the sweep is simple_spread's (its report is
            :func:`~torchrl_actor_attn.experiments.report.build_report`).
    """
    from tqdm.auto import tqdm

    from .sweep import MANIFEST, SweepRun, run_status

    sweep_dir = Path(sweep_dir)
    manifest = json.loads((sweep_dir / MANIFEST).read_text())
    settings = manifest["config"]
    scenario = settings.get("scenario", "simple_spread")
    if scenario == "simple_spread":
        raise ValueError(f"sweep {manifest['name']!r} is simple_spread's: its report is the paper's (build_report)")
    budget = settings["episodes"]
    runs = [SweepRun(r["variant"], int(r["seed"]), sweep_dir / r["dir"]) for r in manifest["runs"]]
    finished = [r for r in runs if run_status(r, budget) == "finished" and any(
        (r.run_dir / f).is_file() for f in ("best.pt", "best.eval.json"))]
    values: dict[str, dict[str, dict[str, dict[int, float]]]] = {}
    curves: dict[str, dict[str, list]] = {}
    minutes: dict[str, dict[str, float | None]] = {}
    groups: list[str] = []
    bar = tqdm(total=len(finished) * len(CHECKPOINTS), unit="ckpt", desc="evaluating", disable=not progress)
    for run in finished:
        per_ckpt = values.setdefault(run.variant, {c: {} for c in CHECKPOINTS})
        for ckpt in CHECKPOINTS:
            result = evaluate_returns_checkpoint(run.run_dir / f"{ckpt}.pt", episodes, seed)
            groups = list(result["group_return"])
            for metric, value in {TOTAL: result["mean_return"], **result["group_return"]}.items():
                per_ckpt[ckpt].setdefault(metric, {})[run.seed] = float(value)
            bar.update(1)
        curves.setdefault(run.variant, {})[str(run.seed)] = _history(run.run_dir, groups)
        minutes.setdefault(run.variant, {})[str(run.seed)] = training_minutes(run.run_dir)
    bar.close()
    metrics = [TOTAL, *groups]
    variants = {}
    for variant in manifest["grid"]["variants"]:
        if variant not in values:
            continue
        entry: dict[str, Any] = {"seeds": sorted(values[variant]["best"][TOTAL])}
        for ckpt in CHECKPOINTS:
            entry[ckpt] = {m: {"per_seed": {str(s): v for s, v in sorted(values[variant][ckpt][m].items())},
                               **mean_ci(list(values[variant][ckpt][m].values()))} for m in metrics}
        entry["training_minutes"] = {"per_seed": minutes[variant],
                                     **mean_ci([m for m in minutes[variant].values() if m is not None])}
        variants[variant] = entry
    names = list(variants)
    differences = [{"a": a, "b": b, "metric": m,
                    **paired_difference(values[a]["best"][m], values[b]["best"][m])}
                   for i, a in enumerate(names) for b in names[i + 1:] for m in metrics]
    return {
        "format": _FORMAT,
        "sweep": manifest["name"],
        "scenario": scenario,
        "scenario_kwargs": settings.get("scenario_kwargs", {}),
        "command": command,
        "grid": manifest["grid"],
        "budget_episodes": budget,
        "groups": groups,
        "evaluation": {"episodes": episodes, "seed": seed, "deterministic": True,
                       "note": "every group's mean episode return (evaluate_returns) on seeded episodes; 'best' "
                               "is best.pt (the best mean return over all agents during training), 'last' last.pt"},
        "statistics": "mean over training seeds with a 95% t-interval; difference: a - b per seed (paired), "
                      "with its t-interval (none with one seed)",
        "finished": len(finished),
        "pending": [r.name for r in runs if r not in finished],
        "variants": variants,
        "differences": differences,
        "references": scenario_references(settings, episodes, seed),
        "curves": curves,
    }


def _cell(stat: dict[str, Any]) -> str:
    ci = stat.get("ci95")
    return f"{stat['mean']:.3f}" + ("" if ci is None else f" [{ci[0]:.3f}, {ci[1]:.3f}]")


def markdown_tables(report: dict[str, Any]) -> str:
    """The report's tables in markdown: returns per variant and checkpoint, references, differences."""
    metrics = [TOTAL, *report["groups"]]
    head = "| | seeds | " + " | ".join(metrics) + " |"
    rule = "|" + " --- |" * (len(metrics) + 2)
    lines = []
    for ckpt in CHECKPOINTS:
        lines += [f"**{ckpt}.pt**: mean episode return over {report['evaluation']['episodes']} seeded episodes "
                  f"(from seed {report['evaluation']['seed']}), mean over training seeds [95% t-interval]", "",
                  head, rule]
        for variant, entry in report["variants"].items():
            cells = [_cell(entry[ckpt][m]) for m in metrics]
            lines.append(f"| {variant} | {len(entry['seeds'])} | " + " | ".join(cells) + " |")
        for name, ref in report["references"].items():
            lines.append(f"| {name} (reference) | – | " + " | ".join(f"{ref[m]:.3f}" for m in metrics) + " |")
        lines.append("")
    if report["differences"]:
        lines += ["Paired differences (best.pt, a − b per seed):", "", "| a − b | metric | seeds | difference |",
                  "| --- | --- | --- | --- |"]
        for d in report["differences"]:
            lines.append(f"| {d['a']} − {d['b']} | {d['metric']} | {d['n']} | {_cell(d)} |")
        lines.append("")
    return "\n".join(lines)


def _curves(report: dict[str, Any], path: Path) -> Path | None:
    """Evaluation during training, one panel per metric (all agents, then each group): each run
    as a line in its variant's colour, the reference controllers as grey lines."""
    metrics = [TOTAL, *report["groups"]]
    if not any(h for per_seed in report["curves"].values() for h in per_seed.values()):
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.6), dpi=110, squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for variant, per_seed in report["curves"].items():
            color = VARIANT_COLORS.get(variant, "tab:gray")
            for k, (_, history) in enumerate(sorted(per_seed.items())):
                points = [(h["episodes"], h[metric]) for h in history if metric in h]
                if points:
                    ax.plot(*zip(*points), color=color, lw=1.2, alpha=0.85, marker="o" if len(points) < 10 else None,
                            ms=3, label=f"{variant}" if k == 0 else None)
        for (name, ref), ls in zip(report["references"].items(), (*_REFERENCE_STYLES, (0, (3, 1, 1, 1, 1, 1)))):
            ax.axhline(ref[metric], ls=ls, lw=0.9, color="0.45", label=f"{name} ({ref[metric]:.2f})")
        ax.set_title("all agents" if metric == TOTAL else f"group {metric}", fontsize=9)
        ax.set_xlabel("training episodes")
        ax.xaxis.set_major_formatter(lambda x, _: f"{x / 1000:g}k")  # "12500" labels run into each other
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("eval mean episode return")
    axes[0][0].legend(fontsize=7, loc="best")
    fig.suptitle(f"{report['scenario']}: learning curves (one line per seed)", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def write_scenario_report(report: dict[str, Any], out: str | Path, sweep_dir: str | Path | None = None) -> dict[str, Path]:
    """Write ``report.json``, ``report.md`` and ``report_curves.png`` into ``out``; with
    ``sweep_dir`` (``out`` elsewhere), also the manifest and each finished run's small files
    (:data:`~torchrl_actor_attn.experiments.report.RUN_EVIDENCE`, ``curve.csv`` and its best
    policy alone as ``policy.pt``, which ``explain`` and ``faithfulness`` accept) under
    ``out/runs/``, so that ``sweep --restore`` and this report work from the committed copy."""
    from ..checkpoint import atomic_write_text
    from .sweep import run_name

    out = Path(out)
    files = {"json": atomic_write_text(out / "report.json", json.dumps(report, indent=2) + "\n")}
    md = [f"# Sweep `{report['sweep']}` on {report['scenario']}", "", f"Command: `{report['command']}`", "",
          report["statistics"] + ".", "", markdown_tables(report)]
    path = _curves(report, out / "report_curves.png")
    if path is not None:
        files["curves_png"] = path
        md += ["![learning curves](report_curves.png)", ""]
    files["md"] = atomic_write_text(out / "report.md", "\n".join(md))
    if sweep_dir is not None:
        metrics = [TOTAL, *report["groups"]]
        every_run = {run_name(v, int(seed)) for v, by_seed in report["curves"].items() for seed in by_seed}
        write_run_evidence(sweep_dir, report, out, columns={m: m for m in metrics}, keep=every_run)
        files["runs"] = out / "runs"
    return files
