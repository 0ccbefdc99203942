"""The chapter-4 report (thesis §4.3, Tables 4.1-4.3): every method's seeds side by side, rliable intervals per
scenario, and the thesis' ranking checked against them.

Inputs, per method, ``results/<experiment>/seed*/`` as ``scripts/run_experiment.py --scenarios`` leaves them:
``eval.csv`` (the 7 test cases on part1/pcb1) and ``transfer/<scenario>/eval.csv`` (zero-shot, test case 1).
:func:`write_report` writes ``report.md``, ``summary.json`` and, per scenario, ``<scenario>_bars.png``,
``<scenario>_intervals.png`` and ``<scenario>_profiles.png``. A method without results is listed as missing,
with the command that makes it; nothing is filled in for it.

Ranking (§4.3, Tables 4.1 / 4.2): MVDeepMDP >= {SVEA, DBC} > {DeepMDP, PAD} > {SAC, DrQ}. Each claim between
adjacent tiers is judged on the IQM over seeds x conditions of the transfer scenarios (robustness and
transferability pooled): *confirmed* when the first method's 95 % CI lies above the second's, *reversed* when
below, otherwise *unresolved* (*consistent* for a ">=" claim); *not tested* while either method has fewer than
MIN_SEEDS seeds (one seed's interval is a point: it would "confirm" any difference). Each claim is judged a second
time at seed level (:func:`rliable_stats.per_run_means`: one score per seed, its mean over the conditions; with 3
seeds its interval is the range of the seed means): the stratified intervals resample seeds per condition and
are too narrow when a seed's conditions move together, so a claim counts as settled only where both agree.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from peginsert.pipelines.aggregate_report import markdown_table, plot_aggregates
from peginsert.pipelines.eval_report import save_figure
from peginsert.pipelines.evaluation import load_rows
from peginsert.pipelines.perception_probe import xy_rmse
from peginsert.pipelines.rliable_stats import (
    aggregate,
    aggregate_with_improvement,
    per_run_means,
    score_matrices,
)
from peginsert.pipelines.transfer import SCENARIOS, THESIS_TABLES

__all__ = ["BUDGET_RUNS", "EXPERIMENTS", "FUSION_VARIANTS", "TIERS", "TRAINED_ELSEWHERE", "load_adaptation", "load_histories",
           "load_method_runs", "load_separation", "meets_finetune_target", "ranking_verdicts", "scenario_table",
           "success_at_updates", "write_report"]

#: thesis label -> results folder of its chapter-4 experiment (made by `make results-ch4-<label lowercased>`:
#: every method under sac_cpu's protocol, 2 mm / 3 deg and 3 updates per rollout)
EXPERIMENTS: dict[str, str] = {
    "SAC": "sac_cpu_realistic_ch4", "DrQ": "drq_cpu_realistic_l2mm_3updates",
    "SVEA": "svea_cpu_realistic_l2mm_3updates", "PAD": "pad_cpu_realistic_l2mm_3updates",
    "DeepMDP": "deepmdp_detachnext_realistic_l2mm_3updates", "DBC": "dbc_cpu_realistic_l2mm_3updates",
    "MVDeepMDP": "mvdeepmdp_beta_perdim_realistic_l2mm_3updates",
}
#: rows trained on another object, shown beside the methods in one scenario's tables (not in its rliable
#: aggregate): Table 4.3's block-trained rows, where the PCB-trained policies fail on the blocks zero-shot
#: (`make results-ch4-block-trained`: trained on block1 / block_board, evaluated on blocks 1-6)
TRAINED_ELSEWHERE: dict[str, dict[str, str]] = {"cross_domain": {
    "SAC, trained on block1": "sac_cpu_realistic_ch4_block1",
    "MVDeepMDP, trained on block1": "mvdeepmdp_beta_perdim_realistic_ch4_block1",
}}
#: Fig. 4.5's other fusions of MVDeepMDP (`make results-ch4-fusion`; gPoE is the MVDeepMDP row): their learning
#: curves and fine-tunings sit beside the methods' in the training-budget and Fig. 4.3 tables
FUSION_VARIANTS: dict[str, str] = {
    "MVDeepMDP, PoE": "mvdeepmdp_poe_realistic_ch4", "MVDeepMDP, MoE": "mvdeepmdp_moe_realistic_ch4",
    "MVDeepMDP, naive": "mvdeepmdp_naive_realistic_ch4",
}
#: the thesis' ranking on transfer (§4.3): each tier above the next; the first relation is ">="
TIERS: tuple[tuple[str, ...], ...] = (("MVDeepMDP",), ("SVEA", "DBC"), ("DeepMDP", "PAD"), ("SAC", "DrQ"))
TIER_RELATIONS = (">=", ">", ">")
TRANSFER_SCENARIOS = ("robustness", "transferability")
REFERENCE = "MVDeepMDP"
MIN_SEEDS = 3
TC1_TARGET = 0.8  # issue 10: every method reaches >= 80 % on TC1 of its training part


def load_method_runs(results_root: str | Path, experiment: str) -> dict[str, dict[str, list[dict]]]:
    """``{seed folder: {"test_cases": rows, <scenario>: rows}}`` of one experiment ({} when it has no results)."""
    root = Path(results_root) / experiment
    runs: dict[str, dict[str, list[dict]]] = {}
    for run in sorted(p for p in root.glob("seed*") if p.is_dir()):
        entry = {}
        if (run / "eval.csv").exists():
            entry["test_cases"] = load_rows(run / "eval.csv")
        for name in SCENARIOS:
            path = run / "transfer" / name / "eval.csv"
            if path.exists():
                entry[name] = load_rows(path)
        if entry:
            runs[run.name] = entry
    return runs


def _labelled(runs: Mapping[str, Mapping[str, list[dict]]], label: str, kinds: Sequence[str]) -> list[tuple[str, dict]]:
    """(run, row with method = label) of the runs that hold every kind in `kinds`."""
    return [(run, {**row, "method": label}) for run, entry in runs.items() if all(k in entry for k in kinds)
            for k in kinds for row in entry[k]]


def _spread(values: Sequence[float], scale: float, fmt: str) -> str:
    finite = [scale * v for v in values if not math.isnan(v)]
    if not finite:
        return "-"
    text = format(sum(finite) / len(finite), fmt)
    return text if len(finite) == 1 else f"{text} [{min(finite):{fmt}}-{max(finite):{fmt}}]"


def scenario_table(scenario: str, rows: Mapping[str, Sequence[Mapping[str, Any]]], metric: str) -> str:
    """Markdown table in the thesis' layout: one row per method, per object our mean [min-max] over seeds and,
    in the adjacent column, the thesis' value (`metric`: "success_rate" or "mean_time_s"). Labels that are not
    methods (e.g. `TRAINED_ELSEWHERE`'s) follow the methods."""
    spec = SCENARIOS[scenario]
    thesis = THESIS_TABLES[scenario]
    columns = list(thesis["columns"])
    key, scale, fmt = ("success", 100.0, ".0f") if metric == "success_rate" else ("time", 1.0, ".2f")
    title = "Success rate [%]" if metric == "success_rate" else "Mean time [s]"
    header = f"| {title} | " + " | ".join(f"{thesis['columns'][c]} | (thesis)" for c in columns) + " |"
    lines = [header, "|---" * (2 * len(columns) + 1) + "|"]
    for method in [*EXPERIMENTS, *(label for label in rows if label not in EXPERIMENTS)]:
        ours = rows.get(method, [])
        theirs = thesis[key].get(method)
        if not ours and theirs is None:
            continue
        cells = []
        for i, c in enumerate(columns):
            values = [float(r[metric]) for r in ours if str(r[spec.column]) == c]
            cells.append(_spread(values, scale, fmt) if values else "-")
            cells.append("-" if theirs is None else format(theirs[i], fmt))
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def ranking_verdicts(methods: Mapping[str, Mapping[str, Sequence[float]]], key: str = "iqm") -> list[dict[str, Any]]:
    """Every thesis claim between adjacent tiers whose two methods have a `key` interval in `methods`
    ({method: {key: [point, lo, hi], "runs": seeds}}), with its verdict (module docstring); a claim whose
    methods have fewer than MIN_SEEDS runs each is "not tested" (its intervals hold no seed variability).
    The two intervals are returned as ``<key>_a`` / ``<key>_b``."""
    out = []
    for upper, lower, relation in zip(TIERS[:-1], TIERS[1:], TIER_RELATIONS, strict=True):
        for a in upper:
            for b in lower:
                if a not in methods or b not in methods:
                    continue
                (pa, la, ha), (pb, lb, hb) = methods[a][key], methods[b][key]
                seeds = min(methods[a].get("runs", MIN_SEEDS), methods[b].get("runs", MIN_SEEDS))
                if seeds < MIN_SEEDS:  # intervals without seed variability: no verdict
                    verdict = f"not tested ({seeds} of {MIN_SEEDS} seeds)"
                elif la > hb:
                    verdict = "confirmed"
                elif lb > ha:
                    verdict = "reversed"
                else:
                    verdict = "consistent" if relation == ">=" else "unresolved"
                out.append({"claim": f"{a} {relation} {b}", "a": a, "b": b, "relation": relation,
                            f"{key}_a": [pa, la, ha], f"{key}_b": [pb, lb, hb], "verdict": verdict})
    return out


def _bars(scenario: str, rows: Mapping[str, Sequence[Mapping[str, Any]]], path: Path) -> None:
    """Grouped bars: per object, each method's mean success over seeds (whiskers: min-max), thesis as dots."""
    import matplotlib.pyplot as plt

    spec, thesis = SCENARIOS[scenario], THESIS_TABLES[scenario]
    columns = list(thesis["columns"])
    methods = [m for m in EXPERIMENTS if rows.get(m)]
    width = 0.8 / max(len(methods), 1)
    fig, ax = plt.subplots(figsize=(1.4 * len(columns) + 2, 3.8))
    for j, m in enumerate(methods):
        per = [[100 * float(r["success_rate"]) for r in rows[m] if str(r[spec.column]) == c] for c in columns]
        x = np.arange(len(columns)) + (j - (len(methods) - 1) / 2) * width
        mean = np.array([np.mean(v) if v else np.nan for v in per])
        err = np.array([[mean[i] - min(v), max(v) - mean[i]] if v else [0, 0] for i, v in enumerate(per)]).T
        bars = ax.bar(x, mean, width, yerr=err, capsize=2, label=m)
        if m in thesis["success"]:
            ax.plot(x, thesis["success"][m], "o", ms=4, color=bars.patches[0].get_facecolor(), mec="k")
    ax.set_xticks(range(len(columns)), [thesis["columns"][c] for c in columns])
    ax.set_ylim(0, 105)
    ax.set_ylabel("Success rate [%]")
    ax.set_title(f"{spec.title}: bars ours (min-max over seeds), dots thesis", fontsize=9)
    ax.legend(fontsize=7, ncol=min(len(methods), 4))
    ax.grid(axis="y", alpha=0.3)
    save_figure(fig, path)


def _aggregate(rows: list[tuple[str, dict]], reps: int, seed: int) -> tuple[dict, dict]:
    scores, conditions = score_matrices(rows)
    methods, improvements = aggregate_with_improvement(scores, REFERENCE, reps=reps, seed=seed)
    summary = {"reference": REFERENCE, "reps": int(reps), "seed": int(seed), "conditions": [list(c) for c in conditions],
               "methods": methods, "improvement": improvements}
    return scores, summary


SEED_LEVEL_INTRO = ("Each claim judged twice: on the IQM over seeds x conditions above, and at seed level (one score "
                    "per seed, its mean over the 8 conditions, bootstrapped over seeds; with 3 seeds the interval is "
                    "the range of the seed means). The first resamples seeds within each condition and is too narrow "
                    "when a seed is good or bad on every condition at once; a verdict holds where both columns agree.")


def _percent_ci(triple: Sequence[float]) -> str:
    return f"{100 * triple[0]:.0f} [{100 * triple[1]:.0f}, {100 * triple[2]:.0f}]"


TEST_CASE_INTRO = "Success rate [%], mean [min-max] over seeds; last column: the >= 80 % on TC1 check of issue 10."
PROBE_TEST_CASE_INTRO = ("Runs beside the methods, evaluated after training, same layout: the chapter-3 SAC "
                         "trainings, Fig. 4.5's other fusions of MVDeepMDP and the probes of the shortfall, each a method with "
                         "one setting changed (its Makefile target says which); their curves are in the report's training-budget table.")


TEST_CASE_TITLE = "Training part (part1 / pcb1), 7 test cases"
PROBE_TEST_CASE_TITLE = "Probes of the shortfall: the 7 test cases after training"
RANKING_TITLE = "The thesis' ranking on transfer (robustness and transferability pooled)"


def _test_case_section(runs: Mapping[str, Mapping[str, Mapping[str, list[dict]]]], *, heading: str,
                       intro: str = TEST_CASE_INTRO, first_column: str = "Method") -> list[str]:
    cases = range(1, 8)
    lines = [heading, "", intro, "",
             f"| {first_column} | seeds | " + " | ".join(f"TC{c}" for c in cases) + " | TC1 >= 80 % |",
             "|---" * 10 + "|"]
    for method, by_run in runs.items():
        evals = [e["test_cases"] for e in by_run.values() if "test_cases" in e]
        if not evals:
            continue
        per = {c: [float(r["success_rate"]) for rows in evals for r in rows if int(r["test_case"]) == c] for c in cases}
        tc1 = [v for v in per[1] if not math.isnan(v)]
        check = "-" if not tc1 else ("pass" if np.mean(tc1) >= TC1_TARGET else f"FAIL ({100 * np.mean(tc1):.0f} %)")
        lines.append(f"| {method} | {len(evals)} | " + " | ".join(_spread(per[c], 100.0, ".0f") for c in cases)
                     + f" | {check} |")
    return lines + [""]


#: thesis Fig. 4.3 / §4.3.2: MVDeepMDP reached 100 % after this many fine-tuning episodes
THESIS_ADAPTATION = {"part2": 30, "part6": 40}
#: issue 10, beyond the thesis: fine-tuning reaches >= 95 % on TC1 within this many episodes
FINETUNE_TARGET, FINETUNE_EPISODES = 0.95, 30


def meets_finetune_target(part_result: Mapping[str, object]) -> bool:
    """Whether one part's fine-tuning reached the target within ``FINETUNE_EPISODES``: its TC1 after a
    fine-tuning of at most that many episodes is >= ``FINETUNE_TARGET``, or its first 10-success streak
    (``episodes_to_first_100``) ended by then. A longer fine-tuning's TC1 after was measured too late to count."""
    first_full = part_result["episodes_to_first_100"]
    after = part_result["final_success_tc1"]
    return (first_full is not None and first_full <= FINETUNE_EPISODES) or (
        after is not None and part_result["episodes"] <= FINETUNE_EPISODES and after >= FINETUNE_TARGET)


def load_adaptation(results_root: str | Path, experiment: str) -> dict[str, dict]:
    """``{label: summary.json}`` of one experiment's fine-tunings (scripts/adapt.py): label ``seedN`` for the
    thesis' recipe (``adaptation/``), ``seedN, <recipe>`` for ``adaptation_<recipe>/`` (make
    results-ch4-finetune-recipes)."""
    out = {}
    for p in sorted(Path(results_root, experiment).glob("seed*/adaptation*/summary.json")):
        recipe = p.parent.name.removeprefix("adaptation").removeprefix("_")
        out[p.parent.parent.name + (f", {recipe}" if recipe else "")] = json.loads(p.read_text())
    return out


def adaptation_colours(labels: Iterable[str]) -> dict[str, str]:
    """Fig. 4.3's line colour per label: methods first in their fixed order, then probes as they come, each its
    own colour (a probe is not in EXPERIMENTS; one fallback colour merged probes' curves). Up to 10 labels take
    matplotlib's default cycle, up to 20 the tab20 palette; past 20 colours would repeat, so more labels raise
    rather than draw two as one."""
    import matplotlib

    labels = list(labels)
    ordered = [m for m in EXPERIMENTS if m in labels] + [m for m in labels if m not in EXPERIMENTS]
    if len(ordered) > 20:
        raise ValueError(f"Fig. 4.3 draws at most 20 labels apart, got {len(ordered)}: {ordered}")
    if len(ordered) <= 10:
        return {m: f"C{i}" for i, m in enumerate(ordered)}
    palette = matplotlib.colormaps["tab20"].colors
    return {m: matplotlib.colors.to_hex(palette[i]) for i, m in enumerate(ordered)}


def _adaptation_section(adaptation: Mapping[str, Mapping[str, dict]], out_dir: Path) -> list[str]:
    """Fig. 4.3: per method, seed and part the episodes to 100 % and TC1 after fine-tuning, and the curves."""
    import matplotlib.pyplot as plt

    from peginsert.pipelines.adaptation import WINDOW, pad_adaptation_cell, rolling_success

    lines = ["## Test-time adaptation (Fig. 4.3)", "",
             "Fine-tuned for 100 episodes with the training hyperparameters on every Table 4.2 part under 90 % "
             "zero-shot; episodes to 100 %: first episode ending 10 consecutive successes. Thesis (MVDeepMDP): "
             + ", ".join(f"{p}: {n} episodes" for p, n in THESIS_ADAPTATION.items()) + ". A recipe after the seed is "
             "beyond the thesis (`make results-ch4-finetune-recipes`): `thesis_30ep` the same recipe for 30 episodes, "
             "`keep_buffer_utd10_30ep` the training run's replay buffer kept and 10 updates per rollout, `utd10_30ep` "
             "the 10 updates alone, `mix_buffer_30ep` half of every batch from the training buffer kept apart (RLPD's "
             "symmetric sampling), `mix_buffer_utd10_30ep` both of the last two (RLPD's recipe). PAD runs are "
             "also adapted PAD's own way, reward-free (its inverse-dynamics loss "
             "alone on the part's observations, encoder only): its env steps and TC1 after, in the last column.", ""]
    rows = [(m, run, r, summary["zero_shot_tc1"].get(r["part"])) for m, by_run in adaptation.items()
            for run, summary in by_run.items() for r in summary["parts"]]
    if not adaptation:
        return lines + ["No run has been adapted yet.", ""]
    lines += [f"| Method | seed | part | zero-shot TC1 [%] | episodes | successes in episodes 1-{FINETUNE_EPISODES} "
              "| episodes to 100 % | TC1 after [%] | PAD reward-free: steps, TC1 after [%] |",
              "|---|---|---|---|---|---|---|---|---|"]
    for m, run, r, zero in rows:
        after = "-" if r["final_success_tc1"] is None else f"{100 * r['final_success_tc1']:.0f}"
        early = r["successes"][:FINETUNE_EPISODES]
        lines.append(f"| {m} | {run} | {r['part']} | {'-' if zero is None else f'{100 * zero:.0f}'} | "
                     f"{len(r['successes'])} | {sum(early):.0f} / {len(early)} | "
                     f"{r['episodes_to_first_100'] or 'not reached'} | {after} | {pad_adaptation_cell(r)} |")
    met = [f"{m} {run} {r['part']}" for m, run, r, _ in rows if meets_finetune_target(r)]
    lines.append(f"\nBeyond the thesis (issue 10): >= {100 * FINETUNE_TARGET:.0f} % on TC1 within {FINETUNE_EPISODES} "
                 f"fine-tuning episodes (TC1 after a fine-tuning of at most {FINETUNE_EPISODES} episodes, or a "
                 f"{WINDOW}-success streak by episode {FINETUNE_EPISODES}): met by {len(met)} of {len(rows)} fine-tunings"
                 + (f" ({', '.join(met)})." if met else "."))
    untouched = [f"{m} {run}" for m, by_run in adaptation.items() for run, s in by_run.items() if not s["parts"]]
    if untouched:
        lines.append(f"\nNothing to adapt (every part >= 90 % zero-shot): {', '.join(untouched)}.")
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    colours = adaptation_colours(adaptation)
    for m, _run, r, _ in rows:
        curve = rolling_success(r["successes"])
        ax.plot(range(1, len(curve) + 1), [100 * v for v in curve], color=colours[m], lw=1, alpha=0.7,
                label=m)
    handles, labels = ax.get_legend_handles_labels()
    unique = dict(zip(labels, handles, strict=True))
    if unique:
        ax.legend(unique.values(), unique.keys(), fontsize=8)
    ax.set_xlabel("Fine-tuning episode")
    ax.set_ylabel("Success, last 10 episodes [%]")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    save_figure(fig, out_dir / "adaptation.png")
    return lines + ["", "![adaptation](adaptation.png)", ""]


#: runs shown beside the methods in the training-budget table: the chapter-3 SAC seeds (this cell, SAC's
#: protocol) and the probes of the 20k-step shortfall (`make results-ch4-protocol-probe`, `-update-probe`)
BUDGET_RUNS: dict[str, str] = {
    "SAC, chapter-3 runs": "sac_cpu_realistic",
    "SAC, chapter-3 protocol, 30k env steps": "sac_cpu_realistic_30k",
    "MVDeepMDP, trained at 2 mm / 3 deg": "mvdeepmdp_cpu_realistic_l2mm_3deg",
    "MVDeepMDP, 3 updates per rollout": "mvdeepmdp_cpu_realistic_3updates",
    "MVDeepMDP, keypoint temperature 0.1": "mvdeepmdp_cpu_realistic_kp01",
    "MVDeepMDP, SAC's protocol, beta 1": "mvdeepmdp_cpu_realistic_l2mm_3updates",
    "MVDeepMDP naive mean, SAC's protocol, beta 1": "mvdeepmdp_naive_realistic_l2mm_3updates",
    "MVDeepMDP, SAC's protocol, beta 1, SAC on the fused mean": "mvdeepmdp_mean_realistic_l2mm_3updates",
    "MVDeepMDP, SAC's protocol, stop-gradient ELBO": "mvdeepmdp_stopgrad_realistic_l2mm_3updates",
    "DrQ, thesis' protocol (5 mm / 15 deg, 2 updates)": "drq_cpu_realistic",
    "DrQ, SAC's protocol, 1 px shift": "drq_shift1_realistic_l2mm_3updates",
    "SVEA, SAC's protocol, 1 px shift": "svea_shift1_realistic_l2mm_3updates",
    "PAD, SAC's protocol, 1 px shift": "pad_shift1_realistic_l2mm_3updates",
    "SVEA, SAC's protocol, 1 px shift, no random-conv copy (svea_beta 0)": "svea_noconv_shift1_realistic_l2mm_3updates",
    "MVDeepMDP, thesis' protocol (5 mm / 15 deg, 1 update, beta 1)": "mvdeepmdp_cpu_realistic",
    "DeepMDP, SAC's protocol, no transition term": "deepmdp_notransition_realistic_l2mm_3updates",
    "DeepMDP as the paper writes it (gradient through phi(s')), SAC's protocol": "deepmdp_cpu_realistic_l2mm_3updates",
    "DBC, bisimulation term as DBC's code writes it (per latent dimension)": "dbc_codeform_realistic_l2mm_3updates",
    "DBC without its bisimulation term (bisim_coef 0)": "dbc_nobisim_realistic_l2mm_3updates",
    "MVDeepMDP, naive, 30k env steps": "mvdeepmdp_naive_realistic_ch4_30k",
    "MVDeepMDP, 30k env steps": "mvdeepmdp_gpoe_realistic_ch4_30k",
}
#: learner updates at which the budget table reads each run's rolling training success
BUDGET_UPDATES = (1000, 2000, 4000, 6000)


def load_histories(results_root: str | Path, experiment: str) -> dict[str, list[dict[str, float]]]:
    """``{seed folder: [{env_steps, updates, success}, ...]}`` from each run's ``history.csv`` (the learning curve
    `run_experiment.py` keeps), rows without a rolling success left out."""
    out = {}
    for path in sorted((Path(results_root) / experiment).glob("seed*/history.csv")):
        with path.open(newline="") as f:
            rows = [{"env_steps": float(r["env_steps"]), "updates": float(r["updates"]),
                     "success": float(r["train/success_rate"]),
                     # runs before 2026-12-20 did not record their own CPU time
                     "cpu_s": float(r["cpu_time_s"]) if r.get("cpu_time_s") not in (None, "") else None}
                    for r in csv.DictReader(f) if r.get("train/success_rate") not in (None, "")]
        if rows:
            out[path.parent.name] = rows
    return out


def success_at_updates(history: Sequence[Mapping[str, float]], updates: float) -> tuple[float, float] | None:
    """(rolling training success, env steps) at the first log row with at least `updates` learner updates."""
    return next(((r["success"], r["env_steps"]) for r in history if r["updates"] >= updates), None)


def _budget_section(histories: Mapping[str, Mapping[str, list[dict]]]) -> list[str]:
    lines = ["## Training budget: rolling training success against learner updates", "",
             "Each run's rolling success (last 50 episodes, training env) at the first log row with at least that "
             "many learner updates, with the env steps it had collected by then; then where it ended. Methods "
             "that learn per update alike but update at different rates separate here. CPU: the run's own CPU "
             "time (learner and actor, `cpu_time_s`), which unlike its wall time does not grow with the runs "
             "beside it; an idle 2-core machine runs it in at most about that long (runs before 2026-12-20 lack it).",
             "",
             "| Run | seed | " + " | ".join(f"{u} updates" for u in BUDGET_UPDATES) +
             " | end: env steps, updates, success, CPU |",
             "|---" * (len(BUDGET_UPDATES) + 3) + "|"]
    for label, by_seed in histories.items():
        for seed, history in by_seed.items():
            cells = [(f"{100 * v[0]:.0f} % ({v[1] / 1000:.1f}k)" if (v := success_at_updates(history, u)) else "-")
                     for u in BUDGET_UPDATES]
            end = history[-1]
            cpu = f", {end['cpu_s'] / 60:.0f} min" if end.get("cpu_s") is not None else ""
            lines.append(f"| {label} | {seed} | " + " | ".join(cells) +
                         f" | {end['env_steps'] / 1000:.1f}k, {end['updates']:.0f}, {100 * end['success']:.0f} %{cpu} |")
    if not histories:
        lines.append("| (no run has a history.csv yet) |" + " |" * (len(BUDGET_UPDATES) + 2))
    return lines + [""]


PROBES = {"perception_probe": "end to end (a fresh CNN trained on the offset)",
          "perception_probe_frozen": "a head on frozen camera encoders (trained runs and an untrained copy)"}


def _probe_section(results_root: str | Path) -> list[str]:
    """The supervised perception probes (`make results-perception-probe[-frozen]`) beside the budget: what a camera
    CNN reads of the hidden offset at each update count, trained on it directly or frozen."""
    lines = ["## Perception probe: the hidden offset read from the cameras, supervised", ""]
    found = [name for name in PROBES if (Path(results_root) / name / "probe.csv").exists()]
    if not found:
        return lines + ["Not run yet (`make results-perception-probe`).", ""]
    floor = json.loads((Path(results_root) / found[0] / "summary.json").read_text())["pose_floor"]
    lines += ["Held-out RMSE of the tool's offset from the *real* board (x, y per axis in mm / yaw in deg) after that "
              "many supervised updates (Adam 3e-4, batch 128) on training-env frames. Pose floor: the hidden "
              f"error's std ({floor['rmse_x_mm']:.2f} mm / {floor['rmse_yaw_deg']:.2f} deg), all that the pose "
              "alone allows.", ""]
    for name in found:
        with (Path(results_root) / name / "probe.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
        updates = sorted({int(r["updates"]) for r in rows})
        lines += [f"`results/{name}/`: {PROBES[name]}.", "",
                  "| Inputs | " + " | ".join(f"{u} updates" for u in updates) + " |", "|---" * (len(updates) + 1) + "|"]
        for variant in dict.fromkeys(r["variant"] for r in rows):
            by_updates = {int(r["updates"]): r for r in rows if r["variant"] == variant}
            lines.append(f"| {variant} | " + " | ".join(
                f"{xy_rmse(r):.2f} / "
                f"{float(r['rmse_yaw_deg']):.2f}" if (r := by_updates.get(u)) else "-" for u in updates) + " |")
        lines += ["", f"![{name}](../{name}/curve.png)", ""]
    return lines


#: results folder of `make results-posterior-snr` -> the frames it read
SNR_FRAMES = {"posterior_snr": "`realistic` training-env frames", "posterior_snr_thesis": "`thesis` training-env frames"}


def _posterior_snr_section(results_root: str | Path) -> list[str]:
    """`make results-posterior-snr`: per MVDeepMDP run and modality, how far the posterior mean moves over the
    frames against the posterior std that a sample of z_joint adds."""
    lines = ["## Posterior signal-to-noise of MVDeepMDP's encoders", ""]
    found = [name for name in SNR_FRAMES if (Path(results_root) / name / "posterior_snr.csv").exists()]
    if not found:
        return lines + ["Not run yet (`make results-posterior-snr`).", ""]
    lines += ["Per modality: spread = the mean over latent dimensions of the std of the posterior mean over the "
              "frames; std = the mean posterior std; SNR = spread / std. SAC reads a sample of the fused latent, so a "
              "modality with SNR << 1 reaches it as noise; a spread near 0 is a posterior that ignores its input.", ""]
    for name in found:
        with (Path(results_root) / name / "posterior_snr.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
        modalities = list(dict.fromkeys(r["modality"] for r in rows))
        lines += [f"`results/{name}/`: {SNR_FRAMES[name]}. Cells: spread / std (SNR).", "",
                  "| run | " + " | ".join(modalities) + " |", "|---" * (len(modalities) + 1) + "|"]
        for run in dict.fromkeys(r["run"] for r in rows):
            cells = {r["modality"]: r for r in rows if r["run"] == run}
            lines.append(f"| {run} | " + " | ".join(
                f"{float(c['mean_spread']):.4f} / {float(c['posterior_std']):.2f} ({float(c['snr']):.3f})"
                if (c := cells.get(m)) else "-" for m in modalities) + " |")
        lines.append("")
    return lines


def _occlusion_section(results_root: str | Path) -> list[str]:
    """`make results-occlusion` beside the probes: what a trained run's success rests on, sensor by sensor."""
    from peginsert.pipelines.occlusion import occlusion_markdown

    path = Path(results_root) / "occlusion" / "eval.csv"
    if not path.exists():
        return ["## Sensor occlusion", "", "Not run yet (`make results-occlusion`).", ""]
    return [occlusion_markdown(load_rows(path), heading="##"), "", "![occlusion](../occlusion/occlusion.png)", ""]


def load_separation(results_root: str | Path, experiment: str) -> dict[str, float]:
    """``{seed folder: part silhouette of its latents}`` (``latents/separation.csv``, scripts/dump_latents.py)."""

    out = {}
    for path in sorted((Path(results_root) / experiment).glob("seed*/latents/separation.csv")):
        with path.open(newline="") as f:
            out[path.parent.parent.name] = float(next(csv.DictReader(f))["silhouette"])
    return out


def _action_sensitivity_section(results_root: str | Path) -> list[str]:
    """`make results-action-sensitivity`: which sensors a trained run's action reads, working policy or not."""
    from peginsert.pipelines.action_sensitivity import load_sensitivity_rows, sensitivity_markdown

    path = Path(results_root) / "action_sensitivity" / "sensitivity.csv"
    if not path.exists():
        return ["## Action sensitivity", "", "Not run yet (`make results-action-sensitivity`).", ""]
    return [sensitivity_markdown(load_sensitivity_rows(path), heading="##"), ""]


def _latents_section(separation: Mapping[str, Mapping[str, float]], figure: Path | None) -> list[str]:
    """Fig. 4.6 as a number: part silhouette of each method's latents, and the thesis' reading checked on it."""
    lines = ["## Latents per part (Fig. 4.6)", "",
             "Silhouette of the part labels on each run's latents (parts 1-7, TC1, 2 episodes each; "
             "pipelines/latents.py): high = one cluster per part. The thesis reads gPoE's single unseparated "
             "cloud as shared, task-relevant features, i.e. expects MVDeepMDP's score to be the lowest.", ""]
    if not separation:
        return lines + ["No run has its latents yet (`latents` scenario of `make results-ch4-<method>`).", ""]
    lines += ["| Method | seeds | silhouette mean [min-max] |", "|---|---|---|"]
    means = {m: float(np.mean(list(v.values()))) for m, v in separation.items()}
    lines += [f"| {m} | {len(v)} | {_spread(list(v.values()), 1.0, '.2f')} |" for m, v in separation.items()]
    if REFERENCE in means and len(means) > 1:
        lowest = min(means, key=means.get)
        lines += ["", f"Lowest mean silhouette: {lowest} ({means[lowest]:.2f}); the thesis' reading "
                  + ("holds." if lowest == REFERENCE else f"does not hold (MVDeepMDP {means[REFERENCE]:.2f}).")]
    if figure is not None and figure.exists():
        lines += ["", f"![t-SNE]({figure.parent.name}/{figure.name})"]
    return lines + [""]


def write_report(results_root: str | Path, out_dir: str | Path, *, reps: int = 2000, seed: int = 0,
                 experiments: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Build ``out_dir/report.md`` (+ summary.json, table.md for the README, plots) from whatever `results_root`
    holds; returns the summary."""
    experiments = dict(EXPERIMENTS if experiments is None else experiments)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = {m: load_method_runs(results_root, e) for m, e in experiments.items()}
    present = {m: r for m, r in runs.items() if r}
    summary: dict[str, Any] = {"experiments": experiments, "reps": int(reps), "seed": int(seed), "scenarios": {},
                               "seeds": {m: sorted(r) for m, r in present.items()}}
    lines = ["# Chapter 4: transfer of every method, `realistic` cell, trained on part1 / pcb1", "",
             "Made by `make results-chapter4` from `results/<experiment>/seed*/` (each run trained and evaluated by "
             "`make results-ch4-<method>`). Cells: our mean [min-max] over seeds; beside each, the thesis' value.", "",
             "| Method | results folder | seeds | status |", "|---|---|---|---|"]
    for m, e in experiments.items():
        n = len(runs[m])
        status = ("missing: run `make results-ch4-" + m.lower() + "`" if n == 0 else
                  f"{n} of {MIN_SEEDS} seeds" if n < MIN_SEEDS else "complete")
        lines.append(f"| {m} | `results/{e}` | {n} | {status} |")
    probe_runs = {label: r for label, e in {**FUSION_VARIANTS, **BUDGET_RUNS}.items()
                  if label not in experiments and (r := load_method_runs(results_root, e))}

    def test_cases(heading: Callable[[str], str]) -> list[str]:
        return (_test_case_section(present, heading=heading(TEST_CASE_TITLE))
                + _test_case_section(probe_runs, heading=heading(PROBE_TEST_CASE_TITLE), intro=PROBE_TEST_CASE_INTRO,
                                     first_column="Probe"))

    lines += [""] + test_cases(lambda title: f"## {title}")
    readme_lines = test_cases(lambda title: f"**{title}** (`results/chapter4/report.md`)")

    for name in SCENARIOS:
        rows = {m: [row for _, row in _labelled(r, m, (name,))] for m, r in present.items()}
        rows = {m: v for m, v in rows.items() if v}
        spec = SCENARIOS[name]
        lines += [f"## {spec.title}: {spec.thesis_table}", ""]
        if not rows:
            lines += ["No run has this scenario yet.", ""]
            continue
        trials = sorted({int(r["trials"]) for v in rows.values() for r in v})
        elsewhere = {label: v for label, e in TRAINED_ELSEWHERE.get(name, {}).items()
                     if (v := [row for _, row in _labelled(load_method_runs(results_root, e), label, (name,))])}
        lines += [f"Test case 1, {', '.join(map(str, trials))} trials per object and seed (thesis: 100)."
                  + ("".join(f" {label}: `results/{TRAINED_ELSEWHERE[name][label]}`." for label in elsewhere)), "",
                  scenario_table(name, {**rows, **elsewhere}, "success_rate"), "",
                  scenario_table(name, {**rows, **elsewhere}, "mean_time_s"), ""]
        _bars(name, rows, out_dir / f"{name}_bars.png")
        scores, agg = _aggregate([p for m, r in present.items() for p in _labelled(r, m, (name,))], reps, seed)
        plot_aggregates(scores, agg, out_dir, prefix=f"{name}_")
        summary["scenarios"][name] = agg
        lines += ["rliable over seeds x objects:", "", markdown_table(agg), "",
                  f"![bars]({name}_bars.png) ![intervals]({name}_intervals.png) ![profiles]({name}_profiles.png)", ""]

    pooled = [p for m, r in present.items() for p in _labelled(r, m, TRANSFER_SCENARIOS)]
    ranking = []
    if pooled:
        scores, agg = _aggregate(pooled, reps, seed)
        per_seed = aggregate(per_run_means(scores), reps=reps, seed=seed)  # the verdicts need no P(X > Y)
        verdicts = ranking_verdicts(agg["methods"])
        seed_verdicts = {v["claim"]: v for v in ranking_verdicts(per_seed, key="mean")}
        for v in verdicts:
            at_seed = seed_verdicts[v["claim"]]
            v["seed_level"] = {k: at_seed[k] for k in ("mean_a", "mean_b", "verdict")}
        summary["transfer"], summary["ranking"] = agg, verdicts
        summary["transfer_seed_level"] = per_seed
        ranking += [markdown_table(agg), "", SEED_LEVEL_INTRO, "",
                    "| Thesis claim | IQM first [%] (95 % CI) | IQM second [%] (95 % CI) | verdict "
                    "| seed-level mean first [%] (95 % CI) | seed-level mean second [%] (95 % CI) | seed-level verdict |",
                    "|---|---|---|---|---|---|---|"]
        ranking += [f"| {v['claim']} | " + " | ".join(_percent_ci(x) for x in (v["iqm_a"], v["iqm_b"]))
                    + f" | {v['verdict']} | "
                    + " | ".join(_percent_ci(x) for x in (v["seed_level"]["mean_a"], v["seed_level"]["mean_b"]))
                    + f" | {v['seed_level']['verdict']} |" for v in verdicts]
        if not verdicts:
            ranking.append("| (no claim has both of its methods yet) | | | | | | |")
        ranking.append("")
    else:
        ranking += ["No run has both transfer scenarios yet.", ""]
    lines += [f"## {RANKING_TITLE}", ""] + ranking
    # the README's chapter-4 block (scripts/readme_tables.py includes a results folder's table.md)
    readme_lines += [f"**{RANKING_TITLE}** (`results/chapter4/report.md`)", ""] + ranking
    (out_dir / "table.md").write_text("\n".join(readme_lines).rstrip("\n") + "\n")
    histories = {label: h for label, e in {**experiments, **FUSION_VARIANTS, **BUDGET_RUNS}.items()
                 if (h := load_histories(results_root, e))}
    summary["budget"] = {label: {seed: {str(u): success_at_updates(h, u) for u in BUDGET_UPDATES}
                                 for seed, h in by_seed.items()} for label, by_seed in histories.items()}
    lines += _budget_section(histories) + _probe_section(results_root) + _posterior_snr_section(results_root) \
        + _occlusion_section(results_root) + _action_sensitivity_section(results_root)
    adaptation = {m: a for m, e in {**experiments, **FUSION_VARIANTS, **BUDGET_RUNS}.items()
                  if (a := load_adaptation(results_root, e))}
    summary["adaptation"] = adaptation
    lines += _adaptation_section(adaptation, out_dir)
    separation = {m: v for m, e in experiments.items() if (v := load_separation(results_root, e))}
    summary["latent_separation"] = separation
    lines += _latents_section(separation, out_dir / "fig4_6" / "tsne.png")
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "report.md").write_text("\n".join(lines))
    return summary
