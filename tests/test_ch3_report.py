"""Chapter 3 report (pipelines/ch3_report.py, scripts/ch3_report.py) on a synthetic results tree."""

import importlib.util
import json
import math
import shutil
from pathlib import Path

import pytest

from peginsert.pipelines.ch3_report import evaluate_checks, load_preset, vision_vs_state, wilson_interval
from peginsert.pipelines.evaluation import write_csv

ROOT = Path(__file__).resolve().parents[1]
NAN = math.nan


def _script(name):
    spec = importlib.util.spec_from_file_location(f"_{name}", ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


run_experiment = _script("run_experiment")  # the layout is the one its collect / merge_eval write


def _rows(method, rates, times, seed=0):
    return [{"method": method, "part": "part1", "board": "pcb1", "test_case": tc, "l_xy_mm": 0.0, "l_psi_deg": 0.0,
             "trials": 100, "successes": s, "success_rate": s / 100, "mean_time_s": t if s else NAN,
             "std_time_s": 0.0 if s else NAN, "seed": seed}
            for tc, (s, t) in enumerate(zip(rates, times), start=1)]


def _history(reach, steps=10000, every=1000):
    """Rolling success below 0.8 until env step `reach` (None: never, capped at 0.85), 0.92 from there;
    wall time 0.3 s per env step; a loss column that starts late (empty fields in history.csv)."""
    rows = []
    for k in range(every, steps + 1, every):
        if reach is None:
            rate = min(0.85, 0.1 + 0.7 * k / steps + 0.1 * (k == steps))
        else:
            rate = 0.92 if k >= reach else 0.1 + 0.7 * k / reach
        row = {"env_steps": k, "updates": k // 2, "wall_time_s": 0.3 * k, "train/success_rate": rate,
               "train/episodes": k // 50}
        if k >= 3 * every:
            row["loss/actor"] = -1.0
        rows.append(row)
    return rows


def _experiment(root, name, runs, tmp):
    """results/<name>/ as scripts/run_experiment.py fills it: {label: (eval rows, history or None)}."""
    for label, (rows, history) in runs.items():
        run_dir = tmp / "outputs" / name / label
        run_dir.mkdir(parents=True)
        write_csv(rows, run_dir / "eval.csv")
        if history is not None:
            (run_dir / "history.json").write_text(json.dumps(history))
            (run_dir / "summary.json").write_text(json.dumps({"env_steps": history[-1]["env_steps"],
                                                              "wall_time_s": history[-1]["wall_time_s"]}))
        run_experiment.collect(run_dir, root / name / label)
    run_experiment.merge_eval(root / name, list(runs))


SD_T = [0.64, 0.7, 0.7, 0.72, 0.72, 0.7, 0.7]


@pytest.fixture()
def results(tmp_path):
    root = tmp_path / "results"
    _experiment(root, "baselines_thesis", {
        "straight_down": (_rows("straight_down", [100, 1, 0, 66, 24, 1, 0], SD_T), None),
        "pose_servo": (_rows("pose_servo", [100, 100, 99, 98, 100, 100, 100], [0.5] * 7), None)}, tmp_path)
    state_t = [[1.0, 1.0, 3.0, 1.0, 2.0, 2.5, 3.0], [1.0, 1.0, 3.2, 1.0, 2.0, 2.5, 3.5],
               [1.0, 1.0, 3.4, 1.0, 2.0, 2.5, 9.9]]
    _experiment(root, "sac_state_thesis", {
        f"seed{k}": (_rows("sac_state", [95, 95, 95, 95, 95, 95, 0 if k == 2 else 90], state_t[k], seed=0),
                     _history(reach)) for k, reach in enumerate([6000, 8000, None])}, tmp_path)
    cpu_t = [[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 4.0], [1.0, 1.0, 1.2, 1.0, 1.0, 1.0, 4.5],
             [1.0, 1.0, 1.4, 1.0, 1.0, 1.0, 5.0]]
    _experiment(root, "sac_cpu_thesis", {
        f"seed{k}": (_rows("sac_cpu", [99] * 7, cpu_t[k]), _history(reach))
        for k, reach in enumerate([2000, 3000, 4000])}, tmp_path)

    _experiment(root, "baselines_realistic", {
        "straight_down": (_rows("straight_down", [30, 1, 0, 20, 10, 1, 0], SD_T), None),
        "random_search": (_rows("random_search", [60, 10, 5, 30, 10, 4, 2], [3.0] * 7), None),
        "spiral_search": (_rows("spiral_search", [62, 12, 6, 28, 12, 5, 6], [2.5] * 7), None),
        "pose_servo": (_rows("pose_servo", [45, 30, 20, 25, 20, 15, 3], [0.5] * 7), None)}, tmp_path)
    cpu = [[88, 88, 80, 95, 70, 50, 5], [92, 90, 85, 95, 80, 60, 6], [97, 92, 90, 95, 90, 70, 7]]
    _experiment(root, "sac_cpu_realistic", {
        f"seed{k}": (_rows("sac_cpu", cpu[k], [1.0 + 0.2 * k] + [2.0] * 6), _history(reach))
        for k, reach in enumerate([5000, None, 7000])}, tmp_path)
    # sac_state_realistic is missing: skipped with a note
    return root


def _line(text, start):
    lines = [ln for ln in text.splitlines() if ln.startswith(start)]
    assert len(lines) == 1, (start, lines)
    return lines[0]


def test_report(results, tmp_path, capsys):
    out = tmp_path / "chapter3"
    assert _script("ch3_report").main(["--results", str(results), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"note: realistic: no {results / 'sac_state_realistic'}/ (or nothing in it): skipped" in printed
    md = (out / "report.md").read_text()
    realistic = md[md.index("## Uncertainty preset `realistic`"):]
    thesis = md[md.index("## Uncertainty preset `thesis`"):md.index("## Uncertainty preset `realistic`")]
    assert "`sac_state_realistic` (missing: skipped)" in realistic
    assert "`sac_cpu_realistic` (3 runs: seed0, seed1, seed2)" in realistic

    # per-test-case tables (readme_tables formatting): baselines one value, agents mean (min–max) over seeds
    assert "| Straight down | 1 | 30 | 1 | 0 | 20 | 10 | 1 | 0 |" in realistic
    assert "| Pose servo | 1 | 45 | 30 | 20 | 25 | 20 | 15 | 3 |" in realistic
    assert ("| SAC, cameras (sac_cpu) | 3 | 92 (88–97) | 90 (88–92) | 85 (80–90) | 95 (95–95) | 80 (70–90) | "
            "60 (50–70) | 6 (5–7) |") in realistic
    assert ("| SAC, cameras (sac_cpu) | 3 | 1.20 (1.00–1.40) | 2.00 (2.00–2.00) | 2.00 (2.00–2.00) | "
            "2.00 (2.00–2.00) | 2.00 (2.00–2.00) | 2.00 (2.00–2.00) | 2.00 (2.00–2.00) |") in realistic
    assert "| Straight down | 1 | 0.64 | 0.70 | - | 0.72 | 0.72 | 0.70 | - |" in thesis
    assert "| SAC, state (sac_state) | 3 | 95 (95–95) | 95 (95–95) | 95 (95–95) | 95 (95–95) | 95 (95–95) | " \
           "95 (95–95) | 60 (0–90) |" in thesis

    # acceptance checks: one passing (thesis), failing and passing ones (realistic)
    assert _line(thesis, "- pose_servo >= 98 %").endswith(
        "on every test case: TC1 100, TC2 100, TC3 99, TC4 98, TC5 100, TC6 100, TC7 100 → **PASS**")
    assert _line(realistic, "- pose_servo and straight_down <= 40 %") == (
        "- pose_servo and straight_down <= 40 % on TC1: pose_servo TC1 45; straight_down TC1 30; "
        "fails: pose_servo TC1 45 > 40 → **FAIL**")
    assert _line(realistic, "- random_search and spiral_search").endswith(
        "spiral_search TC3 6 (6/100, 95 % CI 2.8–12.5) <= TC2 12 (12/100, 95 % CI 7.0–19.8), "
        "TC7 6 (6/100, 95 % CI 2.8–12.5) > TC6 5 (5/100, 95 % CI 2.2–11.2); "
        "fails: spiral_search TC7 6 (6/100, 95 % CI 2.8–12.5) > TC6 5 (5/100, 95 % CI 2.2–11.2) → **FAIL**")
    beats = _line(realistic, "- sac_cpu (mean over 3 seeds) > every baseline")
    assert "TC1 92.3 vs 62 (spiral_search)" in beats
    assert beats.endswith("; fails: TC7 6 <= spiral_search 6 → **FAIL**")  # strictly greater
    assert _line(realistic, "- sac_cpu (mean over 3 seeds) >= 90 %") == (
        "- sac_cpu (mean over 3 seeds) >= 90 % on TC1, TC2, TC4: TC1 92.3, TC2 90, TC4 95 → **PASS**")

    # vision vs state: first reaching 0.9 per seed (env steps, minutes), mean, large-disturbance times
    assert "| SAC, cameras (sac_cpu) | seed0 | 2000 | 10.0 | 10000 |" in thesis
    assert "| SAC, cameras (sac_cpu) | **mean** | 3000 | 15.0 | |" in thesis
    assert "| SAC, state (sac_state) | seed1 | 8000 | 40.0 | 10000 |" in thesis
    assert "| SAC, state (sac_state) | seed2 | never | never | 10000 |" in thesis
    assert "| SAC, state (sac_state) | **mean** | never (2 of 3 seeds reached; mean of those 7000) | never | |" in thesis
    assert "| SAC, state (sac_state) | 3.20 (3.00–3.40) | 2.00 (2.00–2.00) | 3.25 (3.00–3.50) |" in thesis
    assert "| SAC, cameras (sac_cpu) | 1.20 (1.00–1.40) | 1.00 (1.00–1.00) | 4.50 (4.00–5.00) |" in thesis
    assert "vision faster in env steps: **yes**" in thesis
    assert "vision shorter on every large-disturbance case: **no (not on TC7)**" in thesis
    assert "**partly reproduced** for the `thesis` preset" in thesis
    assert "| SAC, cameras (sac_cpu) | seed1 | never | never | 10000 |" in realistic
    assert "**cannot tell** (data missing) for the `realistic` preset" in realistic

    summary = json.loads((out / "summary.json").read_text())
    status = {c["id"]: c["status"] for p in summary["presets"].values() for c in p["checks"]}
    assert status == {"pose_servo_ge_98_every_tc": "PASS", "pose_servo_straight_down_le_40_tc1": "FAIL",
                      "searches_tc3_le_tc2_tc7_le_tc6": "FAIL", "sac_cpu_beats_every_baseline": "FAIL",
                      "sac_cpu_ge_90_tc1_tc2_tc4": "PASS"}
    vs = summary["presets"]["thesis"]["vision_vs_state"]
    assert {r: v["env_steps"] for r, v in vs["first_reaching"]["sac_cpu"]["runs"].items()} == \
        {"seed0": 2000, "seed1": 3000, "seed2": 4000}
    assert {r: v["env_steps"] for r, v in vs["first_reaching"]["sac_state"]["runs"].items()} == \
        {"seed0": 6000, "seed1": 8000, "seed2": None}
    assert vs["first_reaching"]["sac_cpu"]["mean_env_steps"] == 3000
    assert vs["first_reaching"]["sac_state"]["mean_env_steps"] is None
    assert vs["reproduced"] == "partly" and vs["cases_not_shorter"] == ["TC7"]
    assert summary["presets"]["realistic"]["experiments"]["sac_state_realistic"] is None
    cell = summary["presets"]["realistic"]["cells"]["sac_cpu"]["TC1"]["success_rate_pct"]
    assert cell["runs"] == {"seed0": 88.0, "seed1": 92.0, "seed2": 97.0} and cell["min"] == 88.0

    for name in ("test_cases_thesis", "test_cases_realistic", "learning_curves_thesis", "learning_curves_realistic"):
        png = out / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
        assert f"]({name}.png)" in md


def test_checks_fail_and_skip(results):
    # thesis: pose_servo below 98 % on one case fails and names it
    _experiment(results, "baselines_thesis_bad", {
        "pose_servo": (_rows("pose_servo", [100, 100, 99, 97, 100, 100, 100], [0.5] * 7), None)}, results.parent)
    shutil.rmtree(results / "baselines_thesis")
    (results / "baselines_thesis_bad").rename(results / "baselines_thesis")
    [check] = evaluate_checks(load_preset(results, "thesis"))
    assert check.status == "FAIL" and check.failures == ["pose_servo TC4 97 < 98"]

    # realistic without the camera agent: its checks are skipped, never passed, and nothing is invented
    shutil.rmtree(results / "sac_cpu_realistic")
    notes = []
    data = load_preset(results, "realistic", notes)
    checks = {c.id: c for c in evaluate_checks(data)}
    assert checks["sac_cpu_beats_every_baseline"].status == "SKIP"
    assert checks["sac_cpu_ge_90_tc1_tc2_tc4"].status == "SKIP"
    assert "results/sac_cpu_realistic/" in checks["sac_cpu_ge_90_tc1_tc2_tc4"].missing
    assert checks["pose_servo_straight_down_le_40_tc1"].status == "FAIL"
    assert any("sac_cpu_realistic" in n for n in notes)
    assert vision_vs_state(data)["reproduced"] is None


def test_vision_faster_when_more_seeds_converge(tmp_path):
    """2 of 3 camera seeds reach 0.9 and no state seed does: both means are "never", vision still converges
    faster (more seeds reach); equal fractions fall back to the mean env steps of the seeds that reached."""
    root = tmp_path / "results"
    for name, method, reaches in (("sac_cpu_realistic", "sac_cpu", [5000, None, 7000]),
                                  ("sac_state_realistic", "sac_state", [None, None, None])):
        _experiment(root, name, {f"seed{k}": (_rows(method, [50] * 7, [2.0] * 7), _history(reach))
                                 for k, reach in enumerate(reaches)}, tmp_path)
    assert vision_vs_state(load_preset(root, "realistic"))["vision_converges_faster"] is True
    shutil.rmtree(root / "sac_state_realistic")
    _experiment(root, "sac_state_realistic", {f"seed{k}": (_rows("sac_state", [50] * 7, [2.0] * 7), _history(r))
                                              for k, r in enumerate([3000, None, 4000])}, tmp_path / "again")
    assert vision_vs_state(load_preset(root, "realistic"))["vision_converges_faster"] is False


def test_an_experiment_can_replace_a_default_one(results, tmp_path, capsys):
    """--experiment sac_cpu_realistic=sac_cpu_realistic_30k: the checks read the replacement's rows and the
    report names it; the default experiment's rows are not read. An unknown default name is an error."""
    _experiment(results, "sac_cpu_realistic_30k", {
        f"seed{k}": (_rows("sac_cpu", [80 + k] * 7, [1.0] * 7), _history(4000)) for k in range(2)}, tmp_path / "30k")
    out = tmp_path / "chapter3_30k"
    main = _script("ch3_report").main
    assert main(["--results", str(results), "--out", str(out), "--presets", "realistic",
                 "--experiment", "sac_cpu_realistic=sac_cpu_realistic_30k"]) == 0
    md = (out / "report.md").read_text()
    assert "`sac_cpu_realistic_30k` (2 runs: seed0, seed1)" in md and "`sac_cpu_realistic` (" not in md
    assert _line(md, "- sac_cpu (mean over 2 seeds) >= 90 %") == (
        "- sac_cpu (mean over 2 seeds) >= 90 % on TC1, TC2, TC4: TC1 80.5, TC2 80.5, TC4 80.5; "
        "fails: sac_cpu TC1 80.5 < 90, sac_cpu TC2 80.5 < 90, sac_cpu TC4 80.5 < 90 → **FAIL**")
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["presets"]["realistic"]["experiments"]) == \
        {"baselines_realistic", "sac_state_realistic", "sac_cpu_realistic_30k"}

    capsys.readouterr()
    assert main(["--results", str(results), "--out", str(out), "--experiment", "sac_cpu_hard=x"]) == 1
    err = capsys.readouterr().err
    assert "cannot replace experiment(s) ['sac_cpu_hard']" in err and "sac_cpu_realistic" in err
    with pytest.raises(SystemExit):
        main(["--results", str(results), "--out", str(out), "--experiment", "sac_cpu_realistic"])


def test_wilson_interval_matches_the_textbook_values():
    # Wilson (1927) score interval, z = 1.96: 5/10 -> 23.66-76.34 %, 0/10 -> 0-27.75 %, 10/10 -> 72.25-100 %
    assert wilson_interval(5, 10) == pytest.approx((23.66, 76.34), abs=0.01)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 27.75), abs=0.01)
    assert wilson_interval(10, 10) == pytest.approx((72.25, 100.0), abs=0.01)
    with pytest.raises(ValueError, match="trials must be > 0, got 0"):
        wilson_interval(0, 0)
