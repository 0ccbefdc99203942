"""Cartesian admittance controller (thesis eq. 3.3 / 3.4, Table 3.1).

    x_r'' = M^-1 (W - D x_r' - K (x_r - x_d)),     d_ii = 2 zeta_ii sqrt(k_ii m_ii)

integrated with semi-implicit Euler at the control rate. x_r is the reference pose sent to the
stiff servo, x_d the desired pose set by the agent, W the measured (filtered) external wrench.
Poses are 6-vectors [x, y, z (m), roll, pitch, yaw (rad)] in the robot base frame with
R = Rz(yaw) Ry(pitch) Rx(roll); the matching generalized forces are [F_base (N), tau_tool (Nm)]
(for small roll/pitch the tool-frame torque components are the torques about the roll, pitch and
yaw axes). This is exact for yaw, the only actuated rotation, and first-order in the tilt.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class AdmittanceGains:
    """Table 3.1: K in N/m and Nm/rad, zeta dimensionless, M in kg and kg m^2; `rate_hz` is the control rate."""

    stiffness: tuple[float, ...] = (1000.0, 1000.0, 1000.0, 20.0, 20.0, 20.0)
    damping_ratio: tuple[float, ...] = (2.8,) * 6
    inertia: tuple[float, ...] = (3.0, 3.0, 3.0, 0.04, 0.04, 0.04)
    rate_hz: float = 500.0

    def __post_init__(self):
        for name in ("stiffness", "damping_ratio", "inertia"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 6 or not all(v > 0 and np.isfinite(v) for v in value):
                raise ValueError(f"admittance {name} must be 6 positive finite values, got {value}")
            object.__setattr__(self, name, value)
        if not self.rate_hz > 0:
            raise ValueError(f"admittance rate_hz must be > 0, got {self.rate_hz}")

    @property
    def damping(self) -> np.ndarray:
        """Eq. 3.4."""
        return 2.0 * np.asarray(self.damping_ratio) * np.sqrt(np.asarray(self.stiffness) * np.asarray(self.inertia))


class AdmittanceController:
    """Holds the reference state x_r, x_r' and advances it one control period at a time."""

    def __init__(self, gains: AdmittanceGains = AdmittanceGains()):
        self.gains = gains
        self.dt = 1.0 / gains.rate_hz
        # Per-period update x_r' += dt M^-1 (W - D x_r' - K (x_r - x_d)), folded into three vectors.
        m_inv = 1.0 / np.asarray(gains.inertia)
        self.force_gain = self.dt * m_inv
        self.velocity_decay = 1.0 - self.dt * m_inv * gains.damping
        self.spring_gain = self.dt * m_inv * np.asarray(gains.stiffness)
        self.pose = np.zeros(6)
        self.velocity = np.zeros(6)
        self.desired = np.zeros(6)
        self._tmp = np.zeros(6)
        if np.any(self.velocity_decay <= -1.0):
            raise ValueError(f"admittance damping too large for rate {gains.rate_hz} Hz (explicit update unstable)")

    def reset(self, pose: np.ndarray) -> None:
        """Start at rest at `pose` with the desired pose equal to it."""
        self.pose[:] = pose
        self.velocity[:] = 0.0
        self.desired[:] = pose

    def set_desired(self, pose: np.ndarray) -> None:
        self.desired[:] = pose

    def step(self, wrench: np.ndarray) -> np.ndarray:
        """Advance one control period under the external generalized `wrench`; returns x_r."""
        tmp = self._tmp
        np.subtract(self.pose, self.desired, out=tmp)
        tmp *= self.spring_gain
        v = self.velocity
        v *= self.velocity_decay
        v += self.force_gain * wrench
        v -= tmp
        self.pose += v * self.dt
        return self.pose
