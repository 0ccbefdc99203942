"""What the agent does not know: the board's placement error and the sensors' noise (thesis §3.5.3).

`Uncertainty` holds the magnitudes (all 0 by default, which is the calibrated `thesis` cell). Per episode,
`EpisodeDraws.from_rng` takes *one* seed from the task's reset generator (only when some magnitude is
non-zero, so the draws of a zero-uncertainty cell are exactly those it had before this module existed)
and spawns three independent streams from it:

- target error (ex, ey ~ U(-e_mm, e_mm), epsi ~ U(-e_deg, e_deg)): the programmed target against the
  real board; drawn once per episode;
- pose noise: Gaussian, drawn per observation (once per agent step);
- wrench noise: Gaussian on the raw sensor reading, drawn per control period (500 Hz) before the 25 Hz
  filter, where a real sensor's noise sits.

Independent streams keep common random numbers across settings: turning pose noise on does not change
the target errors an evaluation seed draws.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["EpisodeDraws", "UNCERTAINTY_FIELDS", "Uncertainty"]


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Magnitudes of the hidden error and of the sensor noise. Lengths in mm, angles in degrees,
    forces in N, torques in N mm. Target error: half-width of a uniform draw; noise: standard deviation."""

    target_error_mm: float = 0.0
    target_error_deg: float = 0.0
    pose_noise_mm: float = 0.0
    pose_noise_deg: float = 0.0
    wrench_noise_n: float = 0.0
    wrench_noise_nmm: float = 0.0

    def __post_init__(self):
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"{field.name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, field.name, float(value))

    @property
    def active(self) -> bool:
        return any(getattr(self, f.name) > 0 for f in dataclasses.fields(self))

    @property
    def wrench_noise_std(self) -> np.ndarray:
        """Std of the raw reading [F (N), tau (Nm)] in the sensor frame."""
        return np.array([self.wrench_noise_n] * 3 + [self.wrench_noise_nmm * 1e-3] * 3)


UNCERTAINTY_FIELDS = tuple(f.name for f in dataclasses.fields(Uncertainty))


@dataclasses.dataclass
class EpisodeDraws:
    """One episode's hidden target error and its noise generators."""

    target_error: np.ndarray  # (dx mm, dy mm, dyaw deg) of the programmed target in the real board's frame
    pose_rng: np.random.Generator | None
    wrench_rng: np.random.Generator | None

    @classmethod
    def none(cls) -> EpisodeDraws:
        return cls(np.zeros(3), None, None)

    @classmethod
    def from_rng(cls, uncertainty: Uncertainty, rng: np.random.RandomState) -> EpisodeDraws:
        if not uncertainty.active:
            return cls.none()
        target, pose, wrench = np.random.SeedSequence(int(rng.randint(2**31 - 1))).spawn(3)
        target_rng = np.random.default_rng(target)
        e_xy, e_psi = uncertainty.target_error_mm, uncertainty.target_error_deg
        error = np.concatenate([target_rng.uniform(-1.0, 1.0, 2) * e_xy, target_rng.uniform(-1.0, 1.0, 1) * e_psi])
        return cls(error, np.random.default_rng(pose), np.random.default_rng(wrench))

    def pose_noise(self, uncertainty: Uncertainty) -> np.ndarray:
        """Additive noise of one `pose` observation [x, y, z (mm), roll, pitch, yaw (deg)]."""
        if self.pose_rng is None or not (uncertainty.pose_noise_mm or uncertainty.pose_noise_deg):
            return np.zeros(6)
        std = np.array([uncertainty.pose_noise_mm] * 3 + [uncertainty.pose_noise_deg] * 3)
        return self.pose_rng.standard_normal(6) * std
