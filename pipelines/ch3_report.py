"""Chapter 3 report from the committed `results/` folder (thesis §3.5.4-3.5.5, Fig. 3.10, Fig. 3.13).

    python scripts/ch3_report.py [--results results] [--out results/chapter3]

Reads, per uncertainty preset P (``thesis``, ``realistic``), the experiments ``baselines_P`` (one run
per scripted method), ``sac_state_P`` and ``sac_cpu_P`` (one run per training seed), laid out as
`scripts/run_experiment.py` writes them (README, "Results (results/)"). A missing experiment is
skipped with a printed note; nothing is filled in for it. Writes to the output folder:

- ``report.md``: per preset the per-test-case tables (success rate and mean time;
  `readme_tables.results_table`: agents as the mean and the min-max range over seeds, ``93 (88–97)``,
  baselines one row each), the acceptance checks of issue 8 (`CHECKS`) as lines with their numbers
  and PASS / FAIL (SKIP when the data they need is missing), and the "vision vs state" comparison:
  per seed the env steps and wall-clock minutes at which the rolling training success rate
  (history.csv ``train/success_rate``) first reaches 0.9, the mean time to success under large
  disturbances (TC3, TC5, TC7), and whether the thesis' finding is reproduced.
- ``learning_curves_P.png`` (Fig. 3.10 style) and ``test_cases_P.png`` (Fig. 3.13 style, agents with
  min-max error bars over seeds).
- ``summary.json``: the numbers the checks and the comparison use.

Conventions. Rows of the agent experiments are labelled by the agent (``sac_cpu``, ``sac_state``) whatever
their ``method`` column says. Mean over seeds: success rates over every seed; mean times over the seeds
with a success (as in the README tables). A cell without a value is not a number: checks that need it are
SKIP (FAIL if another cell already fails), the comparison treats an agent with no success on a case as
never finishing it. Rates are compared in % rounded to 1e-6 (so 3 seeds at 88, 90, 92 % are >= 90 %).
The test cases a check covers are TC1-TC7 (thesis Table 3.2) plus any other case in the preset's data.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import binomtest

from peginsert.pipelines.eval_report import save_figure, style_test_case_axes
from peginsert.pipelines.evaluation import display_name
from peginsert.pipelines.readme_tables import METHOD_LABELS, experiment_rows, format_cell, results_table
from peginsert.pipelines.report import SUCCESS_KEY, first_reaching

__all__ = ["AGENTS", "CHECKS", "LARGE_DISTURBANCE_CASES", "PRESETS", "ROLES", "THRESHOLD", "Check", "PresetData",
           "check_replacements", "evaluate_checks", "experiment_names", "load_history", "load_preset", "plot_learning_curves", "plot_test_cases",
           "vision_vs_state", "wilson_interval", "write_report"]

PRESETS = ("thesis", "realistic")
AGENTS = ("sac_state", "sac_cpu")  # state only, cameras (+ state)
THESIS_CASES = tuple(range(1, 8))  # Table 3.2
LARGE_DISTURBANCE_CASES = (3, 5, 7)
THRESHOLD = 0.9  # rolling training success rate of "converged" (first_reaching)
_EPS_DIGITS = 6


def _label(method: str) -> str:
    return METHOD_LABELS.get(method, display_name(method))


def _natural_key(text: str):
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(text))]


def _pct(value: float) -> str:
    """A percentage with at most one decimal: 100 -> '100', 92.333 -> '92.3'."""
    text = f"{value:.1f}"
    return text[:-2] if text.endswith(".0") else text


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate, in % (scipy's `binomtest(...).proportion_ci(method="wilson")`;
    unlike the normal interval it stays inside [0, 100] for a search's rate near 0 %)."""
    if trials <= 0:
        raise ValueError(f"trials must be > 0, got {trials}")
    ci = binomtest(int(successes), int(trials)).proportion_ci(confidence_level=confidence, method="wilson")
    return 100.0 * ci.low, 100.0 * ci.high


def _finite(values) -> list[float]:
    return [float(v) for v in values if v is not None and not math.isnan(float(v))]


def _stat(values) -> dict | None:
    """{'mean', 'min', 'max', 'n'} of the finite values, None when there is none."""
    vals = _finite(values)
    if not vals:
        return None
    return {"mean": sum(vals) / len(vals), "min": min(vals), "max": max(vals), "n": len(vals)}


# --- loading ------------------------------------------------------------------------------------------
def load_history(path: str | Path) -> list[dict[str, float]]:
    """Rows of a history.csv (scripts/run_experiment.py) as numbers; empty fields are left out."""
    rows = []
    with Path(path).open(newline="") as f:
        for raw in csv.DictReader(f):
            row = {}
            for key, text in raw.items():
                if key is None or text in (None, ""):
                    continue
                try:
                    row[key] = float(text)
                except ValueError:
                    row[key] = text
            if "env_steps" in row:
                rows.append(row)
    return rows


def _load_experiment(results: Path, name: str) -> dict | None:
    exp_dir = results / name
    if not exp_dir.is_dir():
        return None
    try:
        rows = experiment_rows(exp_dir)
    except FileNotFoundError:
        rows = []
    runs: dict[str, dict] = {}
    for sub in sorted((p for p in exp_dir.iterdir() if p.is_dir()), key=lambda p: _natural_key(p.name)):
        hist, summ = sub / "history.csv", sub / "summary.json"
        if hist.exists() or summ.exists():
            runs[sub.name] = {"history": load_history(hist) if hist.exists() else [],
                              "summary": json.loads(summ.read_text()) if summ.exists() else {}}
    if not rows and not runs:
        return None
    return {"name": name, "dir": exp_dir, "rows": rows, "runs": runs}


@dataclasses.dataclass
class PresetData:
    """The experiments of one uncertainty preset. `cells[(part, board, tc)][method][run] = row`."""

    preset: str
    experiments: dict[str, dict | None]  # role ('baselines', 'sac_state', 'sac_cpu') -> experiment or None
    rows: list[tuple[str, dict]]  # (replicate, row) of every experiment, agent rows relabelled
    cells: dict[tuple[str, str, int], dict[str, dict[str, dict]]]
    baselines: list[str]  # scripted methods in their first-seen order
    agents: list[str]  # agents with evaluation rows
    names: dict[str, str]  # role -> the experiment read for it (experiment_names)

    def folder(self, role: str) -> str:
        return f"results/{self.names[role]}/"

    @property
    def groups(self) -> list[tuple[str, str]]:
        out = []
        for part, board, _ in self.cells:
            if (part, board) not in out:
                out.append((part, board))
        return out

    @property
    def cases(self) -> list[int]:
        return sorted(set(THESIS_CASES) | {tc for _, _, tc in self.cells})

    def keys(self, cases: Sequence[int] | None = None) -> list[tuple[str, str, int]]:
        cases = self.cases if cases is None else cases
        groups = self.groups or [("", "")]
        return [(part, board, tc) for part, board in groups for tc in cases]

    def case_label(self, key: tuple[str, str, int]) -> str:
        part, board, tc = key
        return f"TC{tc}" if len(self.groups) <= 1 else f"{part}/{board} TC{tc}"

    def replicates(self, method: str) -> int:
        """How many runs (seeds) of `method` have evaluation rows."""
        return len({rep for by_method in self.cells.values() for rep in by_method.get(method, {})})

    def runs(self, method: str, key) -> dict[str, dict]:
        return self.cells.get(key, {}).get(method, {})

    def rate(self, method: str, key) -> float | None:
        """Success rate in % (mean over the method's runs), None without rows."""
        rows = self.runs(method, key)
        if not rows:
            return None
        return round(100.0 * sum(float(r["success_rate"]) for r in rows.values()) / len(rows), _EPS_DIGITS)

    def counts(self, method: str, key) -> tuple[int, int] | None:
        """(successes, trials) summed over the method's runs, None without rows."""
        rows = self.runs(method, key)
        if not rows:
            return None
        return sum(int(r["successes"]) for r in rows.values()), sum(int(r["trials"]) for r in rows.values())

    def mean_time(self, method: str, key) -> float | None:
        """Mean time to success in s (mean over the runs with a success); NaN when no run succeeded,
        None without rows."""
        rows = self.runs(method, key)
        if not rows:
            return None
        s = _stat(float(r["mean_time_s"]) for r in rows.values())
        return math.nan if s is None else s["mean"]


ROLES = ("baselines", *AGENTS)


def experiment_names(preset: str, replace: Mapping[str, str] | None = None) -> dict[str, str]:
    """role -> the experiment read for it: `<role>_<preset>`, or what `replace` maps that name to (e.g.
    ``{"sac_cpu_realistic": "sac_cpu_realistic_30k"}``: the same training with a longer budget)."""
    names = {role: f"{role}_{preset}" for role in ROLES}
    return {role: (replace or {}).get(name, name) for role, name in names.items()}


def check_replacements(replace: Mapping[str, str], presets: Sequence[str] = PRESETS) -> None:
    """Every key of `replace` must be a default experiment name of one of `presets`."""
    allowed = sorted(f"{role}_{p}" for p in presets for role in ROLES)
    unknown = sorted(set(replace) - set(allowed))
    if unknown:
        raise ValueError(f"cannot replace experiment(s) {unknown}: the report reads {allowed}")


def load_preset(results: str | Path, preset: str, notes: list[str] | None = None,
                replace: Mapping[str, str] | None = None) -> PresetData:
    """Read `baselines_<preset>`, `sac_state_<preset>`, `sac_cpu_<preset>` (or their replacements, see
    `experiment_names`); missing ones are noted and skipped."""
    results = Path(results)
    notes = [] if notes is None else notes
    names = experiment_names(preset, replace)
    experiments: dict[str, dict | None] = {}
    rows: list[tuple[str, dict]] = []
    for role, name in names.items():
        exp = _load_experiment(results, name)
        experiments[role] = exp
        if exp is None:
            notes.append(f"{preset}: no {results / name}/ (or nothing in it): skipped")
            continue
        if not exp["rows"]:
            notes.append(f"{preset}: {results / name}/ has no eval.csv: no test-case rows from it")
        for rep, row in exp["rows"]:
            rows.append((rep, row if role == "baselines" else dict(row, method=role)))
    cells: dict = {}
    baselines: list[str] = []
    agents: list[str] = []
    for rep, row in rows:
        key = (row["part"], row["board"], int(row["test_case"]))
        cells.setdefault(key, {}).setdefault(row["method"], {})[rep] = row
        target = agents if row["method"] in AGENTS else baselines
        if row["method"] not in target:
            target.append(row["method"])
    return PresetData(preset, experiments, rows, cells, baselines, agents, names)


# --- acceptance checks (issue 8) ---------------------------------------------------------------------------
@dataclasses.dataclass
class Check:
    id: str
    preset: str
    title: str
    status: str  # PASS, FAIL or SKIP
    numbers: str  # the numbers, as written in the report
    failures: list[str]
    missing: list[str]
    values: dict[str, Any]

    def line(self) -> str:
        text = f"- {self.title}: {self.numbers}"
        if self.failures:
            text += f"; fails: {', '.join(self.failures)}"
        if self.missing:
            text += f"; missing: {', '.join(self.missing)}"
        return text + f" → **{self.status}**"


def _finish(id_, data: PresetData, title, numbers, failures, missing, values, need=()) -> Check:
    absent = [data.folder(role) for role in need if data.experiments.get(role) is None]
    missing = absent or missing  # a missing experiment, not each of its cells
    status = "FAIL" if failures else "SKIP" if missing else "PASS"
    return Check(id_, data.preset, title, status, numbers or "-", failures, missing, values)


def _rate_bound(id_: str, methods: Sequence[str], cases: Sequence[int] | None, bound: float, upper: bool,
                role: str = "baselines") -> Callable[[PresetData], Check]:
    """Every method's success rate on `cases` (None: every test case) >= bound (upper=False) / <= bound."""
    op = "<=" if upper else ">="

    def check(data: PresetData) -> Check:
        who = " and ".join(methods)
        if role != "baselines":
            n = data.replicates(methods[0])
            who += f" (mean over {n} seeds)" if n else " (mean over seeds)"
        where = "on every test case" if cases is None else "on " + ", ".join(f"TC{tc}" for tc in cases)
        title = f"{who} {op} {_pct(bound)} % {where}"
        numbers, failures, missing, values = [], [], [], {}
        for method in methods:
            parts = []
            for key in data.keys(cases):
                label = data.case_label(key)
                rate = data.rate(method, key)
                if rate is None:
                    missing.append(f"{method} {label}")
                    continue
                values.setdefault(method, {})[label] = rate
                parts.append(f"{label} {_pct(rate)}")
                if (rate > bound) if upper else (rate < bound):
                    failures.append(f"{method} {label} {_pct(rate)} {'>' if upper else '<'} {_pct(bound)}")
            if parts:
                numbers.append(f"{method} " + ", ".join(parts) if len(methods) > 1 else ", ".join(parts))
        return _finish(id_, data, title, "; ".join(numbers), failures, missing, values, need=(role,))

    return check


def _count_text(data: PresetData, method: str, key) -> str:
    """' (k/n, 95 % CI lo-hi)' of a cell, so a reader sees how many trials a comparison of two rates rests on."""
    k, n = data.counts(method, key)
    lo, hi = wilson_interval(k, n)
    return f" ({k}/{n}, 95 % CI {lo:.1f}–{hi:.1f})"


def _not_above(id_: str, methods: Sequence[str], pairs: Sequence[tuple[int, int]]) -> Callable[[PresetData], Check]:
    """For every method and (a, b) in pairs: success rate on TC a <= on TC b."""

    def check(data: PresetData) -> Check:
        title = " and ".join(methods) + ": " + " and ".join(f"TC{a} <= TC{b}" for a, b in pairs)
        numbers, failures, missing, values = [], [], [], {}
        for method in methods:
            parts = []
            for part, board in data.groups or [("", "")]:
                for a, b in pairs:
                    ka, kb = (part, board, a), (part, board, b)
                    ra, rb = data.rate(method, ka), data.rate(method, kb)
                    la, lb = data.case_label(ka), data.case_label(kb)
                    for r, lab in ((ra, la), (rb, lb)):
                        if r is None:
                            missing.append(f"{method} {lab}")
                    if ra is None or rb is None:
                        continue
                    values.setdefault(method, {}).update({la: ra, lb: rb})
                    ca, cb = _count_text(data, method, ka), _count_text(data, method, kb)
                    text = f"{la} {_pct(ra)}{ca} {'<=' if ra <= rb else '>'} {lb} {_pct(rb)}{cb}"
                    parts.append(text)
                    if ra > rb:
                        failures.append(f"{method} {text}")
            if parts:
                numbers.append(f"{method} " + ", ".join(parts))
        return _finish(id_, data, title, "; ".join(numbers), failures, missing, values, need=("baselines",))

    return check


def _beats_baselines(id_: str, agent: str) -> Callable[[PresetData], Check]:
    """The agent's success rate (mean over seeds) > every baseline's, on every test case."""

    def check(data: PresetData) -> Check:
        n = data.replicates(agent)
        title = f"{agent} (mean over {f'{n} ' if n else ''}seeds) > every baseline on every test case"
        numbers, failures, missing, values = [], [], [], {}
        if not data.baselines and data.experiments.get("baselines") is not None:
            missing.append("baseline rows")
        for key in data.keys():
            label = data.case_label(key)
            rate = data.rate(agent, key)
            if rate is None:
                missing.append(f"{agent} {label}")
            base = {m: data.rate(m, key) for m in data.baselines}
            missing += [f"{m} {label}" for m, r in base.items() if r is None]
            base = {m: r for m, r in base.items() if r is not None}
            if rate is None or not base:
                continue
            best = max(base, key=base.get)
            values[label] = {agent: rate, **base}
            numbers.append(f"{label} {_pct(rate)} vs {_pct(base[best])} ({best})")
            failures += [f"{label} {_pct(rate)} <= {m} {_pct(r)}" for m, r in base.items() if rate <= r]
        return _finish(id_, data, title, ", ".join(numbers), failures, missing, values, need=(agent, "baselines"))

    return check


#: Acceptance checks of issue 8, per preset.
CHECKS: dict[str, tuple[Callable[[PresetData], Check], ...]] = {
    "thesis": (_rate_bound("pose_servo_ge_98_every_tc", ["pose_servo"], None, 98.0, upper=False),),
    "realistic": (
        _rate_bound("pose_servo_straight_down_le_40_tc1", ["pose_servo", "straight_down"], [1], 40.0, upper=True),
        _not_above("searches_tc3_le_tc2_tc7_le_tc6", ["random_search", "spiral_search"], [(3, 2), (7, 6)]),
        _beats_baselines("sac_cpu_beats_every_baseline", "sac_cpu"),
        _rate_bound("sac_cpu_ge_90_tc1_tc2_tc4", ["sac_cpu"], [1, 2, 4], 90.0, upper=False, role="sac_cpu"),
    ),
}


def evaluate_checks(data: PresetData) -> list[Check]:
    return [check(data) for check in CHECKS.get(data.preset, ())]


# --- vision vs state -----------------------------------------------------------------------------------------
def _reaching(exp: dict | None, threshold: float) -> dict | None:
    """{'runs': {run: {env_steps, minutes, budget_env_steps}}, 'mean_env_steps', 'mean_minutes', 'reached'}."""
    if exp is None:
        return None
    runs = {}
    for run, info in exp["runs"].items():
        hist = info["history"]
        if not hist:
            continue
        hit = first_reaching(hist, threshold)
        budget = info["summary"].get("env_steps", hist[-1].get("env_steps"))
        runs[run] = {"env_steps": None if hit is None else hit["env_steps"],
                     "minutes": None if hit is None else hit["wall_time_s"] / 60.0,
                     "budget_env_steps": None if budget is None else int(budget)}
    reached = [r for r in runs.values() if r["env_steps"] is not None]
    every = bool(runs) and len(reached) == len(runs)
    return {"runs": runs, "reached": len(reached), "seeds": len(runs),
            "mean_env_steps": sum(r["env_steps"] for r in reached) / len(reached) if every else None,
            "mean_minutes": sum(r["minutes"] for r in reached) / len(reached) if every else None}


def vision_vs_state(data: PresetData, threshold: float = THRESHOLD) -> dict:
    """First-reaching per seed, mean times under large disturbances and the verdicts (None: cannot tell)."""
    out: dict[str, Any] = {"threshold": threshold, "first_reaching": {}, "large_disturbance_mean_time_s": {}}
    for agent in AGENTS:
        out["first_reaching"][agent] = _reaching(data.experiments.get(agent), threshold)
    fr_cpu, fr_state = out["first_reaching"]["sac_cpu"], out["first_reaching"]["sac_state"]
    faster = None
    if fr_cpu and fr_state and fr_cpu["seeds"] and fr_state["seeds"]:
        def rank(fr):
            # more seeds reaching first (a seed that never reaches makes the mean "never"), then fewer env steps
            steps = [r["env_steps"] for r in fr["runs"].values() if r["env_steps"] is not None]
            return (-fr["reached"] / fr["seeds"], sum(steps) / len(steps) if steps else math.inf)

        faster = bool(rank(fr_cpu) < rank(fr_state))
    out["vision_converges_faster"] = faster

    shorter, worse = None, []
    if all(data.experiments.get(a) is not None for a in AGENTS):
        shorter = True
        for key in data.keys(LARGE_DISTURBANCE_CASES):
            label = data.case_label(key)
            cell = {}
            for agent in AGENTS:
                rows = data.runs(agent, key)
                s = _stat(float(r["mean_time_s"]) for r in rows.values()) if rows else None
                cell[agent] = {"runs": len(rows), "mean": None if s is None else s["mean"],
                               "min": None if s is None else s["min"], "max": None if s is None else s["max"],
                               "runs_with_success": 0 if s is None else s["n"]}
            out["large_disturbance_mean_time_s"][label] = cell
            if not cell["sac_cpu"]["runs"] or not cell["sac_state"]["runs"]:
                shorter = None  # no rows: cannot tell
                continue
            cpu = math.inf if cell["sac_cpu"]["mean"] is None else cell["sac_cpu"]["mean"]
            state = math.inf if cell["sac_state"]["mean"] is None else cell["sac_state"]["mean"]
            if not cpu < state:
                worse.append(label)
        if worse:
            shorter = False
    out["vision_shorter_times_large_disturbances"] = shorter
    out["cases_not_shorter"] = worse
    if faster is None or shorter is None:
        out["reproduced"] = None
    else:
        out["reproduced"] = "yes" if faster and shorter else "partly" if faster or shorter else "no"
    return out


def _steps(v) -> str:
    return "never" if v is None else f"{v:.0f}"


def _minutes(v) -> str:
    return "never" if v is None else f"{v:.1f}"


def _vision_markdown(data: PresetData, vs: dict) -> list[str]:
    thr = vs["threshold"]
    lines = ["### Vision vs state (Fig. 3.10, §3.5.4)", ""]
    absent = [data.folder(a) for a in AGENTS if data.experiments.get(a) is None]
    if absent:
        lines += [f"Missing: {', '.join(absent)}; the comparison needs both agents.", ""]
    lines += [f"First time the rolling training success rate (`{SUCCESS_KEY}`, history.csv) reaches {thr:g}:", "",
              "| agent | run | env steps | wall-clock [min] | env steps run |", "|---|---|---|---|---|"]
    any_row = False
    for agent in AGENTS:
        fr = vs["first_reaching"][agent]
        if not fr or not fr["runs"]:
            continue
        any_row = True
        for run, r in fr["runs"].items():
            lines.append(f"| {_label(agent)} | {run} | {_steps(r['env_steps'])} | {_minutes(r['minutes'])} | "
                         f"{_steps(r['budget_env_steps'])} |")
        if fr["reached"] == fr["seeds"]:
            lines.append(f"| {_label(agent)} | **mean** | {_steps(fr['mean_env_steps'])} | "
                         f"{_minutes(fr['mean_minutes'])} | |")
        else:
            hit = [r for r in fr["runs"].values() if r["env_steps"] is not None]
            those = (f"; mean of those {sum(r['env_steps'] for r in hit) / len(hit):.0f}" if hit else "")
            lines.append(f"| {_label(agent)} | **mean** | never ({fr['reached']} of {fr['seeds']} seeds reached"
                         f"{those}) | never | |")
    if not any_row:
        lines.append("| - | no history.csv | | | |")
    lines.append("")

    cases = [data.case_label(k) for k in data.keys(LARGE_DISTURBANCE_CASES)]
    lines += ["Mean time to success under large disturbances [s] (mean over the seeds with a success, min–max):",
              "", "| agent | " + " | ".join(cases) + " |", "|---|" + "---|" * len(cases)]
    for agent in AGENTS:
        if data.experiments.get(agent) is None:
            continue
        cells = []
        for key in data.keys(LARGE_DISTURBANCE_CASES):
            rows = data.runs(agent, key)
            cells.append(format_cell([float(r["mean_time_s"]) for r in rows.values()], 1.0, ".2f", len(rows)))
        lines.append(f"| {_label(agent)} | " + " | ".join(cells) + " |")
    lines.append("")

    fr_cpu, fr_state = vs["first_reaching"]["sac_cpu"], vs["first_reaching"]["sac_state"]

    def mean_text(fr):
        if fr is None:
            return "missing"
        if not fr["seeds"]:
            return "no history"
        if fr["reached"] < fr["seeds"]:
            return f"never ({fr['reached']} of {fr['seeds']} seeds reached)"
        return f"{fr['mean_env_steps']:.0f} env steps ({fr['mean_minutes']:.1f} min)"

    yes_no = {True: "yes", False: "no", None: "cannot tell (data missing)"}
    lines.append(f"- Convergence (mean over seeds of the first {thr:g}): sac_cpu {mean_text(fr_cpu)} vs "
                 f"sac_state {mean_text(fr_state)} → vision faster in env steps: "
                 f"**{yes_no[vs['vision_converges_faster']]}**")
    parts = []
    for label, cell in vs["large_disturbance_mean_time_s"].items():
        c, s = cell["sac_cpu"]["mean"], cell["sac_state"]["mean"]
        parts.append(f"{label} {'-' if c is None else f'{c:.2f}'} vs {'-' if s is None else f'{s:.2f}'} s")
    verdict = yes_no[vs["vision_shorter_times_large_disturbances"]]
    if vs["cases_not_shorter"]:
        verdict += f" (not on {', '.join(vs['cases_not_shorter'])})"
    lines.append(f"- Mean time to success, sac_cpu vs sac_state: {', '.join(parts) or '-'} → vision shorter on "
                 f"every large-disturbance case: **{verdict}**")
    if fr_cpu and fr_state and fr_cpu["mean_minutes"] is not None and fr_state["mean_minutes"] is not None:
        lines.append(f"- (Wall clock, for reference: sac_cpu {fr_cpu['mean_minutes']:.1f} min vs sac_state "
                     f"{fr_state['mean_minutes']:.1f} min to the first {thr:g}.)")
    rep = vs["reproduced"]
    text = {"yes": "**reproduced**", "partly": "**partly reproduced**", "no": "**not reproduced**",
            None: "**cannot tell** (data missing)"}[rep]
    lines += ["", f"Thesis finding (§3.5.4, Fig. 3.10/3.11: with cameras the agent converges faster in env steps "
                  f"and needs less time to succeed under large disturbances): {text} for the `{data.preset}` preset"
                  + (f" (faster convergence: {yes_no[vs['vision_converges_faster']]}; shorter times under large "
                     f"disturbances: {yes_no[vs['vision_shorter_times_large_disturbances']]})." if rep else ".")]
    return lines


# --- plots -----------------------------------------------------------------------------------------------------
def _curves(histories: Sequence[Sequence[Mapping]], x_key: str, x_scale: float):
    out = []
    for h in histories:
        pts = [(float(r[x_key]) * x_scale, float(r[SUCCESS_KEY])) for r in h
               if x_key in r and isinstance(r.get(SUCCESS_KEY), (int, float))]
        if pts:
            xs, ys = map(np.array, zip(*pts))
            out.append((xs, ys))
    return out


def plot_learning_curves(groups: Mapping[str, Sequence[Sequence[Mapping]]], path: str | Path, title: str = "",
                         threshold: float = THRESHOLD, grid_points: int = 200) -> Path:
    """Fig. 3.10 style: per group (agent) the mean rolling training success over seeds with a min-max
    band, vs env steps (left) and vs wall-clock minutes (right); each seed interpolated on a common grid
    from the latest first logged point to the end of the shortest run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    for ax, (x_key, scale, xlabel) in zip(axes, (("env_steps", 1.0, "environment steps"),
                                                 ("wall_time_s", 1 / 60.0, "wall-clock time [min]"))):
        for i, (label, histories) in enumerate(groups.items()):
            curves = _curves(histories, x_key, scale)
            if not curves:
                continue
            start, end = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
            grid = np.linspace(start, max(start, end), grid_points)  # where every seed has a logged value
            ys = np.stack([np.interp(grid, x, y) for x, y in curves])
            color = f"C{i}"
            ax.plot(grid, ys.mean(0), lw=2, color=color,
                    label=f"{label} ({len(curves)} seed{'s' * (len(curves) > 1)})")
            ax.fill_between(grid, ys.min(0), ys.max(0), color=color, alpha=0.2)
        ax.axhline(threshold, color="0.4", ls="--", lw=1)
        ax.set_xlabel(xlabel)
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize="small")
    axes[0].set_ylabel("success rate (rolling, training episodes)")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)


def plot_test_cases(data: PresetData, path: str | Path, title: str = "") -> Path:
    """Fig. 3.13 style: per (part, board) column, success rate [%] (top) and mean time [s] (bottom) per test
    case, one bar per method; agents are the mean over seeds with min-max error bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = data.groups
    if not groups:
        raise ValueError("no rows to plot")
    methods = data.baselines + data.agents
    cases = sorted({tc for _, _, tc in data.cells})
    fig, axes = plt.subplots(2, len(groups), figsize=(max(9.0, 1.3 * len(cases) + 2) * len(groups), 6.5),
                             squeeze=False, sharex="col")
    width = 0.8 / len(methods)
    for col, (part, board) in enumerate(groups):
        for m, method in enumerate(methods):
            xs = np.arange(len(cases)) + (m - (len(methods) - 1) / 2) * width
            for row_ax, metric, scale in ((0, "success_rate", 100.0), (1, "mean_time_s", 1.0)):
                means, lo, hi = [], [], []
                for tc in cases:
                    runs = data.runs(method, (part, board, tc))
                    s = _stat(scale * float(r[metric]) for r in runs.values())
                    means.append(0.0 if s is None else s["mean"])
                    lo.append(0.0 if s is None else s["mean"] - s["min"])
                    hi.append(0.0 if s is None else s["max"] - s["mean"])
                kw = {"yerr": [lo, hi], "capsize": 3, "error_kw": {"lw": 1}} if method in AGENTS else {}
                axes[row_ax, col].bar(xs, means, width, label=_label(method), color=f"C{m}", **kw)
        style_test_case_axes(axes[:, col], f"{title + ': ' if title else ''}{part} / {board}", cases,
                             legend_columns=min(3, len(methods)))
    return save_figure(fig, path)


# --- report ------------------------------------------------------------------------------------------------------
def _json_safe(obj):
    if isinstance(obj, float):
        return None if math.isnan(obj) or math.isinf(obj) else obj
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _cells_summary(data: PresetData) -> dict:
    out: dict = {}
    for key in sorted(data.cells, key=lambda k: (k[0], k[1], k[2])):
        label = data.case_label(key)
        for method, runs in data.cells[key].items():
            out.setdefault(method, {})[label] = {
                "success_rate_pct": {"runs": {r: 100.0 * float(row["success_rate"]) for r, row in runs.items()},
                                     **(_stat(100.0 * float(row["success_rate"]) for row in runs.values()) or {})},
                "mean_time_s": {"runs": {r: float(row["mean_time_s"]) for r, row in runs.items()},
                                **(_stat(float(row["mean_time_s"]) for row in runs.values()) or {})},
                "trials": sorted({int(row["trials"]) for row in runs.values()}),
            }
    return out


def write_report(results: str | Path = "results", out: str | Path = "results/chapter3",
                 presets: Sequence[str] = PRESETS, log: Callable[[str], None] | None = print,
                 replace: Mapping[str, str] | None = None) -> dict:
    """Write report.md, the PNGs and summary.json to `out`; returns the summary (as written). `replace` maps
    default experiment names to the ones read instead (`experiment_names`)."""
    check_replacements(replace or {}, presets)
    results, out = Path(results), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    notes: list[str] = []
    md = ["# Chapter 3: agents vs baselines, vision vs state", "",
          f"<!-- generated by scripts/ch3_report.py from {results}/: edit the results, not this file -->", "",
          "Success rates in % and mean times to success in s per test case (thesis Table 3.2); agents: mean over "
          "training seeds and the min–max range, e.g. `93 (88–97)`; baselines: one run each. Checks: the "
          "acceptance criteria of issue 8, computed from these rows (success rates of agents are the mean over "
          "seeds).", ""]
    summary: dict[str, Any] = {"results": str(results), "threshold": THRESHOLD, "presets": {}, "notes": notes}
    for preset in presets:
        start = len(notes)
        data = load_preset(results, preset, notes, replace)
        md += [f"## Uncertainty preset `{preset}`", ""]
        found = []
        for role, exp in data.experiments.items():
            name = data.names[role]
            if exp is None:
                found.append(f"`{name}` (missing: skipped)")
            else:
                runs = sorted({rep for rep, _ in exp["rows"]} | set(exp["runs"]), key=_natural_key)
                found.append(f"`{name}` ({len(runs)} run{'s' * (len(runs) != 1)}: {', '.join(runs)})")
        md += ["Experiments: " + "; ".join(found) + ".", ""]
        md += [f"Note: {n}" for n in notes[start:]] + ([""] if notes[start:] else [])
        figures = {}
        md += ["### Test cases", ""]
        if data.rows:
            md += [results_table(data.rows), ""]
            figures["test_cases"] = plot_test_cases(data, out / f"test_cases_{preset}.png", title=preset).name
            md += [f"![test cases]({figures['test_cases']})", ""]
        else:
            md += ["No evaluation rows.", ""]
        checks = evaluate_checks(data)
        md += ["### Acceptance checks (issue 8)", ""]
        md += [c.line() for c in checks] or ["(none for this preset)"]
        md.append("")
        vs = vision_vs_state(data)
        md += _vision_markdown(data, vs)
        groups = {_label(a): [r["history"] for r in data.experiments[a]["runs"].values() if r["history"]]
                  for a in AGENTS if data.experiments.get(a) is not None}
        groups = {k: v for k, v in groups.items() if v}
        if groups:
            figures["learning_curves"] = plot_learning_curves(groups, out / f"learning_curves_{preset}.png",
                                                              title=f"uncertainty preset: {preset}").name
            md += ["", f"![learning curves]({figures['learning_curves']})"]
        md.append("")
        summary["presets"][preset] = {
            "experiments": {data.names[role]: (None if exp is None else
                                                 {"runs": sorted(set(exp["runs"]) | {r for r, _ in exp["rows"]},
                                                                 key=_natural_key),
                                                  "run_summaries": {r: v["summary"] for r, v in exp["runs"].items()}})
                            for role, exp in data.experiments.items()},
            "cells": _cells_summary(data),
            "checks": [dataclasses.asdict(c) for c in checks],
            "vision_vs_state": vs,
            "figures": figures,
        }
    if log is not None:
        for n in notes:
            log(f"note: {n}")
    (out / "report.md").write_text("\n".join(md).rstrip("\n") + "\n")
    summary = _json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
