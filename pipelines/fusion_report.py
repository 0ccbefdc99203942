"""Sweep report of MVDeepMDP variants, thesis Fig. 4.5 / 4.7 / 4.8 style.

Runs are grouped by one config choice (`group_by`: ``fusion`` (Fig. 4.5), ``ablation`` (Fig. 4.7),
``state_processing`` (Fig. 4.8) or ``pipeline``), read from each run's ``.hydra/config.yaml`` (or
the config stored in ``checkpoints/last.pt``). Top: training success-rate curves per group (mean over
seeds, min-max band; ``history.json``), optionally truncated at ``max_env_steps`` (the thesis truncates
at 20000 / 10000 env steps). Tables: success per test case on the training part (``<run>/eval.csv``)
and per part of a transfer scenario. Bottom: zero-shot success per part of the transfer scenario (the
``<run>/transfer/<scenario>/eval.csv`` files written by scripts/transfer_eval.py; default the
second test scenario, transferability), mean over seeds with min-max error bars. Below each table, rliable's IQM
and mean with 95 % stratified-bootstrap CIs over seeds x conditions (test cases, or parts) and the probability
that the reference group (default the first: the full model, gPoE / none / independent) improves on each other
group (:mod:`peginsert.pipelines.rliable_stats`); beside them the same mean and probability at seed level (one
score per seed, whole seeds resampled: the honest width for a few seeds whose conditions move together). Committed results folders
(``results/<experiment>/seed*/``: ``config.yaml``, ``history.csv``) read like run directories.

    python scripts/fusion_report.py multirun/train/2026-12-14_06-00-00 --group-by fusion --out outputs/fig4_5
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from peginsert.envs.catalogue import catalogue_order
from peginsert.pipelines.evaluation import load_rows
from peginsert.pipelines.report import (
    SUCCESS_KEY,
    config_path,
    first_reaching,
    load_run,
    plot_learning_curves,
)
from peginsert.pipelines.rliable_stats import aggregate_with_improvement, score_matrices, seed_level

__all__ = ["GROUP_KEYS", "group_intervals", "group_runs", "interval_markdown", "plot_transfer_success", "run_config",
           "run_label", "success_table", "summary_markdown", "write_fusion_report"]

GROUP_KEYS = ("fusion", "ablation", "state_processing", "pipeline")


def run_config(run_dir: str | Path) -> dict:
    """The run's config as plain containers ({} when neither hydra's nor the checkpoint's is there)."""
    run_dir = Path(run_dir)
    cfg_path = config_path(run_dir)
    if cfg_path is not None:
        import yaml

        return yaml.safe_load(cfg_path.read_text()) or {}
    ckpt = run_dir / "checkpoints" / "last.pt"
    if ckpt.exists():
        import torch

        return dict(torch.load(ckpt, map_location="cpu", weights_only=True).get("config") or {})
    return {}


def run_label(run_dir: str | Path, group_by: str = "fusion") -> str:
    if group_by not in GROUP_KEYS:
        raise ValueError(f"group_by must be one of {GROUP_KEYS}, got {group_by!r}")
    node = run_config(run_dir).get(group_by) or {}
    return str(node.get("name") or Path(run_dir).name) if isinstance(node, Mapping) else str(node)


def group_runs(run_dirs: Sequence[str | Path], group_by: str = "fusion",
               scenario: str = "transferability") -> dict[str, list[dict]]:
    """{label: [run (pipelines.report.load_run: "rows" are its own test cases) + "transfer_rows"]},
    labels in first-seen order."""
    groups: dict[str, list[dict]] = {}
    for d in run_dirs:
        run = load_run(d)
        csv = Path(d) / "transfer" / scenario / "eval.csv"
        run["transfer_rows"] = load_rows(csv) if csv.exists() else []
        groups.setdefault(run_label(d, group_by), []).append(run)
    return groups


def success_table(groups: Mapping[str, Sequence[Mapping]], rows_key: str = "transfer_rows",
                  column: str = "part") -> tuple[list[str], dict[str, dict[str, list[float]]]]:
    """(columns, {label: {column value: success rates of the seeds}}) from each run's ``rows_key``
    rows, e.g. parts of the transfer rows or test cases (``column="test_case"``) of the eval rows."""
    columns: list[str] = []
    table: dict[str, dict[str, list[float]]] = {}
    for label, runs in groups.items():
        for run in runs:
            for row in run[rows_key]:
                key = str(row[column])
                if key not in columns:
                    columns.append(key)
                table.setdefault(label, {}).setdefault(key, []).append(float(row["success_rate"]))
    columns.sort(key=catalogue_order)
    return columns, table


def _markdown_rates(group_by: str, columns: Sequence[str], table: Mapping[str, Mapping[str, Sequence[float]]],
                    header: Sequence[str]) -> list[str]:
    """Rows ``| label | mean (min-max) per column | mean |`` in percent."""
    lines = [f"| {group_by} | " + " | ".join(header) + " | mean |", "|---" * (len(columns) + 2) + "|"]
    for label, cells in table.items():
        vals = [np.asarray(cells.get(c, []), dtype=float) * 100 for c in columns]
        text = [f"{v.mean():.0f} ({v.min():.0f}-{v.max():.0f})" if v.size else "-" for v in vals]
        means = [v.mean() for v in vals if v.size]
        lines.append(f"| {label} | " + " | ".join(text) + f" | {np.mean(means):.1f} |")
    return lines


def group_intervals(groups: Mapping[str, Sequence[Mapping]], rows_key: str, reference: str, *, reps: int = 2000,
                    seed: int = 0, per_seed: bool = False) -> tuple[dict, dict]:
    """``(aggregate, improvement)`` of :mod:`rliable_stats` over each group's runs x conditions of ``rows_key``
    (a group is a method, a run one replicate), or with `per_seed` of its :func:`rliable_stats.seed_level` (one
    score per run); runs without such rows are left out. Raises ValueError when the runs left do not share one
    condition set."""
    pairs = [(f"{i:03d}", {**row, "method": label}) for label, runs in groups.items()
             for i, run in enumerate(runs) for row in run[rows_key]]
    if not pairs:
        return {}, {}
    estimate = seed_level if per_seed else aggregate_with_improvement
    return estimate(score_matrices(pairs)[0], reference, reps=reps, seed=seed)


def _ci(triple: Sequence[float]) -> str:
    point, lo, hi = (100 * float(v) for v in triple)
    return f"{point:.1f} [{lo:.1f}, {hi:.1f}]"


def interval_markdown(group_by: str, agg: Mapping, imp: Mapping, reference: str,
                      seed_agg: Mapping, seed_imp: Mapping) -> list[str]:
    """Rows ``| label | runs | conditions | IQM [CI] | mean [CI] | P(reference > label) [CI] | seed-level mean [CI]
    | seed-level P [CI] |`` in percent (`seed_agg`, `seed_imp`: :func:`group_intervals` with ``per_seed``)."""
    lines = [f"| {group_by} | runs | conditions | IQM [%] [95 % CI] | mean [%] [95 % CI] | "
             f"P({reference} > {group_by}) [%] [95 % CI] | seed-level mean [%] [95 % CI] | "
             f"seed-level P({reference} > {group_by}) [%] [95 % CI] |", "|---" * 8 + "|"]
    for label, entry in agg.items():
        lines.append(f"| {label} | {entry['runs']} | {entry['conditions']} | {_ci(entry['iqm'])} | "
                     f"{_ci(entry['mean'])} | {_ci(imp[label]) if label in imp else '-'} | "
                     f"{_ci(seed_agg[label]['mean'])} | {_ci(seed_imp[label]) if label in seed_imp else '-'} |")
    return lines


def _try_intervals(groups, rows_key: str, reference: str) -> tuple[dict, dict, dict, dict] | str:
    """:func:`group_intervals` over seeds x conditions, then per seed, or why there are none (runs evaluated on
    different conditions pool nothing)."""
    try:
        return (*group_intervals(groups, rows_key, reference),
                *group_intervals(groups, rows_key, reference, per_seed=True))
    except ValueError as e:
        return str(e)


def _interval_section(intervals: tuple[dict, dict, dict, dict] | str, group_by: str, reference: str, what: str
                      ) -> list[str]:
    """The report's interval table from :func:`_try_intervals`' result."""
    if isinstance(intervals, str):
        return ["", f"(no intervals over {what}: {intervals})"]
    agg, imp, seed_agg, seed_imp = intervals
    if not agg:
        return []
    return ["", f"rliable over seeds x {what}: IQM and mean with 95 % stratified-bootstrap CIs, probability of "
                f"improvement of {reference} (a group with one seed has a zero-width CI: its spread is unknown). "
                f"Seed level: one score per seed (its mean over the {what}), whole seeds resampled; with 3 seeds "
                "the interval is the range of the seed means. The stratified one resamples seeds per condition and "
                "is too narrow when a seed's conditions move together.",
            "", *interval_markdown(group_by, agg, imp, reference, seed_agg, seed_imp)]


def _mean_range(values: Sequence[float], fmt: str = ".0f") -> str:
    """``mean (min-max)``, or the value alone for one run; ``-`` for none."""
    v = np.asarray([x for x in values if np.isfinite(x)], dtype=float)
    if not v.size:
        return "-"
    return format(v.mean(), fmt) if v.size == 1 else f"{v.mean():{fmt}} ({v.min():{fmt}}-{v.max():{fmt}})"


def summary_markdown(groups: Mapping[str, Sequence[Mapping]], group_by: str, histories: Mapping[str, Sequence],
                     scenario: str = "transferability", transfer_iqm: Mapping[str, Sequence[float]] | None = None
                     ) -> list[str]:
    """One row per group, one number per run folded into ``mean (min-max)`` over its runs (seeds): TC1 and the
    mean over test cases on the training part, the mean over the parts of ``scenario``, and the rolling training
    success at the last logged step of ``histories`` (the curves' window); with `transfer_iqm` ({label: [point,
    low, high]} in [0, 1]) a last column with rliable's IQM over the parts and its 95 % CI. For the README."""

    def rate(rows, column, value=None):
        vals = [float(r["success_rate"]) for r in rows if value is None or str(r[column]) == value]
        return 100 * float(np.mean(vals)) if vals else float("nan")

    iqm_head = f" {scenario} IQM [%] [95 % CI] |" if transfer_iqm is not None else ""
    lines = [f"| {group_by} | seeds | TC1 [%] | TC1 per seed | TC1-7 mean [%] | {scenario} mean [%] | "
             f"rolling training success at the end |{iqm_head}", "|---" * (7 + bool(iqm_head)) + "|"]
    for label, runs in groups.items():
        tc1 = [rate(run["rows"], "test_case", "1") for run in runs]
        final = [h[-1].get(SUCCESS_KEY, float("nan")) if h else float("nan") for h in histories[label]]
        lines.append(f"| {label} | {len(runs)} | {_mean_range(tc1)} | "
                     + ", ".join("-" if not np.isfinite(v) else f"{v:.0f}" for v in tc1)
                     + f" | {_mean_range([rate(run['rows'], 'test_case') for run in runs], '.1f')}"
                     f" | {_mean_range([rate(run['transfer_rows'], 'part') for run in runs], '.1f')}"
                     f" | {_mean_range(final, '.2f')} |"
                     + (f" {_ci(transfer_iqm[label]) if label in transfer_iqm else '-'} |" if iqm_head else ""))
    return lines


def plot_transfer_success(parts: Sequence[str], table: Mapping[str, Mapping[str, Sequence[float]]],
                          path: str | Path) -> Path:
    """Grouped bars: x = part, one bar per group (mean over seeds) with min-max error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(table)
    width = 0.8 / max(len(labels), 1)
    x = np.arange(len(parts))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.2 * len(parts) + 2), 3.8))
    for i, label in enumerate(labels):
        vals = [np.asarray(table[label].get(p, [np.nan]), dtype=float) * 100 for p in parts]
        mean = np.array([np.nanmean(v) if np.isfinite(v).any() else np.nan for v in vals])
        lo = np.array([np.nanmin(v) if np.isfinite(v).any() else np.nan for v in vals])
        hi = np.array([np.nanmax(v) if np.isfinite(v).any() else np.nan for v in vals])
        ax.bar(x + (i - (len(labels) - 1) / 2) * width, mean, width, label=label,
               yerr=np.stack([mean - lo, hi - mean]), capsize=3)
    ax.set_xticks(x, parts)
    ax.set_ylabel("success rate [%]")
    ax.set_ylim(0, 105)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_fusion_report(run_dirs: Sequence[str | Path], out_dir: str | Path, *, group_by: str = "fusion",
                        scenario: str = "transferability", max_env_steps: int | None = None,
                        reference: str | None = None) -> Path:
    """report.md + learning_curves.png (+ transfer.png when transfer eval.csv files exist), and table.md: the
    one-row-per-group summary that the README includes (scripts/readme_tables.py). `reference`: the group whose
    probability of improvement over the others is reported (default: the first group)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    groups = group_runs(run_dirs, group_by, scenario)
    if not groups:
        raise ValueError("no runs to report")
    reference = next(iter(groups)) if reference is None else reference
    if reference not in groups:
        raise ValueError(f"reference group {reference!r} is not among the runs' groups {sorted(groups)}")
    histories = {label: [[r for r in run["history"] if max_env_steps is None or r["env_steps"] <= max_env_steps]
                         for run in runs] for label, runs in groups.items()}
    plot_learning_curves(histories, out_dir / "learning_curves.png")
    lines = [f"# MVDeepMDP sweep by {group_by}", "", "![learning curves](learning_curves.png)", "",
             f"| {group_by} | runs | env steps (mean) | first 90 % rolling success (env steps, per run) |",
             "|---|---|---|---|"]
    for label, runs in groups.items():
        # the history is rewritten at the end of every (resumed) run; summary.json only once evaluation is done
        steps = [int(run["history"][-1]["env_steps"] if run["history"] else run["summary"].get("env_steps", 0))
                 for run in runs]
        first = [first_reaching(run["history"]) for run in runs]
        lines.append(f"| {label} | {len(runs)} | {np.mean(steps):.0f} | "
                     + ", ".join(str(f["env_steps"]) if f else "-" for f in first) + " |")
    cases, in_domain = success_table(groups, "rows", "test_case")
    if cases:
        lines += ["", "## Test cases on the training part: success rate [%], mean over seeds (min-max)", ""]
        lines += _markdown_rates(group_by, cases, in_domain, [f"TC{c}" for c in cases])
        lines += _interval_section(_try_intervals(groups, "rows", reference), group_by, reference, "test cases")
    parts, table = success_table(groups, "transfer_rows", "part")
    transfer_intervals = _try_intervals(groups, "transfer_rows", reference)
    if parts:
        plot_transfer_success(parts, table, out_dir / "transfer.png")
        lines += ["", f"## Zero-shot {scenario}: success rate [%], mean over seeds (min-max)", ""]
        lines += _markdown_rates(group_by, parts, table, parts)
        lines += _interval_section(transfer_intervals, group_by, reference, f"{scenario} parts")
        lines += ["", "![transfer](transfer.png)"]
    else:
        lines += ["", f"(no `<run>/transfer/{scenario}/eval.csv` found: run scripts/transfer_eval.py first)"]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    steps = f", curves to {max_env_steps} env steps" if max_env_steps is not None else ""
    transfer_iqm = {} if isinstance(transfer_intervals, str) else {k: v["iqm"] for k, v in transfer_intervals[0].items()}
    summary = [f"**MVDeepMDP by {group_by}**: success rate [%] and rolling training success, mean (min-max) over "
               f"seeds{steps} (`{path.as_posix()}`)", "",
               *summary_markdown(groups, group_by, histories, scenario, transfer_iqm)]
    (out_dir / "table.md").write_text("\n".join(summary) + "\n")
    return path
