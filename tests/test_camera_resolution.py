"""Camera resolution measurement (pipelines/camera_resolution.py) on one tiny setting."""

import json

import numpy as np
import pytest

from peginsert.envs.mdp import CAMERA_KEYS
from peginsert.pipelines import camera_resolution as cr

TINY = cr.CameraSetting(image_size=32, fovy_deg=42.0, tilt_deg=30.0)


def test_phase_correlation_finds_a_known_shift():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 255, (32, 32))
    b = np.roll(a, (2, -3), axis=(0, 1))
    dy, dx, peak = cr.phase_correlation(a, b)
    assert abs(dy - 2) < 0.3 and abs(dx + 3) < 0.3 and peak > 0.5
    assert np.abs(cr.phase_correlation(a, a)[:2]).max() < 1e-9


@pytest.fixture(scope="module")
def tiny():
    return cr.measure_setting(TINY, errors_mm=(0.0, 2.0), timing_renders=1)


def test_a_2_mm_error_shifts_the_board_and_0_mm_does_not(tiny):
    rows = tiny["rows"]
    assert len(rows) == 4 and {r["camera"] for r in rows} == set(CAMERA_KEYS)
    assert {r["error_mm"] for r in rows} == {0.0, 2.0}
    keys = {"setting", "image_size", "fovy_deg", "tilt_deg", "distance_mm", "camera", "error_mm", "mm_per_px_h",
            "mm_per_px_v", "mm_per_px_target_x", "pred_shift_x_px", "pc_shift_x_px", "pc_shift_px",
            "board_pc_shift_px", "frac_changed", "board_fraction", "render_ms"}
    assert keys <= set(rows[0])
    for cam in CAMERA_KEYS:
        zero = next(r for r in rows if r["camera"] == cam and r["error_mm"] == 0.0)
        two = next(r for r in rows if r["camera"] == cam and r["error_mm"] == 2.0)
        assert two["pc_shift_px"] > zero["pc_shift_px"] and two["board_pc_shift_px"] > zero["board_pc_shift_px"]
        assert zero["pc_shift_px"] < 0.05 and zero["frac_changed"] == 0.0 < two["frac_changed"]
        # 32 px over the 42 deg field at ~77 mm: ~1.85 mm per pixel, so 2 mm is ~1.1 px
        assert 1.5 < two["mm_per_px_h"] < 2.2 and abs(abs(two["pred_shift_x_px"]) - 2.0 / two["mm_per_px_target_x"]) < 1e-6
        assert two["render_ms"] > 0
    for err, frames in tiny["frames"].items():
        assert err in (0.0, 2.0)
        for cam in CAMERA_KEYS:
            assert frames[cam].shape == (32, 32, 3) and frames[cam].dtype == np.uint8


def test_the_fixed_error_is_the_episode_s_draw():
    from peginsert.envs import make_env

    env = make_env(part="part1", board="pcb1", test_case=1, pixels=False, seed=0, grasp_noise_mm=0,
                   grasp_noise_deg=0, target_error_mm=2.0, target_error_deg=1.0)
    with cr.fixed_target_error((1.5, -0.5, 0.25)):
        td = env.reset()
    np.testing.assert_allclose(env.task._draws.target_error, [1.5, -0.5, 0.25])
    np.testing.assert_allclose(td["pose"][:2].numpy(), 0.0, atol=1e-4)  # TC1: at the programmed target
    env.reset()
    assert np.abs(env.task._draws.target_error[:2]).max() <= 2.0  # outside the context: random again
    env.close()


def test_outputs_are_written(tiny, tmp_path, monkeypatch):
    monkeypatch.setattr(cr, "measure_setting", lambda *a, **k: tiny)
    out = cr.run([TINY], (0.0, 2.0), tmp_path, log=None)
    assert (tmp_path / "camera_resolution.csv").read_text().count("\n") == 5
    data = json.loads((tmp_path / "camera_resolution.json").read_text())
    assert len(data["rows"]) == 4 and data["summary"][0]["image_size"] == 32
    assert (tmp_path / "frames.png").stat().st_size > 0
    assert out["table"].startswith("| size |") and len(out["table"].splitlines()) == 3
