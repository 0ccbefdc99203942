"""Training diagnostics over env steps from a run's history (history.json / results' history.csv):
e.g. MVDeepMDP's per-modality encoder stds (`loss/std_<modality>`) and gPoE weights (`loss/weight_<modality>`)."""

from __future__ import annotations

import csv
import fnmatch
import json
from collections.abc import Mapping, Sequence
from pathlib import Path


def load_history(path: str | Path) -> list[dict[str, float]]:
    """Rows of a history.json or history.csv (empty CSV fields, logged later in training, are dropped)."""
    path = Path(path)
    if path.suffix == ".json":
        return json.loads(path.read_text())
    with path.open(newline="") as f:
        return [{k: float(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(f)]


def matching_columns(rows: Sequence[Mapping], patterns: Sequence[str]) -> list[str]:
    """Columns matching any glob in `patterns`; a pattern that matches nothing is an error naming the columns."""
    columns = sorted({k for row in rows for k in row})
    chosen = []
    for pattern in patterns:
        hits = [c for c in columns if fnmatch.fnmatchcase(c, pattern)]
        if not hits:
            raise ValueError(f"no history column matches {pattern!r}; columns: {columns}")
        chosen += [c for c in hits if c not in chosen]
    return chosen


def plot_history(rows: Sequence[Mapping], panels: Mapping[str, Sequence[str]], path: str | Path,
                 title: str = "") -> dict[str, list[str]]:
    """One panel per entry of `panels` (panel title -> column globs), each column against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from peginsert.pipelines.eval_report import save_figure

    chosen = {name: matching_columns(rows, patterns) for name, patterns in panels.items()}
    fig, axes = plt.subplots(1, len(chosen), figsize=(5 * len(chosen), 3.4), squeeze=False)
    for ax, (name, columns) in zip(axes[0], chosen.items()):
        for column in columns:
            points = [(row["env_steps"], row[column]) for row in rows if column in row]
            ax.plot(*zip(*points), label=column.split("/")[-1])
        ax.set(title=name, xlabel="env steps")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    save_figure(fig, path)
    return chosen
