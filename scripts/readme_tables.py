"""Regenerate the generated blocks of the README and the manual (docs/) from the files under results/.

Usage (from the repository root)::

    python scripts/readme_tables.py --write             # rewrite every block of README.md and docs/**/*.md
    python scripts/readme_tables.py --check             # exit 1 if a block there is out of date
    python scripts/readme_tables.py --write README.md docs/results.md   # only these files

Blocks are delimited by ``<!-- NAME:start -->`` / ``<!-- NAME:end -->`` lines; NAME is one of
``tags``, ``results:claims`` (the paper's claims, judged), ``results:headline``, ``results:reference``,
``results:learning``, ``results:tables``, ``results:cooperation-seeds``, ``results:faithfulness``,
``results:evidence`` (``scripts/evidence_table.py``) and ``results:evidence-headline`` (its measured
rows), ``results:cooperation``, ``results:scenarios``, ``bench`` and ``bench:headline`` (an index of
the benchmarks), ``quickstart``, ``pretrained`` (from the provenance files
``torchrl_actor_attn/pretrained/*.json``). Nothing in them is typed by hand. A guide page (docs/*.md)
shows a headline block and links to the full one on a reference page (docs/reference/). The generators
write links relative to the repository root; in a file below it (``docs/results.md``) they are
rebased to be relative to that file.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evidence_table import evidence_table  # noqa: E402
from tags_table import tags_table  # noqa: E402

RESULTS = Path("results")
EVIDENCE_DIR = RESULTS / "evidence"
PRETRAINED = Path("torchrl_actor_attn") / "pretrained"


def _fmt(x, digits=3):
    return "–" if x is None else f"{x:.{digits}f}"


PAPER_DATA = "torchrl_actor_attn/experiments/paper_reference.json"


def _paper() -> dict:
    """The paper's published values, from the package data the report reads too (one copy)."""
    return json.loads((Path(__file__).resolve().parents[1] / PAPER_DATA).read_text())


def reference_table() -> str:
    path = RESULTS / "reference_policies.json"
    if not path.is_file():
        return "_(no results/reference_policies.json yet)_\n"
    data = json.loads(path.read_text())
    rows = ["| policy | paper_mean_reward | 95% CI | team return | collision episodes | spawn overlaps | final coverage |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in data["results"].items():
        lo, hi = r["paper_mean_reward_ci95"]
        rows.append(f"| {name.replace('_', ' ')} | {_fmt(r['paper_mean_reward'])} | [{_fmt(lo)}, {_fmt(hi)}] | "
                    f"{_fmt(r['team_return'], 2)} | {r['collision_episodes']} | {r['spawn_overlap_episodes']} | "
                    f"{_fmt(r['final_coverage'], 2)} |")
    rows.append("")
    rows.append(f"Command: `{data['command']}` (seed {data['seed']}, {data['episodes']} episodes, N={data['n_agents']}).")
    values = ", ".join(f"{k} {v:.2f}" for k, v in _paper()["paper_mean_reward_by_label"]["table_i"].items())
    rows.append("")
    rows.append(f"The paper's Table I (original MPE physics, not mpe2): {values} — package data, "
                f"`{PAPER_DATA}`.")
    return "\n".join(rows) + "\n"


def _minutes_to_quality(run: Path) -> str:
    path = run / "time_to_quality.json"
    if not path.is_file():
        return "–"
    d = json.loads(path.read_text())
    text = " / ".join("–" if v is None else f"{v['wall_clock_min']:.0f}" for v in d["thresholds"].values())
    return text + " (resumed: includes the stop)" if d["resumed"] else text


def learning_table() -> str:
    runs = sorted(p for p in (RESULTS / "learning").glob("*/eval_best.json")) if (RESULTS / "learning").is_dir() else []
    if not runs:
        return "_(no runs under results/learning/ yet)_\n"
    rows = ["| run | episodes | wall-clock (min) | best eval during training (20 ep.) | best.pt over 100 episodes: paper_mean_reward | 95% CI | collision episodes | final coverage | minutes to eval >= -2.0 / -1.9 / -1.8 | curve |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for ev_path in runs:
        d = ev_path.parent
        ev = json.loads(ev_path.read_text())
        summary = json.loads((d / "summary.json").read_text())
        lo, hi = ev["paper_mean_reward_ci95"]
        wall = summary.get("total_wall_clock_s") or summary.get("wall_clock_s")
        rows.append(f"| `{d.name}` | {summary['episodes']} | {_fmt(wall / 60 if wall else None, 0)} | "
                    f"{_fmt(summary.get('best_eval_paper_mean_reward'))} | **{_fmt(ev['paper_mean_reward'])}** | "
                    f"[{_fmt(lo)}, {_fmt(hi)}] | {ev['collision_episodes']} | {_fmt(ev['final_coverage'], 2)} | "
                    f"{_minutes_to_quality(d)} | [png]({d.as_posix()}/curve.png) |")
    rows.append("")
    rows.append("Exact commands in each run's `command.txt`, every setting in its `config.json`. "
                "Wall-clock: the training loop summed over launches (`total_wall_clock_s`); for a run resumed "
                "from a checkpoint older than that record, the last launch only. Minutes to quality: "
                "from the run's start to the first 20-episode evaluation during training at or above the "
                "threshold (`time_to_quality.json`; '–': not reached or not recorded). Runs shared the 2-core "
                "machine with other runs and benchmarks, so their wall-clock is an upper bound.")
    return "\n".join(rows) + "\n"


def _machine(m: dict) -> str:
    capability = f" ({m['cpu_capability']} kernels)" if m.get("cpu_capability") else ""
    return (f"{m.get('processor') or m.get('cpu', '?')}{capability}, {m.get('cpu_count', '?')} cores, "
            f"torch {m.get('torch') or m.get('versions', {}).get('torch', '?')}")


def collection_table(d: dict) -> str:
    # The SerialEnv column appears once results/bench_collection.json has those contenders.
    has_serial = any(k.startswith("collector_attention_serial_E") for r in d["results"].values() for k in r)
    rows = ["| N | raw mpe2 loop (steps/s) | stock wrapper rollout | lean rollout | Collector + ac-head, stock env | Collector + ac-head, lean env | Collector + ac-head, batched E=4 / 8 / 16 |"
            + (" Collector + ac-head, SerialEnv of lean envs E=4 / 8 / 16 |" if has_serial else ""),
            "| --- | --- | --- | --- | --- | --- | --- |" + (" --- |" if has_serial else "")]
    for n, r in d["results"].items():
        def ratio(key, r=r):
            return f"{r[key]['ratio_to_raw_cpu']:.2f}x" if key in r else "–"

        batched = " / ".join(ratio(f"collector_attention_batched_E{e}") for e in (4, 8, 16))
        serial = " / ".join(ratio(f"collector_attention_serial_E{e}") for e in (4, 8, 16))
        rows.append(f"| {n} | {r['raw']['steps_per_cpu_s']:.0f} | {ratio('stock_rollout')} | {ratio('lean_rollout')} | "
                    f"{ratio('collector_attention_stock')} | {ratio('collector_attention_lean')} | {batched} |"
                    + (f" {serial} |" if has_serial else ""))
    note = "Ratios are joint steps per CPU-second against the raw mpe2 random-action loop measured in the same run."
    if has_serial:  # why the hand-written batched env is kept: its speed over TorchRL's SerialEnv
        over = [r[f"collector_attention_batched_E{e}"]["ratio_to_raw_cpu"] / r[f"collector_attention_serial_E{e}"]["ratio_to_raw_cpu"]
                for r in d["results"].values() for e in (4, 8, 16)
                if f"collector_attention_batched_E{e}" in r and f"collector_attention_serial_E{e}" in r]
        note += (f" `BatchedSimpleSpreadEnv` over `SerialEnv` of the same lean envs, same E and N: "
                 f"{min(over):.2f}x to {max(over):.2f}x.")
    return "\n".join(rows) + "\n\n" + note + "\n"


def update_table(d: dict) -> str:
    rows = ["| contender | CPU ms / update (median) | time vs package | GFLOP / update | GFLOP/s |", "| --- | --- | --- | --- | --- |"]
    names = {"package": "this package (MAACLoss + Adam + FusedSoftUpdate)",
             "package_bf16_torchrl_softupdate": "this package, bfloat16, TorchRL's SoftUpdate instead of FusedSoftUpdate", "maac_loop": "per-agent Python loop (original MAAC style)",
             "stock_sac_q2": "TorchRL DiscreteSACLoss + MultiAgentMLP, 2 Q-nets", "stock_sac_q1": "TorchRL DiscreteSACLoss + MultiAgentMLP, 1 Q-net",
             "package_bf16": "this package, `precision=\"bfloat16\"` (autocast; products in float32 without bfloat16 hardware)",
             "package_bf16_fallback_kernels": "this package, bfloat16, autocast's own fallback kernels (no bfloat16 hardware)",
             "maac_loop_bf16": "per-agent Python loop, bfloat16 autocast (the package's products)"}
    for key, r in d["results"].items():
        rows.append(f"| {names.get(key, key)} | {1000 * r['cpu_s_median']:.1f} | {r['time_vs_package_cpu']:.2f} | "
                    f"{r['gflop_per_update']:.2f} | {r['achieved_gflops_cpu']:.1f} |")
    mm = d["matmul"]
    rows.append("")
    rows.append(f"Measured single-thread matmul peak (1024x1024 @ 1024x1024): {mm['matmul_1024_gflops']:.0f} GFLOP/s; "
                f"the package's update reaches {100 * mm['package_achieved_vs_1024_peak']:.0f}% of it. Its "
                f"{sum(mm['package_matmul_calls'].values())} matrix products, each timed alone at its own shape, "
                f"take {1000 * mm['package_matmul_time_at_isolated_speed_s']:.1f} ms: "
                f"{100 * mm['package_fraction_of_update_time_that_matmuls_need']:.0f}% of the update (the rest is "
                "elementwise work, autograd and dispatch)."
                + (f" The bfloat16 peak is {mm['matmul_1024_bf16_gflops']:.1f} GFLOP/s."
                   if "matmul_1024_bf16_gflops" in mm else ""))
    if d["sweep_package_vs_loop"]:
        rows.append("")
        rows.append("| N | batch | package CPU ms / update | loop / package (CPU time) |")
        rows.append("| --- | --- | --- | --- |")
        for r in d["sweep_package_vs_loop"].values():
            rows.append(f"| {r['n_agents']} | {r['batch_size']} | {1000 * r['package']['cpu_s_median']:.1f} | "
                        f"{r['loop_over_package_cpu']:.2f} |")
    return "\n".join(rows) + "\n"


def scaling_table(d: dict) -> str:
    rows = ["| N | actor fwd (ms) | critic fwd (ms) | update (ms) | GFLOP / update | ms / GFLOP | ops / update |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for n, r in d["results"].items():
        u = r["update"]
        rows.append(f"| {n} | {1000 * r['actor_fwd']['cpu_s_median']:.1f} | {1000 * r['critic_fwd']['cpu_s_median']:.1f} | "
                    f"{1000 * u['cpu_s_median']:.1f} | {u['gflop']:.2f} | {u['ms_per_gflop_cpu']:.1f} | {r['ops_per_update']} |")
    rows.append("")
    rows.append("| N | env joint steps/s (CPU) | agent steps/s |")
    rows.append("| --- | --- | --- |")
    for n, r in d["env_steps"].items():
        rows.append(f"| {n} | {r['steps_per_s_cpu']:.0f} | {r['agent_steps_per_s_cpu']:.0f} |")
    return "\n".join(rows) + "\n"


def _ci(r: dict | None, digits: int = 3) -> str:
    """``mean [lo, hi]`` of a ``{"mean", "ci95"}`` entry, the mean alone where it has no interval
    (one seed), or a dash where the file has none."""
    if not r:
        return "–"
    if r.get("ci95") is None:
        return _fmt(r["mean"], digits)
    mean, lo, hi = (round(x, digits) + 0.0 for x in (r["mean"], *r["ci95"]))  # + 0.0: no "-0.000"
    return f"{mean:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _faithfulness_reports() -> list[dict]:
    """Every committed masking-suite report: simple_spread's (``results/explain/``) and the ``suite`` of
    each scenario's faithfulness report (``results/scenarios/<NAME>/``), scenario reports after."""
    reports = [json.loads(path.read_text()) for path in sorted(RESULTS.glob("explain/faithfulness*.json"))]
    for path in sorted(RESULTS.glob("scenarios/*/faithfulness*.json")):
        d = json.loads(path.read_text())
        if "suite" in d:
            reports.append({**d["suite"], "checkpoint": d["checkpoint"], "command": d["command"],
                            "scenario": d["scenario"]})
    return sorted(reports, key=lambda d: ("scenario" in d, d["checkpoint"], d["baseline"] != "mean", d["baseline"]))


def faithfulness_table() -> str:
    reports = _faithfulness_reports()
    if not reports:
        return "_(no results/explain/faithfulness*.json yet)_\n"
    rows = ["| actor | agents / ranked keys | neutral value | states | P(KL_most > KL_least) | mean KL most / least | median ratio | "
            "top-1 agreement [95% CI] | Kendall τ [95% CI] | deletion area [95% CI] | decision flips: most-attended / "
            "random | τ with gradient importance [95% CI] | command |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for d in reports:
        folder = Path(d["checkpoint"]).parent
        run = f"{folder.parent.parent.name}/{folder.name}" if folder.parent.name == "runs" else folder.name  # a sweep's run
        if "scenario" in d:
            run = f"{d['scenario']}: {run}"
        ranks, deletion = d.get("rank_agreement", {}), d.get("deletion", {})
        trained = ranks.get("trained", {})
        agents = f"{trained['n_agents']} / {trained['keys']}" if "keys" in trained else "–"
        for key, label in (("trained", f"trained `{run}`"), ("random_actor", "re-initialised")):
            r, ra, dc = d[key], ranks.get(key, {}), deletion.get(key)
            area = {"mean": dc["area_between"], "ci95": dc["area_ci95"]} if dc else None
            rows.append(f"| {label} | {agents} | {r['baseline']} | {r['states']} | {r['fraction_most_greater']:.3f} | "
                        f"{r['mean_kl_most']:.2e} / {r['mean_kl_least']:.2e} | {r['median_ratio']:.2f} | "
                        f"{_ci(ra.get('top1'))} | {_ci(ra.get('kendall_tau'))} | {_ci(area)} | {_flips(ra)} | "
                        f"{_ci(ra.get('gradient', {}).get('kendall_tau'))} | `{d['command']}` |")
        control = ranks.get("trained", {}).get("random_attention")
        if control:
            rows.append(f"| random attention (vs the trained importances) | {agents} | {d['baseline']} | {d['states']} | – | – | – | "
                        f"{_ci(control['top1'])} | {_ci(control['kendall_tau'])} | – | – | – | `{d['command']}` |")
    rows.append("")
    rows.append("Ranked keys: what each agent's attention ranks, the N − 1 other agents (ac-head) or the entity slots "
                "of its own observation (ac-local: landmarks and the agents it sees). "
                "Top-1 agreement: the most-attended other agent is the one whose leave-one-out masking changes the "
                "action distribution most (chance 1 / (N − 1): 0.5 with N = 3, where τ = 2·top-1 − 1 and top-1 "
                "equals P(KL_most > KL_least); 0.2 with N = 6, 0.333 on simple_tag's 4 agents, 0.143 on Rover-Tower's and collect_treasure's 8). Deletion area: area between the mean KL curves of deleting the others "
                "most-attended first vs in random order, over the deleted fraction, in units of the KL with all "
                "others masked (0 = no better than random). Decision flips: the fraction of (state, agent) pairs "
                "whose arg-max action changes when the most-attended agent alone is masked, against a random other "
                "agent (Serrano & Smith 2019). τ with gradient importance: Kendall τ between the attention and "
                "|gradient × (input − neutral value)| of the chosen action's log-probability per other agent, a "
                "second reference ranking. CIs: bootstrap over episodes (20 of 25 steps). "
                "Deletion curves: the `.png` beside each JSON (`results/explain/`, `results/scenarios/<NAME>/`).")
    return "\n".join(rows) + "\n"


def _flips(ranks: dict) -> str:
    flips = ranks.get("decision_flip")
    return f"{flips['most_attended']['mean']:.3f} / {flips['random_key']['mean']:.3f}" if flips else "–"


_SCRIPTED_ORDER = ("nearest", "second-nearest", "assignment", "random", "noop")


def _cooperation_runs() -> list[tuple[str, dict]]:
    """``(column label, report)`` of every ``actor-attn cooperate`` report: checkpoints (MAAC's c-head
    first, as in the paper), then the scripted references."""
    folder = RESULTS / "cooperation"
    reports = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]

    def key(d):
        pol = d["policy"]
        if "scripted" in pol:
            return (1, _SCRIPTED_ORDER.index(pol["scripted"]) if pol["scripted"] in _SCRIPTED_ORDER else 99, "")
        return (0, 0 if pol["variant"] == "c-head" else 1, pol["checkpoint"])

    runs = []
    for d in sorted(reports, key=key):
        pol = d["policy"]
        if "scripted" in pol:
            label = f"rule: {pol['scripted']}"
        else:
            run = Path(pol["checkpoint"]).parent.name.split("__")[-1].replace("-episodes", " ep.")
            label = f"{pol['variant']}{' (MAAC)' if pol['variant'] == 'c-head' else ''}, {run}"
        runs.append((label, d))
    return runs


def cooperation_table() -> str:
    runs = _cooperation_runs()
    if not runs:
        return "_(no results/cooperation/*.json yet)_\n"
    paper = _paper()["tables_iii_iv"]
    targets = [r["target"] for r in runs[0][1]["rows"]]
    out = []
    for title, key in (("Table III — cooperative actions (target ends at a landmark other than its nearest at the start)",
                        "cooperative_actions"),
                       ("Table IV — episodes with a collision after the first step (spawn overlaps apart)",
                        "collision_episodes")):
        head = ["target agent"] + [f"paper: {k}" for k in paper[key]] + [label for label, _ in runs]
        rows = [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for i, target in enumerate(targets):
            cells = [target]
            cells += [str(v[i]) if i < len(v) else str(sum(v)) for v in paper[key].values()]
            for _, d in runs:
                row = d["rows"][i]
                cells.append(f"{row[key]} / {row['episodes']}")
            rows.append("| " + " | ".join(cells) + " |")
        out.append("\n".join(rows))
    rows = ["**Conflicts and cedes** (all targets together; conflict: the target's nearest landmark at the start is "
            "also a rule agent's; cede: the target ends at another landmark and that rule agent at the contested one)",
            "",
            "| policy under test | conflicts | cedes | cede rate [95% Wilson CI] | held the contested landmark | "
            "ended at no landmark (all episodes) | target in a collision | spawn overlaps |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for label, d in runs:
        t = d["rows"][-1]
        rate = "–" if t["cede_rate"] is None else f"{t['cede_rate']:.2f}"
        lo, hi = t["cede_rate_ci95"]
        rows.append(f"| {label} | {t['conflicts']} | {t['cedes']} | {rate} [{lo:.2f}, {hi:.2f}] | {t['held']} | "
                    f"{t['at_no_landmark']} / {t['episodes']} | {t['target_collision_episodes']} | "
                    f"{t['spawn_overlap_episodes']} |")
    out.append("\n".join(rows))
    s0 = runs[0][1]["settings"]
    commands = "\n".join(f"- {label}: `{d['command']}`" for label, d in runs)
    out.append(f"Settings: {s0['episodes']} episodes per target from seed(s) {', '.join(map(str, s0['seeds']))}, landmarks "
               f">= {s0['landmark_spacing']} apart ({100 * s0['layout_acceptance']:.0f}% of uniform layouts "
               f"qualified), at a landmark = within {s0['at_radius']}, "
               f"{'arg-max' if s0['deterministic'] else 'sampled'} actions, {s0['max_cycles']} steps. Commands "
               f"(JSON, per-episode records and a markdown table in `results/cooperation/`):\n\n{commands}")
    return "\n\n".join(out) + "\n"


def critic_scaling_table(d: dict) -> str:
    """Update time and peak memory against N, attention critic vs MLP critic; collection steps/s."""
    ns = d["config"]["n_agents"]
    rows = ["| critic | batch | " + " | ".join(f"N={n}: ms / +MB" for n in ns) + " | fitted k (time ~ N^k) |",
            "| --- | --- |" + " --- |" * len(ns) + " --- |"]
    for key, r in d["update"].items():
        variant, batch = key.split("@")
        cells = [f"{r['per_n'][str(n)]['update_ms']:.1f} / {r['per_n'][str(n)]['peak_mb_above_start']:.0f}" for n in ns]
        rows.append(f"| {d['config']['variants'][variant]} (`{variant}`) | {batch} | " + " | ".join(cells)
                    + f" | **{r['exponent']:.2f}** |")
    for batch in d["config"]["batch_sizes"]:
        att, mlp = (d["update"][f"{v}@{batch}"]["per_n"] for v in ("c-head", "no-head"))
        slower = [n for n in ns if mlp[str(n)]["update_ms"] > att[str(n)]["update_ms"]]
        rows.append("")
        rows.append(f"Batch {batch}: the MLP critic's update is the slower one from N = {slower[0]} on "
                    f"({mlp[str(ns[-1])]['update_ms'] / att[str(ns[-1])]['update_ms']:.1f}x at N = {ns[-1]})."
                    if slower else f"Batch {batch}: the MLP critic's update is the faster one at every N measured.")
    envs = d["config"]["env_agents"]
    rows += ["", "| collector worker processes | " + " | ".join(f"N={n} steps/s" for n in envs) + " |",
             "| --- |" + " --- |" * len(envs)]
    for workers, per in d["collection"].items():
        rows.append(f"| {workers} | " + " | ".join(f"{per[str(n)]['steps_per_s']:.0f}" for n in envs) + " |")
    rows += ["", "One MAAC update (CPU time, 1 thread, median) and the peak resident memory it added, each in a "
                 "fresh process; joint env steps per second of TorchRL's `Collector` (0 workers) and "
                 "`MultiSyncCollector` with the ac-head policy.", "", "![update cost against N](results/bench_critic_scaling.png)"]
    return "\n".join(rows) + "\n"


def scenario_envs_table(d: dict) -> str:
    """Joint env steps/s per scenario: raw mpe2, the stock wrapper, the lean wrapper, SerialEnv of each."""
    e = d["config"]["num_envs"]
    rows = ["| scenario | raw mpe2 | stock wrapper | lean wrapper | lean / stock | "
            f"SerialEnv({e}) stock | SerialEnv({e}) lean | lean / stock |", "| --- |" + " --- |" * 7]
    for scenario, r in d["results"].items():
        s = r["steps_per_s"]
        rows.append(f"| {scenario} | {s['raw']:.0f} | {s['stock']:.0f} | {s['lean']:.0f} | **{r['lean_over_stock']:.2f}x** | "
                    f"{s['serial_stock']:.0f} | {s['serial_lean']:.0f} | **{r['serial_lean_over_serial_stock']:.2f}x** |")
    rows += ["", "Joint steps per second (process CPU time, 1 thread, random actions, best of the repeats, the "
                 "contenders alternating); SerialEnv's steps counted per sub-env. The lean wrapper returns the stock "
                 "wrapper's outputs bit for bit (`tests/test_lean_mpe.py`)."]
    return "\n".join(rows) + "\n"


def evidence_budgets_table(d: dict) -> str:
    """The cost per episode of the runs beyond simple_spread N=3, against the paper's task, and the budgets it implies."""
    budgets = d["config"]["budgets"]
    rows = ["| contender | scenario | variant | arguments | s / episode | vs baseline | "
            + " | ".join(f"{b // 1000}k episodes, min per core" for b in budgets) + " |",
            "| --- |" + " --- |" * (5 + len(budgets))]
    for name, r in d["results"].items():
        kwargs = ", ".join(f"{k}={v}" for k, v in r["kwargs"].items()) or "–"
        rows.append(f"| {name} | {r['scenario']} | {r['variant']} | {kwargs} | {r['s_per_episode']:.3f} | "
                    f"**{r['over_baseline']:.2f}x** | "
                    + " | ".join(f"{r['projected_min_per_core'][str(b)]:.0f}" for b in budgets) + " |")
    c = d["config"]
    rows += ["", f"Training loop (collection + updates) per episode, medians of {c['rounds']} alternating runs of "
                 f"{c['episodes']} episodes; {c['num_envs']} envs, batch {c['batch_size']}, {c['precision']}, "
                 f"{c['threads']} thread; baseline `{c['baseline']}` measured in the same run."]
    return "\n".join(rows) + "\n"


def quickstart_table(d: dict) -> str:
    """The quickstart's train command, timed, and the defaults against ``--preset maac``."""
    rows = ["| command | resolved settings | wall clock | training loop, episodes/min |", "| --- | --- | --- | --- |"]
    runs = ([d["quickstart"]] if "quickstart" in d else []) + [r for pair in d["short_runs"] for r in pair.values()]
    for r in runs:
        settings = ", ".join(f"{k} {v}" for k, v in r["resolved"].items())
        rows.append(f"| `{r['command']}` | {settings} | **{r['minutes']:.1f} min** | {r['episodes_per_min']:.0f} |")
    ratio = d["preset_maac_over_defaults"]
    rows += ["", f"`--preset maac` (MAAC's schedule, the 0.1 defaults) takes {ratio['median']:.2f}x the training-loop "
                 "time of the defaults, measured in the same run."]
    return "\n".join(rows) + "\n"


def quickstart_block() -> str:
    path = RESULTS / "bench_quickstart.json"
    if not path.is_file():
        return "_(no results/bench_quickstart.json yet)_\n"
    d = json.loads(path.read_text())
    q = d.get("quickstart")
    head = "" if q is None else (f"Measured: `{q['command']}` took **{q['minutes']:.1f} min** on this project's "
                                 f"2-core machine ({_machine(d['machine'])}; `{path.as_posix()}`).\n\n")
    return head + quickstart_table(d)


def training_table(d: dict) -> str:
    rows = ["| config | envs | update precision | threads | batch | frames/s | updates/s | collect ms / frame | ms / update | "
            "wall vs baseline | projected 100k episodes (min) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in d["results"].items():
        m = r["median"]
        rows.append(f"| `{name}` | {r['num_envs']} | {r['precision']} | {r.get('threads', 1)} | {r.get('batch_size', 1024)} | {m['frames_per_s']:.0f} | {m['updates_per_s']:.2f} | "
                    f"{m['collect_ms_per_frame']:.3f} | {m['update_ms']:.1f} | {m['speedup_vs_baseline_wall']:.2f}x | "
                    f"**{m['projected_paper_scale_min']:.0f}** |")
    c = d["config"]
    rows.append("")
    rows.append(f"Whole `Trainer` runs of {c['episodes_per_run']} episodes (ac-head, MAAC's schedule but for the batch column, no evaluation), medians of "
                f"{c['rounds']} alternating rounds; the projection is 2.5M frames x the measured collection cost per frame "
                f"+ 100k updates x the measured cost per update.")
    return "\n".join(rows) + "\n"


def process_table(d: dict) -> str:
    """The collector-process contenders of ``bench_training`` (``process_results``)."""
    rows = ["| config | collector processes | agents | envs | batch | wall s | frames/s | updates/s | startup s | "
            "learner waited for data s | wall vs in-process | after startup vs in-process |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for name, r in d.get("process_results", {}).items():
        m = r["median"]
        rows.append(f"| `{name}` | {r['procs']} | {r['n_agents']} | {r['num_envs']} | {r['batch_size']} | "
                    f"{m['wall_clock_s']:.1f} | {m['frames_per_s']:.0f} | {m['updates_per_s']:.2f} | {m['startup_s']:.1f} | "
                    f"{m['collect_wait_s']:.1f} | {m['speedup_vs_in_process']:.2f}x | "
                    f"**{m['speedup_after_startup_vs_in_process']:.2f}x** |")
    c = d["config"]
    rows += ["", f"{c['episodes_per_run']} episodes per run, medians of {c['rounds']} alternating rounds; "
             "learner on 1 thread, each worker on 1 thread (0 processes: TorchRL's in-process `Collector`, "
             "otherwise `MultiAsyncCollector`)."]
    return training_table(d) + "\n" + "\n".join(rows) + "\n"


def pretrained_table() -> str:
    files = sorted(PRETRAINED.glob("*.json")) if PRETRAINED.is_dir() else []
    if not files:
        return "_(no pretrained models shipped yet)_\n"
    rows = ["| `--pretrained` | variant | training episodes (best.pt at) | paper_mean_reward, 100 episodes | 95% CI | "
            "collision episodes | final coverage | export | source (commit) | note |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    commands = []
    for path in files:
        d = json.loads(path.read_text())
        ev, tr, src, ex = d["evaluation"], d["training"], d["source"], d["export"]
        lo, hi = ev["paper_mean_reward_ci95"]
        rows.append(f"| `{d['name']}` | {d['variant']} | {tr['episodes']} ({tr['best_checkpoint_at_episode']}) | "
                    f"**{_fmt(ev['paper_mean_reward'])}** | [{_fmt(lo)}, {_fmt(hi)}] | {ev['collision_episodes']} | "
                    f"{_fmt(ev['final_coverage'], 2)} | {ex['bytes'] / 1000:.0f} kB, {ex['parameters']} float32 | "
                    f"`{src['run']}` ({src['commit'][:10]}) | {d['note'] or ''} |")
        commands.append(f"- `{d['name']}`: trained with `{' && '.join(tr['commands'])}`; evaluated with "
                        f"`{ev['command']}` (seed {ev['seed']}, deterministic); exported with `{ex['command']}`.")
    return "\n".join(rows + [""] + commands) + "\n"


def variant_update_table(d: dict) -> str:
    """``bench_variant_update``: one full update per variant, each against the baseline in the same run."""
    base = d["config"]["baseline"]
    rows = [f"| N | precision | variant | CPU ms / update (median) | x {base} |", "| --- | --- | --- | --- | --- |"]
    for n, r in d["results"].items():
        for name, t in r["variants"].items():
            rows.append(f"| {n} | {r['precision']} | {name} | {1000 * t['cpu_s_median']:.1f} | "
                        f"{t['ratio_to_baseline_cpu']:.2f} |")
    return "\n".join(rows) + "\n"


BENCHES = {"bench_collection": collection_table, "bench_update": update_table, "bench_scaling": scaling_table,
           "bench_training": training_table, "bench_training_process": process_table,
           "bench_quickstart": quickstart_table, "bench_critic_scaling": critic_scaling_table,
           "bench_scenario_envs": scenario_envs_table, "bench_evidence_budgets": evidence_budgets_table,
           # The same benchmarks on a CPU without bfloat16 hardware (another session's machine).
           "bench_update_avx2": update_table, "bench_update_avx2_b256": update_table,
           "bench_training_avx2": training_table,
           "bench_variant_update": variant_update_table, "bench_variant_update_glibc": variant_update_table,
           "bench_variant_update_sparsemax": variant_update_table}


def bench_block() -> str:
    parts = []
    for name, make in BENCHES.items():
        path = RESULTS / f"{name}.json"
        if not path.is_file():
            continue
        d = json.loads(path.read_text())
        machine = d.get("machine", {})
        command = d.get("command") or machine.get("command", "?")
        note = f"\n{d['note']}\n" if d.get("note") else ""  # how it was measured (a quiet machine or not)
        parts.append(f"### {name}\n\n`{command}` ({_machine(machine)}; `{path.as_posix()}`)\n\n{make(d)}{note}")
    return "\n".join(parts) if parts else "_(no results/bench_*.json yet)_\n"


def bench_headline() -> str:
    """The guide's index of the benchmarks: each committed ``results/bench_*.json`` of :data:`BENCHES`, its
    command and machine, linked to its full table on the reference page."""
    rows = ["| benchmark | command | machine |", "| --- | --- | --- |"]
    for name in BENCHES:
        path = RESULTS / f"{name}.json"
        if path.is_file():
            d = json.loads(path.read_text())
            machine = d.get("machine", {})
            command = d.get("command") or machine.get("command", "?")
            rows.append(f"| [{name}](docs/reference/benchmarks_tables.md#{name}) | `{command}` | "
                        f"{_machine(machine)} |")
    return "\n".join(rows) + "\n" if len(rows) > 2 else "_(no results/bench_*.json yet)_\n"


PAPER_SWEEP = ("actor-attn sweep --name paper --variants ac-head a-head no-head mlp-share head-share "
               "mlp-head-share c-head --seeds 0 1 2 --num-envs 12 --precision bfloat16 --batch-size 256 "
               "--eval-every 2000 --jobs 2")


def paper_reports() -> list[Path]:
    """The committed sweep reports of the paper's task (``results/sweeps/<NAME>/report.json`` on
    simple_spread in the paper's setting); a scenario's report, or simple_spread's at another N, is
    not one (its evidence belongs under ``results/scenarios/``) and is left out of these tables."""
    reports = sorted((RESULTS / "sweeps").glob("*/report.json")) if (RESULTS / "sweeps").is_dir() else []
    from torchrl_actor_attn.experiments.report import TABLES

    paper_variants = {name for _, rows in TABLES.values() for name, _ in rows}
    keep = []
    for path in reports:
        report = json.loads(path.read_text())
        if "scenario" not in report and report.get("paper_setting", True):  # older reports: the paper's setting
            keep.append((not set(report.get("variants", {})) <= paper_variants, path))
    return [path for _, path in sorted(keep)]  # the paper's variants first, sweeps beyond the paper after


def tables_block() -> str:
    """Tables I and II from the committed sweep reports of the paper's task (:func:`paper_reports`)."""
    reports = paper_reports()
    if not reports:
        return ("_Not yet run._ The sweep behind these tables has not been run yet; the tables appear here once "
                "`results/sweeps/<NAME>/report.json` is committed:\n\n"
                f"```\n{PAPER_SWEEP}\nactor-attn report sweeps/paper --out results/sweeps/paper\n```\n")
    from torchrl_actor_attn.experiments.report import markdown_tables

    parts = []
    for path in reports:
        report = json.loads(path.read_text())
        parts.append(f"### Sweep `{path.parent.name}`\n\nFrom `{path.as_posix()}` (`{report.get('command')}`; how it "
                     f"was trained: `{path.parent.as_posix()}/README.md`):\n\n{markdown_tables(report)}")
    return "\n".join(parts)


def headline_block() -> str:
    """The README's short results table: per variant of the committed sweep reports, the mean over
    seeds with its 95% t-interval beside the paper's value."""
    reports = paper_reports()
    if not reports:
        return "_Not yet run._ The headline table appears here once `results/sweeps/<NAME>/report.json` is committed.\n"
    from torchrl_actor_attn.experiments.report import TABLES

    parts = []
    for path in reports:
        report = json.loads(path.read_text())
        variants, seen = report["variants"], set()
        rows = ["| variant | paper's table | seeds | paper_mean_reward, mean [95% CI] | paper |",
                "| --- | --- | --- | --- | --- |"]
        # the paper's variants in its tables' order, then those beyond the paper (e.g. ac-local)
        named = [(key, name, label) for key, (_, table_rows) in TABLES.items() for name, label in table_rows]
        named += [(None, name, f"{name} (beyond the paper)") for name in variants]
        mapping = report.get("actor_attention", "softmax")  # older reports: the paper's softmax
        if mapping != "softmax":  # the same variant names, another model: say so in every row
            named = [(None, name, f"{name}, {mapping} actor-attention (beyond the paper)") for _, name, _ in named]
        for key, name, label in named:
            if name not in variants or name in seen:
                continue
            seen.add(name)
            stat = variants[name]["best"]["paper_mean_reward"]
            ci = "" if stat.get("ci95") is None else f" [{_fmt(stat['ci95'][0])}, {_fmt(stat['ci95'][1])}]"
            tables = "/".join(k.split("_")[1].upper() for k in TABLES if variants[name]["paper"].get(k) is not None)
            rows.append(f"| {label} | {tables or '–'} | {stat['n']} | **{_fmt(stat['mean'])}**{ci} | "
                        f"{_fmt(variants[name]['paper'].get(key), 2) if key else '–'} |")
        ev = report["evaluation"]
        rows += ["", f"Sweep `{report['sweep']}` (`{path.as_posix()}`): {report['finished']} finished runs of "
                     f"{report['budget_episodes']} episodes; `best.pt` of each run on {ev['episodes']} seeded episodes "
                     f"from seed {ev['seed']}, mean over seeds with a 95% t-interval. mpe2 physics, not the paper's "
                     "original MPE: rewards are not comparable one to one."]
        parts.append("\n".join(rows) + "\n")
    return "\n".join(parts)


#: The paper's claims about its Tables I-IV, each as a paired difference a - b (of best.pt's reward, or of a
#: Tables III-IV total): (the paper's figure, the claim in words, a, b, the Tables III-IV metric or None).
CLAIMS = (
    ("Table I", "MAAC (c-head) scores above ac-head; the paper calls the gap no real difference",
     "ac-head", "c-head", None),
    ("Table I", "the critic head helps: ac-head scores above no-head", "ac-head", "no-head", None),
    ("Table I", "the critic head helps: c-head scores above no-head", "c-head", "no-head", None),
    ("Table I", "the critic head helps beside the actor head: ac-head scores above a-head", "ac-head", "a-head", None),
    ("Table I", "the actor head alone: a-head scores below no-head; the paper calls the gap no real difference",
     "a-head", "no-head", None),
    ("Table II", "sharing the actor's encoder costs reward", "mlp-share", "ac-head", None),
    ("Table II", "sharing the actor's attention head costs reward", "head-share", "ac-head", None),
    ("Table II", "sharing both costs reward", "mlp-head-share", "ac-head", None),
    ("Table III", "ac-head makes more cooperative actions than MAAC", "ac-head", "c-head", "cooperative_actions"),
    ("Table IV", "ac-head has fewer episodes with a collision than MAAC", "ac-head", "c-head", "collision_episodes"),
)


def claim_verdict(difference: dict, paper: float) -> str:
    """The verdict of one claim from the 95% interval of its paired difference: ``holds`` (it excludes 0
    on the paper's side), ``reversed`` (it excludes 0 on the other side), ``does not hold`` (it holds 0
    but not the paper's difference: an effect of the paper's size is ruled out), ``not resolved`` (it
    holds both), ``one seed`` (no interval).

    >>> [claim_verdict({"ci95": ci}, -0.9) for ci in ([-1, -0.5], [0.1, 0.2], [-0.1, 0.1], [-1, 0.1], None)]
    ['holds', 'reversed', 'does not hold', 'not resolved', 'one seed']
    """
    if difference.get("ci95") is None:
        return "one seed"
    lo, hi = difference["ci95"]
    if lo > 0 or hi < 0:
        return "holds" if (lo > 0) == (paper > 0) else "reversed"
    return "not resolved" if lo <= paper <= hi else "does not hold"


def _claim_difference(report: dict, a: str, b: str, metric: str | None) -> dict | None:
    """The paired difference ``a - b`` in one sweep report: of Tables III-IV's ``metric`` (ac-head - c-head
    only), of best.pt's reward where the report holds it, else made from the two variants' per-seed values."""
    if metric is not None:
        coop = report.get("cooperation", {}).get("difference", {})
        return coop.get(metric) if (a, b) == ("ac-head", "c-head") else None
    for d in report.get("differences", []):
        if (d["a"], d["b"]) == (a, b):
            return d
    variants = report.get("variants", {})
    if a not in variants or b not in variants:
        return None
    from torchrl_actor_attn.evaluation.statistics import paired_difference

    per_seed = [{int(s): x for s, x in variants[v]["best"]["paper_mean_reward"]["per_seed"].items()} for v in (a, b)]
    return paired_difference(*per_seed)


def claims_block() -> str:
    """The paper's claims, each judged on the committed sweep report with the most seeds for it."""
    reports = [(path, json.loads(path.read_text())) for path in paper_reports()]
    if not reports:
        return "_Not yet run._ The claims table appears here once `results/sweeps/<NAME>/report.json` is committed.\n"
    tables, coop = _paper()["tables_i_ii"], _paper()["tables_iii_iv"]
    values = {**tables["table_i"], **tables["table_ii"]}  # ac-head is in both, with one value
    rows = ["| the paper's claim | figure | paper | ours, a - b: mean [95% CI] | seeds | verdict | evidence |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for figure, claim, a, b, metric in CLAIMS:
        if metric is None:
            paper = values[a] - values[b]
        else:
            paper = sum(coop[metric]["ac-head (ours)"]) - sum(coop[metric]["c-head (MAAC)"])
        found = [(d["n"], path, d) for path, report in reports
                 if (d := _claim_difference(report, a, b, metric)) is not None and d.get("n")]
        if not found:
            continue
        n, path, d = max(found, key=lambda x: x[0])  # the most seeds; the first such report on a tie
        digits = 3 if metric is None else 1
        what = f"{a} - {b}" + ("" if metric is None else f", {metric.replace('_', ' ')}")
        rows.append(f"| {claim} | {figure} | {paper:+.{digits}f} | {what}: **{_ci(d, digits)}** | {n} | "
                    f"**{claim_verdict(d, paper)}** | [sweep `{path.parent.name}`]"
                    f"(docs/reference/results_tables.md#sweep-{path.parent.name}) |")
    rows += ["", "a - b per training seed (paired), mean with a 95% t-interval; the reward is `paper_mean_reward` of "
                 "each run's `best.pt` on 100 seeded episodes, Tables III-IV count the total over the three target "
                 "agents. Each claim is judged on the committed sweep with the most seeds for it. Verdict: *holds* "
                 "(the interval excludes 0 on the paper's side), *reversed* (it excludes 0 on the other side), "
                 "*does not hold* (it holds 0 but not the paper's difference), *not resolved* (it holds both). "
                 "The paper's values are on the original MPE, ours on mpe2: rewards are not comparable one to one, "
                 "so *does not hold* says only that an effect of the paper's size is not seen here."]
    return "\n".join(rows) + "\n"


def cooperation_seeds_block() -> str:
    """Tables III-IV over training seeds: the section of the sweep report with the most seeds that has them."""
    from torchrl_actor_attn.experiments.report import markdown_tables

    found = []
    for path in paper_reports():
        report = json.loads(path.read_text())
        coop = report.get("cooperation") or {}
        if coop.get("variants"):
            n = max(m["cooperative_actions"]["n"] for m in coop["variants"].values())
            found.append((n, path, report))
    if not found:
        return "_(no sweep report with Tables III-IV over seeds yet)_\n"
    n, path, report = max(found, key=lambda x: x[0])
    section = markdown_tables(report).split("**Tables III-IV over seeds**", 1)[1]
    section = section.split("\n\n**", 1)[0].rstrip()
    return f"From `{path.as_posix()}`:\n\n**Tables III-IV over seeds**{section}\n"


def evidence_headline() -> str:
    """The measured rows of the evidence table (:func:`evidence_table`), without the command column: the
    guide's short form; the full table, with a command for every row, is on a reference page."""
    table = [line for line in evidence_table().splitlines() if line.startswith("|")]
    if len(table) < 2:
        return "_(no evidence table yet)_\n"
    rows = [line for line in table[2:] if "not run yet" not in line]
    # model, agents / keys, top-1 with Shapley (trained, re-initialised), chance, top-1 with ablation,
    # sufficiency at k = 1: the columns a reader checks first; every column is on the reference page.
    keep = (0, 1, 4, 5, 7, 8, 9)
    cut = ["| " + " | ".join(line.strip().strip("|").split(" | ")[k].strip() for k in keep) + " |"
           for line in table[:2] + rows]
    return "\n".join(cut) + f"\n\n{len(rows)} of {len(table) - 2} rows measured, all with the resample baseline.\n"


def _group_attention_rows(d: dict) -> list[str]:
    """A table of a group-attention faithfulness report (``actor-attn faithfulness --episodes``): the
    attention per agent of each (source, target) group pair, trained vs re-initialised vs uniform."""
    trained, control = d["trained"], d.get("reinitialized") or {}
    rows = [f"Attention per group, `{d['command']}` ({trained['episodes']} seeded episodes from seed {trained['seed']}): "
            "the attention one agent of the source group puts on one agent of the target group, mean over steps, "
            "agents and episodes [95% t-interval over episodes]; uniform attention beside it.", "",
            "| source → target | actor, trained | actor, re-initialised | critic, trained (mean over heads) | uniform |",
            "| --- | --- | --- | --- | --- |"]
    for source, targets in trained["actor"].items():
        for target, t in targets.items():
            again = (control.get("actor") or {}).get(source, {}).get(target)
            critic = (trained.get("critic") or {}).get(source, {}).get(target)
            rows.append(f"| {source} → {target} | {_ci(t['per_agent'])} | {_ci(again['per_agent']) if again else '–'} | "
                        f"{_ci(critic['per_agent']) if critic else '–'} | {t['uniform_per_agent']:.3f} |")
    return rows + [""]


def _ground_truth_rows(d: dict) -> list[str]:
    """A table of a ground-truth faithfulness report (``actor-attn faithfulness --episodes`` on Rover-Tower):
    the attention of each group on its true partner, trained vs re-initialised vs uniform."""
    trained, control = d["trained"], d["reinitialized"]
    rows = [f"Attention on the true partner, `{d['command']}` ({trained['episodes']} seeded episodes from seed "
            f"{trained['seed']}): the weight an agent puts on its partner and how often the partner has its row's "
            "largest weight, mean over steps and agents [95% t-interval over episodes]; uniform attention puts "
            f"{d['uniform']:.3f} on every other agent.", "",
            "| group | attention | on partner, trained | top-1, trained | on partner, re-initialised | "
            "top-1, re-initialised | trained, per head |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for attention in ("actor", "critic"):
        for group, t in (trained.get(attention) or {}).items():
            again = (control.get(attention) or {}).get(group) or {}
            heads = " / ".join(f"{h:.3f}" for h in t.get("heads", [])) or "–"
            rows.append(f"| {group} | {attention} | {_ci(t['mean_attention'])} | {_ci(t['top1'])} | "
                        f"{_ci(again.get('mean_attention'))} | {_ci(again.get('top1'))} | {heads} |")
    return rows + [""]


def scenarios_block() -> str:
    """The committed evidence beyond the paper's task (``results/scenarios/<NAME>/``): each sweep's
    evaluation with its references, and the attention per group of its faithfulness reports."""
    folder = RESULTS / "scenarios"
    reports = sorted(folder.glob("*/report.json")) if folder.is_dir() else []
    if not reports:
        return "_(no results/scenarios/*/report.json yet)_\n"
    from torchrl_actor_attn.experiments.scenario_report import markdown_tables

    parts = []
    for path in reports:
        report = json.loads(path.read_text())
        head = (f"### `{path.parent.name}`\n\nFrom `{path.as_posix()}` (`{report['command']}`): {report['finished']} "
                f"finished run{'s' * (report['finished'] != 1)} of {report['budget_episodes']} episodes")
        if "scenario" in report:
            parts.append(f"{head} on {report['scenario']}.\n\n{markdown_tables(report)}")
        else:  # simple_spread off the paper's setting: its metric, with the scripted references
            setting = ", ".join(f"{k}={v}" for k, v in report["setting"].items())
            ev = report["evaluation"]
            rows = [f"{head} on simple_spread ({setting}); paper_mean_reward over {ev['episodes']} seeded episodes "
                    f"from seed {ev['seed']}, mean over seeds [95% t-interval].", "",
                    "| | seeds | best.pt | last.pt |", "| --- | --- | --- | --- |"]
            for name, v in report["variants"].items():
                best, last = v["best"]["paper_mean_reward"], v["last"]["paper_mean_reward"]
                rows.append(f"| {name} | {best['n']} | {_ci(best)} | {_ci(last)} |")
            rows += [f"| {name} (reference) | – | {_fmt(value)} | {_fmt(value)} |" for name, value in report["references"].items()]
            parts.append("\n".join(rows) + "\n")
        for faith in sorted(path.parent.glob("faithfulness*.json")):
            d = json.loads(faith.read_text())
            if "uniform" in d:  # a scenario with a right answer
                parts.append(f"Variant `{d['variant']}`. " + "\n".join(_ground_truth_rows(d)))
            elif isinstance(d.get("trained"), dict) and isinstance(d["trained"].get("actor"), dict):
                parts.append("\n".join(_group_attention_rows(d)))
    return "\n".join(parts)


def _sparse_runs() -> list[tuple[str, Path, Path]]:
    """(name, eval JSON, evidence JSON) of ac-local at N=3: the sparse runs and the softmax ones they compare with."""
    learning = RESULTS / "learning"
    runs = []
    for mapping, pattern in (("sparsemax", "ac-local-sparsemax__e12_bf16_b256__s*__*k-episodes"),
                             ("softmax", "ac-local__e12_bf16_b256__s*__20k-episodes")):
        for d in sorted(learning.glob(pattern)):
            seed, budget = d.name.split("__s")[1].split("__")[0], d.name.split("__")[-1].split("-")[0]
            runs.append((d.name, d / "eval_best.json", EVIDENCE_DIR / f"{mapping}{budget}_ac-local__s{seed}.json"))
    for d in sorted((RESULTS / "sweeps" / "local3" / "runs").glob("ac-local__s*")):
        runs.append((f"local3/{d.name}", d / "best.eval.json", EVIDENCE_DIR / f"local3_{d.name}.json"))
    return [r for r in runs if r[1].is_file()]


def sparse_table() -> str:
    """#40's sparse actor-attention runs beside softmax ones: reward of best.pt over 100 episodes, how sparse
    (exact zeros, keys kept) and, where measured, the evidence row's top-1 agreement with Shapley importance."""
    runs = _sparse_runs()
    if not runs:
        return "_(no sparse runs under results/learning/ yet)_\n"
    rows = ["| run | actor-attention | episodes | best.pt: paper_mean_reward [95% CI] (100 episodes) | weights exactly 0 "
            "| keys kept per row (of 5) | top-1 with Shapley, resample: trained / re-initialised (chance 0.2) |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, ev_path, evidence in runs:
        ev = json.loads(ev_path.read_text())
        summary = json.loads((ev_path.parent / "summary.json").read_text())
        sparsity = ev.get("sparsity")
        agreement = "–"
        if evidence.is_file():
            ranks = json.loads(evidence.read_text())["rank_agreement"]
            agreement = f"{_fmt(ranks['trained']['top1']['mean'])} / {_fmt(ranks['random_actor']['top1']['mean'])}"
        lo, hi = ev["paper_mean_reward_ci95"]
        rows.append(f"| `{name}` | {ev.get('actor_attention', 'softmax')} | {summary['episodes']} | "
                    f"{_fmt(ev['paper_mean_reward'])} [{_fmt(lo)}, {_fmt(hi)}] | "
                    f"{'–' if not sparsity else _fmt(sparsity['exact_zero_share'], 4)} | "
                    f"{'–' if not sparsity else _fmt(sparsity['mean_keys_kept'], 2)} | {agreement} |")
    rows.append("")
    rows.append("ac-local at N=3 with the `local3` sweep's settings (each run's `command.txt`); the reward and the "
                "sparsity are `actor-attn eval` of best.pt on 100 seeded episodes (`eval_best.json`, `best.eval.json`), "
                "the agreement is the run's row of the evidence table (`results/evidence/`). Softmax has no exact "
                "zeros by construction.")
    return "\n".join(rows) + "\n"


#: #40's Rover-Tower sweeps at one budget: softmax ac-head and c-head, and sparsemax ac-head.
ROVER_SWEEPS = ("rover50k", "rover50k-sparsemax")


def rover_sparse_table() -> str:
    """#40's Rover-Tower runs at one budget (results/scenarios/rover50k*/): best.pt's return beside the
    oracles, and each rover's actor and critic attention on its own tower (the world's pairing)."""
    from torchrl_actor_attn.variants import get_variant

    rows = ["| sweep / run | actor-attention | best.pt: rover return [95% CI] (100 episodes) | rover actor: on own "
            "tower [95% CI] | top-1 | per rover | on other rovers / other towers | rover rows: weights exactly 0 / "
            "keys kept (of 7) | rover critic: on own tower, mean over heads | top-1 |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    references = None
    for sweep in ROVER_SWEEPS:
        folder = RESULTS / "scenarios" / sweep
        if not (folder / "report.json").is_file():
            continue
        references = json.loads((folder / "report.json").read_text())["references"]
        for run in sorted((folder / "runs").glob("*__s*")):
            ev = json.loads((run / "best.eval.json").read_text())
            config = json.loads((run / "config.json").read_text())
            sparse = json.loads((run / "eval_best.json").read_text()).get("sparsity") \
                if (run / "eval_best.json").is_file() else None
            sparse = (sparse or {}).get("groups", {}).get("rover")
            faith = folder / f"faithfulness_{run.name}.json"
            trained = json.loads(faith.read_text())["trained"] if faith.is_file() else {}
            actor = (trained.get("actor") or {}).get("rover") or {}
            critic = (trained.get("critic") or {}).get("rover") or {}
            rover, (lo, hi) = ev["group_return"]["rover"], ev["group_return_ci95"]["rover"]
            rest = actor.get("elsewhere")
            rows.append(" | ".join([
                f"| {sweep} / {run.name}",
                config.get("actor_attention", "softmax") if get_variant(config["variant"]).actor_head else "– (no head)",
                f"{_fmt(rover)} [{_fmt(lo)}, {_fmt(hi)}]", _ci(actor.get("mean_attention")),
                _ci(actor.get("top1")), " / ".join(_fmt(x) for x in actor.get("per_agent", [])) or "–",
                "–" if not rest else f"{_fmt(rest['rover']['mean'])} / {_fmt(rest['tower']['mean'])}",
                "–" if not sparse else f"{_fmt(sparse['exact_zero_share'], 3)} / {_fmt(sparse['mean_keys_kept'], 2)}",
                _ci(critic.get("mean_attention")), _ci(critic.get("top1")) + " |"]))
    if references is None:
        return "_(no results/scenarios/rover50k*/report.json yet)_\n"
    rows += ["", f"References on the same 100 episodes: the oracle {_fmt(references['oracle']['mean_return'])}, the "
             f"oracle following the wrong tower {_fmt(references['oracle, wrong tower']['mean_return'])}, random play "
             f"{_fmt(references['random']['mean_return'])}; uniform attention puts 0.143 (1/7) on every other agent. "
             "From each sweep's `report.json` (`actor-attn report`) and each run's `command.txt` and `best.eval.json`; "
             "the sparsity of a sparse run's rover rows from `eval_best.json` (`actor-attn eval best.pt --episodes "
             "100`); the attention from `faithfulness_<run>.json` (`actor-attn faithfulness best.pt --episodes 100 "
             "--no-suite`). Goals for the sparse runs: on own tower ≥ 0.9 and top-1 ≥ 0.95 on every seed."]
    return "\n".join(rows) + "\n"


CONTINUOUS_BUDGET = 20_000


def _best_eval_until(curve: Path, budget: int) -> tuple[float | None, float | None]:
    """(best, last) of a run's 20-episode evaluations during training up to ``budget`` episodes (curve.csv)."""
    import csv

    rows = list(csv.reader(curve.read_text().splitlines()))
    head, body = rows[0], rows[1:]
    if head[:2] == ["episodes", "eval_paper_mean_reward"]:  # a sweep run's curve
        points = [(int(r[0]), float(r[1])) for r in body]
    else:  # collect_run's curve: tag,episode,value
        points = [(int(r[1]), float(r[2])) for r in body if r[0] == "eval/paper_mean_reward"]
    points = [(e, v) for e, v in points if e <= budget + 12]  # the last evaluation of a 20k run is at 20004
    if not points:
        return None, None
    return max(v for _, v in points), points[-1][1]


def continuous_table() -> str:
    """#44's continuous simple_spread runs (results/continuous/) beside the discrete sweep's at the same budget."""
    runs = sorted((RESULTS / "continuous").glob("*__s*__20k-episodes"))
    runs = [d for d in runs if (d / "eval_best.json").is_file()]
    if not runs:
        return "_(no continuous runs under results/continuous/ yet)_\n"
    rows = ["| actions | model | seed | best.pt: paper_mean_reward [95% CI] (100 episodes) | best evaluation up to 20k "
            "(20 episodes) | wall-clock (min) | updates/s |", "| --- | --- | --- | --- | --- | --- | --- |"]
    means: dict[tuple[str, str], list[tuple[float | None, float | None]]] = {}
    for d in runs:
        ev, summary = (json.loads((d / f).read_text()) for f in ("eval_best.json", "summary.json"))
        model, seed = d.name.split("__s")[0], d.name.split("__s")[1].split("__")[0]
        best, _ = _best_eval_until(d / "curve.csv", CONTINUOUS_BUDGET)
        lo, hi = ev["paper_mean_reward_ci95"]
        rows.append(f"| continuous | {model} | {seed} | {_fmt(ev['paper_mean_reward'])} [{_fmt(lo)}, {_fmt(hi)}] | "
                    f"{_fmt(best)} | {_fmt(summary['total_wall_clock_s'] / 60, 1)} | {_fmt(summary['updates_per_s'], 1)} |")
        means.setdefault(("continuous", model), []).append((ev["paper_mean_reward"], best))
    for variant in ("ac-head", "c-head", "no-head"):
        for d in sorted((RESULTS / "sweeps" / "paper" / "runs").glob(f"{variant}__s*")):
            best, _ = _best_eval_until(d / "curve.csv", CONTINUOUS_BUDGET)
            summary = json.loads((d / "summary.json").read_text())
            wall = summary.get("total_wall_clock_s") or summary["wall_clock_s"]
            rows.append(f"| discrete | {variant} | {d.name.split('__s')[1]} | – | {_fmt(best)} | "
                        f"≈ {_fmt(wall / 60 * CONTINUOUS_BUDGET / summary['episodes'], 1)} | "
                        f"{_fmt(summary['updates_per_s'], 1)} |")
            means.setdefault(("discrete", variant), []).append((None, best))
    mean = lambda xs: None if any(x is None for x in xs) else sum(xs) / len(xs)  # noqa: E731
    rows += ["", "Means over the seeds above:", "", "| actions | model | seeds | best.pt (100 episodes) | best evaluation "
             "up to 20k |", "| --- | --- | --- | --- | --- |"]
    for (actions, model), values in means.items():
        rows.append(f"| {actions} | {model} | {len(values)} | {_fmt(mean([v[0] for v in values]))} | "
                    f"{_fmt(mean([v[1] for v in values]))} |")
    rows.append("")
    rows.append("Continuous: `results/continuous/<run>/` (each `command.txt`; `stock-masac` is TorchRL's multi-agent SAC "
                "modules in `benchmarks/stock_masac.py`), all with the same flags: 12 envs, batch 256, float32, 2 Q-nets, "
                "20k episodes, evaluations every 2k. Discrete: the paper sweep's runs (`results/sweeps/paper/`, "
                "100k episodes, bfloat16, 1 Q-net) read at their evaluations up to 20k; their wall-clock is a fifth "
                "of the whole run's. The continuous runs ran two or three at a time on this 2-core machine, beside tests: their wall-clock and updates/s are only indicative.")
    return "\n".join(rows) + "\n"


BLOCKS = {"tags": tags_table, "results:claims": claims_block, "results:cooperation-seeds": cooperation_seeds_block, "results:scenarios": scenarios_block, "pretrained": pretrained_table, "results:headline": headline_block, "results:tables": tables_block, "results:cooperation": cooperation_table, "results:faithfulness": faithfulness_table, "results:evidence": evidence_table, "results:evidence-headline": evidence_headline, "results:reference": reference_table, "results:learning": learning_table,
          "bench": bench_block, "bench:headline": bench_headline, "quickstart": quickstart_block,
          "results:sparse": sparse_table, "results:continuous": continuous_table,
          "results:rover-sparse": rover_sparse_table}

# A Markdown link or image target: ](target) or ](target "title").
_LINK = re.compile(r"\]\(([^)\s]+)")


def rebase_links(text: str, prefix: str) -> str:
    """Prefix the repository-relative link targets in ``text`` with ``prefix`` (``"../"`` for a file in
    docs/); URLs, anchors and absolute targets are left alone.

    >>> rebase_links("[png](results/a.png) [u](https://x.org/a) [s](#top)", "../")
    '[png](../results/a.png) [u](https://x.org/a) [s](#top)'
    """
    if not prefix:
        return text

    def fix(m: re.Match) -> str:
        target = m.group(1)
        if re.match(r"[a-zA-Z][a-zA-Z0-9+.-]*:", target) or target.startswith(("#", "/")):
            return m.group(0)
        return "](" + prefix + target

    return _LINK.sub(fix, text)


def render(text: str, prefix: str = "") -> str:
    """``text`` with every generated block it has rewritten; ``prefix`` rebases the blocks' links."""
    for name, make in BLOCKS.items():
        start, end = f"<!-- {name}:start -->", f"<!-- {name}:end -->"
        i, j = text.find(start), text.find(end)
        if i < 0 or j < i:
            continue
        text = text[: i + len(start)] + "\n" + rebase_links(make(), prefix) + text[j:]
    return text


def link_prefix(path: Path) -> str:
    """What turns a link relative to the working directory (the repository root) into one relative to
    ``path``: ``""`` for README.md, ``"../"`` for docs/results.md."""
    rel = Path(os.path.relpath(Path.cwd(), path.resolve().parent)).as_posix()
    return "" if rel == "." else rel + "/"


def default_files() -> list[Path]:
    """README.md and every Markdown page of the manual (docs/, without its build folder)."""
    files = [Path("README.md")] if Path("README.md").is_file() else []
    if Path("docs").is_dir():
        files += sorted(p for p in Path("docs").rglob("*.md") if "_build" not in p.parts)
    return files


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--write", type=Path, nargs="*", metavar="FILE",
                       help="rewrite the blocks of these Markdown files (default: README.md and docs/**/*.md)")
    group.add_argument("--check", type=Path, nargs="*", metavar="FILE",
                       help="exit 1 if a block of these files is out of date (default: as for --write)")
    args = parser.parse_args(argv)
    paths = args.write if args.write is not None else args.check
    paths = paths or default_files()
    stale = []
    for path in paths:
        text = path.read_text()
        new = render(text, link_prefix(path))
        if args.write is not None:
            if new != text:
                path.write_text(new)
        elif new != text:
            stale.append(path)
    for path in stale:
        print(f"{path}: generated blocks are out of date; run scripts/readme_tables.py --write {path}", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
