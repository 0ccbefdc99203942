"""Env conformance (TorchRL and gymnasium), determinism, bad input and instability handling."""

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from peginsert.envs import board_names, get_part, make_env, part_names

PAIRS = [(p, get_part(p).default_board) for p in part_names()] + [("part1", b) for b in ("pcb2", "pcb3", "pcba1")]


@pytest.mark.parametrize("part,board", PAIRS)
def test_check_env_specs_every_part_and_board(part, board):
    check_env_specs(make_env(part=part, board=board, pixels=False, test_case=2, seed=1))


def test_check_env_specs_with_cameras():
    env = make_env(part="part3", pixels=True, image_size=32, test_case=1)
    check_env_specs(env)
    td = env.reset()
    assert td["camera_0"].shape == (32, 32, 3) and td["camera_0"].dtype == torch.uint8
    for key in ("pose", "twist", "wrench"):
        assert td[key].shape == (6,) and td[key].dtype == torch.float32


def test_every_board_is_covered_by_the_conformance_checks():
    assert {b for _, b in PAIRS} == set(board_names())


@pytest.mark.filterwarnings("ignore:.*Box observation space.*infinity")
@pytest.mark.parametrize("part,board", PAIRS)
def test_gymnasium_check_env_every_part_and_board(part, board):
    env = gymnasium.make("peginsert.envs.gym_env:peginsert/Insertion-v0", part=part, board=board,
                         pixels=(part == "part5"), image_size=16, test_case=2)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=0)
    assert info == {"is_success": False} and {"pose", "twist", "wrench"} <= set(obs)
    _, _, _, _, info = env.step(np.zeros(4, dtype=np.float32))
    assert "is_success" in info


def test_gymnasium_id_is_registered_by_the_gym_module():
    import peginsert.envs.gym_env  # noqa: F401

    env = gymnasium.make("peginsert/Insertion-v0", part="part2", pixels=True, image_size=16, test_case=1)
    obs, _ = env.reset(seed=1)
    assert obs["camera_1"].shape == (16, 16, 3)


def _rollout(seed, steps=15):
    env = make_env(part="part2", test_case=6, pixels=False, seed=seed)
    actions = torch.Generator().manual_seed(0)
    td = env.reset()
    trace = [td["pose"].clone()]
    for _ in range(steps):
        td["action"] = torch.rand(4, generator=actions) * 2 - 1
        td = env.step(td)["next"]
        trace.append(td["pose"].clone())
        if td["done"]:
            break
    return torch.stack(trace)


def test_same_seed_same_trajectory_different_seed_different_start():
    a, b, c = _rollout(3), _rollout(3), _rollout(4)
    assert torch.equal(a, b)
    assert not torch.allclose(a[0], c[0])


def test_episodes_differ_within_a_seeded_run():
    env = make_env(part="part1", test_case=7, pixels=False, seed=0)
    starts = {tuple(env.reset()["pose"].tolist()) for _ in range(5)}
    assert len(starts) == 5


@pytest.mark.parametrize("kwargs,match", [
    ({"part": "part42"}, r"unknown part 'part42'; known: \['part1'"),
    ({"board": "pcb7"}, r"unknown board 'pcb7'; known: \['pcb1'"),
    ({"test_case": 0}, r"unknown test case 0; allowed: \[1, 2, 3, 4, 5, 6, 7\]"),
    ({"stifness": 3}, r"unknown environment option\(s\) \['stifness'\]; allowed: \["),
    ({"part": "block1", "board": "pcb1"}, r"no footprint for part 'block1'"),
    ({"test_case": 2, "l_xy_mm": 3.0}, r"test_case=2 fixes l_xy_mm/l_psi_deg"),
])
def test_bad_arguments_name_the_value_and_the_allowed_ones(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_env(pixels=False, **kwargs)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_action_is_rejected_without_corrupting_the_episode(bad):
    env = make_env(pixels=False, test_case=1)
    td = env.reset()
    before = env.physics.get_state().copy()
    td["action"] = torch.tensor([0.0, bad, 0.0, 0.0])
    with pytest.raises(ValueError, match="finite"):
        env.step(td)
    assert np.array_equal(env.physics.get_state(), before)
    td["action"] = torch.zeros(4)
    env.step(td)  # the episode goes on


def test_out_of_range_actions_are_clipped_to_the_limits():
    poses = []
    for action in ([5.0, 0.0, 0.0, -3.0], [1.0, 0.0, 0.0, -1.0]):
        env = make_env(pixels=False, test_case=1, seed=0, grasp_noise_mm=0.0, grasp_noise_deg=0.0)
        td = env.reset()
        td["action"] = torch.tensor(action)
        poses.append(env.step(td)["next", "pose"])
    assert torch.equal(poses[0], poses[1])


def test_simulator_instability_ends_the_episode_with_a_flag():
    env = make_env(pixels=False, test_case=1)
    td = env.reset()
    env.physics.data.qvel[:] = np.nan  # what a blown-up simulation looks like
    td["action"] = torch.zeros(4)
    out = env.step(td)["next"]
    assert out["unstable"].item() and out["done"].item() and out["truncated"].item()
    assert not out["terminated"].item() and not out["success"].item()
    assert torch.isfinite(out["pose"]).all()
    td = env.reset()  # a reset recovers
    td["action"] = torch.zeros(4)
    assert not env.step(td)["next", "unstable"].item()


def test_no_nan_over_many_random_episodes():
    for part in ("part1", "part4", "part6", "block4"):
        env = make_env(part=part, test_case=7, pixels=False, seed=7)
        policy_rng = torch.Generator().manual_seed(1)
        for _ in range(3):
            td = env.reset()
            for _ in range(100):
                td["action"] = torch.rand(4, generator=policy_rng) * 2 - 1
                td = env.step(td)["next"]
                for key in ("pose", "twist", "wrench"):
                    assert torch.isfinite(td[key]).all(), (part, key)
                assert not td["unstable"].item()
                if td["done"]:
                    break


def test_cameras_see_the_part_move_relative_to_the_holes():
    env = make_env(part="part1", pixels=True, image_size=48, test_case=1, grasp_noise_mm=0.0, grasp_noise_deg=0.0)
    a = env.reset()
    assert not torch.equal(a["camera_0"], a["camera_1"])
    assert a["camera_0"].float().std() > 10  # not a blank frame
    env.physics.set_grasp_offset(0.002, 0.0, 0.0)  # the part shifted 2 mm in the hand, tool unchanged
    frame = env.physics.render(48, 48, camera_id="camera_0")
    assert np.abs(frame.astype(int) - a["camera_0"].numpy().astype(int)).sum() > 1000
