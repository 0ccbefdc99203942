"""rliable aggregation of evaluation rows (pipelines/rliable_stats.py, pipelines/aggregate_report.py)."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from peginsert.pipelines.evaluation import write_csv
from peginsert.pipelines.rliable_stats import (
    aggregate,
    improvement,
    per_run_means,
    performance_profiles,
    score_matrices,
    seed_level,
)

ROOT = Path(__file__).resolve().parents[1]


def _row(method, tc, rate, seed=0, part="part1", board="pcb1"):
    s = round(100 * rate)
    return {"method": method, "part": part, "board": board, "test_case": tc, "l_xy_mm": 0.0, "l_psi_deg": 0.0,
            "trials": 100, "successes": s, "success_rate": s / 100, "mean_time_s": 1.0 if s else math.nan,
            "std_time_s": 0.0, "seed": seed}


X = np.array([[1.0, 0.5, 0.9], [0.8, 0.2, 0.9], [0.6, 0.7, 0.1]])  # 3 runs x 3 conditions
Y = np.array([[0.9, 0.5, 0.3], [0.8, 0.1, 0.4]])


def test_score_matrices_order_runs_and_conditions():
    rows = [(f"seed{r}", _row("a", tc, X[r, tc - 1])) for r in (2, 0, 1) for tc in (3, 1, 2)]
    scores, conds = score_matrices(rows)
    assert conds == [("part1", "pcb1", 1), ("part1", "pcb1", 2), ("part1", "pcb1", 3)]
    np.testing.assert_allclose(scores["a"], X)


def test_score_matrices_reject_missing_and_duplicate_conditions():
    rows = [("seed0", _row("a", 1, 1.0)), ("seed0", _row("a", 2, 1.0)), ("seed0", _row("b", 1, 0.5))]
    with pytest.raises(ValueError, match=r"'b', run 'seed0' lacks conditions \[\('part1', 'pcb1', 2\)\]"):
        score_matrices(rows)
    with pytest.raises(ValueError, match="two rows"):
        score_matrices([("s", _row("a", 1, 1.0)), ("s", _row("a", 1, 0.5))])


def test_aggregate_points_equal_independent_estimates_and_cis_bracket_them():
    out = aggregate({"x": X, "one_run": X[:1]}, reps=500, seed=3)
    point, lo, hi = out["x"]["iqm"]
    assert point == pytest.approx(stats.trim_mean(X.ravel(), 0.25))
    assert out["x"]["mean"][0] == pytest.approx(X.mean())
    assert lo <= point <= hi and hi - lo > 0
    assert out["x"]["runs"] == 3 and out["x"]["conditions"] == 3
    # one run: resampling runs within a condition changes nothing
    _, lo1, hi1 = out["one_run"]["mean"]
    assert lo1 == pytest.approx(hi1) == pytest.approx(X[0].mean())
    assert aggregate({"x": X}, reps=500, seed=3) == aggregate({"x": X}, reps=500, seed=3)


def test_a_methods_intervals_do_not_depend_on_the_other_methods():
    """Adding a seed to one method (or a new method before it) must leave every other method's CIs unchanged."""
    Z = np.array([[0.2, 0.3, 0.9], [0.0, 0.6, 0.4], [0.5, 0.5, 0.5], [1.0, 0.1, 0.0]])
    alone = aggregate({"x": X}, reps=300, seed=1)["x"]
    for others in ({"z": Z}, {"z": Z[:2]}, {"y": Y, "z": Z}):
        assert aggregate({**others, "x": X}, reps=300, seed=1)["x"] == alone
    pair = improvement({"x": X, "y": Y}, "x", reps=300, seed=1)["y"]
    assert improvement({"x": X, "z": Z, "y": Y}, "x", reps=300, seed=1)["y"] == pair
    taus = np.linspace(0, 1, 5)
    _, cis_alone = performance_profiles({"x": X}, taus, reps=300, seed=1)
    _, cis_with = performance_profiles({"z": Z, "x": X}, taus, reps=300, seed=1)
    np.testing.assert_array_equal(cis_with["x"], cis_alone["x"])


def test_probability_of_improvement_is_the_mean_mann_whitney_statistic():
    expected = np.mean([np.mean([(xi > yj) + 0.5 * (xi == yj) for xi in X[:, k] for yj in Y[:, k]])
                        for k in range(X.shape[1])])
    out = improvement({"x": X, "y": Y}, "x", reps=500, seed=0)
    assert set(out) == {"y"}
    assert out["y"][0] == pytest.approx(expected)
    assert out["y"][1] <= expected <= out["y"][2]
    with pytest.raises(KeyError, match="'z'"):
        improvement({"x": X}, "z")


def test_performance_profile_is_the_fraction_above_tau():
    taus = np.array([0.0, 0.5, 0.85, 1.0])
    profiles, cis = performance_profiles({"x": X}, taus, reps=200, seed=0)
    np.testing.assert_allclose(profiles["x"], [(X > t).mean() for t in taus])
    assert cis["x"].shape == (2, len(taus))


def test_aggregate_results_script_writes_summary_table_and_plots(tmp_path):
    root = tmp_path / "results"
    write_csv([_row("straight_down", tc, r) for tc, r in ((1, 0.1), (2, 0.0))], root / "base" / "eval.csv")
    for k, (r1, r2) in enumerate([(1.0, 0.9), (0.8, 0.95), (0.9, 1.0)]):
        write_csv([_row("sac_cpu", 1, r1, seed=k), _row("sac_cpu", 2, r2, seed=k)],
                  root / "sac" / f"seed{k}" / "eval.csv")
    out = tmp_path / "agg"
    cmd = [sys.executable, str(ROOT / "scripts" / "aggregate_results.py"), "--results", str(root), "--experiments",
           "base", "sac", "--reference", "sac_cpu", "--out", str(out), "--reps", "200"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["methods"]["sac_cpu"]["runs"] == 3 and summary["methods"]["straight_down"]["runs"] == 1
    assert summary["methods"]["sac_cpu"]["mean"][0] == pytest.approx(np.mean([1.0, 0.9, 0.8, 0.95, 0.9, 1.0]))
    assert summary["improvement"]["straight_down"][0] == pytest.approx(1.0)
    table = (out / "table.md").read_text().splitlines()
    assert table[2].startswith("| SAC, cameras (sac_cpu) | 3 | 94 [")  # IQM: trim_mean 0.25 = 0.9375; best first
    assert table[3].startswith("| Straight down | 1 | 5 [5, 5] |")
    assert (out / "intervals.png").stat().st_size > 0 and (out / "profiles.png").stat().st_size > 0
    bad = subprocess.run(cmd[:-4] + ["--reference", "nope", "--out", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert bad.returncode == 2 and "reference method 'nope'" in bad.stderr


def test_vectorised_probability_of_improvement_equals_rliables():
    from rliable import metrics

    from peginsert.pipelines.rliable_stats import probability_of_improvement

    rng = np.random.default_rng(0)
    for shape_x, shape_y in (((3, 5), (2, 5)), ((4, 1), (4, 1)), ((1, 7), (3, 7))):
        x = rng.integers(0, 5, shape_x) / 4  # coarse values: many ties
        y = rng.integers(0, 5, shape_y) / 4
        assert probability_of_improvement(x, y) == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-12)
    assert probability_of_improvement(X, X) == pytest.approx(0.5)


def test_seed_level_resamples_whole_runs():
    means_x, means_y = X.mean(axis=1), Y.mean(axis=1)
    np.testing.assert_allclose(per_run_means({"x": X})["x"], means_x[:, None])
    agg, imp = seed_level({"x": X, "y": Y}, "x", reps=2000, seed=0)
    assert agg["x"]["runs"] == 3 and agg["x"]["conditions"] == 1
    # 3 runs: each run mean is drawn three times with probability 1/27 > 2.5 %, so the interval is their range
    assert agg["x"]["mean"] == pytest.approx([means_x.mean(), means_x.min(), means_x.max()])
    expected = np.mean([(a > b) + 0.5 * (a == b) for a in means_x for b in means_y])
    assert imp["y"][0] == pytest.approx(expected) and imp["y"][1] <= expected <= imp["y"][2]
    # narrower per condition than per seed when the runs' conditions move together
    together = np.array([[0.2, 0.3, 0.25], [0.5, 0.6, 0.55], [0.8, 0.9, 0.85]])
    _, lo_c, hi_c = aggregate({"t": together}, reps=2000, seed=0)["t"]["mean"]
    _, lo_s, hi_s = seed_level({"t": together}, "t", reps=2000, seed=0)[0]["t"]["mean"]
    assert hi_c - lo_c < hi_s - lo_s
