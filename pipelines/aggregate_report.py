"""The rliable aggregate of several experiments' evaluation rows: summary.json, table.md and two plots.

``write_report(results_root, experiments, out_dir, reference=...)`` reads every ``results/<experiment>/``
(``readme_tables.experiment_rows``: one run per seed folder, or per ``run`` value), pools their methods and writes

* ``summary.json``: per method runs, conditions, IQM and mean success with 95 % stratified-bootstrap CIs, and
  ``P(reference > method)`` with its CI (``rliable_stats``);
* ``table.md``: the same as a markdown table (the README includes it through a results block);
* ``intervals.png`` (IQM and mean with CIs) and ``profiles.png`` (performance profiles).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from peginsert.pipelines.eval_report import save_figure
from peginsert.pipelines.evaluation import display_name
from peginsert.pipelines.readme_tables import METHOD_LABELS, experiment_rows
from peginsert.pipelines.rliable_stats import aggregate, improvement, performance_profiles, score_matrices

__all__ = ["markdown_table", "plot_aggregates", "write_report"]

TAUS = np.linspace(0.0, 1.0, 41)


def _label(method: str) -> str:
    return METHOD_LABELS.get(method, display_name(method))


def _pct(triple: Sequence[float]) -> str:
    point, lo, hi = (100.0 * v for v in triple)
    return f"{point:.0f} [{lo:.0f}, {hi:.0f}]"


def markdown_table(summary: dict) -> str:
    """Markdown of a ``summary.json`` dict: one row per method, best IQM first."""
    ref = summary["reference"]
    methods = sorted(summary["methods"], key=lambda m: -summary["methods"][m]["iqm"][0])
    lines = [f"| Method | runs | IQM success [%] (95 % CI) | Mean success [%] (95 % CI) | P({_label(ref)} > method) |",
             "|---|---|---|---|---|"]
    for m in methods:
        e = summary["methods"][m]
        p = summary["improvement"].get(m)
        p_text = "-" if p is None else f"{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]"
        lines.append(f"| {_label(m)} | {e['runs']} | {_pct(e['iqm'])} | {_pct(e['mean'])} | {p_text} |")
    conds = summary["conditions"]
    lines += ["", f"{len(conds)} conditions ({', '.join(sorted({f'{c[0]}/{c[1]}' for c in conds}))}, test cases "
              f"{', '.join(str(c[2]) for c in conds)}); stratified bootstrap over runs within each condition, "
              f"{summary['reps']} replications. One run gives a zero-width interval (no seed variability measured)."]
    return "\n".join(lines)


def plot_aggregates(scores: dict, summary: dict, out_dir: Path, prefix: str = "") -> None:
    """`<prefix>intervals.png` (IQM and mean with CIs, best first) and `<prefix>profiles.png` (performance
    profiles) of `scores` ({method: [runs, conditions]}) and their `summary` (as `write_report` builds it)."""
    import matplotlib.pyplot as plt

    methods = sorted(scores, key=lambda m: -summary["methods"][m]["iqm"][0])
    fig, axes = plt.subplots(1, 2, figsize=(9, 0.5 * len(methods) + 1.5), sharey=True)
    for ax, name in zip(axes, ("iqm", "mean"), strict=True):
        for y, m in enumerate(methods):
            point, lo, hi = summary["methods"][m][name]
            ax.plot([100 * lo, 100 * hi], [y, y], lw=6, alpha=0.5)
            ax.plot(100 * point, y, "k|", ms=14)
        ax.set_xlim(-2, 102)
        ax.set_xlabel(f"{name.upper() if name == 'iqm' else 'Mean'} success [%]")
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(methods)), [_label(m) for m in methods])
    axes[0].invert_yaxis()  # best first, at the top
    save_figure(fig, out_dir / f"{prefix}intervals.png")

    profiles, cis = performance_profiles(scores, TAUS, reps=summary["reps"], seed=summary["seed"])
    fig, ax = plt.subplots(figsize=(6, 4))
    for m in methods:
        line, = ax.plot(100 * TAUS, profiles[m], label=_label(m))
        ax.fill_between(100 * TAUS, cis[m][0], cis[m][1], color=line.get_color(), alpha=0.15)
    ax.set_xlabel(r"Success rate $\tau$ [%]")
    ax.set_ylabel(r"Fraction of run x condition scores $> \tau$")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save_figure(fig, out_dir / f"{prefix}profiles.png")


def write_report(results_root: str | Path, experiments: Sequence[str], out_dir: str | Path, *, reference: str,
                 reps: int = 2000, seed: int = 0) -> dict:
    """Aggregate ``experiments`` (folders of ``results_root``) into ``out_dir``; returns the summary dict."""
    rows, owner = [], {}
    for name in experiments:
        for run, row in experiment_rows(Path(results_root) / name):
            if owner.setdefault(row["method"], name) != name:
                raise ValueError(f"method {row['method']!r} appears in both {owner[row['method']]!r} and {name!r}: "
                                 "aggregate one preset at a time")
            rows.append((run, row))
    scores, conditions = score_matrices(rows)
    if reference not in scores:
        raise KeyError(f"reference method {reference!r} is not in {sorted(scores)}")
    summary = {"experiments": list(experiments), "reference": reference, "reps": int(reps), "seed": int(seed),
               "conditions": [list(c) for c in conditions],
               "methods": aggregate(scores, reps=reps, seed=seed),
               "improvement": improvement(scores, reference, reps=reps, seed=seed)}
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "table.md").write_text(markdown_table(summary) + "\n")
    plot_aggregates(scores, summary, out_dir)
    return summary
