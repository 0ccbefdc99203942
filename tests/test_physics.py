"""Low-level control and sensing: admittance law, F/T filter and gravity compensation, fused loop."""

import numpy as np
import pytest

from peginsert.envs import make_env
from peginsert.envs.admittance import AdmittanceController, AdmittanceGains
from peginsert.envs.ft_sensor import WrenchFilter, lowpass_beta


def test_damping_follows_eq_3_4():
    gains = AdmittanceGains()
    assert np.allclose(gains.damping, 2 * 2.8 * np.sqrt(np.array([1000] * 3 + [20] * 3) * np.array([3] * 3 + [0.04] * 3)))
    with pytest.raises(ValueError, match="stiffness"):
        AdmittanceGains(stiffness=(1, 2, 3))


def test_admittance_matches_the_continuous_second_order_response():
    """Constant wrench W from rest: x(t) solves M x'' + D x' + K x = W (x_d = 0); compare with the
    closed-form overdamped solution."""
    gains = AdmittanceGains()
    ctrl = AdmittanceController(gains)
    ctrl.reset(np.zeros(6))
    wrench = np.array([2.0, 0, 0, 0, 0, 0.1])
    xs = np.array([ctrl.step(wrench).copy() for _ in range(1000)])  # 2 s
    t = np.arange(1, 1001) * ctrl.dt
    for axis, (k, m, d) in enumerate(zip(gains.stiffness, gains.inertia, gains.damping)):
        if wrench[axis] == 0:
            assert np.allclose(xs[:, axis], 0.0)
            continue
        s1, s2 = np.roots([m, d, k])  # real, distinct (zeta = 2.8)
        x_inf = wrench[axis] / k
        exact = x_inf * (1 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2))
        assert np.max(np.abs(xs[:, axis] - exact)) < 0.02 * x_inf
        assert xs[-1, axis] == pytest.approx(x_inf, rel=0.05)
        assert np.max(xs[:, axis]) <= x_inf * 1.001  # overdamped: no overshoot


def test_filter_cutoff_is_minus_3db():
    rate, fc = 500.0, 25.0
    filt = WrenchFilter(cutoff_hz=fc, rate_hz=rate)
    t = np.arange(5000) / rate
    out = np.array([filt.update(np.full(6, np.sin(2 * np.pi * fc * ti)))[0] for ti in t])
    gain = np.abs(out[2500:]).max()
    assert gain == pytest.approx(1 / np.sqrt(2), abs=0.05)
    assert lowpass_beta(25.0, 500.0) == pytest.approx(np.exp(-2 * np.pi * 25 / 500))
    with pytest.raises(ValueError, match="Nyquist"):
        WrenchFilter(cutoff_hz=300.0, rate_hz=500.0)


@pytest.fixture(scope="module")
def env():
    return make_env(part="part1", test_case=1, pixels=False, grasp_noise_mm=0.0, grasp_noise_deg=0.0, seed=0)


def _run(physics, desired, periods):
    physics.set_desired_pose(desired)
    zs = []
    for _ in range(periods):
        physics.step(1)
        zs.append(physics.tcp_position()[2])
    return np.array(zs)


def test_free_space_step_reaches_target_without_overshoot(env):
    physics = env.physics
    start = np.array([0.0, 0.0, 0.02, 0, 0, 0])
    physics.teleport_tool(start)
    zs = _run(physics, start - [0, 0, 0.002, 0, 0, 0], 1500)  # 2 mm down, 3 s
    travel = start[2] - zs
    assert travel[-1] == pytest.approx(0.002, abs=0.1e-3)
    assert travel.max() < 0.002 * 1.05
    assert np.max(np.abs(physics.wrench()[:3])) < 0.05  # free space reads near zero


def test_free_space_wrench_is_near_zero_at_rest_and_in_motion(env):
    physics = env.physics
    physics.teleport_tool(np.array([0.0, 0.0, 0.02, 0, 0, np.deg2rad(10)]))
    physics.step(100)
    assert np.max(np.abs(physics.wrench())) < 1e-3
    physics.set_desired_pose(np.array([0.004, -0.003, 0.016, 0, 0, np.deg2rad(14)]))
    peak = 0.0
    for _ in range(200):
        physics.step(1)
        peak = max(peak, float(np.max(np.abs(physics.wrench()[:3]))))
    assert peak < 0.3  # only the payload's inertial force while accelerating


def test_pressing_on_the_board_stops_at_the_surface_with_force_k_times_error(env):
    physics = env.physics
    # 3 mm off the footprint: every lead lands on solid board.
    physics.teleport_tool(np.array([0.003, 0.0, 0.002, 0, 0, 0]))
    for _ in range(20):
        position = physics.tcp_position()
        physics.set_desired_pose(np.array([*position[:2], position[2] - 0.002, 0, 0, 0]))
        physics.step(50)
    tips = physics.pin_tips()
    assert np.all(tips[:, 2] > -0.05e-3) and np.all(tips[:, 2] < 0.05e-3)  # resting on the surface
    fz = physics.wrench()[2]
    error = physics.reference_pose()[2] - physics.controller.desired[2]
    assert fz == pytest.approx(1000.0 * error, rel=0.05)
    assert fz == pytest.approx(2.0, abs=0.15)  # K_z x 2 mm


def test_fused_loop_equals_the_per_period_reference_loop():
    envs = [make_env(part="part1", test_case=1, pixels=False, grasp_noise_mm=0.0, grasp_noise_deg=0.0)
            for _ in range(2)]
    envs[0].physics.fused = False
    envs[1].physics.fold_every = 1
    traces = []
    for e in envs:
        physics = e.physics
        physics.teleport_tool(np.array([0.0, 0.0, 0.01, 0, 0, 0]))
        physics.set_desired_pose(np.array([0.001, -0.0005, 0.008, 0, 0, np.deg2rad(1.0)]))
        trace = []
        for _ in range(100):
            physics.step(1)
            trace.append(np.r_[physics.tcp_position(), physics.wrench(), physics.reference_pose()])
        traces.append(np.array(trace))
    assert np.max(np.abs(traces[0] - traces[1])) < 1e-9
