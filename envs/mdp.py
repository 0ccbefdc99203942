"""The insertion MDP, independent of the backend (thesis §3.1, §3.3.1, Table 3.2).

Everything here works on poses in the workspace frame {w} (the insertion pose of the TCP): the
observation assembly, the reward (eq. 3.1), termination, the reset procedure (Algorithm 6),
the z_init curriculum and the test cases. A backend (the MuJoCo cell, later a robot bridge) supplies
tool pose, twist and wrench and executes desired poses; it never re-implements these rules.

Units: lengths in mm and angles in degrees at the interface (specs, observations, test cases);
the backend converts to SI.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from peginsert.envs.poses import euler_to_mat, mat_to_euler

# The observation's keys (Table 3.1): the two wrist cameras and the proprioceptive / force state, in the order
# every encoder and buffer uses by default.
CAMERA_KEYS: tuple[str, ...] = ("camera_0", "camera_1")
STATE_KEYS: tuple[str, ...] = ("pose", "twist", "wrench")

# Table 3.2: (l_xy mm, l_psi deg).
TEST_CASES: dict[int, tuple[float, float]] = {
    1: (0.0, 0.0), 2: (5.0, 0.0), 3: (10.0, 0.0), 4: (0.0, 7.0), 5: (0.0, 15.0), 6: (5.0, 7.0), 7: (10.0, 15.0),
}


def disturbance_of_test_case(test_case: int) -> tuple[float, float]:
    """(l_xy mm, l_psi deg) of a Table 3.2 test case."""
    if test_case not in TEST_CASES:
        raise ValueError(f"unknown test case {test_case!r}; allowed: {sorted(TEST_CASES)}")
    return TEST_CASES[test_case]


class Pose(NamedTuple):
    """A pose in the workspace frame: position (mm) and roll/pitch/yaw (deg)."""

    position: np.ndarray
    rpy: np.ndarray


@dataclasses.dataclass(frozen=True)
class MDPConfig:
    """Thesis §3.1 values. `reward_alpha` (1/mm) is the reward sensitivity in eq. 3.1 (not given in the
    thesis: 0.1/mm makes the reward -0.2 at 2 mm and -0.76 at 10 mm)."""

    max_steps: int = 100
    workspace_radius_mm: float = 15.0
    rotation_limit_deg: float = 45.0
    action_limits: tuple[float, float, float, float] = (2.0, 2.0, 2.0, 1.0)  # mm, mm, mm, deg per step
    reward_alpha: float = 0.1
    success_reward: float = 10.0
    rotation_penalty: float = -2.0
    z_init_mm: float = 2.0
    l_xy_mm: float = 0.0
    l_psi_deg: float = 0.0

    def __post_init__(self):
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        for name in ("workspace_radius_mm", "rotation_limit_deg", "reward_alpha", "z_init_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("l_xy_mm", "l_psi_deg"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")


class Outcome(NamedTuple):
    reward: float
    terminated: bool  # a true MDP terminal: no bootstrapping (success, rotation limit)
    truncated: bool  # the episode stops but the state is not terminal (time limit, left workspace)
    success: bool
    reason: str  # "", "success", "rotation_limit", "left_workspace", "time_limit"


class ZInitCurriculum:
    """Raise z_init from `start_mm` to `stop_mm` by `step_mm` after every `streak` consecutive successes
    (thesis §3.5.1: 2 mm -> 30 mm after every 100 consecutive successes).

    `z_init_mm` / `consecutive` start it part-way (a resumed run: the state lives in the env process, which a
    checkpoint does not hold; :meth:`replay` recomputes it from the finished episodes' successes)."""

    def __init__(self, start_mm: float = 2.0, stop_mm: float = 30.0, step_mm: float = 4.0, streak: int = 100,
                 z_init_mm: float | None = None, consecutive: int = 0):
        if not (0 < start_mm <= stop_mm and step_mm > 0 and streak >= 1):
            raise ValueError(f"curriculum needs 0 < start <= stop, step > 0, streak >= 1; got "
                             f"start={start_mm}, stop={stop_mm}, step={step_mm}, streak={streak}")
        z_init_mm = start_mm if z_init_mm is None else float(z_init_mm)
        if not (start_mm <= z_init_mm <= stop_mm and consecutive >= 0):
            raise ValueError(f"curriculum state needs start <= z_init <= stop and consecutive >= 0; got "
                             f"z_init={z_init_mm} in [{start_mm}, {stop_mm}], consecutive={consecutive}")
        self.start_mm, self.stop_mm, self.step_mm, self.streak = start_mm, stop_mm, step_mm, streak
        self.z_init_mm = z_init_mm
        self.consecutive = int(consecutive)

    def update(self, success: bool) -> float:
        """Record one finished episode; returns the z_init for the next one."""
        self.consecutive = self.consecutive + 1 if success else 0
        if self.consecutive >= self.streak and self.z_init_mm < self.stop_mm:
            self.z_init_mm = min(self.z_init_mm + self.step_mm, self.stop_mm)
            self.consecutive = 0
        return self.z_init_mm

    def replay(self, successes) -> ZInitCurriculum:
        """:meth:`update` with each episode's success in order (exact for one env); returns self."""
        self.trace(successes)
        return self

    def trace(self, successes) -> list[float]:
        """The z_init each of these episodes started at (then :meth:`update` with its success)."""
        starts = []
        for success in successes:
            starts.append(self.z_init_mm)
            self.update(bool(success))
        return starts

    def state_dict(self) -> dict:
        return {"z_init_mm": self.z_init_mm, "consecutive": self.consecutive}

    def load_state_dict(self, state: dict) -> None:
        self.z_init_mm, self.consecutive = float(state["z_init_mm"]), int(state["consecutive"])


class InsertionMDP:
    """Rules of the insertion task on workspace-frame poses."""

    def __init__(self, config: MDPConfig = MDPConfig(), curriculum: ZInitCurriculum | None = None):
        self.config = config
        self.curriculum = curriculum
        self._limits = np.asarray(config.action_limits, dtype=float)

    @property
    def z_init_mm(self) -> float:
        return self.curriculum.z_init_mm if self.curriculum is not None else self.config.z_init_mm

    # --- Algorithm 6, lines 4-6 -------------------------------------------------------------------
    def sample_initial_pose(self, rng: np.random.RandomState, seat_depth_mm: float) -> Pose:
        """Initial TCP pose: disturbance U(-l_xy, l_xy)^2, U(-l_psi, l_psi) applied to the target (eq. 3.2),
        lifted so that the pin tips are z_init above the board surface."""
        c = self.config
        dx, dy = rng.uniform(-c.l_xy_mm, c.l_xy_mm, size=2) if c.l_xy_mm > 0 else (0.0, 0.0)
        dpsi = rng.uniform(-c.l_psi_deg, c.l_psi_deg) if c.l_psi_deg > 0 else 0.0
        return Pose(np.array([dx, dy, seat_depth_mm + self.z_init_mm]), np.array([0.0, 0.0, dpsi]))

    # --- action -> desired pose (§3.1) ------------------------------------------------------------
    def scale_action(self, action: np.ndarray) -> np.ndarray:
        """Normalised action in [-1, 1]^4 -> [dx, dy, dz (mm), dpsi (deg)]. Rejects non-finite values."""
        action = np.asarray(action, dtype=float)
        if action.shape != (4,):
            raise ValueError(f"action must have shape (4,) = [dx, dy, dz, dpsi], got {action.shape}")
        if not np.all(np.isfinite(action)):
            raise ValueError(f"action must be finite, got {action.tolist()}")
        return np.clip(action, -1.0, 1.0) * self._limits

    def desired_pose(self, tool: Pose, action: np.ndarray) -> Pose:
        """x_d: the current tool pose displaced by the action in the tool frame. Roll and pitch are not
        actuated (4-D action), so the desired tilt is zero rather than the measured one: the measured
        tilt would otherwise be accepted into x_d every step and drift under contact torques."""
        dx, dy, dz, dpsi = self.scale_action(action)
        yaw = np.deg2rad(tool.rpy[2])
        c, s = np.cos(yaw), np.sin(yaw)
        position = tool.position + np.array([c * dx - s * dy, s * dx + c * dy, dz])
        return Pose(position, np.array([0.0, 0.0, tool.rpy[2] + dpsi]))

    # --- reward and termination (eq. 3.1) ---------------------------------------------------------
    def outcome(self, tool: Pose, pins_in_holes: bool, step: int, true_tool: Pose | None = None) -> Outcome:
        """`tool`: the TCP relative to the *programmed* target (what the robot knows); `true_tool`: relative
        to the real board's insertion pose (None: the same, i.e. no placement error). `pins_in_holes`:
        every pin tip is inside its own hole (reported by the backend).

        Success (TCP at or below the real insertion pose, z_w <= 0, every pin in its own hole) and the
        reward distance use the real board; the rotation limit and the workspace cylinder are the robot's
        safety limits, enforced in the frame it knows."""
        c = self.config
        true_tool = tool if true_tool is None else true_tool
        if true_tool.position[2] <= 0.0 and pins_in_holes:
            return Outcome(c.success_reward, True, False, True, "success")
        if np.any(np.abs(tool.rpy) > c.rotation_limit_deg):
            return Outcome(c.rotation_penalty, True, False, False, "rotation_limit")
        reward = -float(np.tanh(c.reward_alpha * np.linalg.norm(true_tool.position)))
        if np.hypot(tool.position[0], tool.position[1]) > c.workspace_radius_mm:
            return Outcome(reward, False, True, False, "left_workspace")
        if step >= c.max_steps:
            return Outcome(reward, False, True, False, "time_limit")
        return Outcome(reward, False, False, False, "")

    def end_episode(self, success: bool) -> None:
        if self.curriculum is not None:
            self.curriculum.update(success)


def relative_pose(target_pos: np.ndarray, target_rot: np.ndarray, pos: np.ndarray, rot: np.ndarray) -> Pose:
    """Pose of (pos [m], rot) in the frame (target_pos [m], target_rot), in mm and degrees."""
    p = target_rot.T @ (pos - target_pos) * 1e3
    return Pose(p, np.rad2deg(mat_to_euler(target_rot.T @ rot)))


def absolute_pose(target_pos: np.ndarray, target_rot: np.ndarray, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of `relative_pose`: world position (m) and rotation matrix."""
    return target_pos + target_rot @ (pose.position * 1e-3), target_rot @ euler_to_mat(np.deg2rad(pose.rpy))
