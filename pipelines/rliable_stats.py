r"""Success aggregated over seeds x conditions with rliable (Agarwal et al. 2021, "Deep RL at the edge of the
statistical precipice").

Scores: one success rate in [0, 1] per (run, condition). A *run* is one replicate of a method (a training seed,
or the single evaluation of a scripted baseline); a *condition* is one (part, board, test case). Each method gets
a matrix ``[runs, conditions]``; every method must cover the same conditions (a comparison on different test
sets would rank nothing).

* IQM: mean of the middle 50 % of the pooled run x condition scores (``rliable.metrics.aggregate_iqm``);
  mean: the plain mean (``aggregate_mean``).
* 95 % CIs: stratified bootstrap (``rliable.library.get_interval_estimates``): within each condition the runs are
  resampled with replacement, ``reps`` times, percentile interval. A method with one run has a zero-width CI:
  its variability over seeds is unknown, and the reports say so.
* Probability of improvement ``P(X > Y) = 1/K sum_k P(X_k > Y_k)`` with ``P(X_k > Y_k)`` the Mann-Whitney U
  statistic over runs of condition ``k`` (ties count 1/2; ``metrics.probability_of_improvement``), with its CI.
* Performance profile: fraction of run x condition scores ``> tau`` for ``tau`` in [0, 1], with bootstrap CIs.
* Seed level (:func:`per_run_means`, :func:`seed_level`): each run collapsed to one score, its mean over the
  conditions, and the same estimates on those ``[runs, 1]`` matrices, so the bootstrap resamples whole runs. The
  stratified bootstrap above resamples runs independently per condition; when a run's conditions move together (a
  good seed is good on every test case) its interval is narrower than the number of seeds justifies. With 3 runs
  the seed-level percentile interval of the mean is [lowest, highest run mean] (each has 1/27 > 2.5 % chance of
  being drawn three times), so two methods' seed-level intervals are disjoint only when every run of one is above
  every run of the other.
* Every method (and every pair) is bootstrapped under its own fresh ``seed``, so its interval depends on its own
  scores only: adding a seed to one method leaves the others' intervals as they were.

rliable is used as is; this module only arranges the project's evaluation rows into its score matrices.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
from rliable import library as rly
from rliable import metrics

__all__ = ["AGGREGATES", "aggregate", "aggregate_with_improvement", "improvement", "performance_profiles", "probability_of_improvement",
           "per_run_means", "score_matrices", "seed_level", "add_bootstrap_arguments", "check_bootstrap_arguments"]

#: name -> aggregate function of an ``[runs, conditions]`` matrix
AGGREGATES = {"iqm": metrics.aggregate_iqm, "mean": metrics.aggregate_mean}


def score_matrices(rows: Sequence[tuple[str, Mapping[str, Any]]], metric: str = "success_rate"
                   ) -> tuple[dict[str, np.ndarray], list[tuple[str, str, int]]]:
    """``({method: [runs, conditions]}, conditions)`` from ``(run, row)`` pairs (``readme_tables.experiment_rows``).

    Conditions are sorted ``(part, board, test_case)``. Raises ValueError when a run lacks a condition that another
    run or method has, or has it twice."""
    cells: dict[str, dict[str, dict[tuple, float]]] = {}
    for run, row in rows:
        cond = (str(row["part"]), str(row["board"]), int(row["test_case"]))
        by_run = cells.setdefault(str(row["method"]), {}).setdefault(str(run), {})
        if cond in by_run:
            raise ValueError(f"method {row['method']!r}, run {run!r}: two rows for condition {cond}")
        by_run[cond] = float(row[metric])
    if not cells:
        raise ValueError("no evaluation rows to aggregate")
    conditions = sorted({c for runs in cells.values() for by_run in runs.values() for c in by_run})
    out = {}
    for method, runs in cells.items():
        for run, by_run in runs.items():
            missing = [c for c in conditions if c not in by_run]
            if missing:
                raise ValueError(f"method {method!r}, run {run!r} lacks conditions {missing}: every run of every "
                                 "method must be evaluated on the same (part, board, test case) set")
        out[method] = np.array([[runs[r][c] for c in conditions] for r in sorted(runs)], dtype=float)
    return out, conditions


@contextmanager
def _global_numpy_seed(seed: int) -> Iterator[None]:
    """rliable 1.2 draws its bootstrap indices from numpy's global RNG (``StratifiedBootstrap.update_indices``
    ignores ``random_state``), so reproducible intervals need that RNG seeded; its state is restored after."""
    state = np.random.get_state()
    np.random.seed(int(seed))
    try:
        yield
    finally:
        np.random.set_state(state)


def aggregate(scores: Mapping[str, np.ndarray], *, reps: int = 2000, seed: int = 0
              ) -> dict[str, dict[str, Any]]:
    """``{method: {"runs", "conditions", "<aggregate>": [point, ci_low, ci_high] for AGGREGATES}}``."""
    names = list(AGGREGATES)

    def func(x: np.ndarray) -> np.ndarray:
        return np.array([AGGREGATES[n](x) for n in names])

    points, cis = _each_method_seeded(scores, lambda s: rly.get_interval_estimates(s, func, reps=int(reps)), seed)
    out = {}
    for method, x in scores.items():
        entry: dict[str, Any] = {"runs": int(x.shape[0]), "conditions": int(x.shape[1])}
        for i, n in enumerate(names):
            entry[n] = [float(points[method][i]), float(cis[method][0, i]), float(cis[method][1, i])]
        out[method] = entry
    return out


def _each_method_seeded(scores: Mapping[str, Any], estimate, seed: int) -> tuple[dict, dict]:
    """``estimate({method: scores})`` (an rliable call returning two dicts) per method, the global RNG reseeded
    before each: rliable draws every method's bootstrap indices from one RNG stream in dict order, so one call for
    all would make a method's interval depend on which methods come before it and how many runs they have."""
    first, second = {}, {}
    for method, x in scores.items():
        with _global_numpy_seed(seed):
            a, b = estimate({method: x})
        first[method], second[method] = a[method], b[method]
    return first, second


def probability_of_improvement(scores_x: np.ndarray, scores_y: np.ndarray) -> float:
    """rliable's ``metrics.probability_of_improvement`` (per condition the Mann-Whitney ``U / (n_x n_y)``, i.e.
    ``P(X > Y) + P(X = Y) / 2`` over run pairs, then the mean over conditions), vectorised: rliable calls scipy's
    ``mannwhitneyu`` once per condition and bootstrap replicate, ~250x slower (tests/test_rliable_stats.py
    checks equality)."""
    diff = scores_x[:, None, :] - scores_y[None, :, :]  # [n_x, n_y, conditions]
    return float(((diff > 0) + 0.5 * (diff == 0)).mean(axis=(0, 1)).mean())


def improvement(scores: Mapping[str, np.ndarray], reference: str, *, reps: int = 2000, seed: int = 0
                ) -> dict[str, list[float]]:
    """``{other: [P(reference > other), ci_low, ci_high]}`` for every other method."""
    if reference not in scores:
        raise KeyError(f"reference method {reference!r} not among {sorted(scores)}")
    pairs = {m: (scores[reference], x) for m, x in scores.items() if m != reference}
    if not pairs:
        return {}
    points, cis = _each_method_seeded(
        pairs, lambda s: rly.get_interval_estimates(s, probability_of_improvement, reps=int(reps)), seed)
    return {m: [float(np.squeeze(points[m])), float(np.squeeze(cis[m][0])), float(np.squeeze(cis[m][1]))]
            for m in pairs}


def aggregate_with_improvement(scores: Mapping[str, np.ndarray], reference: str, *, reps: int = 2000, seed: int = 0
                               ) -> tuple[dict[str, dict[str, Any]], dict[str, list[float]]]:
    """``(aggregate(scores), improvement(scores, reference))``; the second is ``{}`` when `reference` is absent."""
    agg = aggregate(scores, reps=reps, seed=seed)
    return agg, improvement(scores, reference, reps=reps, seed=seed) if reference in scores else {}


def per_run_means(scores: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``{method: [runs, 1]}``: each run's mean score over its conditions."""
    return {m: np.asarray(x, dtype=float).mean(axis=1, keepdims=True) for m, x in scores.items()}


def seed_level(scores: Mapping[str, np.ndarray], reference: str, *, reps: int = 2000, seed: int = 0
               ) -> tuple[dict[str, dict[str, Any]], dict[str, list[float]]]:
    """:func:`aggregate_with_improvement` of :func:`per_run_means`: the mean over runs of each run's mean, and
    ``P(reference > other)`` over run pairs, with CIs that resample whole runs (module docstring). Only the
    ``"mean"`` entry is meant to be read: an IQM of a handful of run means trims nothing below 4 runs."""
    return aggregate_with_improvement(per_run_means(scores), reference, reps=reps, seed=seed)


def performance_profiles(scores: Mapping[str, np.ndarray], taus: np.ndarray, *, reps: int = 2000, seed: int = 0
                         ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """``(profiles {method: [len(taus)]}, cis {method: [2, len(taus)]})``: fraction of scores > tau."""
    return _each_method_seeded(
        scores, lambda s: rly.create_performance_profile(s, np.asarray(taus), reps=int(reps)), seed)


def add_bootstrap_arguments(parser, results_default: str) -> None:
    """The `--results`, `--reps` and `--seed` options shared by the scripts that aggregate with rliable."""
    parser.add_argument("--results", default=results_default, help="results root (default: the repo's results/)")
    parser.add_argument("--reps", type=int, default=2000, help="bootstrap replications (default 2000)")
    parser.add_argument("--seed", type=int, default=0, help="bootstrap seed (default 0)")


def check_bootstrap_arguments(parser, args) -> None:
    if args.reps < 100:
        parser.error(f"--reps must be >= 100 for a 95 % interval, got {args.reps}")

