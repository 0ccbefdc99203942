"""Evaluation over the thesis test cases (§3.5.2-3.5.3, Table 3.2) and its CSV / markdown outputs.

`evaluate` runs `trials` episodes per (part, board, test case) and returns one row per case with the
columns `COLUMNS`. Metrics (§3.5.2): success rate = successes / trials; mean and std (population,
ddof = 0) of the time to success = steps x 0.1 s over the *successful* trials only; both are NaN when
no trial succeeded (written as an empty CSV field, shown as "-" in the markdown table like the thesis).
An episode that ends without success (time limit, workspace, rotation limit, simulator instability)
is a failure.

Reproducibility: trial i of a case uses seed `trial_seed(seed, part, board, test_case, i)` (a hash
that does not depend on Python's salted `hash`), set on the env (reset procedure: grasp offset,
initial-pose disturbance) and on the policy (`policy.reset(seed=...)`) before the trial, so a trial's
outcome does not depend on the trials before it and re-running gives identical rows.
"""

from __future__ import annotations

import csv
import math
import zlib
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

COLUMNS = ("method", "part", "board", "test_case", "l_xy_mm", "l_psi_deg", "trials", "successes",
           "success_rate", "mean_time_s", "std_time_s", "seed")
CONTROL_PERIOD_S = 0.1  # the agent acts at 10 Hz
_INT_COLUMNS = ("test_case", "trials", "successes", "seed")
_FLOAT_COLUMNS = ("l_xy_mm", "l_psi_deg", "success_rate", "mean_time_s", "std_time_s")

__all__ = ["COLUMNS", "CONTROL_PERIOD_S", "baseline_kwargs_from_env", "display_name", "evaluate", "load_rows",
           "markdown_table", "plot_test_cases", "run_trial",
           "trial_seed", "write_csv", "write_markdown_table"]


def trial_seed(seed: int, part: str, board: str, test_case: int, trial: int) -> int:
    """Deterministic 32-bit seed of one trial."""
    entropy = [int(seed) & 0xFFFFFFFF, zlib.crc32(str(part).encode()), zlib.crc32(str(board).encode()),
               int(test_case), int(trial)]
    return int(np.random.SeedSequence(entropy).generate_state(1)[0])


def _settings(env):
    base = env
    while not hasattr(base, "settings") and hasattr(base, "base_env"):
        base = base.base_env
    return getattr(base, "settings", None)


def baseline_kwargs_from_env(env) -> dict[str, Any]:
    """`action_limits` and `stiffness_z` (N/m) of an insertion env, to build a baseline that matches it."""
    settings = _settings(env)
    if settings is None:
        return {}
    return {"action_limits": tuple(float(v) for v in settings.mdp.action_limits),
            "stiffness_z": float(settings.gains.stiffness[2])}


def run_trial(env, policy, seed: int, max_steps: int) -> tuple[bool, int]:
    """One episode from a reset seeded with `seed`; returns (success, steps taken)."""
    env.set_seed(seed, static_seed=True)
    if hasattr(policy, "reset"):
        policy.reset(seed=seed)
    td = env.reset()
    for step in range(1, max_steps + 1):
        td = policy(td)
        td = env.step(td)
        nxt = td.get("next")
        if bool(nxt.get("success").any()):
            return True, step
        if bool(nxt.get("done").any()):
            return False, step
        td = nxt  # holds the next observation and `is_init` (False): all the policy reads
    return False, max_steps


def _row(method, part, board, test_case, l_xy, l_psi, trials, times, seed) -> dict[str, Any]:
    successes = len(times)
    return {
        "method": method, "part": part, "board": board, "test_case": int(test_case),
        "l_xy_mm": float(l_xy), "l_psi_deg": float(l_psi), "trials": int(trials), "successes": successes,
        "success_rate": successes / trials,
        "mean_time_s": float(np.mean(times)) if times else math.nan,
        "std_time_s": float(np.std(times)) if times else math.nan,
        "seed": int(seed),
    }


def evaluate(policy_factory: Callable[[Any], Any], parts: Sequence[str], boards: Sequence[str | None],
             test_cases: Sequence[int], trials: int, seed: int, env_kwargs: Mapping[str, Any] | None = None,
             method_name: str = "policy", progress: bool = True) -> list[dict[str, Any]]:
    """Success rate and time to success of a policy over the test cases.

    Args:
        policy_factory: `policy_factory(env) -> policy` (a TorchRL policy: td -> td with "action"), called
            once per (part, board, test case) env. The env is wrapped in an `InitTracker`, so policies that
            keep episode state see `is_init`; `policy.reset(seed=...)` is also called before each trial.
        parts, boards: catalogue names; a board of None means the part's default board.
        test_cases: Table 3.2 ids (1..7). trials: episodes per case. seed: base seed (see module doc).
        env_kwargs: further `make_env` keyword arguments (pixels, grasp noise, overrides); `part`,
            `board`, `test_case` and `seed` are set here.
        method_name: the `method` column. progress: show a tqdm bar with the running success rate.

    Returns: one dict per (part, board, test case) with the keys `COLUMNS`.
    """
    from torchrl.envs import InitTracker, TransformedEnv
    from tqdm.auto import tqdm

    from peginsert.envs import make_env

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    env_kwargs = dict(env_kwargs or {})
    clash = sorted({"part", "board", "test_case", "seed"} & set(env_kwargs))
    if clash:
        raise ValueError(f"env_kwargs must not set {clash}: evaluate sets them")
    env_kwargs.setdefault("pixels", False)
    cases = [(p, b, int(tc)) for p in parts for b in boards for tc in test_cases]
    rows = []
    bar = tqdm(total=len(cases) * trials, desc=method_name, disable=not progress, dynamic_ncols=True)
    try:
        for part, board, tc in cases:
            base = make_env(part=part, board=board, test_case=tc, seed=seed, **env_kwargs)
            settings = base.settings
            board_name, part_name = settings.board.name, settings.part.name
            env = TransformedEnv(base, InitTracker())
            policy = policy_factory(env)
            times = []
            with torch.no_grad():
                for i in range(trials):
                    ok, steps = run_trial(env, policy, trial_seed(seed, part_name, board_name, tc, i),
                                          settings.mdp.max_steps)
                    if ok:
                        times.append(steps * CONTROL_PERIOD_S)
                    bar.update(1)
                    bar.set_postfix_str(f"{part_name}/{board_name} TC{tc} success {len(times)}/{i + 1} "
                                        f"({100.0 * len(times) / (i + 1):.0f}%)")
            env.close()
            rows.append(_row(method_name, part_name, board_name, tc, settings.mdp.l_xy_mm, settings.mdp.l_psi_deg,
                             trials, times, seed))
    finally:
        bar.close()
    return rows


# --- outputs ------------------------------------------------------------------------------------------
def _fmt(value) -> str:
    if isinstance(value, float):
        return "" if math.isnan(value) else repr(value)
    return str(value)


def write_csv(rows: Iterable[Mapping[str, Any]], path: str | Path) -> Path:
    """Rows to CSV with the columns `COLUMNS` (NaN written as an empty field)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for row in rows:
            writer.writerow({c: _fmt(row[c]) for c in COLUMNS})
    return path


def _parse(column: str, text: str):
    if column in _INT_COLUMNS:
        return int(text)
    if column in _FLOAT_COLUMNS:
        return math.nan if text.strip() in ("", "nan", "NaN") else float(text)
    return text


def load_rows(csv_paths: str | Path | Iterable[str | Path]) -> list[dict[str, Any]]:
    """Read and concatenate eval.csv files written by `write_csv` (values typed as `evaluate` returns them)."""
    if isinstance(csv_paths, (str, Path)):
        csv_paths = [csv_paths]
    rows = []
    for path in csv_paths:
        with Path(path).open(newline="") as f:
            reader = csv.DictReader(f)
            missing = sorted(set(COLUMNS) - set(reader.fieldnames or ()))
            if missing:
                raise ValueError(f"{path}: not an evaluation CSV, missing columns {missing}")
            rows.extend({c: _parse(c, r[c]) for c in COLUMNS} for r in reader)
    return rows


def display_name(method: str) -> str:
    """'spiral_search' -> 'Spiral search' (thesis table style)."""
    text = str(method).replace("_", " ").strip()
    return text[:1].upper() + text[1:]


def _groups(rows: Sequence[Mapping[str, Any]]):
    """{(part, board): (methods in first-seen order, sorted test cases, {(method, tc): row})}."""
    groups: dict[tuple[str, str], tuple[list, set, dict]] = {}
    for row in rows:
        methods, cases, cells = groups.setdefault((row["part"], row["board"]), ([], set(), {}))
        if row["method"] not in methods:
            methods.append(row["method"])
        cases.add(int(row["test_case"]))
        cells[(row["method"], int(row["test_case"]))] = row
    return {k: (m, sorted(c), cells) for k, (m, c, cells) in groups.items()}


def markdown_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Thesis Table B.1 layout per (part, board): a "Success rate [%]" and a "Mean time [s]" table,
    rows = methods, columns = test cases; "-" where there is no value."""
    out = []
    for (part, board), (methods, cases, cells) in _groups(rows).items():
        trials = sorted({int(cells[k]["trials"]) for k in cells})
        out.append(f"### {part} / {board} ({', '.join(map(str, trials))} trials per test case)\n")
        for title, metric in (("Success rate [%]", "success_rate"), ("Mean time [s]", "mean_time_s")):
            out.append("| | " + title + " |" + " |" * (len(cases) - 1))
            out.append("|---" * (len(cases) + 1) + "|")
            out.append("| | " + " | ".join(f"Test case {tc}" for tc in cases) + " |")
            for method in methods:
                values = []
                for tc in cases:
                    row = cells.get((method, tc))
                    value = math.nan if row is None else float(row[metric])
                    if math.isnan(value):
                        values.append("-")
                    elif metric == "success_rate":
                        values.append(f"{100.0 * value:.0f}")
                    else:
                        values.append(f"{value:.2f}")
                out.append(f"| **{display_name(method)}** | " + " | ".join(values) + " |")
            out.append("")
    return "\n".join(out)


def write_markdown_table(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """`markdown_table(rows)` to a file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(markdown_table(rows))
    return path


def plot_test_cases(rows: Sequence[Mapping[str, Any]], path: str | Path) -> Path:
    """Thesis Fig. 3.13 style PNG (see `peginsert.pipelines.eval_report.plot_test_cases`)."""
    from peginsert.pipelines.eval_report import plot_test_cases as _plot

    return _plot(rows, path)
