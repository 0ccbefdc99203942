"""The backend-independent MDP: reward (eq. 3.1), termination, reset sampling, curriculum, test cases."""

import numpy as np
import pytest

from peginsert.envs.mdp import (
    TEST_CASES,
    InsertionMDP,
    MDPConfig,
    Pose,
    ZInitCurriculum,
    absolute_pose,
    disturbance_of_test_case,
    relative_pose,
)


def pose(x=0.0, y=0.0, z=5.0, yaw=0.0, roll=0.0, pitch=0.0):
    return Pose(np.array([x, y, z]), np.array([roll, pitch, yaw]))


def test_table_3_2():
    assert TEST_CASES == {1: (0, 0), 2: (5, 0), 3: (10, 0), 4: (0, 7), 5: (0, 15), 6: (5, 7), 7: (10, 15)}
    with pytest.raises(ValueError, match=r"unknown test case 8.*\[1, 2, 3, 4, 5, 6, 7\]"):
        disturbance_of_test_case(8)


def test_reward_is_minus_tanh_alpha_distance():
    mdp = InsertionMDP(MDPConfig(reward_alpha=0.1))
    out = mdp.outcome(pose(3.0, 4.0, 0.0 + 12.0), pins_in_holes=False, step=1)
    assert out.reward == pytest.approx(-np.tanh(0.1 * 13.0))
    assert not (out.terminated or out.truncated or out.success)


def test_success_needs_depth_and_pins_in_their_holes():
    mdp = InsertionMDP()
    assert mdp.outcome(pose(z=-0.01), True, 3) == (10.0, True, False, True, "success")
    # At depth but a pin outside its own hole is not a success.
    assert not mdp.outcome(pose(z=-0.01), False, 3).success
    assert not mdp.outcome(pose(z=0.5), True, 3).success


def test_rotation_limit_terminates_with_penalty_and_workspace_exit_truncates():
    mdp = InsertionMDP()
    out = mdp.outcome(pose(yaw=45.5), False, 3)
    assert (out.reward, out.terminated, out.reason) == (-2.0, True, "rotation_limit")
    out = mdp.outcome(pose(x=12.0, y=9.1), False, 3)  # radius 15.06 mm
    assert out.truncated and not out.terminated and out.reason == "left_workspace"
    assert out.reward == pytest.approx(-np.tanh(0.1 * np.linalg.norm([12.0, 9.1, 5.0])))
    out = mdp.outcome(pose(), False, 100)
    assert out.truncated and out.reason == "time_limit"
    assert not mdp.outcome(pose(), False, 99).truncated


def test_initial_pose_is_uniform_within_disturbance_and_z_init_above_surface():
    mdp = InsertionMDP(MDPConfig(l_xy_mm=5.0, l_psi_deg=7.0, z_init_mm=2.0))
    rng = np.random.RandomState(0)
    poses = [mdp.sample_initial_pose(rng, seat_depth_mm=1.0) for _ in range(2000)]
    xy = np.array([p.position[:2] for p in poses])
    yaw = np.array([p.rpy[2] for p in poses])
    assert np.all(np.abs(xy) <= 5.0) and np.all(np.abs(yaw) <= 7.0)
    assert xy.std(axis=0) == pytest.approx([5.0 / np.sqrt(3)] * 2, rel=0.05)  # uniform on [-5, 5]
    assert yaw.std() == pytest.approx(7.0 / np.sqrt(3), rel=0.05)
    assert all(p.position[2] == pytest.approx(3.0) for p in poses)  # tips 2 mm above the surface


def test_action_scaling_clips_and_rejects_non_finite():
    mdp = InsertionMDP()
    assert np.allclose(mdp.scale_action([1, -1, 0.5, 3.0]), [2.0, -2.0, 1.0, 1.0])
    for bad in ([np.nan, 0, 0, 0], [0, np.inf, 0, 0]):
        with pytest.raises(ValueError, match="finite"):
            mdp.scale_action(bad)
    with pytest.raises(ValueError, match="shape"):
        mdp.scale_action([0, 0, 0])


def test_desired_pose_displaces_in_the_tool_frame():
    mdp = InsertionMDP()
    tool = pose(x=1.0, y=2.0, z=3.0, yaw=90.0, roll=0.3)
    desired = mdp.desired_pose(tool, np.array([0.5, 0.0, -1.0, 1.0]))
    # dx = +1 mm in a tool frame yawed by 90 deg is +1 mm along workspace y; tilt is not actuated.
    assert np.allclose(desired.position, [1.0, 3.0, 1.0])
    assert np.allclose(desired.rpy, [0.0, 0.0, 91.0])


def test_relative_and_absolute_pose_are_inverse():
    target_pos, target_rot = np.array([0.01, -0.02, 0.003]), np.eye(3)
    p = pose(x=1.5, y=-2.0, z=4.0, yaw=12.0, roll=1.0, pitch=-2.0)
    pos, rot = absolute_pose(target_pos, target_rot, p)
    back = relative_pose(target_pos, target_rot, pos, rot)
    assert np.allclose(back.position, p.position) and np.allclose(back.rpy, p.rpy)


def test_curriculum_raises_z_init_after_consecutive_successes_only():
    c = ZInitCurriculum(start_mm=2.0, stop_mm=10.0, step_mm=4.0, streak=3)
    for _ in range(2):
        c.update(True)
    c.update(False)  # the streak restarts
    assert c.z_init_mm == 2.0
    for _ in range(3):
        c.update(True)
    assert c.z_init_mm == 6.0
    for _ in range(6):
        c.update(True)
    assert c.z_init_mm == 10.0  # capped at stop
    state = c.state_dict()
    d = ZInitCurriculum(start_mm=2.0, stop_mm=10.0, step_mm=4.0, streak=3)
    d.load_state_dict(state)
    assert d.state_dict() == state


def test_curriculum_replay_equals_live_updates_and_starts_part_way():
    outcomes = [True] * 5 + [False] + [True] * 4
    live = ZInitCurriculum(start_mm=2.0, stop_mm=30.0, step_mm=4.0, streak=3)
    for success in outcomes:
        live.update(success)
    replayed = ZInitCurriculum(start_mm=2.0, stop_mm=30.0, step_mm=4.0, streak=3).replay(outcomes)
    # 5 successes: one raise (2 -> 6) and 2 towards the next; the failure resets; 4 more: 6 -> 10, 1 left over
    assert replayed.state_dict() == live.state_dict() == {"z_init_mm": 10.0, "consecutive": 1}
    resumed = ZInitCurriculum(start_mm=2.0, stop_mm=30.0, step_mm=4.0, streak=3, **live.state_dict())
    assert resumed.update(True) == 10.0 and resumed.update(True) == 14.0


@pytest.mark.parametrize("state", [{"z_init_mm": 1.0}, {"z_init_mm": 31.0}, {"consecutive": -1}])
def test_curriculum_rejects_a_state_outside_its_range(state):
    with pytest.raises(ValueError, match="curriculum state"):
        ZInitCurriculum(start_mm=2.0, stop_mm=30.0, **state)


def test_mdp_uses_curriculum_z_init_and_counts_episodes():
    c = ZInitCurriculum(start_mm=2.0, stop_mm=30.0, step_mm=4.0, streak=1)
    mdp = InsertionMDP(MDPConfig(), curriculum=c)
    mdp.end_episode(success=True)
    assert mdp.sample_initial_pose(np.random.RandomState(0), 1.0).position[2] == pytest.approx(7.0)


@pytest.mark.parametrize("field,value", [("max_steps", 0), ("reward_alpha", 0.0), ("l_xy_mm", -1.0)])
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        MDPConfig(**{field: value})
