"""Scripted baselines of thesis §3.5.5 (components/baselines.py)."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import InitTracker, TransformedEnv

from peginsert.components.baselines import RandomSearch, SpiralSearch, StraightDown

# Synthetic tensordicts carry no episode marker on purpose (the tests call reset()).
pytestmark = pytest.mark.filterwarnings("ignore:.*InitTracker:UserWarning")
LIMITS = np.array([2.0, 2.0, 2.0, 1.0])


def _env(test_case, seed=0, **kwargs):
    from peginsert.envs import make_env

    base = make_env(test_case=test_case, pixels=False, seed=seed, grasp_noise_mm=0, grasp_noise_deg=0, **kwargs)
    return TransformedEnv(base, InitTracker())


def _td(x=0.0, y=0.0, z=2.0, yaw=0.0, fz=0.0, batch=()):
    pose = torch.zeros(*batch, 6)
    pose[..., 0], pose[..., 1], pose[..., 2], pose[..., 5] = x, y, z, yaw
    wrench = torch.zeros(*batch, 6)
    wrench[..., 2] = fz
    return TensorDict({"pose": pose, "wrench": wrench}, batch_size=batch)


def _commanded_path(policy, steps, yaw_deg=0.0):
    """Feed the policy a tool that follows every command exactly; return the workspace xy displacements."""
    x = np.zeros(2)
    deltas = []
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    policy.reset()
    for _ in range(steps):
        a = policy(_td(*x, yaw=yaw_deg))["action"].numpy().astype(float)
        tool = a[:2] * LIMITS[:2]
        step = np.array([c * tool[0] - s * tool[1], s * tool[0] + c * tool[1]])  # tool -> workspace frame
        deltas.append(step)
        x = x + step
    return np.array(deltas)


def test_straight_down_inserts_tc1_without_grasp_noise():
    env = _env(1)
    out = env.rollout(100, StraightDown(), break_when_any_done=True)
    assert out["next", "success"][-1].item()
    assert out.shape[0] <= 15
    assert torch.all(out["action"][:, :2] == 0)  # no xy motion when nothing pushes the tool


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_straight_down_fails_with_large_xy_offset(seed):
    env = _env(3, seed=seed)
    out = env.rollout(100, StraightDown(), break_when_any_done=True)
    offset = out["pose"][0, :2].norm().item()
    if offset < 2.0:
        pytest.skip(f"seed {seed} drew a small offset ({offset:.2f} mm)")
    assert not out["next", "success"].any()
    assert out["next", "pose"][-1, 2].item() > 0.5  # the leads rest on the board surface


def _press(policy, seed=1, steps=25):
    env = _env(3, seed=seed)
    out = env.rollout(steps, policy, break_when_any_done=False)
    assert out["pose"][0, :2].norm().item() > 2.0  # leads land on solid board
    assert not out["next", "success"].any()
    return out["next", "wrench"][:, 2]


def test_force_controller_settles_near_2n_on_the_board():
    fz = _press(StraightDown(force_target_n=2.0))
    assert abs(fz[-5:].mean().item() - 2.0) < 0.3
    assert fz[-5:].std().item() < 0.02  # settled, not oscillating


def test_force_controller_tracks_an_unsaturated_target():
    fz = _press(StraightDown(force_target_n=1.5))  # below the 2 N the action limit allows: exact tracking
    assert abs(fz[-3:].mean().item() - 1.5) < 0.03


def test_force_law_in_free_space_and_in_contact():
    p = StraightDown(force_target_n=2.0, force_kp=0.5, force_ki=0.0)
    assert p(_td(fz=0.0))["action"][2].item() == -1.0  # free space: full speed down (saturated)
    p = StraightDown(force_target_n=1.0, force_kp=0.5, force_ki=0.0)
    # dz = -(F_d + k_p (F_d - F_z)) / K_z = -(1 + 0.5 * (1 - 1.4)) / 1000 m = -0.8 mm -> -0.4 normalised
    assert p(_td(fz=1.4))["action"][2].item() == pytest.approx(-0.4, abs=1e-6)


def test_spiral_is_eq_3_6_and_an_archimedean_spiral():
    dtheta, dr, n = 0.3, 0.06, 120
    policy = SpiralSearch(angle_step_rad=dtheta, radius_step_mm=dr)
    for yaw in (0.0, 25.0):  # the tool-frame action must map back to the same workspace path
        deltas = _commanded_path(policy, n, yaw_deg=yaw)
        k = np.arange(n)
        expected = (dr * k * dtheta)[:, None] * np.stack([np.cos(k * dtheta), np.sin(k * dtheta)], axis=1)
        unsat = np.linalg.norm(expected, axis=1) < 1.9
        np.testing.assert_allclose(deltas[unsat], expected[unsat], atol=1e-5)
    # Summed path vs its centre C (closed form of sum n z^n): radius linear in the swept angle.
    deltas = _commanded_path(policy, 100)
    path = np.cumsum(deltas, axis=0)
    z = complex(math.cos(dtheta), math.sin(dtheta))
    centre = dr * dtheta * z / (1 - z) ** 2
    rel = path[:, 0] + 1j * path[:, 1] - centre
    radius, angle = np.abs(rel)[20:], np.unwrap(np.angle(rel))[20:]
    assert np.all(np.diff(angle) > 0)  # winds one way
    slope, intercept = np.polyfit(angle, radius, 1)
    assert slope == pytest.approx(dr / (2 * math.sin(dtheta / 2)), rel=0.02)  # ~ dr / dtheta per radian
    assert np.max(np.abs(radius - (slope * angle + intercept))) < 0.02  # mm: a straight line
    assert abs(centre) < 0.3 and 5.0 < radius[-1] < 7.0  # around the start, ~6 mm after 100 steps


def test_random_search_bounded_and_reproducible():
    k = (0.5, 0.3)
    a = _commanded_path(RandomSearch(step_x_mm=k[0], step_y_mm=k[1], seed=3), 200)
    assert np.all(np.abs(a[:, 0]) <= k[0] + 1e-5) and np.all(np.abs(a[:, 1]) <= k[1] + 1e-5)
    assert np.abs(a[:, 0]).max() > 0.8 * k[0] and np.abs(a[:, 1]).max() > 0.8 * k[1]  # uses the range
    assert abs(a[:, 0].mean()) < 0.1 * k[0]  # zero-mean U(-1, 1)
    b = _commanded_path(RandomSearch(step_x_mm=k[0], step_y_mm=k[1], seed=3), 200)
    np.testing.assert_array_equal(a, b)
    c = _commanded_path(RandomSearch(step_x_mm=k[0], step_y_mm=k[1], seed=4), 200)
    assert not np.allclose(a, c)
    p = RandomSearch(step_x_mm=k[0], step_y_mm=k[1], seed=0)
    p.reset(seed=3)
    np.testing.assert_array_equal(_commanded_path(p, 200), a)


def test_episode_state_resets_from_is_init_per_batch_element():
    policy = SpiralSearch(angle_step_rad=0.5, radius_step_mm=0.2)
    td = _td(batch=(2,))
    td["is_init"] = torch.ones(2, 1, dtype=torch.bool)
    first = policy(td.clone())["action"]
    assert torch.all(first[:, :2] == 0)  # n = 0: no displacement
    td["is_init"] = torch.zeros(2, 1, dtype=torch.bool)
    for _ in range(5):
        policy(td.clone())
    moving = policy(td.clone())["action"]
    assert torch.all(moving[:, :2].abs().sum(-1) > 0)
    td["is_init"] = torch.tensor([[True], [False]])
    out = policy(td.clone())["action"]
    assert torch.all(out[0, :2] == 0) and out[1, :2].abs().sum() > 0


def test_explicit_reset_without_markers_warns_and_restarts():
    policy = SpiralSearch(angle_step_rad=0.5, radius_step_mm=0.2)
    with pytest.warns(UserWarning, match="InitTracker"):
        policy(_td())
    for _ in range(5):
        policy(_td())
    assert policy(_td())["action"][:2].abs().sum() > 0
    policy.reset()
    assert torch.all(policy(_td())["action"][:2] == 0)


def test_step_count_marker():
    policy = SpiralSearch(angle_step_rad=0.5, radius_step_mm=0.2)
    td = _td()
    for n in range(6):
        td["step_count"] = torch.tensor([n])
        policy(td)
    td["step_count"] = torch.tensor([0])
    assert torch.all(policy(td)["action"][:2] == 0)


def test_policy_holds_start_pose_not_the_target():
    """The baselines do not know the disturbance: they hold the first observed xy / yaw, not zero."""
    policy = StraightDown()
    policy(_td(x=3.0, y=-1.0, yaw=5.0))
    a = policy(_td(x=3.2, y=-1.0, yaw=5.5))["action"]
    assert a[0].item() < 0 and a[3].item() == pytest.approx(-0.5, abs=1e-5)


def test_bad_arguments():
    with pytest.raises(ValueError):
        StraightDown(action_limits=(2.0, 2.0, 2.0))
    with pytest.raises(ValueError):
        SpiralSearch(angle_step_rad=0.0)
    with pytest.raises(ValueError):
        RandomSearch(step_x_mm=-1.0)


def _pose_servo_episode(seed, **env_kwargs):
    from peginsert.components.baselines import PoseServo
    from peginsert.envs import make_env

    env = TransformedEnv(make_env(pixels=False, seed=seed, **env_kwargs), InitTracker())
    policy = PoseServo(stiffness_z=1000.0)
    td = env.reset()
    actions = []
    for _ in range(100):
        td = policy(td)
        actions.append(td["action"].clone())
        td = env.step(td)["next"]
        if td["done"].item():
            break
    return env, td, torch.stack(actions)


def test_pose_servo_aligns_before_pressing_and_inserts_from_10mm():
    env, td, actions = _pose_servo_episode(0, test_case=3, grasp_noise_mm=0.0, grasp_noise_deg=0.0)
    assert td["success"].item()
    assert actions[0, 2] == 0.0 and actions[0, :2].abs().max() == 1.0  # far off: moves at full speed, holds z
    pressing = (actions[:, 2] < 0).nonzero()
    assert len(pressing) > 0 and (actions[: pressing[0, 0], 2] == 0).all()


def test_pose_servo_trusts_the_programmed_target():
    """With a hidden placement error it presses at the programmed target: next to the real holes."""
    env, td, _ = _pose_servo_episode(4, test_case=1, grasp_noise_mm=0.0, grasp_noise_deg=0.0,
                                     target_error_mm=3.0)
    error = env.base_env.task._draws.target_error
    assert np.abs(error[:2]).max() > 1.0 and not td["success"].item()
    true = env.base_env.task.true_tool_pose(env.base_env.physics)
    np.testing.assert_allclose(td["pose"][:2].numpy(), 0.0, atol=0.2)
    np.testing.assert_allclose(true.position[:2], error[:2], atol=0.3)
