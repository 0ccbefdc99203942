"""Figures of evaluation rows (thesis Fig. 3.13): success rate and mean time per test case, one bar per method."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = ["plot_test_cases"]


def plot_test_cases(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """PNG with, per (part, board) column, success rate [%] on top and mean time [s] below, grouped bars
    per test case with one bar per method (missing / NaN times are left empty)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from peginsert.pipelines.evaluation import _groups, display_name

    groups = _groups(rows)
    if not groups:
        raise ValueError("no rows to plot")
    fig, axes = plt.subplots(2, len(groups), figsize=(9.0 * len(groups), 6.5), squeeze=False,
                             sharex="col")
    for col, ((part, board), (methods, cases, cells)) in enumerate(groups.items()):
        width = 0.8 / len(methods)
        for m, method in enumerate(methods):
            xs = [i + (m - (len(methods) - 1) / 2) * width for i in range(len(cases))]
            rates, times = [], []
            for tc in cases:
                row = cells.get((method, tc))
                rates.append(math.nan if row is None else 100.0 * float(row["success_rate"]))
                times.append(math.nan if row is None else float(row["mean_time_s"]))
            label = display_name(method)
            axes[0, col].bar(xs, [0.0 if math.isnan(r) else r for r in rates], width, label=label)
            axes[1, col].bar(xs, [0.0 if math.isnan(t) else t for t in times], width, label=label)
        style_test_case_axes(axes[:, col], f"{part} / {board}", cases, legend_columns=min(4, len(methods)))
    return save_figure(fig, path)


def style_test_case_axes(column, title: str, cases, legend_columns: int) -> None:
    """Labels of one (success rate, mean time) column of a Fig. 3.13 style plot."""
    column[0].set_title(title)
    column[0].set_ylabel("Success rate [%]")
    column[0].set_ylim(0, 105)
    column[1].set_ylabel("Mean time [s]")
    column[1].set_xticks(range(len(cases)), [f"Test case {tc}" for tc in cases], rotation=30)
    for ax in column:
        ax.grid(axis="y", alpha=0.3)
    column[0].legend(fontsize="small", ncols=legend_columns)


def save_figure(fig, path) -> Path:
    """Write `fig` as a PNG (parent folders created) and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
