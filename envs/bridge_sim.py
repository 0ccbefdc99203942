"""The MuJoCo cell behind the bridge's four calls, with every command validated before anything moves.

`SimCell` plays the robot side of thesis Fig. 3.5: it owns the simulator and what a real cell hides from
the agent (grasp offset, board placement error, sensor noise), and executes trajectories, admittance
periods and gripper commands. It computes no reward and no termination: the client's `InsertionMDP`
does, from the observations. A simulated trajectory is executed as the in-process reset does it (the
simulation reset to rest at the last waypoint, the part in hand), so a bridge episode is an in-process
episode, bit for bit.

Safety rules (`SafetyLimits`), checked before a command runs; a refused command raises `CommandRejected`
with the reason and changes nothing:

- `execute_action` only while holding the part in the target frame after a trajectory, from inside the
  MDP's cylinder (R = workspace_radius_mm, |roll, pitch, yaw| <= rotation_limit_deg: the episode has ended
  otherwise), to a desired pose inside R_limit (R + one xy step) and psi_limit (rotation limit + one yaw
  step), z in [z_min, z_max], at most one action's displacement from the current pose.
- `execute_trajectory` waypoints inside the frame's region (target: R_limit, pin tips not below the board
  surface; grasp: a small cylinder above the tray pose), or straight up from the current pose (a retreat);
  changing frames only at the transit clearance in both frames.
- `command_gripper("close")` only open, empty and at the grasp pose; `"open"` only holding at the grasp pose.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from peginsert.envs.bridge_protocol import (
    ARRAY_FIELDS,
    CAMERA_FIELDS,
    FRAMES,
    GRIPPER_COMMANDS,
    OBSERVATION_FIELDS,
    CommandRejected,
    ProtocolError,
    decode_array,
    decode_pose,
    decode_rng_state,
    encode_array,
    encode_rng_state,
)
from peginsert.envs.factory import EnvSettings, build_dm_env
from peginsert.envs.mdp import MDPConfig, Pose, absolute_pose, relative_pose
from peginsert.envs.poses import mat_to_euler

MM = 1e-3
MAX_WAYPOINTS = 32
TRAY_OFFSET_M = np.array([0.10, 0.0, 0.04])  # the tray's grasp pose, beside and above the board (sim only)
TOL = 1e-6  # rounding slack on limits (mm, deg)


@dataclasses.dataclass(frozen=True)
class SafetyLimits:
    """The cell's motion limits (mm, deg), in the programmed target frame unless noted."""

    workspace_radius_mm: float = 15.0  # motions start inside the MDP's cylinder ...
    rotation_limit_deg: float = 45.0  # ... and inside its rotation limit
    radius_limit_mm: float = 15.0 + 2.0 * math.sqrt(2.0)  # R_limit: no commanded pose outside
    psi_limit_deg: float = 46.0  # no commanded |roll|, |pitch|, |yaw| beyond
    z_min_mm: float = -10.0
    z_max_mm: float = 60.0
    step_xy_mm: float = 2.0 * math.sqrt(2.0)  # one execute_action: at most this far from the current pose
    step_z_mm: float = 2.0
    step_psi_deg: float = 1.0
    transit_clearance_mm: float = 10.0  # frames are changed only this high above both frames' origins
    grasp_radius_mm: float = 2.0  # grasp-frame waypoints: within this of the tray pose's axis ...
    grasp_yaw_deg: float = 5.0  # ... and this yaw
    at_grasp_tolerance_mm: float = 0.5  # the gripper acts only this close to the grasp pose
    tracking_tolerance_mm: float = 1.0  # executed motions: the tool may lag/overshoot the command by this

    @classmethod
    def from_mdp(cls, mdp: MDPConfig, **overrides) -> SafetyLimits:
        ax, ay, az, apsi = (float(v) for v in mdp.action_limits)
        step_xy = math.hypot(ax, ay)
        values = dict(workspace_radius_mm=mdp.workspace_radius_mm, rotation_limit_deg=mdp.rotation_limit_deg,
                      radius_limit_mm=mdp.workspace_radius_mm + step_xy, psi_limit_deg=mdp.rotation_limit_deg + apsi,
                      step_xy_mm=step_xy, step_z_mm=az, step_psi_deg=apsi)
        return cls(**{**values, **overrides})

    def describe(self) -> dict[str, float]:
        return {k: float(v) for k, v in dataclasses.asdict(self).items()}


def settings_description(settings: EnvSettings) -> dict[str, Any]:
    """The cell-side settings a client can check its own against (XML-RPC types only; None omitted)."""
    out = {"grasp_noise_mm": settings.grasp_noise_mm, "grasp_noise_deg": settings.grasp_noise_deg,
           "ft_cutoff_hz": settings.ft_cutoff_hz, "physics_timestep": settings.physics_timestep,
           "camera_tilt_deg": settings.camera_tilt_deg, "camera_distance_mm": settings.camera_distance_mm,
           "camera_fovy_deg": settings.camera_fovy_deg, "friction": settings.friction,
           **dataclasses.asdict(settings.uncertainty)}
    for name, value in dataclasses.asdict(settings.gains).items():
        out[name] = [float(v) for v in np.atleast_1d(value)]
    return {k: (float(v) if isinstance(v, (int, float)) else v) for k, v in out.items() if v is not None}


def _options(options: Any, call: str) -> np.random.RandomState | None:
    """The optional struct of sim-only options: {"rng": RandomState state} (see bridge_backend)."""
    if not isinstance(options, Mapping) or not set(options) <= {"rng"}:
        keys = sorted(options) if isinstance(options, Mapping) else type(options).__name__
        raise ProtocolError(f"{call}: options must be a struct with at most the key 'rng', got {keys!r:.80}")
    if "rng" not in options:
        return None
    rng = np.random.RandomState()
    rng.set_state(decode_rng_state(options["rng"], f"{call}: rng"))
    return rng


class SimCell:
    """The simulated cell. Not thread-safe: the server serializes calls."""

    def __init__(self, settings: EnvSettings, seed: int | None = 0, limits: SafetyLimits | None = None):
        self.settings = settings
        self._env, self.task = build_dm_env(settings, seed=seed)
        self.physics = self._env.physics
        self.n_sub_steps = self._env._n_sub_steps
        self.limits = limits or SafetyLimits.from_mdp(settings.mdp)
        self.seat_depth_mm = float(settings.part.seat_depth)
        self.own_rng = self.task.random  # the cell's randomness when the client shares no stream
        self.grasp_pos, self.grasp_rot = self.task.target_pos + TRAY_OFFSET_M, np.eye(3)
        self.gripper, self.holding, self.placed = "open", False, False
        self.frame, self.ready = "grasp", False  # ready: execute_action allowed (after a target trajectory)
        self.counts = {"actions": 0, "trajectories": 0, "gripper": 0, "rejected": 0, "unstable": 0}
        self.closed = False
        self.out_of_bounds: list[str] = []  # executed motions that ended outside the limits (must stay empty)
        with self.physics.reset_context():
            self._teleport("grasp", np.array([0.0, 0.0, self.limits.transit_clearance_mm, 0.0, 0.0, 0.0]))

    # --- frames ------------------------------------------------------------------------------------
    def _frame(self, frame: str) -> tuple[np.ndarray, np.ndarray]:
        if frame == "target":
            return self.task.programmed_pos, self.task.programmed_rot
        return self.grasp_pos, self.grasp_rot

    def tool(self, frame: str | None = None) -> np.ndarray:
        """The tool pose [mm, deg] in `frame` (default: the current one), noise-free."""
        pos, rot = self._frame(frame or self.frame)
        pose = relative_pose(pos, rot, self.physics.tcp_position(), self.physics.tool_rotation())
        return np.concatenate([pose.position, pose.rpy])

    def _teleport(self, frame: str, waypoint: np.ndarray) -> None:
        pos, rot = self._frame(frame)
        position, rotation = absolute_pose(pos, rot, Pose(waypoint[:3], waypoint[3:]))
        self.physics.teleport_tool(np.concatenate([position, mat_to_euler(rotation)]))

    def at_grasp(self) -> bool:
        if self.frame != "grasp":
            return False
        tool, tol = self.tool("grasp"), self.limits.at_grasp_tolerance_mm
        return bool(np.all(np.abs(tool[:3]) <= tol) and abs(tool[5]) <= tol)

    def state(self) -> dict[str, Any]:
        return {"gripper": self.gripper, "holding": self.holding, "frame": self.frame, "ready": self.ready,
                "at_grasp": self.at_grasp(), "tool": [float(v) for v in self.tool()]}

    def describe(self) -> dict[str, Any]:
        s = self.settings
        return {"simulated": True, "part": s.part.name, "board": s.board.name, "seat_depth_mm": self.seat_depth_mm,
                "cameras": list(s.image_shape) if s.pixels else [], "limits": self.limits.describe(),
                "settings": settings_description(s)}

    # --- execute_trajectory ------------------------------------------------------------------------
    def _check_waypoint(self, frame: str, i: int, wp: np.ndarray, start: np.ndarray) -> None:
        lim = self.limits
        retreat = (frame == self.frame and np.all(np.abs(wp[[0, 1, 3, 4, 5]] - start[[0, 1, 3, 4, 5]]) <= 1e-3)
                   and start[2] <= wp[2] <= lim.z_max_mm)
        if retreat:  # straight up from where the tool is: always allowed (leaving the board)
            return
        radius, angles = math.hypot(wp[0], wp[1]), np.abs(wp[3:])
        if frame == "target":
            if radius > lim.radius_limit_mm + TOL:
                raise CommandRejected(f"waypoint {i} lies {radius:.3f} mm from the target axis, outside "
                                      f"R_limit = {lim.radius_limit_mm:.3f} mm")
            if not self.seat_depth_mm - TOL <= wp[2] <= lim.z_max_mm + TOL:
                raise CommandRejected(f"waypoint {i} z = {wp[2]:.3f} mm must lie in [{self.seat_depth_mm}, "
                                      f"{lim.z_max_mm}] mm (pin tips not below the board surface)")
            if angles[2] > lim.psi_limit_deg + TOL or np.any(angles[:2] > TOL):
                raise CommandRejected(f"waypoint {i} angles {wp[3:].tolist()} deg: roll and pitch must be 0 and "
                                      f"|yaw| <= psi_limit = {lim.psi_limit_deg} deg")
        else:
            if radius > lim.grasp_radius_mm + TOL or not 0.0 - TOL <= wp[2] <= lim.z_max_mm + TOL:
                raise CommandRejected(f"grasp-frame waypoint {i} {wp[:3].tolist()} mm lies outside the cylinder "
                                      f"r <= {lim.grasp_radius_mm} mm, 0 <= z <= {lim.z_max_mm} mm above the tray")
            if angles[2] > lim.grasp_yaw_deg + TOL or np.any(angles[:2] > TOL):
                raise CommandRejected(f"grasp-frame waypoint {i} angles {wp[3:].tolist()} deg: roll and pitch "
                                      f"must be 0 and |yaw| <= {lim.grasp_yaw_deg} deg")

    def execute_trajectory(self, frame: Any, waypoints: Any, options: Any = None) -> dict[str, Any]:
        if not isinstance(frame, str) or frame not in FRAMES:
            raise ProtocolError(f"execute_trajectory: frame must be one of {list(FRAMES)}, got {frame!r:.40}")
        points = decode_array(waypoints, "execute_trajectory: waypoints", dtype="float64", shape=(None, 6),
                              finite=True)
        if not 1 <= len(points) <= MAX_WAYPOINTS:
            raise ProtocolError(f"execute_trajectory: 1 to {MAX_WAYPOINTS} waypoints, got {len(points)}")
        rng = _options({} if options is None else options, "execute_trajectory")
        start, clearance = self.tool(), self.limits.transit_clearance_mm
        if frame != self.frame and (start[2] < clearance - TOL or points[0][2] < clearance - TOL):
            raise CommandRejected(f"changing from the {self.frame} frame to the {frame} frame needs the tool "
                                  f"(z = {start[2]:.2f} mm) and the first waypoint (z = {points[0][2]:.2f} mm) "
                                  f"at least {clearance} mm up")
        for i, wp in enumerate(points):
            self._check_waypoint(frame, i, wp, start if i == 0 else points[i - 1])
        # The simulated joint trajectory: reset to rest at the last waypoint, the part in hand, as the
        # in-process reset does; the board placement is drawn at the first approach after a grasp.
        with self.physics.reset_context():
            self.task.apply_grasp(self.physics)
            if frame == "target" and self.holding and not self.placed:
                self.task.draw_placement(self.physics, rng if rng is not None else self.own_rng)
                self.placed = True
            self.frame = frame
            self._teleport(frame, points[-1])
        self.ready = frame == "target" and self.holding
        self.counts["trajectories"] += 1
        reply = {"state": self.state()}
        if rng is not None:
            reply["rng"] = encode_rng_state(rng)
        return reply

    # --- execute_action ----------------------------------------------------------------------------
    def execute_action(self, desired_pose: Any) -> dict[str, Any]:
        desired = decode_pose(desired_pose, "execute_action: desired_pose")
        lim = self.limits
        if not self.ready:
            why = "no part in the gripper" if not self.holding else \
                f"the tool is in the {self.frame} frame" if self.frame != "target" else "the last motion failed"
            raise CommandRejected(f"execute_action needs a trajectory to the target first ({why})")
        tool = self.tool("target")
        if math.hypot(tool[0], tool[1]) > lim.workspace_radius_mm or np.max(np.abs(tool[3:])) > lim.rotation_limit_deg:
            raise CommandRejected(f"the tool {np.round(tool, 3).tolist()} is outside the workspace (R = "
                                  f"{lim.workspace_radius_mm} mm, {lim.rotation_limit_deg} deg): the episode is over")
        radius, step = math.hypot(desired[0], desired[1]), desired - tool
        checks = [
            (radius <= lim.radius_limit_mm + TOL, f"lies {radius:.3f} mm from the target axis, outside R_limit = "
                                                  f"{lim.radius_limit_mm:.3f} mm"),
            (np.max(np.abs(desired[3:])) <= lim.psi_limit_deg + TOL,
             f"has angles {desired[3:].tolist()} deg beyond psi_limit = {lim.psi_limit_deg} deg"),
            (lim.z_min_mm - TOL <= desired[2] <= lim.z_max_mm + TOL,
             f"has z = {desired[2]:.3f} mm outside [{lim.z_min_mm}, {lim.z_max_mm}] mm"),
            (math.hypot(step[0], step[1]) <= lim.step_xy_mm + TOL and abs(step[2]) <= lim.step_z_mm + TOL
             and abs(step[5]) <= lim.step_psi_deg + TOL,
             f"is {np.round(step[[0, 1, 2, 5]], 3).tolist()} (dx, dy, dz mm, dyaw deg) from the tool: one action moves "
             f"at most {lim.step_xy_mm:.3f} mm in xy, {lim.step_z_mm} mm in z, {lim.step_psi_deg} deg in yaw"),
        ]
        for ok, why in checks:
            if not ok:
                raise CommandRejected(f"desired pose {np.round(desired, 3).tolist()} {why}")
        # As InsertionTask.before_step and one dm_control step: the desired pose, then n_sub_steps periods.
        position, rotation = absolute_pose(self.task.programmed_pos, self.task.programmed_rot,
                                           Pose(desired[:3], desired[3:]))
        self.physics.set_desired_pose(np.concatenate([position, mat_to_euler(rotation)]))
        self.counts["actions"] += 1
        # dm_control is loaded with the physics (build_dm_env), not when this module is imported
        from dm_control.rl.control import PhysicsError

        try:
            self.physics.step(self.n_sub_steps)
        except PhysicsError as err:
            self.ready = False  # the state is not trustworthy: a trajectory resets it
            self.counts["unstable"] += 1
            return {"unstable": True, "error": str(err)[:200], "state": self.state()}
        self._check_bounds(desired)
        return {"unstable": False, "state": self.state()}

    def _check_bounds(self, desired: np.ndarray) -> None:
        """Record an executed motion whose result lies outside the limits (the hostile-input run asserts none)."""
        lim, tool = self.limits, self.tool("target")
        slack = lim.tracking_tolerance_mm
        ok = (math.hypot(tool[0], tool[1]) <= lim.radius_limit_mm + slack
              and np.max(np.abs(tool[3:])) <= lim.psi_limit_deg + slack
              and lim.z_min_mm - slack <= tool[2] <= lim.z_max_mm + slack
              and math.hypot(desired[0], desired[1]) <= lim.radius_limit_mm + TOL)
        if not ok and len(self.out_of_bounds) < 100:
            self.out_of_bounds.append(f"desired {np.round(desired, 3).tolist()}, tool {np.round(tool, 3).tolist()}")

    def hold(self) -> None:
        """Stop accepting actions until the next trajectory (after a fault in the middle of a command)."""
        self.ready = False
        self.physics.set_desired_pose(self.physics.reference_pose())

    # --- get_observation ---------------------------------------------------------------------------
    def get_observation(self, fields: Any) -> dict[str, Any]:
        if not (isinstance(fields, list) and all(isinstance(f, str) for f in fields)) \
                or len(set(fields)) != len(fields) or not set(fields) <= set(OBSERVATION_FIELDS):
            raise ProtocolError(f"get_observation: fields must be a list of distinct names from "
                                f"{list(OBSERVATION_FIELDS)}, got {fields!r:.120}")
        if not self.settings.pixels and set(fields) & set(CAMERA_FIELDS):
            raise CommandRejected("get_observation: this cell serves no cameras (started with pixels=false)")
        task, physics = self.task, self.physics
        observe = {"pose": lambda: task.observe_pose(physics), "twist": lambda: task.observe_twist(physics),
                   "wrench": lambda: task.observe_wrench(physics),
                   "camera_0": lambda: task.observe_camera(physics, "camera_0"),
                   "camera_1": lambda: task.observe_camera(physics, "camera_1"),
                   "robot_pose": lambda: self.tool("target"),
                   "true_pose": lambda: self._pose_array(task.true_tool_pose(physics))}
        reply = {"state": self.state(), "arrays": {f: encode_array(observe[f]()) for f in fields if f in ARRAY_FIELDS}}
        if "pins_in_holes" in fields:
            reply["pins_in_holes"] = bool(physics.pins_in_holes(task.holes_m, surface_z=0.0))
        if "cell" in fields:
            reply["cell"] = self.describe()
        return reply

    @staticmethod
    def _pose_array(pose: Pose) -> np.ndarray:
        return np.concatenate([pose.position, pose.rpy])

    # --- command_gripper ---------------------------------------------------------------------------
    def command_gripper(self, command: Any, options: Any = None) -> dict[str, Any]:
        if not isinstance(command, str) or command not in GRIPPER_COMMANDS:
            raise ProtocolError(f"command_gripper: command must be one of {list(GRIPPER_COMMANDS)}, "
                                f"got {command!r:.40}")
        rng = _options({} if options is None else options, "command_gripper")
        if not self.at_grasp():
            raise CommandRejected(f"command_gripper({command!r}) only at the grasp pose; the tool is at "
                                  f"{np.round(self.tool(), 2).tolist()} in the {self.frame} frame")
        if command == "close":
            if self.holding or self.gripper == "closed":
                raise CommandRejected("command_gripper('close'): the gripper already holds a part")
            self.task.draw_grasp(self.physics, rng if rng is not None else self.own_rng)
            self.gripper, self.holding, self.placed = "closed", True, False
        else:
            if not self.holding:
                raise CommandRejected("command_gripper('open'): the gripper is already open and empty")
            self.gripper, self.holding, self.ready = "open", False, False
        self.counts["gripper"] += 1
        reply = {"state": self.state()}
        if rng is not None:
            reply["rng"] = encode_rng_state(rng)
        return reply

    def close(self) -> None:
        """Free the simulator and its GL context (call on the thread that rendered: a context freed by the
        garbage collector on another thread cannot be made current there). The cell refuses calls after."""
        if not self.closed:
            self.physics.free()  # dm_control's Environment.close() frees nothing; Physics.free() does
            self.closed = True

    def call(self, method: str, params: tuple) -> Any:
        """Dispatch one of the four calls with its positional parameters (arity checked here)."""
        if self.closed:
            raise RuntimeError(f"{method}: the simulated cell is closed")
        arity = {"execute_trajectory": (2, 3), "execute_action": (1, 1), "get_observation": (1, 1),
                 "command_gripper": (1, 2)}[method]
        if not arity[0] <= len(params) <= arity[1]:
            wanted = arity[0] if arity[0] == arity[1] else f"{arity[0]} or {arity[1]}"
            raise ProtocolError(f"{method} takes {wanted} parameters, got {len(params)}")
        return getattr(self, method)(*params)
