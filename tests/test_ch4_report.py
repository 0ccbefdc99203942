"""The chapter-4 report: tables against an independent computation, missing methods named, ranking verdicts."""

from __future__ import annotations

import json
import math
import runpy
from pathlib import Path

import numpy as np
import pytest

from peginsert.pipelines.action_sensitivity import write_sensitivity_rows
from peginsert.pipelines.ch4_report import (
    BUDGET_RUNS,
    EXPERIMENTS,
    FUSION_VARIANTS,
    TRAINED_ELSEWHERE,
    adaptation_colours,
    meets_finetune_target,
    ranking_verdicts,
    scenario_table,
    write_report,
)
from peginsert.pipelines.evaluation import write_csv
from peginsert.pipelines.occlusion import wilson_interval
from peginsert.pipelines.transfer import SCENARIOS, THESIS_TABLES

ROOT = Path(__file__).resolve().parents[1]


def _row(method, part, board, rate, seed, tc=1, time_s=2.0):
    s = round(20 * rate)
    return {"method": method, "part": part, "board": board, "test_case": tc, "l_xy_mm": 0.0, "l_psi_deg": 0.0,
            "trials": 20, "successes": s, "success_rate": s / 20, "mean_time_s": time_s if s else math.nan,
            "std_time_s": 0.0, "seed": seed}


def _write_run(root: Path, experiment: str, method: str, seed: int, rate: float) -> None:
    """One finished run: 7 test cases and the three scenarios, every object at `rate` (+0.05 per object index)."""
    run = root / experiment / f"seed{seed}"
    write_csv([_row(method, "part1", "pcb1", rate, seed, tc=tc) for tc in range(1, 8)], run / "eval.csv")
    for name, spec in SCENARIOS.items():
        rows = []
        for i, c in enumerate(THESIS_TABLES[name]["columns"]):
            part, board = (spec.parts[0], c) if spec.column == "board" else (c, spec.boards[0] or "default")
            rows.append(_row(method, part, board, min(1.0, rate + 0.05 * i), seed))
        write_csv(rows, run / "transfer" / name / "eval.csv")


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    root = tmp_path_factory.mktemp("results")
    for seed, rate in enumerate((0.9, 0.8, 1.0)):
        _write_run(root, EXPERIMENTS["MVDeepMDP"], "mvdeepmdp_cpu", seed, rate)
    for seed, rate in enumerate((0.1, 0.2)):
        _write_run(root, EXPERIMENTS["DrQ"], "drq_cpu", seed, rate)
    adapted = {"method": "drq_cpu", "window": 10, "zero_shot_tc1": {"part2": 0.1},
               "parts": [{"part": "part2", "episodes": 12, "env_steps": 600, "wall_time_s": 60.0,
                          "episodes_to_first_100": 12, "final_success_tc1": 0.95, "final_trials": 20,
                          "successes": [0.0, 0.0] + [1.0] * 10}]}
    (root / EXPERIMENTS["DrQ"] / "seed0" / "adaptation").mkdir(parents=True)
    (root / EXPERIMENTS["DrQ"] / "seed0" / "adaptation" / "summary.json").write_text(json.dumps(adapted))
    recipe = dict(adapted, parts=[dict(adapted["parts"][0], episodes_to_first_100=None, final_success_tc1=0.4)])
    (root / EXPERIMENTS["DrQ"] / "seed0" / "adaptation_keep_buffer_utd10_30ep").mkdir(parents=True)
    (root / EXPERIMENTS["DrQ"] / "seed0" / "adaptation_keep_buffer_utd10_30ep" / "summary.json").write_text(
        json.dumps(recipe))
    pad_probe = root / BUDGET_RUNS["PAD, SAC's protocol, 1 px shift"] / "seed0" / "adaptation"
    pad_probe.mkdir(parents=True)
    pad_part = dict(adapted["parts"][0], pad={"steps": 1000, "final_success_tc1": 0.35, "final_trials": 20})
    (pad_probe / "summary.json").write_text(json.dumps(dict(adapted, method="pad_cpu", parts=[pad_part])))
    naive = root / FUSION_VARIANTS["MVDeepMDP, naive"] / "seed0" / "adaptation_thesis_30ep"
    naive.mkdir(parents=True)
    (naive / "summary.json").write_text(json.dumps(dict(recipe, method="mvdeepmdp_cpu")))
    for experiment, values in ((EXPERIMENTS["MVDeepMDP"], (0.05, 0.15)), (EXPERIMENTS["DrQ"], (0.4,))):
        for seed, value in enumerate(values):
            (root / experiment / f"seed{seed}" / "latents").mkdir(parents=True, exist_ok=True)
            (root / experiment / f"seed{seed}" / "latents" / "separation.csv").write_text(
                f"label,source,latents,dims,parts,silhouette\nx,run,140,50,7,{value}\n")
    # learning curves: DrQ seed0 updates 0.2 per env step; the chapter-3 SAC run 0.3 (as history.csv holds them)
    # (env steps, updates, success, own CPU seconds: "" for a run from before cpu_time_s was recorded)
    curves = {EXPERIMENTS["DrQ"]: [(5000, 1000, 0.1, 400), (10000, 2000, 0.2, 810), (20000, 3900, 0.3, 1650)],
              BUDGET_RUNS["SAC, chapter-3 runs"]: [(500, 0, "", ""), (4000, 1000, 0.1, ""), (7000, 2000, 0.16, ""),
                                                  (14000, 4100, 0.8, ""), (20000, 6000, 1.0, "")]}
    # an evaluated probe (its 7 test cases) and one that only has a curve
    probe_run = root / BUDGET_RUNS["DeepMDP, SAC's protocol, no transition term"] / "seed0"
    write_csv([_row("deepmdp_cpu", "part1", "pcb1", 0.95, 0, tc=tc) for tc in range(1, 8)], probe_run / "eval.csv")
    write_csv([_row("mvdeepmdp_cpu", "part1", "pcb1", 0.85, 0, tc=tc) for tc in range(1, 8)],
              root / FUSION_VARIANTS["MVDeepMDP, naive"] / "seed0" / "eval.csv")
    for experiment, rows in curves.items():
        (root / experiment / "seed0").mkdir(parents=True, exist_ok=True)
        (root / experiment / "seed0" / "history.csv").write_text(
            "env_steps,loss/alpha,train/success_rate,updates,cpu_time_s\n" +
            "".join(f"{e},0.1,{r},{u},{c}\n" for e, u, r, c in rows))
    probe = root / "perception_probe"
    probe.mkdir()
    (probe / "probe.csv").write_text("variant,updates,train_loss,rmse_x_mm,rmse_y_mm,rmse_yaw_deg,seconds\n"
                                     "pose,100,1.0,1.2,1.1,2.0,0.5\npose,500,0.9,1.1,1.2,1.9,2.0\n"
                                     "cameras,100,0.5,0.3,0.4,1.5,30\n")
    (probe / "summary.json").write_text(json.dumps({"pose_floor": {"rmse_x_mm": 1.1547, "rmse_y_mm": 1.1547,
                                                                   "rmse_yaw_deg": 1.7321}}))
    (root / "posterior_snr").mkdir()
    (root / "posterior_snr" / "posterior_snr.csv").write_text(
        "run,modality,mean_spread,posterior_std,snr\nuntrained,camera_0,0.008,0.8,0.01\nuntrained,pose,0.24,0.8,0.3\n"
        "gpoe/seed0,pose,0.9,0.12,7.5\n")
    write_csv([_row("sac_cpu (seed0)", "part1", "pcb1", 1.0, 0), _row("sac_cpu (seed0), cameras held", "part1", "pcb1",
                                                                      0.0, 0)], root / "occlusion" / "eval.csv")
    sensitivity = [{"method": "sac_cpu: sac/seed0", "part": "part1", "board": "pcb1", "test_case": 1, "trials": 10,
                    "success_rate": 0.9, "condition": condition, "steps": 400, "action_abs_mean": 0.5,
                    "action_change": change, "action_spread": 0.8, "relative_change": change / 0.8}
                   for condition, change in (("cameras", 1.6), ("pose", 0.4))]
    write_sensitivity_rows(sensitivity, root / "action_sensitivity" / "sensitivity.csv")
    # a block-trained run (Table 4.3's extra row): only its cross-domain scenario, 0.7 on block1 (+0.05 per block)
    block_run = root / TRAINED_ELSEWHERE["cross_domain"]["SAC, trained on block1"] / "seed0"
    write_csv([_row("sac_cpu", c, "block_board", min(1.0, 0.7 + 0.05 * i), 0)
               for i, c in enumerate(THESIS_TABLES["cross_domain"]["columns"])], block_run / "transfer" / "cross_domain" / "eval.csv")
    out = root / "chapter4"
    summary = write_report(root, out, reps=100)
    return root, out, summary


def test_tables_show_mean_and_range_over_seeds_beside_the_thesis(report):
    _, out, summary = report
    text = (out / "report.md").read_text()
    assert summary["seeds"] == {"MVDeepMDP": ["seed0", "seed1", "seed2"], "DrQ": ["seed0", "seed1"]}
    # Table 4.2, first object (Type 2): MVDeepMDP seeds 90/80/100 -> 90 [80-100]; thesis 87
    row = next(line for line in text.splitlines() if line.startswith("| MVDeepMDP | 90 [80-100] | 87 |"))
    assert "| 93 [85-100] | 100 |" in row  # Type 3: +5 per object index (capped at 100), thesis 100
    # methods without results are listed as missing with their command, and get no numbers
    assert "missing: run `make results-ch4-svea`" in text
    assert not any(line.startswith("| SVEA | 4") for line in text.splitlines())
    for name in SCENARIOS:
        for kind in ("bars", "intervals", "profiles"):
            assert (out / f"{name}_{kind}.png").stat().st_size > 0


def test_test_case_section_checks_tc1_at_80_percent(report):
    text = (report[1] / "report.md").read_text()
    assert "| MVDeepMDP | 3 | 90 [80-100] |" in text and text.count("| pass |") == 3  # and the probe, the fusion
    assert "| DrQ | 2 | 15 [10-20] |" in text and "FAIL (15 %)" in text


def test_aggregates_match_an_independent_mean(report):
    _, _, summary = report
    agg = summary["scenarios"]["transferability"]
    expected = np.mean([min(1.0, r + 0.05 * i) for r in (0.9, 0.8, 1.0) for i in range(6)])
    assert agg["methods"]["MVDeepMDP"]["mean"][0] == pytest.approx(expected, abs=1e-6)
    assert agg["methods"]["MVDeepMDP"]["runs"] == 3 and agg["methods"]["DrQ"]["runs"] == 2
    assert agg["improvement"]["DrQ"][0] == pytest.approx(1.0)  # every MVDeepMDP score above every DrQ one
    # pooled transfer: robustness (2 objects) + transferability (6)
    assert summary["transfer"]["methods"]["DrQ"]["conditions"] == 8
    assert [v["claim"] for v in summary["ranking"]] == []  # DrQ is two tiers below: no adjacent claim yet
    assert json.loads((report[1] / "summary.json").read_text())["seeds"] == summary["seeds"]


def test_ranking_verdicts_follow_the_intervals():
    iqm = {"MVDeepMDP": [0.9, 0.85, 0.95], "SVEA": [0.88, 0.8, 0.93], "DBC": [0.5, 0.4, 0.6],
           "DeepMDP": [0.7, 0.65, 0.75], "PAD": [0.3, 0.2, 0.45], "SAC": [0.1, 0.0, 0.2], "DrQ": [0.5, 0.4, 0.55]}
    verdicts = {v["claim"]: v["verdict"] for v in ranking_verdicts({m: {"iqm": x} for m, x in iqm.items()})}
    assert verdicts == {
        "MVDeepMDP >= SVEA": "consistent", "MVDeepMDP >= DBC": "confirmed",
        "SVEA > DeepMDP": "confirmed", "SVEA > PAD": "confirmed",
        "DBC > DeepMDP": "reversed", "DBC > PAD": "unresolved",
        "DeepMDP > SAC": "confirmed", "DeepMDP > DrQ": "confirmed",
        "PAD > SAC": "unresolved", "PAD > DrQ": "unresolved",
    }
    few = {m: {"iqm": x, "runs": 3 if m != "SAC" else 1} for m, x in iqm.items()}  # SAC: one seed
    verdicts = {v["claim"]: v["verdict"] for v in ranking_verdicts(few)}
    assert verdicts["DeepMDP > SAC"] == "not tested (1 of 3 seeds)" and verdicts["DeepMDP > DrQ"] == "confirmed"


def test_time_table_uses_finite_times_only():
    rows = {"SAC": [_row("sac_cpu", "part1", "pcba1", 0.0, 0), _row("sac_cpu", "part1", "pcba1", 0.5, 1, time_s=3.0),
                    _row("sac_cpu", "part1", "pcb2", 0.0, 0)]}
    table = scenario_table("robustness", rows, "mean_time_s").splitlines()
    assert table[0] == "| Mean time [s] | PCBA Layout 1 | (thesis) | PCB Layout 2 | (thesis) |"
    sac = next(line for line in table if line.startswith("| SAC |"))
    assert sac == "| SAC | 3.00 | 8.94 | - | 5.25 |"  # failed seeds have no time; thesis SAC row beside
    assert any(line.startswith("| MVDeepMDP | - | 1.81 |") for line in table)  # thesis-only rows kept


def test_script_reports_an_empty_results_folder_with_exit_1(tmp_path):
    main = runpy.run_path(str(ROOT / "scripts" / "ch4_report.py"), run_name="ch4_report_script")["main"]
    assert main(["--results", str(tmp_path), "--out", str(tmp_path / "out"), "--reps", "100"]) == 1
    assert "missing: run `make results-ch4-sac`" in (tmp_path / "out" / "report.md").read_text()


def test_adaptation_section_lists_each_adapted_part(report):
    _, out, summary = report
    text = (out / "report.md").read_text()
    # 12 episodes, 10 of them successes, the streak complete at episode 12
    assert "| DrQ | seed0 | part2 | 10 | 12 | 10 / 12 | 12 | 95 | - |" in text
    assert "| DrQ | seed0, keep_buffer_utd10_30ep | part2 | 10 | 12 | 10 / 12 | not reached | 40 | - |" in text
    assert "| MVDeepMDP, naive | seed0, thesis_30ep | part2 | 10 | 12 | 10 / 12 | not reached | 40 | - |" in text
    # a probe's fine-tuning is listed too, and PAD's reward-free adaptation beside its fine-tuning
    assert "| PAD, SAC's protocol, 1 px shift | seed0 | part2 | 10 | 12 | 10 / 12 | 12 | 95 | 1000, 35 |" in text
    assert ("met by 2 of 4 fine-tunings (DrQ seed0 part2, PAD, SAC's protocol, 1 px shift seed0 part2)."
            in text)
    assert list(summary["adaptation"]) == ["DrQ", "MVDeepMDP, naive", "PAD, SAC's protocol, 1 px shift"]
    assert (out / "adaptation.png").stat().st_size > 0


@pytest.mark.parametrize(("episodes", "first_full", "after", "met"), [
    (30, None, 0.95, True),    # a 30-episode fine-tuning at the target on TC1 after
    (30, None, 0.9, False),    # ... below it
    (100, None, 1.0, False),   # TC1 after 100 episodes comes too late
    (100, 30, 0.5, True),      # ... but a streak complete by episode 30 counts
    (100, 31, 1.0, False),     # ... and one complete at 31 does not
    (30, None, None, False),   # never evaluated
])
def test_finetune_target_counts_only_what_happened_within_30_episodes(episodes, first_full, after, met):
    part = {"episodes": episodes, "episodes_to_first_100": first_full, "final_success_tc1": after}
    assert meets_finetune_target(part) is met


def test_adaptation_colours_give_every_probe_its_own_colour():
    colours = adaptation_colours(["PAD, SAC's protocol, 1 px shift", "MVDeepMDP, naive", "DrQ", "MVDeepMDP"])
    assert list(colours) == ["DrQ", "MVDeepMDP", "PAD, SAC's protocol, 1 px shift", "MVDeepMDP, naive"]
    assert len(set(colours.values())) == 4
    many = adaptation_colours([f"probe {i}" for i in range(20)])  # past the default cycle: still 20 apart
    assert len(set(many.values())) == 20
    with pytest.raises(ValueError, match="at most 20"):
        adaptation_colours([f"probe {i}" for i in range(21)])


def test_latents_section_checks_the_thesis_reading_on_the_silhouette(report):
    _, out, summary = report
    text = (out / "report.md").read_text()
    assert summary["latent_separation"] == {"MVDeepMDP": {"seed0": 0.05, "seed1": 0.15}, "DrQ": {"seed0": 0.4}}
    assert "| MVDeepMDP | 2 | 0.10 [0.05-0.15] |" in text and "| DrQ | 1 | 0.40 |" in text
    assert "Lowest mean silhouette: MVDeepMDP (0.10); the thesis' reading holds." in text


def test_probe_table_gives_per_axis_xy_and_yaw_rmse_against_the_pose_floor(report, tmp_path):
    md = (report[1] / "report.md").read_text()
    assert "error's std (1.15 mm / 1.73 deg)" in md and "| Inputs | 100 updates | 500 updates |" in md
    assert "| pose | 1.15 / 2.00 | 1.15 / 1.90 |" in md  # sqrt((1.2² + 1.1²) / 2) = 1.15
    assert "| cameras | 0.35 / 1.50 | - |" in md  # sqrt((0.3² + 0.4²) / 2) = 0.354
    assert "`results/perception_probe/`: end to end" in md and "perception_probe_frozen" not in md
    write_report(tmp_path, tmp_path / "chapter4", reps=10)
    assert "Not run yet (`make results-perception-probe`)." in (tmp_path / "chapter4" / "report.md").read_text()


def test_occlusion_section_shows_success_per_held_sensor(report, tmp_path):
    md = (report[1] / "report.md").read_text()
    trials = _row("x", "part1", "pcb1", 1.0, 0)["trials"]
    assert "## Sensor occlusion" in md and "| run | none | cameras held |" in md
    assert f"| sac_cpu (seed0) | 100 [{100 * wilson_interval(trials, trials)[0]:.0f}-100] | 0 [0-" in md
    write_report(tmp_path, tmp_path / "chapter4", reps=10)
    assert "Not run yet (`make results-occlusion`)." in (tmp_path / "chapter4" / "report.md").read_text()


def test_action_sensitivity_section_gives_relative_and_absolute_change_per_held_sensor(report, tmp_path):
    md = (report[1] / "report.md").read_text()
    assert "## Action sensitivity" in md and "| cameras held | pose held |" in md
    assert "| sac_cpu: sac/seed0 | 1 | 10 | 90 | 0.50 | 0.800 | 2.00 (1.600) | 0.50 (0.400) |" in md
    write_report(tmp_path, tmp_path / "chapter4", reps=10)
    assert "Not run yet (`make results-action-sensitivity`)." in (tmp_path / "chapter4" / "report.md").read_text()


def test_posterior_snr_section_gives_spread_std_and_snr_per_run_and_modality(report, tmp_path):
    md = (report[1] / "report.md").read_text()
    assert "`results/posterior_snr/`: `realistic` training-env frames" in md and "posterior_snr_thesis" not in md
    assert "| run | camera_0 | pose |" in md
    assert "| untrained | 0.0080 / 0.80 (0.010) | 0.2400 / 0.80 (0.300) |" in md
    assert "| gpoe/seed0 | - | 0.9000 / 0.12 (7.500) |" in md  # a modality a run lacks is "-"
    write_report(tmp_path, tmp_path / "chapter4", reps=10)
    assert "Not run yet (`make results-posterior-snr`)." in (tmp_path / "chapter4" / "report.md").read_text()


def test_budget_table_reads_success_at_matched_update_counts(report):
    _, out, summary = report
    md = (out / "report.md").read_text()
    assert "| DrQ | seed0 | 10 % (5.0k) | 20 % (10.0k) | - | - | 20.0k, 3900, 30 %, 28 min |" in md  # 1650 s
    assert "| SAC, chapter-3 runs | seed0 | 10 % (4.0k) | 16 % (7.0k) | 80 % (14.0k) | 100 % (20.0k) | 20.0k, 6000, 100 % |" in md
    assert summary["budget"]["DrQ"]["seed0"]["4000"] is None and "MVDeepMDP" not in summary["budget"]


def test_probes_with_an_evaluation_get_their_test_cases_in_the_report_and_the_readme_table(report):
    _, out, _ = report
    text, table = (out / "report.md").read_text(), (out / "table.md").read_text()
    row = "| DeepMDP, SAC's protocol, no transition term | 1 | " + " | ".join(["95"] * 7) + " | pass |"
    assert row in text and row in table
    assert "| MVDeepMDP, naive | 1 | " + " | ".join(["85"] * 7) + " | pass |" in table  # Fig. 4.5's variant
    assert "| SAC, chapter-3 runs | 1 |" not in text  # a curve alone is no evaluated probe
    # the README table holds the method and probe tables, headings turned to bold lines, no plots
    assert "| MVDeepMDP | 3 | 90 [80-100] |" in table and "**Training part (part1 / pcb1), 7 test cases**" in table
    assert "##" not in table and "![" not in table


def test_the_readme_table_carries_the_ranking_verdicts_of_the_report(report):
    _, out, summary = report
    text, table = (out / "report.md").read_text(), (out / "table.md").read_text()
    assert "**The thesis' ranking on transfer (robustness and transferability pooled)**" in table
    verdict_rows = [line for line in text.split("## The thesis' ranking")[1].split("\n## ")[0].splitlines()
                    if line.startswith("| ") and "---" not in line]
    assert len(verdict_rows) >= 2 + len(summary["ranking"])  # the IQM table's rows and one per claim
    assert all(row in table for row in verdict_rows)
    assert all(f"| {v['claim']} |" in table and v["verdict"] in table for v in summary["ranking"])


def test_block_trained_rows_follow_the_methods_in_table_4_3_and_stay_out_of_its_aggregate(report):
    root, out, summary = report
    text = (out / "report.md").read_text()
    section = text.split("## Cross-domain")[1].split("\n## ")[0]
    rows = [line for line in section.splitlines() if line.startswith("| SAC, trained on block1 |")]
    assert len(rows) == 2  # success and time tables
    assert rows[0].split(" | ")[1:4:2] == ["70", "75"]  # block 1 and block 2, ours; the thesis columns are "-"
    labels = [line.split(" | ")[0] for line in section.splitlines() if line.startswith("| ") and "---" not in line]
    assert labels.index("| SAC, trained on block1") > labels.index("| MVDeepMDP")
    assert "SAC, trained on block1" not in summary["scenarios"]["cross_domain"]["methods"]
    assert "`results/sac_cpu_realistic_ch4_block1`" in section


def test_a_claim_settled_per_condition_can_stay_unresolved_per_seed(tmp_path):
    """Seeds that are good or bad on every object at once: the stratified bootstrap (seeds resampled per object)
    separates DBC from DeepMDP, the seed-level one (whole seeds resampled: the range of the seed means) does not."""
    for seed, rate in enumerate((0.5, 0.6, 0.9)):
        _write_run(tmp_path, EXPERIMENTS["DBC"], "dbc_cpu", seed, rate)
    for seed, rate in enumerate((0.4, 0.55, 0.45)):
        _write_run(tmp_path, EXPERIMENTS["DeepMDP"], "deepmdp_cpu", seed, rate)
    summary = write_report(tmp_path, tmp_path / "out", reps=500)
    (claim,) = summary["ranking"]
    assert claim["claim"] == "DBC > DeepMDP" and claim["verdict"] == "confirmed"
    seed_means = {m: [np.mean([min(1.0, r + 0.05 * i) for i in (0, 1, 0, 1, 2, 3, 4, 5)]) for r in rates]
                  for m, rates in (("DBC", (0.5, 0.6, 0.9)), ("DeepMDP", (0.4, 0.55, 0.45)))}
    for m, key in (("DBC", "mean_a"), ("DeepMDP", "mean_b")):
        point, lo, hi = claim["seed_level"][key]
        assert point == pytest.approx(np.mean(seed_means[m]))
        assert (lo, hi) == pytest.approx((min(seed_means[m]), max(seed_means[m])))
    assert claim["seed_level"]["verdict"] == "unresolved"
    assert "| DBC > DeepMDP | " in (tmp_path / "out" / "report.md").read_text().split("## The thesis' ranking")[1]
