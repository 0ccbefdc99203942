"""Sensor occlusion (`peginsert.pipelines.occlusion`): held readings, the reference episode, the evaluation."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from peginsert.pipelines.evaluation import InstantiatePolicyFactory
from peginsert.pipelines.occlusion import (
    CONDITIONS,
    HeldAtReset,
    HeldObservation,
    OccludedPolicy,
    evaluate_occluded,
    held_transform,
    reference_observation,
    split_method,
    wilson_interval,
    write_occlusion_markdown,
)

STATE = {"pixels": False}


def test_held_observation_replaces_only_its_key_and_broadcasts():
    value = torch.arange(6.0)
    td = TensorDict({"wrench": torch.randn(4, 6), "pose": torch.randn(4, 6)}, batch_size=[4])
    pose = td["pose"].clone()
    out = HeldObservation("wrench", value)(td)
    assert torch.equal(out["wrench"], value.expand(4, 6)) and torch.equal(out["pose"], pose)
    with pytest.raises(ValueError, match=r"wrench: observation shape \(4, 3\)"):
        HeldObservation("wrench", value)(TensorDict({"wrench": torch.zeros(4, 3)}, batch_size=[4]))


def test_held_at_reset_keeps_each_episodes_first_reading():
    held = HeldAtReset("camera_0")

    def step(value, init):
        td = TensorDict({"camera_0": torch.full((2, 2, 3), float(value)), "is_init": torch.tensor([init])}, [])
        return held(td)["camera_0"]

    with pytest.raises(RuntimeError, match="must be a reset one"):
        step(1, False)
    assert [float(step(v, i).unique()) for v, i in ((1, True), (2, False), (3, False), (4, True), (5, False))] == \
        [1, 1, 1, 4, 4]
    with pytest.raises(KeyError, match="needs 'is_init'"):
        held(TensorDict({"camera_0": torch.zeros(2, 2, 3)}, []))


def test_occluded_policy_sees_the_held_reading_and_leaves_the_live_one_to_the_harness():
    seen = []

    class Recorder(torch.nn.Module):
        def forward(self, td):
            seen.append(td["pose"].clone())
            return td.set("action", torch.zeros(6))

        def reset(self, seed=None):
            seen.append(seed)

    policy = OccludedPolicy(Recorder(), held_transform({"pose": torch.full((6,), 7.0)}))
    live = TensorDict({"pose": torch.ones(6)}, batch_size=[])
    out = policy(live)
    policy.reset(seed=3)
    assert torch.equal(seen[0], torch.full((6,), 7.0)) and seen[1] == 3
    assert torch.equal(live["pose"], torch.ones(6)) and "action" in out.keys()


def test_reference_observation_is_the_seeded_reset_reading():
    first = reference_observation(["pose", "wrench"], part="part1", board=None, test_case=7, env_kwargs=STATE)
    again = reference_observation(["pose", "wrench"], part="part1", board=None, test_case=7, env_kwargs=STATE)
    other = reference_observation(["pose"], part="part1", board=None, test_case=7, seed=1, env_kwargs=STATE)
    assert first.keys() == {"pose", "wrench"} and first["pose"].shape == (6,)
    assert torch.equal(first["pose"], again["pose"]) and not torch.equal(first["pose"], other["pose"])
    with pytest.raises(ValueError, match=r"\['camera_0'\] are not observed"):
        reference_observation(["camera_0"], part="part1", board=None, env_kwargs=STATE)


def test_holding_the_pose_blinds_the_pose_servo():
    # the pose servo reads the offset in `pose` alone: at test case 7 (10 mm / 15 deg) it inserts with the live
    # pose and, held at test case 1's reference reading (no offset), it presses where the holes are not
    servo = InstantiatePolicyFactory({"_target_": "peginsert.components.baselines.PoseServo"})
    rows = evaluate_occluded(servo, ["none", "pose"], part="part1", board=None, test_cases=[7], trials=3,
                             method="pose_servo", env_kwargs=STATE, progress=False)
    assert [r["method"] for r in rows] == ["pose_servo", "pose_servo, pose held"]
    assert rows[0]["success_rate"] == 1.0 and rows[1]["success_rate"] == 0.0
    with pytest.raises(ValueError, match=r"unknown occlusion condition\(s\) \['eyes'\]"):
        evaluate_occluded(servo, ["eyes"], part="part1", board=None, test_cases=[1], trials=1)


def test_wilson_interval_matches_its_formula():
    k, n, z = 7, 30, 1.959963984540054
    p = k / n
    centre, half = (p + z**2 / (2 * n)) / (1 + z**2 / n), z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / (1 + z**2 / n)
    low, high = wilson_interval(k, n)
    assert low == pytest.approx(centre - half, abs=1e-9) and high == pytest.approx(centre + half, abs=1e-9)


def test_markdown_has_one_column_per_condition(tmp_path):
    assert [split_method(f"run (seed0), {c} held" if c != "none" else "run (seed0)") for c in CONDITIONS] == \
        [("run (seed0)", c) for c in CONDITIONS]
    rows = [{"method": "sac (seed0)", "test_case": 1, "trials": 10, "successes": 10, "success_rate": 1.0},
            {"method": "sac (seed0), cameras held", "test_case": 1, "trials": 10, "successes": 3, "success_rate": 0.3}]
    text = write_occlusion_markdown(rows, tmp_path / "o.md").read_text()
    low, high = wilson_interval(3, 10)
    assert "| run | none | cameras held |" in text
    assert f"| sac (seed0) | 100 [{100 * wilson_interval(10, 10)[0]:.0f}-100] | 30 [{100 * low:.0f}-{100 * high:.0f}] |" in text
