"""MuJoCo physics of the insertion cell with named accessors and the 500 Hz low-level control loop.

One `step()` of this Physics is one control period (2 ms at 500 Hz): `substeps` MuJoCo steps with the
servo tracking the current reference, then one F/T sample (gravity compensated, moved to the TCP,
low-pass filtered) and one admittance update of the reference pose. `timestep()` returns the control
period so that dm_control's `control.Environment` counts time correctly.
"""

from __future__ import annotations

import mujoco
import numpy as np
from dm_control.mujoco import engine
from dm_control.rl.control import PhysicsError

from peginsert.envs.admittance import AdmittanceController, AdmittanceGains
from peginsert.envs.board_geometry import Rect
from peginsert.envs.ft_sensor import WrenchFilter

GRAVITY = np.array([0.0, 0.0, -9.81])
SERVO_JOINTS = ("x", "y", "z", "yaw", "pitch", "roll")
# Admittance pose order [x, y, z, roll, pitch, yaw] -> servo joint order [x, y, z, yaw, pitch, roll].
_POSE_TO_JOINTS = np.array([0, 1, 2, 5, 4, 3])


def _skew(v: np.ndarray) -> np.ndarray:
    """Matrix of the cross product: _skew(a) @ b == a x b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class InsertionPhysics(engine.Physics):
    """Physics with accessors for the tool, the F/T sensor and the held part's pins."""

    def configure(self, gains: AdmittanceGains = AdmittanceGains(), ft_cutoff_hz: float = 25.0,
                  fused: bool = True, fold_every: int = 10) -> None:
        """Set up the control loop; call once after construction. `fused=False` runs the readable
        per-period reference loop (filterpy filter + AdmittanceController) instead of the fused one."""
        m = self.model
        self.controller = AdmittanceController(gains)
        self.wrench_filter = WrenchFilter(ft_cutoff_hz, gains.rate_hz)
        period = 1.0 / gains.rate_hz
        self.substeps = max(1, int(round(period / m.opt.timestep)))
        if abs(self.substeps * m.opt.timestep - period) > 1e-9:
            raise ValueError(f"control period {period} s is not a multiple of the physics timestep {m.opt.timestep} s")
        self._ids = {name: m.body(name).id for name in ("tool", "gripper", "part")}
        self._ids.update({name: m.site(name).id for name in ("tcp", "ft")})
        self._pin_sites = np.array([m.site(f"pin_tip_{i}").id for i in range(self._count_pins())])
        self._joint_qpos = np.array([m.jnt_qposadr[m.joint(j).id] for j in SERVO_JOINTS])
        self._joint_dof = np.array([m.jnt_dofadr[m.joint(j).id] for j in SERVO_JOINTS])
        self._actuators = np.array([m.actuator(j).id for j in SERVO_JOINTS])
        # Sensor -> TCP lever arm in the tool frame (the site and the TCP are fixed on the gripper).
        self._ft_offset = m.site_pos[self._ids["ft"]] - m.site_pos[self._ids["tcp"]]
        # Views into MjData that the control loop reads every period.
        self._rot = self.data.site_xmat[self._ids["ft"]].reshape(3, 3)  # sensor frame == tool frame
        self._raw = self.data.sensordata[:6]  # [force, torque] the flange exerts on the gripper, site frame
        self._twist = np.zeros(6)
        self._wrench_noise_std, self._wrench_rng = np.zeros(6), None
        self.fused = fused
        self.fold_every = int(fold_every)
        self._state = np.zeros(18)
        self._tmp_a, self._tmp_b = np.zeros(18), np.zeros(18)
        self._state_perm = np.concatenate([np.arange(6), 6 + _POSE_TO_JOINTS, np.arange(12, 18)])
        self.refresh_payload()

    def _count_pins(self) -> int:
        n = 0
        while mujoco.mj_name2id(self.model.ptr, mujoco.mjtObj.mjOBJ_SITE, f"pin_tip_{n}") >= 0:
            n += 1
        return n

    # --- the servo + admittance loop ----------------------------------------------------------------
    def timestep(self) -> float:
        return self.controller.dt

    def set_wrench_noise(self, std: np.ndarray, rng: np.random.Generator | None) -> None:
        """Gaussian noise on the raw F/T reading [F (N), tau (Nm)], sensor frame, one draw per control
        period, before the low-pass filter. `rng=None` or a zero `std` turns it off."""
        std = np.asarray(std, dtype=float).reshape(6)
        if not (np.all(np.isfinite(std)) and np.all(std >= 0)):
            raise ValueError(f"wrench noise std must be 6 finite values >= 0, got {std.tolist()}")
        self._wrench_noise_std = std
        self._wrench_rng = rng if np.any(std > 0) else None

    def _wrench_noise(self, nstep: int) -> np.ndarray | None:
        if self._wrench_rng is None:
            return None
        return self._wrench_rng.standard_normal((nstep, 6)) * self._wrench_noise_std

    def step(self, nstep: int = 1) -> None:
        """Advance `nstep` control periods (raises dm_control's PhysicsError on instability)."""
        with self.check_invalid_state():
            if self.fused:
                self._step_fused(nstep)
            else:
                self._step_per_period(nstep)
        if not (np.all(np.isfinite(self.data.qpos)) and np.all(np.isfinite(self.controller.pose))):
            raise PhysicsError("non-finite state in the insertion cell")

    def _measured_wrench(self, noise: np.ndarray | None = None) -> np.ndarray:
        """External wrench at the TCP, tool frame: shift @ (static payload reading - raw reading); the
        static reading is linear in the gravity direction seen by the sensor, rot[2]."""
        raw = self._raw if noise is None else self._raw + noise
        return self._gravity_map @ self._rot[2] - self._shift @ raw

    def _step_per_period(self, nstep: int) -> None:
        """Reference loop: sensor -> filterpy low-pass -> admittance -> servo set-point, each period."""
        m, d = self.model.ptr, self.data.ptr
        noise = self._wrench_noise(nstep)
        for i in range(nstep):
            mujoco.mj_step(m, d, self.substeps)
            filtered = self.wrench_filter.update(self._measured_wrench(None if noise is None else noise[i]))
            generalized = np.concatenate([self._rot @ filtered[:3], filtered[3:]])
            self.data.ctrl[:] = self.controller.step(generalized)[_POSE_TO_JOINTS]

    def _step_fused(self, nstep: int) -> None:
        """The same loop as `_step_per_period`, folded into one affine map per period.

        Filter, admittance and wrench mapping are linear in the state s = [filtered wrench, pose,
        velocity] and the raw sensor reading, given the tool rotation: s' = A s + B raw + c. The rotation
        changes by at most a degree per agent step, so (A, B, c) are rebuilt every `fold_every` periods
        instead of every period; this cuts the Python work per period from ~10 numpy calls to 3."""
        m, d = self.model.ptr, self.data.ptr
        state, raw, servo_ctrl = self._state, self._raw, self.data.ctrl
        tmp_a, tmp_b = self._tmp_a, self._tmp_b
        pose_slice = slice(6, 12)
        noise = self._wrench_noise(nstep)
        noisy_raw = np.empty(6)
        self._pack_state()
        for i in range(nstep):
            mujoco.mj_step(m, d, self.substeps)
            if i % self.fold_every == 0:
                a_mat, b_mat, c_vec = self._fold()
            np.matmul(a_mat, state, out=tmp_a)
            if noise is None:
                np.matmul(b_mat, raw, out=tmp_b)
            else:
                np.add(raw, noise[i], out=noisy_raw)
                np.matmul(b_mat, noisy_raw, out=tmp_b)
            np.add(tmp_a, tmp_b, out=state)
            state += c_vec
            servo_ctrl[:] = state[pose_slice]
        self._unpack_state()

    def _fold(self):
        """(A, B, c) of the fused period update at the current tool rotation (see `_step_fused`)."""
        ctrl, beta = self.controller, self.wrench_filter.beta
        rb = np.eye(6)
        rb[:3, :3] = self._rot
        gain = ctrl.force_gain[:, None] * rb  # diag(dt M^-1) Rb
        meas_b = -(1.0 - beta) * self._shift
        meas_c = (1.0 - beta) * (self._gravity_map @ self._rot[2])
        a_mat = np.zeros((18, 18))
        b_mat = np.zeros((18, 6))
        c_vec = np.zeros(18)
        a_mat[:6, :6] = beta * np.eye(6)
        b_mat[:6] = meas_b
        c_vec[:6] = meas_c
        v_rows = slice(12, 18)
        a_mat[v_rows, :6] = gain * beta
        a_mat[v_rows, 6:12] = -np.diag(ctrl.spring_gain)
        a_mat[v_rows, 12:] = np.diag(ctrl.velocity_decay)
        b_mat[v_rows] = gain @ meas_b
        c_vec[v_rows] = gain @ meas_c + ctrl.spring_gain * ctrl.desired
        a_mat[6:12] = ctrl.dt * a_mat[v_rows]
        a_mat[6:12, 6:12] += np.eye(6)
        b_mat[6:12] = ctrl.dt * b_mat[v_rows]
        c_vec[6:12] = ctrl.dt * c_vec[v_rows]
        perm = self._state_perm  # pose rows in servo joint order, so ctrl is a slice of the state
        return a_mat[perm][:, perm], b_mat[perm], c_vec[perm]

    def _pack_state(self) -> None:
        s = np.concatenate([self.wrench_filter.value, self.controller.pose, self.controller.velocity])
        self._state[:] = s[self._state_perm]

    def _unpack_state(self) -> None:
        s = np.empty(18)
        s[self._state_perm] = self._state
        self.wrench_filter.reset(s[:6])
        self.controller.pose[:] = s[6:12]
        self.controller.velocity[:] = s[12:]

    def refresh_payload(self) -> None:
        """Recompute the payload below the sensor (mass, COM) after the held part's pose changed.

        Static reading (flange on gripper, site frame) with gravity direction u = R^T e_z:
        F_s = m g u, tau_s = c x F_s (c: payload COM from the site). The external wrench at the sensor
        is static - raw; at the TCP its torque gains r x F (r: sensor position from the TCP)."""
        mujoco.mj_forward(self.model.ptr, self.data.ptr)
        g = self._ids["gripper"]
        mass = float(self.model.body_subtreemass[g])
        r = self.data.site_xmat[self._ids["ft"]].reshape(3, 3)
        com = r.T @ (self.data.subtree_com[g] - self.data.site_xpos[self._ids["ft"]])
        static = np.vstack([np.eye(3), _skew(com)]) * mass * -GRAVITY[2]
        self._shift = np.block([[np.eye(3), np.zeros((3, 3))], [_skew(self._ft_offset), np.eye(3)]])
        self._gravity_map = self._shift @ static  # 6 x 3: maps rot[2] to the shifted static wrench

    # --- named accessors ----------------------------------------------------------------------------
    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self._ids["tcp"]].copy()

    def tool_rotation(self) -> np.ndarray:
        return self.data.xmat[self._ids["tool"]].reshape(3, 3).copy()

    def tool_twist(self) -> np.ndarray:
        """[v (m/s), omega (rad/s)] of the TCP in the base frame (the tool body origin is the TCP)."""
        mujoco.mj_objectVelocity(self.model.ptr, self.data.ptr, mujoco.mjtObj.mjOBJ_BODY,
                                 self._ids["tool"], self._twist, 0)
        return np.concatenate([self._twist[3:], self._twist[:3]])

    def wrench(self) -> np.ndarray:
        """Filtered external wrench [F (N), tau (Nm)] in the tool frame at the TCP."""
        return self.wrench_filter.value.copy()

    def reference_pose(self) -> np.ndarray:
        """Admittance reference x_r [x, y, z, roll, pitch, yaw] (m, rad), base frame."""
        return self.controller.pose.copy()

    def pin_tips(self) -> np.ndarray:
        """World positions (m) of the pin tips, [num_pins, 3]."""
        return self.data.site_xpos[self._pin_sites].copy()

    def pins_in_holes(self, holes: list[Rect], surface_z: float) -> bool:
        """Every pin tip below the board surface and inside its own hole (`holes[i]` for pin i, metres)."""
        tips = self.data.site_xpos[self._pin_sites]
        return all(t[2] < surface_z and h.contains(t[0], t[1]) for t, h in zip(tips, holes))

    def set_grasp_offset(self, dx: float, dy: float, dyaw: float) -> None:
        """Place the part in the gripper with an in-hand offset (m, rad) from its nominal grasp."""
        p = self._ids["part"]
        self.model.body_pos[p] = [dx, dy, 0.0]
        self.model.body_quat[p] = [np.cos(dyaw / 2), 0.0, 0.0, np.sin(dyaw / 2)]
        self.refresh_payload()

    def teleport_tool(self, pose: np.ndarray) -> None:
        """Put the tool at rest at `pose` [x, y, z, roll, pitch, yaw] (m, rad); resets controller and filter."""
        joints = np.asarray(pose, dtype=float)[_POSE_TO_JOINTS]
        self.data.qpos[self._joint_qpos] = joints
        self.data.qvel[self._joint_dof] = 0.0
        self.data.ctrl[self._actuators] = joints
        self.data.act[self.model.actuator_actadr[self._actuators]] = joints  # servo set-point filters
        self.controller.reset(pose)
        self.wrench_filter.reset()
        mujoco.mj_forward(self.model.ptr, self.data.ptr)

    def set_desired_pose(self, pose: np.ndarray) -> None:
        """Desired pose x_d [x, y, z, roll, pitch, yaw] (m, rad) for the admittance controller."""
        self.controller.set_desired(pose)
