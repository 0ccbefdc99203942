"""Evaluation pipeline over the thesis test cases (pipelines/evaluation.py, eval_report.py, configs)."""

import math
from pathlib import Path

import pytest

from peginsert.components.baselines import RandomSearch, SpiralSearch, StraightDown
from peginsert.pipelines.evaluation import (
    COLUMNS,
    baseline_kwargs_from_env,
    evaluate,
    load_rows,
    markdown_table,
    plot_test_cases,
    trial_seed,
    write_csv,
    write_markdown_table,
)

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _random_search(env):
    return RandomSearch(**baseline_kwargs_from_env(env))


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], float) and math.isnan(a[k]):
            assert math.isnan(b[k]), k
        else:
            assert a[k] == b[k], k


@pytest.fixture(scope="module")
def rows():
    return evaluate(_random_search, parts=["part1"], boards=[None], test_cases=[1, 3], trials=3, seed=5,
                    env_kwargs={"grasp_noise_mm": 0.3}, method_name="random_search", progress=False)


def test_rows_have_the_columns_and_consistent_metrics(rows):
    assert len(rows) == 2
    for row in rows:
        assert tuple(row) == COLUMNS
        assert row["part"] == "part1" and row["board"] == "pcb1" and row["trials"] == 3 and row["seed"] == 5
        assert row["success_rate"] == row["successes"] / row["trials"]
        if row["successes"]:
            assert 0.0 < row["mean_time_s"] <= 10.0 and row["std_time_s"] >= 0.0
            assert round(row["mean_time_s"] * 10 * row["successes"]) == pytest.approx(
                row["mean_time_s"] * 10 * row["successes"], abs=1e-6)  # whole steps x 0.1 s
        else:
            assert math.isnan(row["mean_time_s"]) and math.isnan(row["std_time_s"])
    assert [(r["test_case"], r["l_xy_mm"], r["l_psi_deg"]) for r in rows] == [(1, 0.0, 0.0), (3, 10.0, 0.0)]


def test_same_seed_same_rows(rows):
    again = evaluate(_random_search, parts=["part1"], boards=[None], test_cases=[1, 3], trials=3, seed=5,
                     env_kwargs={"grasp_noise_mm": 0.3}, method_name="random_search", progress=False)
    for a, b in zip(rows, again, strict=True):
        _same(a, b)


def test_straight_down_succeeds_on_tc1():
    rows = evaluate(lambda env: StraightDown(**baseline_kwargs_from_env(env)), ["part1"], ["pcb1"], [1], trials=2,
                    seed=0, env_kwargs={"grasp_noise_mm": 0, "grasp_noise_deg": 0}, method_name="sd", progress=False)
    assert rows[0]["successes"] == 2 and rows[0]["std_time_s"] == 0.0 and rows[0]["mean_time_s"] < 1.5


def test_trial_seeds_are_deterministic_and_distinct():
    assert trial_seed(0, "part1", "pcb1", 1, 0) == trial_seed(0, "part1", "pcb1", 1, 0)
    seeds = {trial_seed(s, p, "pcb1", tc, i) for s in (0, 1) for p in ("part1", "part2") for tc in (1, 2)
             for i in range(5)}
    assert len(seeds) == 40


def test_evaluate_rejects_bad_arguments():
    with pytest.raises(ValueError, match="trials"):
        evaluate(_random_search, ["part1"], [None], [1], trials=0, seed=0, progress=False)
    with pytest.raises(ValueError, match="test_case"):
        evaluate(_random_search, ["part1"], [None], [1], trials=1, seed=0, env_kwargs={"test_case": 2},
                 progress=False)
    with pytest.raises(ValueError, match="part"):
        evaluate(_random_search, ["no_such_part"], [None], [1], trials=1, seed=0, progress=False)


def _synthetic():
    base = dict(part="part1", board="pcb1", l_xy_mm=0.0, l_psi_deg=0.0, trials=4, seed=0)
    return [
        dict(method="straight_down", test_case=1, successes=4, success_rate=1.0, mean_time_s=0.65, std_time_s=0.05,
             **base),
        dict(method="straight_down", test_case=2, successes=0, success_rate=0.0, mean_time_s=math.nan,
             std_time_s=math.nan, **base),
        dict(method="spiral_search", test_case=1, successes=3, success_rate=0.75, mean_time_s=1.0, std_time_s=0.1,
             **base),
        dict(method="spiral_search", test_case=2, successes=1, success_rate=0.25, mean_time_s=5.3, std_time_s=0.0,
             **base),
    ]


def test_outputs_round_trip_and_are_written(tmp_path, rows):
    synthetic = [{c: r[c] for c in COLUMNS} for r in _synthetic()]
    write_csv(synthetic, tmp_path / "a" / "eval.csv")
    write_csv(rows, tmp_path / "b" / "eval.csv")
    merged = load_rows([tmp_path / "a" / "eval.csv", tmp_path / "b" / "eval.csv"])
    assert len(merged) == len(synthetic) + len(rows)
    for a, b in zip(synthetic + rows, merged, strict=True):
        _same(dict(a), b)
    text = markdown_table(merged)
    assert "Success rate [%]" in text and "Mean time [s]" in text
    assert "| **Straight down** | 100 | 0 |" in text and "| **Straight down** | 0.65 | - |" in text
    assert "| **Spiral search** | 75 | 25 |" in text
    md = write_markdown_table(merged, tmp_path / "eval.md")
    png = plot_test_cases(merged, tmp_path / "eval.png")
    assert md.read_text() == text
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    with pytest.raises(ValueError, match="missing columns"):
        (tmp_path / "bad.csv").write_text("x,y\n1,2\n")
        load_rows(tmp_path / "bad.csv")


@pytest.mark.parametrize("name, cls", [("straight_down", StraightDown), ("random_search", RandomSearch),
                                       ("spiral_search", SpiralSearch)])
def test_policy_configs_instantiate(name, cls):
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    with initialize_config_dir(config_dir=str(CONFIGS), version_base=None):
        cfg = compose(config_name="evaluate", overrides=[f"policy={name}", "env.part=part2"])
    policy = instantiate(cfg.policy, action_limits=(1.0, 1.0, 1.0, 0.5), stiffness_z=500.0)()
    assert type(policy) is cls and policy.action_limits == (1.0, 1.0, 1.0, 0.5) and policy.stiffness_z == 500.0
    assert cfg.env.part == "part2" and cfg.env.pixels is False and cfg.eval.trials == 100
    assert list(cfg.eval.test_cases) == [1, 2, 3, 4, 5, 6, 7]
