"""Chapter 3 qualitative figures (pipelines/ch3_figures.py, scripts/ch3_figures.py) on short scripted runs."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from peginsert.pipelines import ch3_figures as ch3

ROOT = Path(__file__).resolve().parents[1]
FAST = {"max_steps": 10}


@pytest.fixture(scope="module")
def rollouts():
    # Fig. 3.14 setting: 40 mm above the surface, the disturbance of test case 7; a scripted policy.
    return ch3.collect_rollouts(ch3.baseline_factory("straight_down"), 3, part="part1", board="pcb1", test_case=7,
                                seed=0, env_kwargs={"z_init_mm": 40.0, **FAST})


def test_rollouts_have_the_recorded_shapes_and_start_40_mm_up(rollouts):
    r = rollouts
    assert len(r) == 3 and r.pose.shape == (3, 11, 6) and r.wrench.shape == (3, 11, 6)
    assert r.success.shape == (3,) and r.steps.shape == (3,) and len(set(r.seeds.tolist())) == 3
    assert (r.steps == 10).all() and not r.success.any()  # 10 steps cannot descend 40 mm
    assert np.isfinite(r.pose).all() and np.isfinite(r.wrench).all()
    # pose z is relative to the seated insertion pose: the pin tips start z_init above the surface.
    assert r.z_init_mm == 40.0 and r.seat_depth_mm > 0
    np.testing.assert_allclose(r.pose[:, 0, 2], 40.0 + r.seat_depth_mm, atol=0.05)
    assert (r.pose[:, -1, 2] < r.pose[:, 0, 2] - 1.0).all()  # it goes down
    assert r.l_xy_mm == 10.0 and r.l_psi_deg == 15.0
    assert np.abs(r.pose[:, 0, :2]).max() <= 10.0 + 1e-6 and np.abs(r.pose[:, 0, :2]).max() > 0.0
    again = ch3.collect_rollouts(ch3.baseline_factory("straight_down"), 3, part="part1", board="pcb1", test_case=7,
                                 seed=0, env_kwargs={"z_init_mm": 40.0, **FAST})
    np.testing.assert_array_equal(again.pose, r.pose)


def test_episodes_that_end_early_are_nan_padded_and_the_figures_are_written(rollouts, tmp_path):
    # Straight down seats the part within a few steps on test case 1 (z_init 2 mm).
    paths = ch3.search_paths(["straight_down", "spiral_search"] + [n for n in ch3.OPTIONAL_BASELINES
                                                                   if n in ch3.available_baselines()],
                             test_case=1, seed=0, max_steps=20)
    sd = paths["straight_down"]
    assert sd.pose.shape == (1, 21, 6) and sd.success[0] and 0 < sd.steps[0] < 20
    n = int(sd.steps[0])
    assert np.isfinite(sd.pose[0, : n + 1]).all() and np.isnan(sd.pose[0, n + 1:]).all()
    assert np.isnan(sd.wrench[0, n + 1:]).all()
    assert sd.pose[0, n, 2] <= 0.0  # seated: TCP at or below the insertion pose
    files = [ch3.plot_search_paths(paths, tmp_path / "fig3_12.png"),
             ch3.plot_trajectories(rollouts, tmp_path / "fig3_14.png"),
             ch3.plot_wrench_bands(rollouts, tmp_path / "fig3_15.png"),
             ch3.plot_wrench_bands(sd, tmp_path / "fig3_15_end.png", align="end")]
    for f in files:
        assert f.exists() and f.stat().st_size > 10_000, f
    aligned = ch3.align_end(sd.pose, sd.steps)
    np.testing.assert_array_equal(aligned[0, -(n + 1):], sd.pose[0, : n + 1])
    assert np.isnan(aligned[0, : 20 - n]).all()
    saved = ch3.Rollouts.load(sd.save(tmp_path / "sd.npz"))
    np.testing.assert_allclose(saved.pose, sd.pose, atol=1e-4)
    assert saved.part == "part1" and saved.steps[0] == n and saved.success[0]


def test_unknown_baselines_are_rejected_and_missing_optional_ones_skipped(monkeypatch):
    with pytest.raises(ValueError, match="unknown baseline"):
        ch3.search_paths(["no_such_search"], max_steps=2)
    monkeypatch.setattr(ch3, "available_baselines", lambda names=ch3.BASELINES: [n for n in names
                                                                                 if n != "pose_servo"])
    with pytest.warns(UserWarning, match="pose_servo"):
        paths = ch3.search_paths(["straight_down", "pose_servo"], test_case=1, max_steps=2)
    assert list(paths) == ["straight_down"]


def test_script_writes_the_three_figures(tmp_path):
    spec = importlib.util.spec_from_file_location("ch3_script", ROOT / "scripts" / "ch3_figures.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    summary = script.main(["--out", str(tmp_path), "--policy", "straight_down", "--episodes", "2",
                           "--max-steps", "5", "--search-methods", "straight_down", "--search-steps", "5",
                           "--no-progress"])
    for name in ("fig3_12_search_paths.png", "fig3_14_trajectories.png", "fig3_15_wrench.png",
                 "trajectories.npz", "figures.json"):
        assert (tmp_path / name).exists(), name
    assert summary["fig3_14"]["episodes"] == 2 and summary["fig3_14"]["z_init_mm"] == 40.0
    assert ch3.Rollouts.load(tmp_path / "trajectories.npz").pose.shape == (2, 6, 6)


def test_a_trained_run_is_the_policy(tmp_path):
    from hydra import compose, initialize_config_dir

    from peginsert.pipelines.sac import train

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose(config_name="train", overrides=[
            "pipeline=sac_state", "collector=sync", "progress=false", "eval.trials=0", "report.baselines_dir=null",
            "train.total_env_steps=200", "train.updates_per_batch=1", "train.learning_starts=100",
            "collector.init_random_frames=100", "model.hidden=[64,64]"])
    train(cfg, tmp_path / "run")
    factory, env_kwargs = ch3.run_policy_factory(tmp_path / "run")
    assert env_kwargs["pixels"] is False
    r = ch3.collect_rollouts(factory, 2, test_case=7, env_kwargs={**env_kwargs, "z_init_mm": 40.0, **FAST})
    assert r.pose.shape == (2, 11, 6)
    np.testing.assert_allclose(r.pose[:, 0, 2], 40.0 + r.seat_depth_mm, atol=0.05)
