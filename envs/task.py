"""dm_control task of the insertion MDP on the MuJoCo cell (suite style: a Task over a Physics).

The task only translates between the cell (metres, radians, world frame) and the backend-independent
`InsertionMDP` (workspace frame, mm and degrees), which owns the rules.
"""

from __future__ import annotations

import collections

import numpy as np
from dm_control.suite import base

from peginsert.envs.board_geometry import Rect, pin_holes
from peginsert.envs.mdp import CAMERA_KEYS, InsertionMDP, Outcome, Pose, absolute_pose, relative_pose
from peginsert.envs.physics import InsertionPhysics
from peginsert.envs.poses import euler_to_mat, mat_to_euler
from peginsert.envs.specs import BoardSpec, PartSpec
from peginsert.envs.uncertainty import EpisodeDraws, Uncertainty

MM = 1e-3


class InsertionTask(base.Task):
    """Insert the held part into its footprint on the board (thesis §3.1, Algorithm 6).

    Two frames: the real insertion pose of the board (`target_pos`, `target_rot`: reward, success, and
    what the cameras see) and the *programmed* target the robot believes in (`programmed_pos`,
    `programmed_rot`), displaced from it by the episode's hidden placement error. The initial pose, the
    `pose` observation, the workspace cylinder and the rotation limit live in the programmed frame."""

    def __init__(self, part: PartSpec, board: BoardSpec, mdp: InsertionMDP, *, grasp_noise_mm: float,
                 grasp_noise_deg: float, pixels: bool, image_shape: tuple[int, int],
                 uncertainty: Uncertainty = Uncertainty(), random=None):
        super().__init__(random=random)
        if grasp_noise_mm < 0 or grasp_noise_deg < 0:
            raise ValueError(f"grasp noise must be >= 0, got {grasp_noise_mm} mm, {grasp_noise_deg} deg")
        self.part, self.board, self.mdp = part, board, mdp
        self.grasp_noise_mm, self.grasp_noise_deg = grasp_noise_mm, grasp_noise_deg
        self.pixels, self.image_shape = pixels, tuple(image_shape)
        footprint = board.footprint_of(part)
        self.holes_m = [Rect(h.x0 * MM, h.y0 * MM, h.x1 * MM, h.y1 * MM)
                        for h in pin_holes(part, footprint, board.clearance)]
        # Workspace frame {w}: the TCP pose with the part seated (pin tips seat_depth below the surface).
        self.target_pos = np.array([footprint[0], footprint[1], -part.seat_depth]) * MM
        self.target_rot = np.eye(3)
        self.uncertainty = uncertainty
        self._draws = EpisodeDraws.none()  # hidden: never observed
        self.programmed_pos, self.programmed_rot = self.target_pos.copy(), self.target_rot.copy()
        self.grasp_offset = np.zeros(3)  # (dx mm, dy mm, dyaw deg) of the current episode, not observed
        self.steps = 0
        self.outcome = Outcome(0.0, False, False, False, "")

    # --- Algorithm 6 ------------------------------------------------------------------------------
    def initialize_episode(self, physics: InsertionPhysics) -> None:
        # One generator in this order (grasp, disturbance, placement): the seeds' episodes depend on it.
        rng = self.random
        self.draw_grasp(physics, rng)
        pose = self.mdp.sample_initial_pose(rng, self.part.seat_depth)
        self.draw_placement(physics, rng)
        self.move_to(physics, pose)
        self.steps = 0
        self.outcome = Outcome(0.0, False, False, False, "")

    # The steps of the reset, also run one by one by the simulated bridge cell (envs/bridge_sim.py).
    def draw_grasp(self, physics: InsertionPhysics, rng: np.random.RandomState) -> None:
        """Pick the part: the in-hand offset U(-g, g) (hidden) is drawn and applied to the held part."""
        g_xy, g_psi = self.grasp_noise_mm, self.grasp_noise_deg
        self.grasp_offset = np.array([rng.uniform(-g_xy, g_xy) if g_xy else 0.0,
                                      rng.uniform(-g_xy, g_xy) if g_xy else 0.0,
                                      rng.uniform(-g_psi, g_psi) if g_psi else 0.0])
        self.apply_grasp(physics)

    def apply_grasp(self, physics: InsertionPhysics) -> None:
        physics.set_grasp_offset(self.grasp_offset[0] * MM, self.grasp_offset[1] * MM,
                                 np.deg2rad(self.grasp_offset[2]))

    def draw_placement(self, physics: InsertionPhysics, rng: np.random.RandomState) -> None:
        """The episode's hidden board placement error and sensor noise generators (only when some
        uncertainty is on, so the thesis cell's seeds are unchanged)."""
        self._draws = EpisodeDraws.from_rng(self.uncertainty, rng)
        ex, ey, epsi = self._draws.target_error
        self.programmed_pos = self.target_pos + self.target_rot @ np.array([ex, ey, 0.0]) * MM
        self.programmed_rot = self.target_rot @ euler_to_mat(np.array([0.0, 0.0, np.deg2rad(epsi)]))
        physics.set_wrench_noise(self.uncertainty.wrench_noise_std, self._draws.wrench_rng)

    def move_to(self, physics: InsertionPhysics, pose: Pose) -> None:
        """Put the tool at rest at `pose`, a pose relative to the programmed target."""
        position, rotation = absolute_pose(self.programmed_pos, self.programmed_rot, pose)
        physics.teleport_tool(np.concatenate([position, mat_to_euler(rotation)]))

    def tool_pose(self, physics: InsertionPhysics) -> Pose:
        """The TCP relative to the programmed target (noise-free: the robot's own pose)."""
        return relative_pose(self.programmed_pos, self.programmed_rot, physics.tcp_position(),
                             physics.tool_rotation())

    def true_tool_pose(self, physics: InsertionPhysics) -> Pose:
        """The TCP relative to the real board's insertion pose (simulation only)."""
        return relative_pose(self.target_pos, self.target_rot, physics.tcp_position(), physics.tool_rotation())

    def before_step(self, action, physics: InsertionPhysics) -> None:
        desired = self.mdp.desired_pose(self.tool_pose(physics), action)
        position, rotation = absolute_pose(self.programmed_pos, self.programmed_rot, desired)
        physics.set_desired_pose(np.concatenate([position, mat_to_euler(rotation)]))

    def after_step(self, physics: InsertionPhysics) -> None:
        self.steps += 1
        seated = physics.pins_in_holes(self.holes_m, surface_z=0.0)
        self.outcome = self.mdp.outcome(self.tool_pose(physics), seated, self.steps,
                                        true_tool=self.true_tool_pose(physics))
        if self.outcome.terminated or self.outcome.truncated:
            self.mdp.end_episode(self.outcome.success)

    # --- observation, reward, termination ---------------------------------------------------------
    def get_observation(self, physics: InsertionPhysics) -> collections.OrderedDict:
        obs = collections.OrderedDict()
        obs["pose"] = self.observe_pose(physics)
        obs["twist"] = self.observe_twist(physics)
        obs["wrench"] = self.observe_wrench(physics)
        if self.pixels:
            for name in CAMERA_KEYS:
                obs[name] = self.observe_camera(physics, name)
        return obs

    def observe_pose(self, physics: InsertionPhysics) -> np.ndarray:
        pose = self.tool_pose(physics)
        noise = self._draws.pose_noise(self.uncertainty)  # one draw per observation, i.e. per agent step
        return (np.concatenate([pose.position, pose.rpy]) + noise).astype(np.float32)

    def observe_twist(self, physics: InsertionPhysics) -> np.ndarray:
        twist, rot = physics.tool_twist(), self.programmed_rot
        return np.concatenate([rot.T @ twist[:3] / MM, np.rad2deg(rot.T @ twist[3:])]).astype(np.float32)

    def observe_wrench(self, physics: InsertionPhysics) -> np.ndarray:
        wrench = physics.wrench()
        return np.concatenate([wrench[:3], wrench[3:] / MM]).astype(np.float32)  # N, N mm

    def observe_camera(self, physics: InsertionPhysics, name: str) -> np.ndarray:
        return np.ascontiguousarray(physics.render(*self.image_shape, camera_id=name))

    def get_reward(self, physics: InsertionPhysics) -> float:
        return self.outcome.reward

    def get_termination(self, physics: InsertionPhysics):
        """dm_env convention: discount 0 ends a terminal episode, 1 a truncated one, None continues."""
        if self.outcome.terminated:
            return 0.0
        if self.outcome.truncated:
            return 1.0
        return None
