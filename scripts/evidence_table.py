"""One faithfulness table for every committed model: the evidence beside each attention explanation.

Every committed model has one row, made from its JSON ``results/evidence/<NAME>.json``, which
``actor-attn faithfulness`` writes with the command stored in it (the same settings for every row:
:data:`SETTINGS`). A model whose JSON is not there yet has a row that says so and gives the command.

Usage (from the repository root)::

    python scripts/evidence_table.py                      # print the table (Markdown)
    python scripts/evidence_table.py --missing            # print the commands of the rows still to run
    python scripts/evidence_table.py --run pretrained_ac-head local3_ac-local__s0   # run these rows' commands
    python scripts/evidence_table.py --run rover_ac-head__s0 --quick                 # smaller settings (QUICK)

The table is also the ``results:evidence`` block of docs/explain.md (``scripts/readme_tables.py``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

RESULTS = Path("results")
EVIDENCE = RESULTS / "evidence"

#: The settings of every row (a row's JSON records the command it was made with).
SETTINGS = ["--states", "500", "--n-samples", "25", "--draws", "10", "--adversarial-states", "100",
            "--adversarial-steps", "100", "--baseline", "resample"]
#: Smaller settings for a first pass where CPU is scarce (``--run NAME --quick``); the JSON records them.
QUICK = ["--states", "200", "--n-samples", "10", "--draws", "5", "--adversarial-states", "50",
         "--adversarial-steps", "60", "--baseline", "resample"]
#: Scenarios whose faithfulness report scores attention per episode too (ground truth, groups): fewer episodes.
EPISODES = ["--episodes", "20"]


def models() -> dict[str, list[str]]:
    """Row name -> the policy arguments of ``actor-attn faithfulness`` (every committed model)."""
    rows: dict[str, list[str]] = {"pretrained_ac-head": ["--pretrained", "ac-head"]}
    for k in range(10):
        rows[f"seeds10_ac-head__s{k}"] = [f"results/sweeps/seeds10/runs/ac-head__s{k}/policy.pt", "--no-critic"]
    # c-head's critic attention: seeds10's c-head__s0 is this run (same command); its best.pt holds the critic.
    rows["seeds10_c-head__s0_critic"] = ["results/learning/c-head__e12_bf16_b256_t2__s0__100k-episodes/best.pt"]
    for k in range(3):
        rows[f"local3_ac-local__s{k}"] = [f"results/sweeps/local3/runs/ac-local__s{k}/policy.pt", "--no-critic"]
    for k in range(3):  # #40: sparsemax actor-attention at 20k episodes (results/learning/)
        rows[f"sparsemax20k_ac-local__s{k}"] = [
            f"results/learning/ac-local-sparsemax__e12_bf16_b256__s{k}__20k-episodes/policy.pt", "--no-critic"]
    for k in range(3):  # continued to the local3 budget
        rows[f"sparsemax100k_ac-local__s{k}"] = [
            f"results/learning/ac-local-sparsemax__e12_bf16_b256__s{k}__100k-episodes/policy.pt", "--no-critic"]
    rows["softmax20k_ac-local__s0"] = ["results/learning/ac-local__e12_bf16_b256__s0__20k-episodes/policy.pt",
                                       "--no-critic"]  # #40: the softmax run at the sparse runs' budget
    for k in range(2):  # #44: continuous actions (results/continuous/), the log-density of the mean action
        rows[f"continuous_ac-head__s{k}"] = [f"results/continuous/ac-head__s{k}__20k-episodes/policy.pt", "--no-critic"]
    rows["local6_ac-local__s0"] = ["results/scenarios/local6/runs/ac-local__s0/policy.pt", "--no-critic"]
    rows["spread6_ac-head__s0"] = ["results/scenarios/spread6/runs/ac-head__s0/policy.pt", "--no-critic"]
    for name in ("tag/ac-head__s0", "treasure/ac-head__s0", "rover/ac-head__s0", "rover/ac-head__s1",
                 "rover/ac-uniform__s0"):
        scenario, run = name.split("/")
        rows[f"{scenario}_{run}"] = [f"results/scenarios/{scenario}/runs/{run}/policy.pt", "--no-critic", *EPISODES]
    return rows


def command(name: str, quick: bool = False) -> list[str]:
    """The ``actor-attn faithfulness`` command of row ``name`` (with :data:`QUICK` settings if ``quick``)."""
    return ["actor-attn", "faithfulness", *models()[name], *(QUICK if quick else SETTINGS),
            "--out", str(EVIDENCE / f"{name}.json")]


def _ci(r: dict | None) -> str:
    if not r:
        return "–"
    return f"{r['mean']:.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}]"


def _m(r: dict | None) -> str:
    return "–" if not r else f"{r['mean']:.3f}"


def _suite(d: dict) -> dict:
    return d.get("suite", d)


def critic_row(name: str, d: dict) -> str:
    """One Markdown row of a critic's rank agreement (``d["critic"]``; the actor's checks do not apply)."""
    t, r = d["critic"]["trained"], d["critic"]["random_critic"]
    return (f"| {name} (critic attention, mean over heads; importance to Q) | {t['n_agents']} / {t['keys']} | "
            f"{t['baseline']} | {t['states']} | {_ci(t['top1'])} | {_m(r['top1'])} | "
            f"{_m(t.get('uniform_attention', {}).get('top1'))} | {t['chance_top1']:.3f} | "
            f"{_m(t['ablation']['top1'])} / {_m(r['ablation']['top1'])} | – | – | – | – | `{d['command']}` |")


def row(name: str, d: dict) -> str:
    """One Markdown row of a faithfulness JSON (its suite; for a scenario report, ``d["suite"]``)."""
    if "critic" in d and "rank_agreement" not in d:
        return critic_row(name, d)
    s = _suite(d)
    ranks, sanity = s["rank_agreement"], s.get("sanity") or {}
    t, r = ranks["trained"], ranks["random_actor"]
    suf = (sanity.get("sufficiency") or {}).get("trained")
    adv = (sanity.get("adversarial") or {}).get("trained")
    rnd = sanity.get("randomization")
    unit = " log-density" if suf and suf.get("score") == "log_density" else ""  # a continuous policy's
    sufficiency = "–" if not suf else (f"{suf['sufficiency']['attention'][0]:.3f} / {suf['sufficiency']['random'][0]:.3f} "
                                       f"(of {suf['original']:.3f}){unit}")
    comprehensive = "–" if not suf else (f"{suf['comprehensiveness']['attention'][0]:.3f} / "
                                         f"{suf['comprehensiveness']['random'][0]:.3f}")
    adversarial = "–" if not adv else (f"{adv['divergence']['median']:.3f} / "
                                       f"{adv['ignoring_model']['divergence']['median']:.3f}")
    randomized = "–" if not rnd else f"{rnd['attention'][-1]:.2f} / {rnd['importance'][0]:.2f}"
    return (f"| {name} | {t['n_agents']} / {t['keys']} | {t['baseline']} | {t['states']} | {_ci(t['top1'])} | "
            f"{_m(r['top1'])} | {_m(t.get('uniform_attention', {}).get('top1'))} | {t['chance_top1']:.3f} | "
            f"{_m(t['ablation']['top1'])} / {_m(r['ablation']['top1'])} | {sufficiency} | {comprehensive} | "
            f"{adversarial} | {randomized} | `{d['command']}` |")


def evidence_table() -> str:
    """The table of every committed model (rows still to run say so, with their command)."""
    lines = ["| model | agents / keys | baseline | states | top-1 with Shapley: trained [95% CI] | re-initialised | "
             "uniform | chance | top-1 with ablation: trained / re-initialised | sufficiency k = 1: attended / random "
             "(of the original) | comprehensiveness k = 1: attended / random | adversarial JS, median: trained / "
             "ignoring model | randomisation ρ: attention (all layers) / importance (top layer) | command |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    missing = []
    for name in models():
        path = EVIDENCE / f"{name}.json"
        if path.is_file():
            d = json.loads(path.read_text())
            if "rank_agreement" in _suite(d) or "critic" in d:
                lines.append(row(name, d))
                continue
        missing.append(name)
        lines.append(f"| {name} | not run yet | | | | | | | | | | | | `{shlex.join(command(name))}` |")
    lines.append("")
    lines.append(f"{len(models()) - len(missing)} of {len(models())} rows measured; the others give the command "
                 "that makes them (`python scripts/evidence_table.py --missing` lists them). "
                 "Top-1: the most-attended key is the one with the largest |Shapley value| of the taken action's "
                 "log-probability (ties 1/k); uniform attention ties every key, so it scores chance exactly. "
                 "Sufficiency: probability of the original action with only the most-attended key kept (the rest at "
                 "the baseline), beside a random key; comprehensiveness: its drop with that key removed. The "
                 "continuous rows attribute and report the log-density of the mean action instead "
                 "(docs/continuous.md), and their adversarial KL is that of the Gaussians. "
                 "Adversarial JS: the median over (state, agent) of the largest Jensen-Shannon divergence (bits) "
                 "from the model's attention that keeps the action distribution within KL 0.01; a model whose "
                 "output ignores its attention is the control that moves freely. Randomisation: Spearman ρ with "
                 "the trained model's attention after every layer is re-initialised, and of the Shapley importance "
                 "after the top layer alone. A critic row ranks the critic's keys (every other agent's observation and action) "
                 "by their Shapley importance to Q_i of the taken action, against a re-initialised critic; the actor's "
                 "sufficiency, adversarial and randomisation checks are not run on it. Baselines: docs/explain.md.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missing", action="store_true", help="print the commands of the rows not yet measured")
    parser.add_argument("--run", nargs="+", metavar="NAME", help="run these rows' commands (one after another)")
    parser.add_argument("--quick", action="store_true", help="with --run: the smaller QUICK settings")
    args = parser.parse_args(argv)
    if args.run:
        unknown = [n for n in args.run if n not in models()]
        if unknown:
            parser.error(f"unknown rows {unknown}; rows: {', '.join(models())}")
        for name in args.run:
            cmd = command(name, args.quick)
            subprocess.run([sys.executable, "-m", "torchrl_actor_attn.cli", *cmd[1:]], check=True)
        return 0
    if args.missing:
        for name in models():
            if not (EVIDENCE / f"{name}.json").is_file():
                sys.stdout.write(shlex.join(command(name)) + "\n")
        return 0
    sys.stdout.write(evidence_table())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
