"""README result tables generated from the committed `results/` folder.

Convention (README, "Results (results/)"; `scripts/run_experiment.py` writes it): every experiment writes
`results/<experiment>/` with small files only. Its evaluation rows (columns `evaluation.COLUMNS`) are
`results/<experiment>/eval.csv` when that file exists (all runs merged, optionally with a leading `run`
column naming the run: the training seed folder or the method), else every `eval.csv` below the folder
(one per run folder, `seed0/eval.csv`, `seed1/eval.csv`, ...).

A README block

    <!-- results:baselines_thesis -->
    ... generated, do not edit ...
    <!-- /results:baselines_thesis -->

(each marker alone on its line, outside fenced code) is regenerated from `results/baselines_thesis/`:
per (part, board) a success-rate table and a mean-time table, one row per method, one column per test
case. A *replicate* of a method is one run: the `run` column's value where the file has one, else the
`seed` value (and the file, when rows come from several files). With one replicate a cell is the value
(`93`, `1.25`); with several it is the mean over replicates and the min-max range (`93 (88–97)`,
`1.25 (1.10–1.40)`). Mean times are averaged over the replicates that had a success (a replicate with
no success has no time); `-` when no replicate has a value. Success rates in %, rounded to integers;
times in s with two decimals.

A folder without evaluation rows that holds a `table.md` (an aggregate written by a report script, e.g.
`scripts/aggregate_results.py`) is included as that file says, so its figures too come from results/. A block
name may name a nested folder, `results:chapter4/fig4_5` for `results/chapter4/fig4_5/`.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from peginsert.pipelines.evaluation import display_name, load_rows

__all__ = ["Block", "EXPERIMENTS", "check", "experiment_block", "experiment_rows", "find_blocks", "render",
           "format_cell", "results_table", "update"]

#: The experiments the project reports (any other folder name works too).
EXPERIMENTS = ("baselines_thesis", "baselines_realistic", "sac_state_thesis", "sac_cpu_thesis",
               "sac_state_realistic", "sac_cpu_realistic")

# a folder under results/, nested folders joined by "/" (e.g. chapter4/fig4_5)
_NAME = r"[A-Za-z0-9][A-Za-z0-9_.-]*(?:/[A-Za-z0-9][A-Za-z0-9_.-]*)*"
_OPEN = re.compile(rf"^<!-- results:({_NAME}) -->$")
_CLOSE = re.compile(rf"^<!-- /results:({_NAME}) -->$")
_FENCE = re.compile(r"^(```|~~~)")
DASH = "\u2013"  # en dash of the min-max range
#: Row labels of the trained methods (the `method` column is the pipeline name); others: `display_name`.
METHOD_LABELS = {"sac_state": "SAC, state (sac_state)", "sac_cpu": "SAC, cameras (sac_cpu)",
                 "sac": "SAC, cameras (sac)", "mvdeepmdp_cpu": "MVDeepMDP (mvdeepmdp_cpu)",
                 "mvdeepmdp": "MVDeepMDP (mvdeepmdp)"}


@dataclasses.dataclass(frozen=True)
class Block:
    """A marker block of a README: `name`, 0-based line indices of its opening and closing marker."""

    name: str
    open_line: int
    close_line: int


def find_blocks(text: str) -> list[Block]:
    """The `<!-- results:NAME -->` ... `<!-- /results:NAME -->` blocks of `text`, in order.

    A marker counts only alone on its line (surrounding whitespace ignored) and outside fenced code
    blocks, so the README can mention the syntax inline. Raises ValueError on a marker without its
    partner, a closing marker of another name, nested blocks or a name used twice."""
    blocks: list[Block] = []
    open_name, open_line, fence = None, -1, None
    for i, raw in enumerate(text.splitlines()):
        line = raw.strip()
        m = _FENCE.match(line)
        if m and open_name is None:
            if fence is None:
                fence = m.group(1)
            elif line.startswith(fence):
                fence = None
            continue
        if fence is not None:
            continue
        if (m := _OPEN.match(line)) is not None:
            if open_name is not None:
                raise ValueError(f"line {i + 1}: results block {m.group(1)!r} opened inside block {open_name!r} "
                                 f"(line {open_line + 1})")
            open_name, open_line = m.group(1), i
        elif (m := _CLOSE.match(line)) is not None:
            if open_name != m.group(1):
                raise ValueError(f"line {i + 1}: closing marker of {m.group(1)!r} without its opening marker"
                                 + (f" (block {open_name!r} is open)" if open_name else ""))
            blocks.append(Block(open_name, open_line, i))
            open_name = None
    if open_name is not None:
        raise ValueError(f"line {open_line + 1}: results block {open_name!r} is never closed "
                         f"(add '<!-- /results:{open_name} -->')")
    names = [b.name for b in blocks]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"results block(s) {dupes} appear more than once")
    return blocks


# --- rows ---------------------------------------------------------------------------------------------
def _run_labels(path: Path) -> list[str]:
    """The `run` column of an eval.csv, row by row ('' where the file has none)."""
    with path.open(newline="") as f:
        return [row.get("run") or "" for row in csv.DictReader(f)]


def experiment_rows(experiment_dir: str | Path) -> list[tuple[str, dict[str, Any]]]:
    """(replicate id, row) for every evaluation row of an experiment (see the module doc for which files)."""
    experiment_dir = Path(experiment_dir)
    if not experiment_dir.is_dir():
        raise FileNotFoundError(f"no results folder {experiment_dir}")
    merged = experiment_dir / "eval.csv"
    files = [merged] if merged.exists() else sorted(experiment_dir.rglob("eval.csv"))
    if not files:
        raise FileNotFoundError(f"{experiment_dir}: no eval.csv in the results folder")
    out = []
    for path in files:
        rel = path.relative_to(experiment_dir).as_posix()
        seen = set()
        for run, row in zip(_run_labels(path), load_rows(path), strict=True):
            rep = run or f"seed{row['seed']}"
            if len(files) > 1:
                rep = f"{rel}#{rep}"
            key = (row["method"], row["part"], row["board"], row["test_case"], rep)
            if key in seen:
                raise ValueError(f"{path}: two rows for method {key[0]!r}, {key[1]}/{key[2]}, test case {key[3]} "
                                 f"in run {rep!r}: tell runs apart by a `run` column, the `seed` column or one "
                                 "eval.csv per run folder")
            seen.add(key)
            out.append((rep, row))
    return out


def format_cell(values: Sequence[float], scale: float, fmt: str, replicates: int) -> str:
    finite = [scale * v for v in values if not math.isnan(v)]
    if not finite:
        return "-"
    mean = sum(finite) / len(finite)
    if replicates == 1:
        return format(mean, fmt)
    return f"{format(mean, fmt)} ({format(min(finite), fmt)}{DASH}{format(max(finite), fmt)})"


def results_table(rows: Sequence[tuple[str, Mapping[str, Any]]], source: str | None = None) -> str:
    """The markdown of one results block (see the module doc) from `experiment_rows` output."""
    groups: dict[tuple[str, str], dict] = {}
    for rep, row in rows:
        g = groups.setdefault((row["part"], row["board"]), {"methods": {}, "cases": set(), "trials": {}})
        cells = g["methods"].setdefault(row["method"], {"reps": [], "cells": {}})
        if rep not in cells["reps"]:
            cells["reps"].append(rep)
        cells["cells"].setdefault(int(row["test_case"]), {})[rep] = row
        g["cases"].add(int(row["test_case"]))
        g["trials"].setdefault(int(row["trials"]), {})[row["method"]] = None  # methods in first-seen order
    out = []
    for (part, board), g in groups.items():
        cases = sorted(g["cases"])
        if len(g["trials"]) == 1:
            trials = f"{next(iter(g['trials']))} trials per test case"
        else:  # e.g. the searches evaluated with more trials than the other baselines: say which has which
            trials = "trials per test case: " + ", ".join(
                f"{n} ({', '.join(METHOD_LABELS.get(m, display_name(m)) for m in methods)})"
                for n, methods in sorted(g["trials"].items()))
        head = f"**{part} / {board}**, {trials}"
        if source:
            head += f" (`{source}`)"
        out += [head + ":", ""]
        for title, metric, scale, fmt in (("Success rate [%]", "success_rate", 100.0, ".0f"),
                                          ("Mean time [s]", "mean_time_s", 1.0, ".2f")):
            out.append(f"| {title} | seeds | " + " | ".join(f"TC{tc}" for tc in cases) + " |")
            out.append("|---|---|" + "---|" * len(cases))
            for method, m in g["methods"].items():
                n = len(m["reps"])
                values = []
                for tc in cases:
                    by_rep = m["cells"].get(tc, {})
                    values.append(format_cell([float(r[metric]) for r in by_rep.values()], scale, fmt, len(by_rep)))
                out.append(f"| {METHOD_LABELS.get(method, display_name(method))} | {n} | " + " | ".join(values) + " |")
            out.append("")
    return "\n".join(out).rstrip("\n")


def experiment_block(results_root: str | Path, name: str) -> str:
    """The generated content of block `name` (without the markers)."""
    note = f"<!-- generated by scripts/readme_tables.py from results/{name}/: edit the results, not this table -->"
    folder = Path(results_root) / name
    table = folder / "table.md"
    if table.is_file() and not any(folder.rglob("eval.csv")):
        return note + "\n\n" + table.read_text().rstrip("\n")
    return note + "\n\n" + results_table(experiment_rows(folder), source=f"results/{name}/")


# --- README --------------------------------------------------------------------------------------------
def render(text: str, results_root: str | Path) -> str:
    """`text` with every results block's content regenerated from `results_root`."""
    lines = text.splitlines(keepends=True)
    out, pos = [], 0
    for block in find_blocks(text):
        out += lines[pos:block.open_line + 1]
        out.append(experiment_block(results_root, block.name) + "\n")
        pos = block.close_line
    out += lines[pos:]
    return "".join(out)


def check(readme: str | Path, results_root: str | Path) -> str:
    """A unified diff (README as it is -> as generated); empty when README and results agree."""
    readme = Path(readme)
    old = readme.read_text()
    new = render(old, results_root)
    return "".join(difflib.unified_diff(old.splitlines(keepends=True), new.splitlines(keepends=True),
                                        fromfile=f"{readme} (committed)", tofile=f"{readme} (from results/)"))


def update(readme: str | Path, results_root: str | Path) -> bool:
    """Rewrite the results blocks of `readme` in place; True when something changed."""
    readme = Path(readme)
    old = readme.read_text()
    new = render(old, results_root)
    if new != old:
        readme.write_text(new)
    return new != old
