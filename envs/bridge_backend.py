"""The insertion MDP over the bridge's four calls: the `backend="bridge"` of `make_env` and the gym id.

`BridgeBackend` stands where the in-process backend's dm_control environment and task stand (the
TorchRL and gymnasium front-ends use `reset()`, `step(action)`, `outcome` and the seedable `_random`), and
runs the same `InsertionMDP` on the client:

- reset (Algorithm 6): place the previous part back if one is held (lift, trajectory to the grasp pose,
  open), pick a part (close at the grasp pose, lift), sample the disturbance with the MDP, and move to
  x_init through an approach waypoint above it;
- step: the action -> desired pose from the robot's own pose (`InsertionMDP.desired_pose`),
  `execute_action`, then `get_observation`; reward and termination from `InsertionMDP.outcome`.

Simulated cells and the random stream: in-process, one generator per env draws, in order, the grasp
offset, the disturbance and the board placement. To give the same episodes for the same seed, the client
sends its generator's state along with the two calls after which a simulated cell draws (the grasp and the
approach) and continues from the state it gets back; the cell draws its hidden values from it and never
reports them. A real cell draws nothing and is sent no state.
"""

from __future__ import annotations

import collections
import math
import time
from typing import Any, NamedTuple

import numpy as np

from peginsert.envs.bridge_client import BridgeBusy, BridgeClient
from peginsert.envs.bridge_protocol import (
    CAMERA_FIELDS,
    STATE_FIELDS,
    ProtocolError,
    decode_array,
    decode_pose,
    decode_rng_state,
    encode_array,
    encode_rng_state,
)
from peginsert.envs.factory import EnvSettings, use_headless_rendering
from peginsert.envs.mdp import InsertionMDP, Outcome, Pose


class TimeStep(NamedTuple):
    observation: collections.OrderedDict
    reward: float | None


def check_cell(settings: EnvSettings, cell: dict[str, Any], address: str) -> None:
    """Refuse an env whose settings the cell contradicts (part, board, cameras, sim settings it reports),
    or whose MDP would command what the cell's limits refuse."""
    problems = []
    for name, mine in (("part", settings.part.name), ("board", settings.board.name)):
        if cell.get(name) is not None and cell[name] != mine:
            problems.append(f"{name}: the env asks for {mine!r}, the cell has {cell[name]!r}")
    if abs(float(cell.get("seat_depth_mm", settings.part.seat_depth)) - settings.part.seat_depth) > 1e-9:
        problems.append(f"seat_depth_mm: {settings.part.seat_depth} here, {cell['seat_depth_mm']} on the cell")
    cameras = list(cell.get("cameras", []))
    if settings.pixels and cameras != list(settings.image_shape):
        problems.append(f"cameras: the env wants {list(settings.image_shape)} frames, the cell serves "
                        f"{cameras or 'none (pixels=false)'}")
    if "settings" in cell:
        from peginsert.envs.bridge_sim import settings_description

        mine = settings_description(settings)
        for key in sorted(set(mine) | set(cell["settings"])):
            if mine.get(key) != cell["settings"].get(key):
                problems.append(f"{key}: {mine.get(key)!r} here, {cell['settings'].get(key)!r} on the cell")
    limits, mdp = cell.get("limits", {}), settings.mdp
    ax, ay, az, apsi = (float(v) for v in mdp.action_limits)
    for name, mine, theirs in (("workspace_radius_mm", mdp.workspace_radius_mm, "workspace_radius_mm"),
                               ("rotation_limit_deg", mdp.rotation_limit_deg, "rotation_limit_deg"),
                               ("action xy step (mm)", math.hypot(ax, ay), "step_xy_mm"),
                               ("action z step (mm)", az, "step_z_mm"), ("action yaw step (deg)", apsi, "step_psi_deg")):
        if theirs in limits and mine > limits[theirs] + 1e-9:
            problems.append(f"{name} = {mine} exceeds the cell's limit {limits[theirs]}")
    if problems:
        raise ValueError(f"the cell at {address} does not match this env:\n  " + "\n  ".join(problems))


class BridgeBackend:
    """dm_env-style episodes of the insertion MDP on a bridge cell (see the module doc)."""

    def __init__(self, settings: EnvSettings, address: str, token: str | None = None, seed: int | None = 0,
                 handover_s: float = 2.0, **client_options):
        self.settings = settings
        self.mdp = InsertionMDP(settings.mdp, curriculum=settings.curriculum)
        self._random = np.random.RandomState(seed)
        self.client = BridgeClient(address, token, **client_options)
        reply = self._take_control(handover_s)
        self.cell = reply["cell"]
        check_cell(settings, self.cell, self.client.address)
        self.simulated = bool(self.cell.get("simulated", False))
        self.limits = self.cell.get("limits", {})
        self.clearance = float(self.limits.get("transit_clearance_mm", 10.0))
        self.seat_depth = float(settings.part.seat_depth)
        self.fields = [*STATE_FIELDS, *(CAMERA_FIELDS if settings.pixels else ()), "robot_pose", "pins_in_holes",
                       *(("true_pose",) if self.simulated else ())]
        self.state = reply["state"]
        self.steps = 0
        self.outcome = Outcome(0.0, False, False, False, "")
        self._robot: Pose | None = None

    def _take_control(self, handover_s: float) -> dict:
        """The first call; a cell still held by a client that just closed (another env of this process, a
        probe env) is asked again for up to `handover_s`: the server frees it when it sees the close."""
        deadline = time.monotonic() + handover_s
        while True:
            try:
                return self.client.get_observation(["cell"])
            except BridgeBusy:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)

    @property
    def random(self) -> np.random.RandomState:
        return self._random

    # --- calls that carry the random stream (simulated cells only) --------------------------------
    def _shared(self, reply: dict, call: str) -> dict:
        if self.simulated:
            if "rng" not in reply:
                raise ProtocolError(f"{call}: the simulated cell returned no rng state")
            self._random.set_state(decode_rng_state(reply["rng"], f"{call} reply: rng"))
        self.state = reply["state"]
        return reply

    def _options(self) -> dict | None:
        return {"rng": encode_rng_state(self._random)} if self.simulated else None

    def _trajectory(self, frame: str, waypoints: list[list[float]], share_rng: bool = False) -> dict:
        payload = encode_array(np.asarray(waypoints, dtype=np.float64).reshape(-1, 6))
        if share_rng:
            return self._shared(self.client.execute_trajectory(frame, payload, self._options()), "execute_trajectory")
        reply = self.client.execute_trajectory(frame, payload)
        self.state = reply["state"]
        return reply

    def _lift(self) -> None:
        """Straight up to the transit clearance in the current frame (a retreat: always allowed)."""
        x, y, z, roll, pitch, yaw = self.state["tool"]
        if z < self.clearance:
            self._trajectory(self.state["frame"], [[x, y, self.clearance, roll, pitch, yaw]])

    # --- Algorithm 6 -------------------------------------------------------------------------------
    def reset(self) -> TimeStep:
        self.state = self.client.get_observation([])["state"]
        up = self.clearance
        grasp_approach = [[0.0, 0.0, up, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]
        if self.state["holding"]:  # line 9 of the previous episode: put the part back
            self._lift()
            self._trajectory("grasp", grasp_approach)
            self.state = self.client.command_gripper("open")["state"]
        if not self.state["at_grasp"]:  # lines 1, 3: go to the part's grasp pose
            self._lift()
            self._trajectory("grasp", grasp_approach)
        self._shared(self.client.command_gripper("close", self._options()), "command_gripper")
        self._lift()
        pose = self.mdp.sample_initial_pose(self._random, self.seat_depth)  # lines 4-6 (line 2: one target)
        x, y, z = pose.position
        start = [x, y, z, *pose.rpy]
        self._trajectory("target", [[x, y, z + up, *pose.rpy], start], share_rng=True)  # line 7
        self.steps = 0
        self.outcome = Outcome(0.0, False, False, False, "")
        return TimeStep(self._observe(), None)

    def step(self, action: np.ndarray) -> TimeStep:
        if self._robot is None:
            raise RuntimeError("step() before reset()")
        desired = self.mdp.desired_pose(self._robot, action)
        reply = self.client.execute_action(encode_array(np.concatenate([desired.position, desired.rpy])))
        self.state = reply["state"]
        if reply.get("unstable"):
            use_headless_rendering()  # before dm_control loads the GL driver (see its doc: triton must come first)
            # the in-process backend's error, for the same handlers
            from dm_control.rl.control import PhysicsError

            raise PhysicsError(f"the cell reported an unstable simulation: {reply.get('error', '')}")
        self.steps += 1
        observation = self._observe()
        self.outcome = self.mdp.outcome(self._robot, self._seated, self.steps, true_tool=self._true)
        if self.outcome.terminated or self.outcome.truncated:
            self.mdp.end_episode(self.outcome.success)
        return TimeStep(observation, self.outcome.reward)

    def _observe(self) -> collections.OrderedDict:
        reply = self.client.get_observation(self.fields)
        self.state = reply["state"]
        arrays = reply.get("arrays", {})
        missing = [f for f in self.fields if f != "pins_in_holes" and f not in arrays]
        if missing or not isinstance(reply.get("pins_in_holes"), bool):
            raise ProtocolError(f"get_observation: the cell's reply lacks {missing or ['pins_in_holes']}")
        obs = collections.OrderedDict()
        for name in STATE_FIELDS:
            obs[name] = decode_array(arrays[name], f"observation {name}", dtype="float32", shape=(6,))
        if self.settings.pixels:
            height, width = self.settings.image_shape
            for name in CAMERA_FIELDS:
                obs[name] = decode_array(arrays[name], f"observation {name}", dtype="uint8", shape=(height, width, 3))
        robot = decode_pose(arrays["robot_pose"], "observation robot_pose")
        self._robot = Pose(robot[:3], robot[3:])
        if self.simulated:
            true = decode_pose(arrays["true_pose"], "observation true_pose")
            self._true = Pose(true[:3], true[3:])
        else:
            self._true = None  # a real cell: success from the programmed frame and the cell's seated check
        self._seated = reply["pins_in_holes"]
        return obs

    def close(self) -> None:
        self.client.close()
