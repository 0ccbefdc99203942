"""The physical insertion: true holes, clearance-limited capture, no tunnelling, success by seating."""

import numpy as np
import pytest
import torch

from peginsert.envs import make_env, part_names


def _press_down(env, steps=40, offset_mm=(0.0, 0.0)):
    td = env.reset()
    if any(offset_mm):
        physics = env.physics
        pose = np.r_[physics.tcp_position() + np.array([*offset_mm, 0.0]) * 1e-3, 0.0, 0.0, 0.0]
        physics.teleport_tool(pose)  # the observation in `td` is stale; the policy ignores it
    lowest = np.inf
    for _ in range(steps):
        td["action"] = torch.tensor([0.0, 0.0, -1.0, 0.0])  # the largest downward action
        td = env.step(td)["next"]
        lowest = min(lowest, float(env.physics.pin_tips()[:, 2].min()))
        if td["done"]:
            break
    return td, lowest


@pytest.mark.parametrize("part", part_names())
def test_straight_down_inserts_every_part_when_aligned(part):
    env = make_env(part=part, test_case=1, pixels=False, grasp_noise_mm=0.0, grasp_noise_deg=0.0)
    td, _ = _press_down(env)
    assert td["success"].item() and td["terminated"].item()
    assert td["pose"][2] <= 0.0


@pytest.mark.parametrize("part", ["part1", "part4", "part6", "block1", "block4"])
def test_a_3mm_offset_fails_and_no_pin_passes_through_solid_board(part):
    env = make_env(part=part, test_case=1, pixels=False, grasp_noise_mm=0.0, grasp_noise_deg=0.0)
    td, lowest = _press_down(env, steps=60, offset_mm=(3.0, 0.0))
    assert not td["success"].item()
    assert lowest > -0.1e-3  # pins rest on the surface (contact penetration < 0.1 mm)
    assert td["wrench"][2] == pytest.approx(2.0, abs=0.3)  # pressing with K_z x 2 mm


def test_capture_range_is_set_by_the_clearance():
    def inserted(offset_mm, board):
        env = make_env(part="part1", board=board, test_case=1, pixels=False, grasp_noise_mm=0.0,
                       grasp_noise_deg=0.0)
        return _press_down(env, offset_mm=(offset_mm, 0.0))[0]["success"].item()

    assert inserted(0.3, "pcb1") and not inserted(0.8, "pcb1")
    # A wider clearance (pcb3: 0.5 mm) captures an offset that the tighter pcb2 (0.3 mm) does not.
    assert inserted(0.55, "pcb3") and not inserted(0.55, "pcb2")
