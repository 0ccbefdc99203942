"""Force/torque sensor between flange and gripper: gravity compensation and low-pass filter.

The raw MuJoCo force/torque sensor at the `ft` site reads the wrench the flange exerts on the
gripper subtree (gripper + held part). The external wrench on the tool, expressed in the tool frame
at the TCP, is obtained by removing the static weight of that subtree (so a free-space reading is
near zero) and moving the reference point from the sensor to the TCP. The result is low-pass
filtered with a first-order filter (filterpy's order-0 fading-memory filter, i.e. exponential
smoothing y += (1 - beta)(x - y)) whose cutoff f_c sets beta = exp(-2 pi f_c / f_s): thesis §3.3.2
uses 25 Hz; at the 500 Hz control rate beta = 0.73.
"""

from __future__ import annotations

import numpy as np
from filterpy.memory import FadingMemoryFilter


def lowpass_beta(cutoff_hz: float, rate_hz: float) -> float:
    if not 0 < cutoff_hz < rate_hz / 2:
        raise ValueError(f"filter cutoff must be in (0, {rate_hz / 2}) Hz (Nyquist), got {cutoff_hz}")
    return float(np.exp(-2.0 * np.pi * cutoff_hz / rate_hz))


class WrenchFilter:
    """First-order low-pass on the 6-D wrench (filterpy FadingMemoryFilter, order 0)."""

    def __init__(self, cutoff_hz: float = 25.0, rate_hz: float = 500.0):
        self.cutoff_hz = cutoff_hz
        self.rate_hz = rate_hz
        self._filter = FadingMemoryFilter(x0=np.zeros(6), dt=1.0 / rate_hz, order=0,
                                          beta=lowpass_beta(cutoff_hz, rate_hz))

    def reset(self, value: np.ndarray | None = None) -> None:
        self._filter.x = np.zeros(6) if value is None else np.array(value, dtype=float)

    def update(self, wrench: np.ndarray) -> np.ndarray:
        self._filter.update(wrench)
        return self._filter.x

    @property
    def beta(self) -> float:
        return self._filter.beta

    @property
    def value(self) -> np.ndarray:
        return self._filter.x
