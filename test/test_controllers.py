"""Kinematic and velocity-loop controllers: closed forms, Lyapunov, refusals."""

import math

import numpy as np
import pytest

from wmr_backstepping.core.dynamic import (
    Backstepping, CommandFilter, DynamicGains, InverseDynamics, make_controller, MODES)
from wmr_backstepping.core.kinematic import KinematicController, KinematicGains
from wmr_backstepping.core.model import phi, PRESETS, rk4_step, RobotParameters, RobotState
from wmr_backstepping.core.stability import check_gain_rate, worst_spectral_radius

PIONEER = PRESETS['pioneer3dx_laser']


def test_kinematic_law_gives_the_commanded_point_velocity():
    gains = KinematicGains(a=0.2, kx=1.5, ky=0.7, lx=0.0, ly=0.0)
    ctrl = KinematicController(gains)
    x, y, yaw = 0.3, -0.4, 0.8
    hd, hd_dot = (1.0, 1.0), (0.1, -0.2)
    u, w = ctrl.compute(x, y, yaw, hd, hd_dot)
    # h' = [u cos - a w sin, u sin + a w cos] must equal hd' + K e (linear law).
    e = ctrl.error(x, y, yaw, hd)
    h_dot = (u * math.cos(yaw) - 0.2 * w * math.sin(yaw),
             u * math.sin(yaw) + 0.2 * w * math.cos(yaw))
    assert h_dot == pytest.approx((0.1 + 1.5 * e[0], -0.2 + 0.7 * e[1]))


def test_kinematic_saturation_bounds_the_correction():
    ctrl = KinematicController(KinematicGains(a=0.2, kx=1.0, ky=1.0, lx=0.3, ly=0.3))
    u, w = ctrl.compute(0.0, 0.0, 0.0, (100.0, 0.0), (0.0, 0.0))
    assert u == pytest.approx(0.3)
    assert w == pytest.approx(0.0, abs=1e-12)


def test_paper_equation_2_is_a_special_case():
    # a = 1, unit gains, no saturation: u = cos(psi)(xd' + ex) + sin(psi)(yd' + ey).
    ctrl = KinematicController(KinematicGains(a=1.0, kx=1.0, ky=1.0, lx=0.0, ly=0.0))
    yaw = 0.4
    e = ctrl.error(0.0, 0.0, yaw, (2.0, 1.0))
    u, w = ctrl.compute(0.0, 0.0, yaw, (2.0, 1.0), (0.1, 0.2))
    assert u == pytest.approx(math.cos(yaw) * (0.1 + e[0]) + math.sin(yaw) * (0.2 + e[1]))
    assert w == pytest.approx(-math.sin(yaw) * (0.1 + e[0]) + math.cos(yaw) * (0.2 + e[1]))


def test_kinematic_loop_alone_converges_with_ideal_velocity():
    ctrl = KinematicController(KinematicGains())
    x, y, yaw, dt = 1.0, -1.0, 0.0, 0.001
    for k in range(20000):
        t = k * dt
        hd = (0.5 * t, 0.2)
        u, w = ctrl.compute(x, y, yaw, hd, (0.5, 0.0))
        x += dt * u * math.cos(yaw)
        y += dt * u * math.sin(yaw)
        yaw += dt * w
    e = ctrl.error(x, y, yaw, (0.5 * 20.0, 0.2))
    assert math.hypot(*e) < 1e-4


def test_command_filter_tracks_a_step_and_its_derivatives():
    filt = CommandFilter(20.0)
    filt.reset((0.0, 0.0))
    dt = 0.005
    values = [filt.update((1.0, -2.0), dt) for _ in range(400)]
    final, rate, accel = values[-1]
    assert final == pytest.approx((1.0, -2.0), abs=1e-9)
    assert rate == pytest.approx((0.0, 0.0), abs=1e-8)
    # Derivative outputs are consistent with the filtered value.
    positions = np.array([v[0][0] for v in values])
    rates = np.array([v[1][0] for v in values])
    assert np.allclose(np.gradient(positions, dt)[5:-5], rates[5:-5], atol=0.05)
    # Critically damped: no overshoot.
    assert positions.max() <= 1.0 + 1e-12


def _continuous_backstepping(gamma, disturbance, duration=10.0, h=5e-4):
    """Integrate plant + filter + controller as one ODE and record V along it."""
    robot = RobotParameters(PIONEER)
    gains = DynamicGains(gamma=gamma)
    ctrl = Backstepping(PIONEER, gains)
    wn = gains.filter_frequency

    def reference(t):
        return (0.3 + 0.1 * math.sin(t), 0.4 * math.cos(0.5 * t))

    def f(t, z):
        v, filt, tau, d_hat = z[0:2], z[2:6], z[6:8], z[8:10]
        vc = reference(t)
        vf = (filt[0], filt[2])
        vf_dot = (filt[1], filt[3])
        vf_ddot = tuple(wn * wn * (vc[i] - filt[2 * i]) - 2 * wn * filt[2 * i + 1]
                        for i in range(2))
        tau_dot, d_dot, e1, e2 = ctrl.derivatives(vf, vf_dot, vf_ddot, tuple(v), tuple(tau),
                                                  tuple(d_hat))
        drift = phi(PIONEER, v[0], v[1])
        v_dot = (drift[0] + tau[0] / PIONEER.theta1 + disturbance[0],
                 drift[1] + tau[1] / PIONEER.theta2 + disturbance[1])
        dz = np.array([v_dot[0], v_dot[1], vf_dot[0], vf_ddot[0], vf_dot[1], vf_ddot[1],
                       tau_dot[0], tau_dot[1], d_dot[0], d_dot[1]])
        tilde = np.subtract(disturbance, d_hat)
        lyap = 0.5 * (np.dot(e1, e1) + np.dot(e2, e2)) + \
            0.5 * float(np.sum(tilde * tilde / np.array(gamma)))
        v_dot_lyap = -sum(gains.k1[i] * e1[i] ** 2 + gains.k2[i] * e2[i] ** 2 for i in range(2))
        return dz, lyap, v_dot_lyap

    # Start away from the reference, with the filter on it and tau holding v = 0.
    z = np.zeros(10)
    z[2], z[4] = reference(0.0)
    lyapunov, rates = [], []
    for k in range(int(duration / h)):
        t = k * h
        k1, lyap, rate = f(t, z)
        lyapunov.append(lyap)
        rates.append(rate)
        k2 = f(t + h / 2, z + h / 2 * k1)[0]
        k3 = f(t + h / 2, z + h / 2 * k2)[0]
        k4 = f(t + h, z + h * k3)[0]
        z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    del robot
    return np.array(lyapunov), np.array(rates), z, h


def test_lyapunov_function_never_increases_with_constant_disturbance():
    disturbance = (-0.5 / 1.5, 0.02 / 0.03)
    lyapunov, rates, z, h = _continuous_backstepping((5.0, 5.0), disturbance)
    increments = np.diff(lyapunov)
    assert lyapunov[0] > 0.1
    assert increments.max() <= 1e-9 * lyapunov[0]
    # V' = -e1' K1 e1 - e2' K2 e2 along the solution: V(t) - V(0) = integral of that.
    integral = np.concatenate([[0.0], np.cumsum(0.5 * h * (rates[1:] + rates[:-1]))])
    assert np.allclose(lyapunov - lyapunov[0], integral, atol=1e-3 * lyapunov[0])
    assert lyapunov[-1] < 1e-6 * lyapunov[0]
    # And the estimate converges to the true disturbance.
    assert z[8:10] == pytest.approx(disturbance, rel=1e-3)


def test_sampled_backstepping_rejects_a_constant_disturbance():
    robot = RobotParameters(PIONEER)
    d_force = (-0.5, 0.02)
    ctrl = make_controller('backstepping', PIONEER, DynamicGains())
    state, dt = RobotState(), 0.005
    for k in range(int(20.0 / dt)):
        tau = ctrl.step((0.3, 0.2), (state.u, state.w), dt)
        for i in range(5):
            state = rk4_step(robot, state, tau, dt / 5, disturbance=lambda t, s: d_force)
    assert (state.u, state.w) == pytest.approx((0.3, 0.2), abs=1e-6)
    assert ctrl.force_estimate(robot) == pytest.approx(d_force, rel=1e-3)


def test_inverse_dynamics_baselines():
    robot = RobotParameters(PIONEER)
    load = (-0.5, 0.02)
    results = {}
    for adaptive in (False, True):
        ctrl = InverseDynamics(PIONEER, DynamicGains(), adaptive=adaptive)
        state, dt = RobotState(), 0.005
        for _ in range(int(20.0 / dt)):
            tau = ctrl.step((0.3, 0.2), (state.u, state.w), dt)
            for i in range(5):
                state = rk4_step(robot, state, tau, dt / 5, disturbance=lambda t, s: load)
        results[adaptive] = (state, ctrl)
    plain, _ = results[False]
    adaptive, ctrl = results[True]
    # Without estimator: a steady error e1 = d / K (exact for this linear error equation).
    d_u = load[0] / robot.mass
    assert 0.3 - plain.u == pytest.approx(-d_u / 10.0, rel=1e-3)
    # With the one-step estimator the error vanishes and the estimate is the force.
    assert (adaptive.u, adaptive.w) == pytest.approx((0.3, 0.2), abs=1e-5)
    assert ctrl.force_estimate(robot) == pytest.approx(load, rel=1e-3)


def test_kinematic_mode_passes_the_reference_through():
    ctrl = make_controller('kinematic', PIONEER)
    assert ctrl.step((0.25, -0.1), (0.0, 0.0), 0.01) == (0.25, -0.1)
    assert set(MODES) == {'backstepping', 'inverse_dynamics', 'adaptive_inverse_dynamics',
                          'kinematic'}


def test_gain_rate_limits_match_the_reference_simulation():
    paper_g50 = DynamicGains(gamma=(50.0, 50.0))
    paper_g5 = DynamicGains(gamma=(5.0, 5.0))
    moderate = DynamicGains(k1=(20.0, 10.0), k2=(10.0, 5.0), gamma=(20.0, 20.0))
    assert worst_spectral_radius('backstepping', PIONEER, paper_g50, 0.002) < 1.0
    assert worst_spectral_radius('backstepping', PIONEER, paper_g50, 0.003) > 1.0
    assert worst_spectral_radius('backstepping', PIONEER, paper_g5, 0.005) < 1.0
    assert worst_spectral_radius('backstepping', PIONEER, paper_g5, 0.010) > 1.0
    assert worst_spectral_radius('backstepping', PIONEER, moderate, 0.010) < 1.0
    # The paper's gains at the paper scenario's rate are accepted.
    assert check_gain_rate('backstepping', PIONEER, paper_g5, 0.005) < 1.0


def test_diverging_gain_rate_is_refused_with_advice():
    with pytest.raises(ValueError) as info:
        check_gain_rate('backstepping', PIONEER, DynamicGains(gamma=(50.0, 50.0)), 0.003)
    message = str(info.value)
    assert 'diverge at control_period 0.003 s' in message
    assert 'use control_period <= 0.002' in message
    assert 'gamma' in message
    with pytest.raises(ValueError, match=r'use control_period <= 0.00[5-9]'):
        check_gain_rate('backstepping', PIONEER, DynamicGains(), 0.010)
    with pytest.raises(ValueError, match=r'inverse_dynamics gains k_id=\[500.0, 500.0\]'):
        check_gain_rate('inverse_dynamics', PIONEER, DynamicGains(k_id=(500.0, 500.0)), 0.01)
    with pytest.raises(ValueError, match=r'control_period must be > 0 s'):
        check_gain_rate('backstepping', PIONEER, DynamicGains(), 0.0)


@pytest.mark.parametrize('kwargs,message', [
    ({'k1': (0.0, 14.0)}, r'k1\[0\] must be > 0'),
    ({'k2': (75.0,)}, r'k2 must have 2 elements'),
    ({'gamma': (-1.0, 5.0)}, r'gamma\[0\] must be >= 0'),
    ({'filter_frequency': 0.0}, r'filter_frequency must be > 0 rad/s'),
    ({'k1': (float('nan'), 1.0)}, r'k1\[0\] must be a finite number'),
])
def test_bad_dynamic_gains_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DynamicGains(**kwargs)


@pytest.mark.parametrize('kwargs,message', [
    ({'a': 0.0}, r'a must be > 0 m'),
    ({'kx': -1.0}, r'kx must be > 0 1/s'),
    ({'lx': -0.1}, r'lx must be >= 0 m/s'),
])
def test_bad_kinematic_gains_refused(kwargs, message):
    with pytest.raises(ValueError, match=message):
        KinematicGains(**kwargs)


def test_unknown_mode_refused():
    with pytest.raises(ValueError, match=r'mode must be one of backstepping'):
        make_controller('pid', PIONEER)
