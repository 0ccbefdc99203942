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

Parallel evaluation (`workers > 1`) rests on that: this process and `workers - 1` spawned ones (spawn:
MuJoCo's EGL contexts do not survive a fork) each build the env of a case once and run the trials they
are handed with the same `run_trial`, each on its own copy of the policy and with this process' torch
thread count; the outcomes are ordered by trial index, so the rows are bit-for-bit those of the serial
harness. The policy factory then has to be picklable: `ConstantPolicyFactory(policy)` for a trained
policy, `InstantiatePolicyFactory(cfg)` for a hydra config.

`record_video_dir` writes trial 0 of every case as a video (both wrist cameras and a side view,
`peginsert.pipelines.video`), named `<part>_<board>_tc<N>.<mp4|gif>`.
"""

from __future__ import annotations

import csv
import logging
import math
import numbers
import pickle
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
_log = logging.getLogger(__name__)

__all__ = ["COLUMNS", "CONTROL_PERIOD_S", "ConstantPolicyFactory", "InstantiatePolicyFactory",
           "baseline_kwargs_from_env", "display_name", "evaluate", "load_rows", "markdown_table", "plot_test_cases",
           "run_trial", "trial_seed", "video_name", "write_csv", "write_markdown_table"]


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


def run_trial(env, policy, seed: int, max_steps: int, video=None) -> tuple[bool, int]:
    """One episode from a reset seeded with `seed`; returns (success, steps taken). `video` (an
    `EpisodeVideo`) gets a frame after the reset and after every step."""
    env.set_seed(seed, static_seed=True)
    if hasattr(policy, "reset"):
        policy.reset(seed=seed)
    td = env.reset()
    if video is not None:
        video.add_frame()
    for step in range(1, max_steps + 1):
        td = policy(td)
        td = env.step(td)
        if video is not None:
            video.add_frame()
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


class ConstantPolicyFactory:
    """`policy_factory` that returns the same `policy` for every env: the picklable form of
    `lambda env: policy`, so that `evaluate(workers > 1)` can hand each worker a copy."""

    def __init__(self, policy):
        self.policy = policy

    def __call__(self, env):
        return self.policy


class InstantiatePolicyFactory:
    """`policy_factory` from a hydra policy config (`_target_`, optionally `_partial_`): a fresh policy per
    env, given the env's action limits and z stiffness (`baseline_kwargs_from_env`) unless the config sets
    them. Picklable (the config is kept as a plain container)."""

    def __init__(self, policy_cfg: Mapping[str, Any]):
        from omegaconf import DictConfig, OmegaConf

        if isinstance(policy_cfg, DictConfig):
            policy_cfg = OmegaConf.to_container(policy_cfg, resolve=True)
        if "_target_" not in policy_cfg:
            raise ValueError(f"policy_cfg needs a _target_, got keys {sorted(policy_cfg)}")
        self.policy_cfg = dict(policy_cfg)

    def __call__(self, env):
        from hydra.utils import instantiate

        extra = {k: v for k, v in baseline_kwargs_from_env(env).items() if k not in self.policy_cfg}
        policy = instantiate(self.policy_cfg, **extra)
        return policy() if callable(policy) and not hasattr(policy, "forward") else policy


def video_name(part: str, board: str, test_case: int) -> str:
    """File stem of a case's video: `<part>_<board>_tc<N>`."""
    return f"{part}_{board}_tc{int(test_case)}"


def _case_env(policy_factory, part, board, test_case: int, seed: int, env_kwargs: Mapping[str, Any], video):
    """(env, policy, settings, EpisodeVideo or None) of one (part, board, test case); `video` is
    (directory, format) or None. The recorder is built before the env first renders."""
    from torchrl.envs import InitTracker, TransformedEnv

    from peginsert.envs import make_env

    base = make_env(part=part, board=board, test_case=test_case, seed=seed, **env_kwargs)
    settings = base.settings
    recorder = None
    if video is not None:
        from peginsert.pipelines.video import EpisodeVideo

        recorder = EpisodeVideo(base, video[0], video_name(settings.part.name, settings.board.name, test_case),
                                video_format=video[1])
    env = TransformedEnv(base, InitTracker())
    return env, policy_factory(env), settings, recorder


def evaluate(policy_factory: Callable[[Any], Any], parts: Sequence[str], boards: Sequence[str | None],
             test_cases: Sequence[int], trials: int, seed: int, env_kwargs: Mapping[str, Any] | None = None,
             method_name: str = "policy", progress: bool = True, workers: int = 1,
             record_video_dir: str | Path | None = None, video_format: str = "auto") -> list[dict[str, Any]]:
    """Success rate and time to success of a policy over the test cases.

    Args:
        policy_factory: `policy_factory(env) -> policy` (a TorchRL policy: td -> td with "action"), called
            once per (part, board, test case) env. The env is wrapped in an `InitTracker`, so policies that
            keep episode state see `is_init`; `policy.reset(seed=...)` is also called before each trial.
            With `workers > 1` it must be picklable (`ConstantPolicyFactory`, `InstantiatePolicyFactory`).
        parts, boards: catalogue names; a board of None means the part's default board.
        test_cases: Table 3.2 ids (1..7). trials: episodes per case. seed: base seed (see module doc).
        env_kwargs: further `make_env` keyword arguments (pixels, grasp noise, overrides); `part`,
            `board`, `test_case` and `seed` are set here.
        method_name: the `method` column. progress: show a tqdm bar with the running success rate;
            without it, one INFO log line per finished case (a batch job's log shows how far it is).
        workers: processes running trials: this one and `workers - 1` spawned ones. Same rows for any
            value, provided the policy's randomness comes from `policy.reset(seed=...)` (deterministic
            policies, the baselines). The spawned workers use this process' torch thread count (results
            of a network can depend on it): set it to 1 (`torch.set_num_threads(1)`, the pipelines'
            `threads: 1`) so that N workers use N cores.
        record_video_dir: if set, trial 0 of every case is written there as `<part>_<board>_tc<N>.<ext>`
            (wrist cameras + side view; recording does not change the rows).
        video_format: "auto" (MP4 with PyAV installed, else GIF) | "mp4" | "gif".

    Returns: one dict per (part, board, test case) with the keys `COLUMNS`.
    """
    from tqdm.auto import tqdm

    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if isinstance(workers, bool) or not isinstance(workers, numbers.Integral) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    env_kwargs = dict(env_kwargs or {})
    clash = sorted({"part", "board", "test_case", "seed"} & set(env_kwargs))
    if clash:
        raise ValueError(f"env_kwargs must not set {clash}: evaluate sets them")
    env_kwargs.setdefault("pixels", False)
    video = None
    if record_video_dir is not None:
        from peginsert.pipelines.video import resolve_video_format

        video = (Path(record_video_dir), resolve_video_format(video_format))
    cases = [(p, b, int(tc)) for p in parts for b in boards for tc in test_cases]
    if workers > 1:
        factory_bytes = _pickled(policy_factory, workers)  # fails early, even where one trial needs no worker
        if len(cases) * trials > 1:
            return _evaluate_parallel(policy_factory, factory_bytes, cases, trials, seed, env_kwargs, method_name,
                                      progress, int(workers), video)
    rows = []
    bar = tqdm(total=len(cases) * trials, desc=method_name, disable=not progress, dynamic_ncols=True)
    try:
        for part, board, tc in cases:
            env, policy, settings, recorder = _case_env(policy_factory, part, board, tc, seed, env_kwargs, video)
            board_name, part_name = settings.board.name, settings.part.name
            times = []
            with torch.no_grad():
                for i in range(trials):
                    ok, steps = run_trial(env, policy, trial_seed(seed, part_name, board_name, tc, i),
                                          settings.mdp.max_steps, video=recorder if i == 0 else None)
                    if i == 0 and recorder is not None:
                        recorder.close()
                    if ok:
                        times.append(steps * CONTROL_PERIOD_S)
                    bar.update(1)
                    bar.set_postfix_str(f"{part_name}/{board_name} TC{tc} success {len(times)}/{i + 1} "
                                        f"({100.0 * len(times) / (i + 1):.0f}%)")
            env.close()
            rows.append(_row(method_name, part_name, board_name, tc, settings.mdp.l_xy_mm, settings.mdp.l_psi_deg,
                             trials, times, seed))
            if not progress:
                _log_case(method_name, rows[-1], len(rows), len(cases))
    finally:
        bar.close()
    return rows


def _log_case(method_name: str, row: Mapping[str, Any], cases_done: int, cases_total: int) -> None:
    time = "" if math.isnan(row["mean_time_s"]) else f", mean time {row['mean_time_s']:.1f} s"
    _log.info("%s: %s/%s TC%d %d/%d successes (%.0f %%)%s [case %d of %d]", method_name, row["part"], row["board"],
              row["test_case"], row["successes"], row["trials"], 100.0 * row["success_rate"], time, cases_done,
              cases_total)


# --- parallel workers ---------------------------------------------------------------------------------
class _TrialRunner:
    """Runs single trials of any case in one process, keeping the env and policy of the last case (a
    process is handed the trials in (case, trial) order, so it builds each case's env at most once)."""

    def __init__(self, policy_factory, seed: int, env_kwargs: Mapping[str, Any], video):
        self.policy_factory, self.seed, self.env_kwargs, self.video = policy_factory, seed, env_kwargs, video
        self.case_index, self.env = None, None

    def __call__(self, case_index: int, case: tuple[str, str | None, int], trial: int):
        """(case index, trial, success, steps, (part, board, l_xy_mm, l_psi_deg))."""
        if self.case_index != case_index:
            self.close()
            self.env, self.policy, self.settings, self.recorder = _case_env(self.policy_factory, *case, self.seed,
                                                                            self.env_kwargs, self.video)
            self.case_index = case_index
        settings, recorder = self.settings, self.recorder
        part_name, board_name, tc = settings.part.name, settings.board.name, case[2]
        with torch.no_grad():
            ok, steps = run_trial(self.env, self.policy, trial_seed(self.seed, part_name, board_name, tc, trial),
                                  settings.mdp.max_steps, video=recorder if trial == 0 else None)
        if trial == 0 and recorder is not None:
            recorder.close()
        return case_index, trial, ok, steps, (part_name, board_name, settings.mdp.l_xy_mm, settings.mdp.l_psi_deg)

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
        self.case_index, self.env = None, None


_WORKER: dict[str, Any] = {}  # a spawned worker's `_TrialRunner`, or the error that prevented it


def _init_worker(factory_bytes: bytes, seed: int, env_kwargs: dict[str, Any], video, threads: int) -> None:
    # The parent's torch thread count: a network's float reductions can depend on it (the thesis CNN's
    # actions differ in the last bit between 1 and 2 threads), and the rows must not. An unpicklable
    # factory must not kill the process here (the pool would only report it broken): keep the error.
    torch.set_num_threads(threads)
    _WORKER.clear()
    try:
        _WORKER["runner"] = _TrialRunner(pickle.loads(factory_bytes), seed, env_kwargs, video)
    except Exception as err:  # re-raised in the parent by `_run_task`
        _WORKER["error"] = err


def _run_task(case_index: int, case: tuple[str, str | None, int], trial: int):
    if "error" in _WORKER:
        raise RuntimeError(f"the evaluation worker could not unpickle policy_factory: {_WORKER['error']!r}") \
            from _WORKER["error"]
    return _WORKER["runner"](case_index, case, trial)


def _pickled(policy_factory, workers: int) -> bytes:
    # Plain pickle: each worker gets its own copy of the policy (no shared-memory tensors).
    try:
        return pickle.dumps(policy_factory)
    except (pickle.PicklingError, AttributeError, TypeError) as err:
        raise TypeError(f"workers={workers} needs a picklable policy_factory, got {policy_factory!r} ({err}); "
                        f"use ConstantPolicyFactory(policy) instead of `lambda env: policy`, "
                        f"InstantiatePolicyFactory(cfg) for a hydra config, or a module-level function") from err


def _evaluate_parallel(policy_factory, factory_bytes: bytes, cases, trials: int, seed: int,
                       env_kwargs: dict[str, Any], method_name: str, progress: bool, workers: int,
                       video) -> list[dict[str, Any]]:
    """`evaluate` in this process plus `workers - 1` spawned ones. Trials are handed out one at a time
    in (case, trial) order, which balances the load; this process runs trials while the others start
    (a spawned worker needs a few seconds to import torch and build its first env)."""
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    import torch.multiprocessing as mp
    from tqdm.auto import tqdm

    from peginsert.envs.factory import use_headless_rendering

    use_headless_rendering()  # the workers inherit the GL backend before they import dm_control
    tasks = deque((c, case, i) for c, case in enumerate(cases) for i in range(trials))
    spawned = min(workers, len(tasks)) - 1
    outcomes: list[dict[int, tuple[bool, int]]] = [{} for _ in cases]
    rows: list[dict[str, Any] | None] = [None] * len(cases)  # a case's row, once its last trial is in
    bar = tqdm(total=len(tasks), desc=method_name, disable=not progress, dynamic_ncols=True)

    def record(result) -> None:
        c, i, ok, steps, (part_name, board_name, l_xy, l_psi) = result
        outcomes[c][i] = (ok, steps)
        done, successes = len(outcomes[c]), sum(o for o, _ in outcomes[c].values())
        bar.update(1)
        bar.set_postfix_str(f"{part_name}/{board_name} TC{cases[c][2]} success {successes}/{done} "
                            f"({100.0 * successes / done:.0f}%)")
        if done == trials:
            # Times in trial order, as the serial loop appends them (the mean and std are order-sensitive).
            times = [steps * CONTROL_PERIOD_S for ok, steps in (outcomes[c][t] for t in range(trials)) if ok]
            rows[c] = _row(method_name, part_name, board_name, cases[c][2], l_xy, l_psi, trials, times, seed)
            if not progress:
                _log_case(method_name, rows[c], sum(r is not None for r in rows), len(cases))

    local = _TrialRunner(policy_factory, seed, env_kwargs, video)
    try:
        with ProcessPoolExecutor(spawned, mp_context=mp.get_context("spawn"), initializer=_init_worker,
                                 initargs=(factory_bytes, seed, env_kwargs, video, torch.get_num_threads())) as pool:
            in_flight: set = set()
            try:
                while tasks or in_flight:
                    while tasks and len(in_flight) < 2 * spawned:  # each worker: one running, one queued
                        in_flight.add(pool.submit(_run_task, *tasks.popleft()))
                    if tasks:
                        record(local(*tasks.popleft()))
                        finished = {f for f in in_flight if f.done()}
                    else:
                        finished = wait(in_flight, return_when=FIRST_COMPLETED).done
                    for future in finished:
                        in_flight.discard(future)
                        record(future.result())
            except BaseException:
                for future in in_flight:
                    future.cancel()
                raise
    finally:
        local.close()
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
