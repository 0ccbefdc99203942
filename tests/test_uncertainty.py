"""Hidden placement error and sensor noise (issue 8): hidden from every key, seeded, physically placed."""

import math
from pathlib import Path

import gymnasium
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs import InitTracker, TransformedEnv

from peginsert.components.baselines import RandomSearch, SpiralSearch
from peginsert.envs import make_env
from peginsert.envs.uncertainty import UNCERTAINTY_FIELDS, EpisodeDraws, Uncertainty

CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "configs")
HARD = dict(target_error_mm=5.0, target_error_deg=7.0, pose_noise_mm=0.03, pose_noise_deg=0.02,
            wrench_noise_n=0.1, wrench_noise_nmm=5.0)

# Recorded with the code of commit 679caba, before the uncertainty settings existed: pose, wrench and reward
# after 12 steps. With every new setting at 0 the cell must reproduce them exactly (same draws, same physics).
GOLDEN = {
    (SpiralSearch, 6, 3): [-1.5245150327682495, 3.731523275375366, 1.000407099723816, 0.0008989872876554728,
                           4.6666675189044327e-05, 5.547609806060791, 0.04349638521671295, 0.3777506351470947,
                           1.3027634620666504, -1.7543809413909912, -0.41962024569511414, 0.2034592628479004,
                           -0.3929820656776428],
    (RandomSearch, 2, 11): [2.715827465057373, -1.1048946380615234, 1.005872130393982, 0.00018876357353292406,
                            0.0007201350526884198, -0.00010631481563905254, -0.0568704754114151,
                            0.003479956416413188, 0.18799972534179688, -0.12519457936286926,
                            0.6727342009544373, -0.048178862780332565, -0.30041199922561646],
}


@pytest.mark.parametrize("case", list(GOLDEN), ids=["spiral_tc6", "random_tc2"])
@pytest.mark.parametrize("explicit_zeros", [False, True])
def test_zero_uncertainty_reproduces_the_cell_before_it_existed(case, explicit_zeros):
    cls, tc, seed = case
    zeros = {k: 0.0 for k in UNCERTAINTY_FIELDS} if explicit_zeros else {}
    env = TransformedEnv(make_env(part="part2", test_case=tc, pixels=False, seed=seed, **zeros), InitTracker())
    policy = cls(stiffness_z=1000.0)
    policy.reset(seed=seed)
    td = env.reset()
    for _ in range(12):
        td = env.step(policy(td))["next"]
    got = torch.cat([td["pose"], td["wrench"], td["reward"]]).double().numpy()
    np.testing.assert_array_equal(got, np.array(GOLDEN[case]))


def _keys(td):
    return sorted(str(k) for k in td.keys(include_nested=True, leaves_only=True))


def test_the_hidden_error_appears_in_no_key_spec_or_info():
    plain, hard = make_env(pixels=True, image_size=16, seed=0), make_env(pixels=True, image_size=16, seed=0, **HARD)
    assert plain.observation_spec == hard.observation_spec and plain.full_done_spec == hard.full_done_spec
    td_plain, td_hard = plain.reset(), hard.reset()
    assert _keys(td_plain) == _keys(td_hard)
    for env, td in ((plain, td_plain), (hard, td_hard)):
        td["action"] = torch.zeros(4)
        td = env.step(td)
    assert _keys(td_plain) == _keys(td_hard)
    assert not any(word in key for key in _keys(td_hard) for word in ("target", "error", "grasp", "noise"))
    gym_env = gymnasium.make("peginsert.envs.gym_env:peginsert/Insertion-v0", pixels=False, **HARD)
    obs, info = gym_env.reset(seed=0)
    assert set(obs) == {"pose", "twist", "wrench"} and set(info) == {"is_success"}
    _, _, _, _, info = gym_env.step(np.zeros(4, dtype=np.float32))
    assert set(info) == {"is_success", "unstable", "reason"}


def test_pose_is_relative_to_the_programmed_target_and_the_reward_to_the_real_board():
    env = make_env(pixels=False, test_case=1, seed=4, grasp_noise_mm=0.0, grasp_noise_deg=0.0,
                   target_error_mm=3.0, target_error_deg=5.0)
    td = env.reset()
    error = env.task._draws.target_error
    assert np.abs(error[:2]).max() > 0.5  # this seed draws a sizeable error
    np.testing.assert_allclose(td["pose"][[0, 1, 3, 4, 5]].numpy(), 0.0, atol=1e-6)  # no disturbance in TC1
    true = env.task.true_tool_pose(env.physics)
    # The TCP sits over the programmed target: in the real board's frame it is displaced by the error.
    np.testing.assert_allclose(true.position[:2], error[:2], atol=1e-6)
    np.testing.assert_allclose(true.rpy[2], error[2], atol=1e-6)
    td["action"] = torch.zeros(4)
    nxt = env.step(td)["next"]
    true = env.task.true_tool_pose(env.physics)
    assert nxt["reward"].item() == pytest.approx(-math.tanh(0.1 * np.linalg.norm(true.position)), abs=1e-6)
    observed = nxt["pose"][:3].double().numpy()
    assert nxt["reward"].item() != pytest.approx(-math.tanh(0.1 * np.linalg.norm(observed)), abs=1e-3)


def test_the_cameras_see_the_real_board():
    def frame(seed, **kw):
        env = make_env(pixels=True, image_size=48, test_case=1, seed=seed, grasp_noise_mm=0.0, grasp_noise_deg=0.0,
                       **kw)
        td = env.reset()
        return td["pose"], td["camera_0"].float()

    pose_a, cam_a = frame(0)
    pose_b, cam_b = frame(1)
    assert torch.equal(pose_a, pose_b) and torch.equal(cam_a, cam_b)  # nothing random in TC1 without errors
    pose_a, cam_a = frame(0, target_error_mm=2.0)
    pose_b, cam_b = frame(1, target_error_mm=2.0)
    assert torch.equal(pose_a, pose_b)  # the pose cannot tell the two boards apart ...
    assert ((cam_a - cam_b).abs().amax(-1) > 8).sum() > 20  # ... the camera can (pads and holes moved)


def _trace(seed, steps=8, **kw):
    env = make_env(pixels=False, test_case=6, seed=seed, **kw)
    td = env.reset()
    out = [torch.cat([td["pose"], td["wrench"]])]
    for _ in range(steps):
        td["action"] = torch.tensor([0.3, -0.2, -1.0, 0.1])
        td = env.step(td)["next"]
        out.append(torch.cat([td["pose"], td["wrench"]]))
    return torch.stack(out), env.task._draws.target_error.copy()


def test_same_seed_same_error_and_noise_other_seed_other_draws():
    (a, err_a), (b, err_b), (c, err_c) = _trace(7, **HARD), _trace(7, **HARD), _trace(8, **HARD)
    assert torch.equal(a, b) and np.array_equal(err_a, err_b)
    assert not torch.equal(a, c) and not np.array_equal(err_a, err_c)
    assert np.all(np.abs(err_a) <= [5.0, 5.0, 7.0])


def test_noise_streams_are_independent_of_each_other():
    """Turning noise on changes neither the hidden errors nor the grasp/disturbance draws of a seed."""
    _, err_quiet = _trace(3, steps=1, target_error_mm=2.0, target_error_deg=3.0)
    _, err_noisy = _trace(3, steps=1, target_error_mm=2.0, target_error_deg=3.0, pose_noise_mm=0.5,
                          wrench_noise_n=1.0)
    np.testing.assert_array_equal(err_quiet, err_noisy)


def _free_space_readings(steps, **noise):
    env = make_env(pixels=False, test_case=1, seed=0, z_init_mm=20.0, max_steps=steps, grasp_noise_mm=0.0, grasp_noise_deg=0.0,
                   **noise)
    td = env.reset()
    rows = []
    for _ in range(steps):
        td["action"] = torch.zeros(4)
        td = env.step(td)["next"]
        rows.append(torch.cat([td["pose"], td["wrench"]]).double())
    return torch.stack(rows).numpy()


def test_pose_noise_has_the_configured_std():
    rows = _free_space_readings(120, pose_noise_mm=0.5, pose_noise_deg=0.2)
    quiet = _free_space_readings(3)
    np.testing.assert_allclose(rows[:, :3].std(axis=0), 0.5, rtol=0.25)
    np.testing.assert_allclose(rows[:, 3:6].std(axis=0), 0.2, rtol=0.25)
    np.testing.assert_allclose(rows[:, :3].mean(axis=0), quiet[-1, :3], atol=0.2)  # unbiased


def test_wrench_noise_enters_before_the_25hz_filter():
    """Force noise of std s per 500 Hz sample leaves s sqrt((1 - b) / (1 + b)) after the first-order filter
    (b = exp(-2 pi 25 / 500)); a noise added after the filter would keep std s."""
    sigma = 1.0
    rows = _free_space_readings(150, wrench_noise_n=sigma)
    beta = math.exp(-2 * math.pi * 25.0 / 500.0)
    expected = sigma * math.sqrt((1 - beta) / (1 + beta))
    np.testing.assert_allclose(rows[:, 6:9].std(axis=0), expected, rtol=0.25)


@pytest.mark.parametrize("field", UNCERTAINTY_FIELDS)
@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_bad_magnitudes_name_the_setting(field, bad):
    with pytest.raises(ValueError, match=field):
        make_env(pixels=False, **{field: bad})


def test_zero_uncertainty_draws_nothing():
    rng = np.random.RandomState(0)
    state = rng.get_state()[1].copy()
    draws = EpisodeDraws.from_rng(Uncertainty(), rng)
    assert np.array_equal(rng.get_state()[1], state) and draws.pose_rng is None and not draws.target_error.any()


@pytest.mark.parametrize("preset,expected", [
    ("thesis", dict(grasp_noise_mm=0.3, grasp_noise_deg=2.0, target_error_mm=0.0, pose_noise_mm=0.0)),
    ("realistic", dict(grasp_noise_mm=0.5, grasp_noise_deg=3.0, target_error_mm=2.0, target_error_deg=3.0)),
    ("hard", dict(target_error_mm=5.0, target_error_deg=7.0, grasp_noise_mm=0.5)),
])
def test_uncertainty_presets_feed_make_env(preset, expected):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base=None):
        cfg = compose("train", overrides=[f"uncertainty={preset}"])
    assert {k: cfg.env[k] for k in expected} == expected
    assert set(UNCERTAINTY_FIELDS) <= set(cfg.env)
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base=None):
        eval_cfg = compose("evaluate", overrides=[f"uncertainty={preset}"])
    assert {k: eval_cfg.env[k] for k in expected} == expected
