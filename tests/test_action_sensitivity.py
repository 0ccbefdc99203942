"""Action sensitivity (`peginsert.pipelines.action_sensitivity`): the statistics against their formula, and a run
through the evaluation harness."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Transform

from peginsert.pipelines.action_sensitivity import (
    ActionSensitivity,
    action_sensitivity,
    load_sensitivity_rows,
    sensitivity_markdown,
    write_sensitivity_rows,
)
from peginsert.pipelines.occlusion import held_transform


class PosePolicy(torch.nn.Module):
    """Stateless: a = tanh(pose @ W); reads nothing else."""

    def __init__(self, action_dim: int = 4, seed: int = 0):
        super().__init__()
        self.weight = torch.nn.Parameter(torch.randn(6, action_dim, generator=torch.Generator().manual_seed(seed)))

    def forward(self, td):
        return td.set("action", torch.tanh(td["pose"] @ self.weight))


class Marker(Transform):
    """Writes a key the held pass would otherwise leak into the harness's tensordict."""

    def __init__(self):
        super().__init__(in_keys=["pose"], out_keys=["held_marker"])

    def forward(self, td):
        return td.set("held_marker", torch.ones(()))


def _steps(n=7, seed=1):
    g = torch.Generator().manual_seed(seed)
    return [TensorDict({"pose": torch.randn(6, generator=g), "wrench": torch.randn(6, generator=g)}, []) for _ in range(n)]


def test_statistics_equal_their_formula_and_ignored_sensors_give_zero():
    policy = PosePolicy()
    reference_pose = torch.linspace(-1, 1, 6)
    probe = ActionSensitivity(policy, {"pose": held_transform({"pose": reference_pose}),
                                       "wrench": held_transform({"wrench": torch.zeros(6)})})
    steps = _steps()
    outs = [probe(td) for td in steps]
    rows = {r["condition"]: r for r in probe.summary()}

    with torch.no_grad():
        live = torch.stack([torch.tanh(td["pose"] @ policy.weight) for td in steps])
        held = torch.tanh(reference_pose @ policy.weight)
    spread = (live - live.mean(0)).norm(dim=-1).mean()
    change = (live - held).norm(dim=-1).mean()
    assert all(torch.allclose(o["action"], a) for o, a in zip(outs, live))  # the harness gets the live action
    assert rows["wrench"]["action_change"] == 0.0 and rows["wrench"]["relative_change"] == 0.0
    assert rows["pose"]["steps"] == 7 and math.isclose(rows["pose"]["action_spread"], float(spread), rel_tol=1e-6)
    assert math.isclose(rows["pose"]["action_change"], float(change), rel_tol=1e-6)
    assert math.isclose(rows["pose"]["relative_change"], float(change / spread), rel_tol=1e-6)
    assert math.isclose(rows["pose"]["action_abs_mean"], float(live.abs().mean()), rel_tol=1e-6)


def test_held_pass_leaves_the_harness_tensordict_alone():
    probe = ActionSensitivity(PosePolicy(), {"pose": Marker()})
    td = _steps(1)[0]
    pose = td["pose"].clone()
    probe(td)
    assert "held_marker" not in td.keys() and torch.equal(td["pose"], pose)
    with pytest.raises(ValueError, match="at least one held condition"):
        ActionSensitivity(PosePolicy(), {})
    with pytest.raises(RuntimeError, match="not been called"):
        ActionSensitivity(PosePolicy(), {"pose": Marker()}).summary()


def test_harness_run_measures_the_pose_and_round_trips(tmp_path):
    # state-only cell: the pose policy moves with the pose (held at the reference episode's reset reading) and not
    # at all with the wrench
    rows = action_sensitivity(PosePolicy(seed=3), ["none", "pose", "wrench"], part="part1", board=None, test_case=4,
                              trials=2, method="pose_policy", env_kwargs={"pixels": False})
    by = {r["condition"]: r for r in rows}
    assert set(by) == {"pose", "wrench"} and by["pose"]["steps"] >= 2 and by["pose"]["trials"] == 2
    assert by["pose"]["relative_change"] > 0.1 and by["wrench"]["action_change"] == 0.0
    write_sensitivity_rows(rows, tmp_path / "s.csv")
    assert load_sensitivity_rows(tmp_path / "s.csv") == rows
    md = sensitivity_markdown(rows)
    assert "| wrench held | pose held |" in md and f"{by['pose']['relative_change']:.2f}" in md
