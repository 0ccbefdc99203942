"""pipelines/history_plot.py: loading a run's history and choosing the columns to plot."""

import csv

import pytest

from peginsert.pipelines.history_plot import load_history, matching_columns, plot_history


@pytest.fixture
def history_csv(tmp_path):
    path = tmp_path / "history.csv"
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=["env_steps", "loss/std_camera_0", "loss/std_pose", "loss/weight_pose"])
        writer.writeheader()
        writer.writerow({"env_steps": 1000})  # before learning starts: no loss columns yet
        writer.writerow({"env_steps": 2000, "loss/std_camera_0": 0.9, "loss/std_pose": 0.5, "loss/weight_pose": 0.3})
        writer.writerow({"env_steps": 3000, "loss/std_camera_0": 0.7, "loss/std_pose": 0.4, "loss/weight_pose": 0.35})
    return path


def test_load_drops_empty_fields_and_matches_globs(history_csv):
    rows = load_history(history_csv)
    assert rows[0] == {"env_steps": 1000.0} and rows[2]["loss/std_pose"] == 0.4
    assert matching_columns(rows, ["loss/std_*"]) == ["loss/std_camera_0", "loss/std_pose"]
    with pytest.raises(ValueError, match="loss/kl_"):
        matching_columns(rows, ["loss/kl_*"])


def test_plot_writes_one_panel_per_group(history_csv, tmp_path):
    out = tmp_path / "fig" / "diag.png"
    chosen = plot_history(load_history(history_csv), {"std": ["loss/std_*"], "w": ["loss/weight_*"]}, out)
    assert chosen == {"std": ["loss/std_camera_0", "loss/std_pose"], "w": ["loss/weight_pose"]}
    assert out.stat().st_size > 1000
