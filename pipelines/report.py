"""Run and sweep reports: learning curves (thesis Fig. 3.10 style) and test-case tables vs baselines.

A run directory holds `history.json` (logged rows: env_steps, wall_time_s, train/success_rate, ...),
`eval.csv` and `summary.json`; a committed results folder (`results/<experiment>/<run>/`, what
scripts/run_experiment.py keeps) holds `history.csv` and `config.yaml` instead, and reads the same; a sweep is a set of run directories grouped by a label (the pipeline
name by default). The learning curve of a group is the mean over seeds with a min-max band, on a
common env-step grid (each run's curve interpolated).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from peginsert.pipelines.evaluation import load_rows, markdown_table, plot_test_cases

SUCCESS_KEY = "train/success_rate"


def first_reaching(history: Sequence[Mapping], threshold: float = 0.9) -> dict | None:
    """Env steps and wall time at which the rolling training success rate first reaches `threshold`."""
    for row in history:
        if row.get(SUCCESS_KEY, 0.0) >= threshold:
            return {"env_steps": int(row["env_steps"]), "wall_time_s": float(row["wall_time_s"])}
    return None


def load_history(run_dir: str | Path) -> list[dict]:
    """The logged rows of a run directory (`history.json`) or of a results folder (`history.csv`)."""
    run_dir = Path(run_dir)
    if (run_dir / "history.json").exists():
        return json.loads((run_dir / "history.json").read_text())
    if not (run_dir / "history.csv").exists():
        return []
    with (run_dir / "history.csv").open(newline="") as f:
        return [{k: (int(float(v)) if k == "env_steps" else float(v)) for k, v in row.items() if v not in ("", None)}
                for row in csv.DictReader(f)]


def config_path(run_dir: str | Path) -> Path | None:
    """The resolved config of a run directory (`.hydra/config.yaml`) or of a results folder (`config.yaml`)."""
    for path in (Path(run_dir) / ".hydra" / "config.yaml", Path(run_dir) / "config.yaml"):
        if path.exists():
            return path
    return None


def load_run(run_dir: str | Path) -> dict:
    run_dir = Path(run_dir)
    history = load_history(run_dir)
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    cfg_path = config_path(run_dir)
    name = None
    if cfg_path is not None:
        import yaml

        name = (yaml.safe_load(cfg_path.read_text()).get("pipeline") or {}).get("name")
    rows = load_rows(run_dir / "eval.csv") if (run_dir / "eval.csv").exists() else []
    return {"dir": run_dir, "name": name or run_dir.name, "history": history, "summary": summary, "rows": rows}


def plot_learning_curves(groups: Mapping[str, Sequence[Sequence[Mapping]]], path: str | Path,
                         key: str = SUCCESS_KEY, grid_points: int = 200) -> Path:
    """One mean line and min-max band per group (e.g. state-only vs cameras), x = env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for label, histories in groups.items():
        curves = [(np.array([r["env_steps"] for r in h]), np.array([r.get(key, np.nan) for r in h]))
                  for h in histories if h]
        if not curves:
            continue
        end = min(x[-1] for x, _ in curves)
        grid = np.linspace(0, end, grid_points)
        ys = np.stack([np.interp(grid, x, y, left=0.0) for x, y in curves])
        line, = ax.plot(grid, ys.mean(0), lw=2, label=f"{label} ({len(curves)} seed{'s' * (len(curves) > 1)})")
        ax.fill_between(grid, ys.min(0), ys.max(0), color=line.get_color(), alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate (rolling, training episodes)")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def baseline_rows(baselines_dir: str | Path | None) -> list[dict]:
    if not baselines_dir or not Path(baselines_dir).exists():
        return []
    files = sorted(Path(baselines_dir).glob("*/eval.csv"))
    return load_rows(files) if files else []


def write_run_report(run_dir: str | Path, *, name: str, history: Sequence[Mapping], rows: Sequence[Mapping],
                     summary: Mapping, baselines_dir: str | Path | None = None) -> Path:
    """report.md (+ learning_curve.png, comparison.png) of one training run."""
    run_dir = Path(run_dir)
    lines = [f"# {name}", ""]
    lines.append(f"- env steps: {int(summary.get('env_steps', 0))}, updates: {int(summary.get('updates', 0))}, "
                 f"episodes: {int(summary.get('episodes', 0))}, wall time: {summary.get('wall_time_s', 0) / 60:.1f} min"
                 + (f" (own CPU time {summary['cpu_time_s'] / 60:.1f} min: the wall time grows with the load beside "
                    f"the run, this does not)" if "cpu_time_s" in summary else ""))
    reached = first_reaching(history)
    lines.append("- first reached 90 % rolling training success: " + (
        f"{reached['env_steps']} env steps, {reached['wall_time_s'] / 60:.1f} min" if reached else "not reached"))
    if history:
        plot_learning_curves({name: [history]}, run_dir / "learning_curve.png")
        lines += ["", "![learning curve](learning_curve.png)"]
    if rows:
        all_rows = list(rows) + baseline_rows(baselines_dir)
        lines += ["", "## Test cases", "", markdown_table(all_rows)]
        plot_test_cases(all_rows, run_dir / "comparison.png")
        lines += ["", "![comparison](comparison.png)"]
    path = run_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_sweep_report(run_dirs: Sequence[str | Path], out_dir: str | Path,
                       baselines_dir: str | Path | None = None) -> Path:
    """Learning curves grouped by pipeline name (Fig. 3.10) and the per-test-case comparison (Fig. 3.13)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    runs = [load_run(d) for d in run_dirs]
    groups: dict[str, list] = {}
    for run in runs:
        groups.setdefault(run["name"], []).append(run["history"])
    plot_learning_curves(groups, out_dir / "learning_curves.png")
    lines = ["# Sweep report", "", "![learning curves](learning_curves.png)", "", "| run | pipeline | env steps | "
             "wall time [min] | first 90 % (env steps / min) |", "|---|---|---|---|---|"]
    for run in runs:
        s, reached = run["summary"], first_reaching(run["history"])
        first = f"{reached['env_steps']} / {reached['wall_time_s'] / 60:.1f}" if reached else "-"
        lines.append(f"| {run['dir'].name} | {run['name']} | {int(s.get('env_steps', 0))} | "
                     f"{s.get('wall_time_s', 0) / 60:.1f} | {first} |")
    # One row label per run (seeds of one pipeline would otherwise share a method name).
    rows = [dict(r, method=f"{r['method']} {run['dir'].name}") for run in runs for r in run["rows"]]
    rows += baseline_rows(baselines_dir)
    if rows:
        lines += ["", markdown_table(rows), "", "![test cases](test_cases.png)"]
        plot_test_cases(rows, out_dir / "test_cases.png")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
