"""Model, parameters and disturbances against closed forms."""

import math

import pytest

from wmr_backstepping.core.disturbance import (
    make_disturbance, RampDisturbance, SinusoidDisturbance, StepDisturbance, WindDrag)
from wmr_backstepping.core.model import (
    DynamicParameters, phi, phi_jacobian, preset, PRESETS, rk4_step, RobotParameters,
    RobotState)

PIONEER = PRESETS['pioneer3dx_laser']


def run(robot, state, command, duration, dt=0.001, disturbance=None):
    for k in range(int(round(duration / dt))):
        state = rk4_step(robot, state, command, dt, k * dt, disturbance)
    return state


def test_presets_hold_published_values():
    assert PIONEER.as_tuple() == (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)
    assert preset('khepera3').theta1 == 0.0228
    assert set(PRESETS) == {'pioneer3dx_laser', 'pioneer3dx', 'khepera3'}


def test_straight_line_first_order_response():
    robot = RobotParameters(PIONEER)
    u_ref = 0.5
    state = run(robot, RobotState(), (u_ref, 0.0), 2.0)
    tau = PIONEER.theta1 / PIONEER.theta4
    expected_u = u_ref / PIONEER.theta4 * (1.0 - math.exp(-2.0 / tau))
    assert state.u == pytest.approx(expected_u, rel=1e-9)
    # x(t) = U (t - tau (1 - e^{-t/tau})) with U = u_ref / th4, and no sideways motion.
    u_inf = u_ref / PIONEER.theta4
    assert state.x == pytest.approx(u_inf * (2.0 - tau * (1.0 - math.exp(-2.0 / tau))),
                                    rel=1e-9)
    assert state.y == pytest.approx(0.0, abs=1e-12)
    assert state.w == 0.0
    steady = run(robot, state, (u_ref, 0.0), 10.0)
    assert steady.u == pytest.approx(u_ref / PIONEER.theta4, rel=1e-9)


def test_constant_turn_is_a_circle_of_radius_u_over_w():
    robot = RobotParameters(PIONEER)
    u, w = 0.3, 0.5
    # Commands that hold (u, w) in steady state: u' = w' = 0.
    u_ref = PIONEER.theta4 * u - PIONEER.theta3 * w * w
    w_ref = (PIONEER.theta5 * u + PIONEER.theta6) * w
    start = RobotState(0.0, 0.0, 0.0, u, w)
    for duration in (1.0, 3.0, 12.5):
        state = run(robot, start, (u_ref, w_ref), duration)
        radius = u / w
        assert state.u == pytest.approx(u, abs=1e-12)
        assert state.w == pytest.approx(w, abs=1e-12)
        assert state.yaw == pytest.approx(w * duration, rel=1e-9)
        assert state.x == pytest.approx(radius * math.sin(w * duration), abs=1e-9)
        assert state.y == pytest.approx(radius * (1.0 - math.cos(w * duration)), abs=1e-9)


def test_disturbance_force_shifts_steady_velocity():
    robot = RobotParameters(PIONEER, mass=1.5, inertia=0.03)
    force = StepDisturbance(0.0, -0.5, 0.0)
    state = run(robot, RobotState(), (0.5, 0.0), 20.0, disturbance=force)
    # th4 u = u_ref + th1 F / m in steady state.
    assert state.u == pytest.approx((0.5 + PIONEER.theta1 * -0.5 / 1.5) / PIONEER.theta4,
                                    rel=1e-9)
    assert robot.force_to_acceleration(-0.5, 0.02) == pytest.approx((-0.5 / 1.5, 0.02 / 0.03))
    assert robot.acceleration_to_force(*robot.force_to_acceleration(0.3, 0.1)) == \
        pytest.approx((0.3, 0.1))


def test_jacobian_matches_finite_differences():
    for u, w in ((0.0, 0.0), (0.4, 0.7), (-0.2, 1.5)):
        jac = phi_jacobian(PIONEER, u, w)
        h = 1e-6
        for col, (du, dw) in enumerate(((h, 0.0), (0.0, h))):
            plus = phi(PIONEER, u + du, w + dw)
            minus = phi(PIONEER, u - du, w - dw)
            for row in range(2):
                assert jac[row][col] == pytest.approx((plus[row] - minus[row]) / (2 * h),
                                                      abs=1e-6)


def test_point_ahead():
    assert RobotState(1.0, 2.0, math.pi / 2).point_ahead(0.2) == pytest.approx((1.0, 2.2))


@pytest.mark.parametrize('field,value,message', [
    ('theta1', 0.0, r'theta1 must be > 0'),
    ('theta2', -1.0, r'theta2 must be > 0'),
    ('theta4', float('nan'), r'theta4 must be a finite number'),
    ('theta3', float('inf'), r'theta3 must be a finite number'),
    ('theta6', 'x', r'theta6 must be a finite number'),
])
def test_bad_dynamic_parameters_refused(field, value, message):
    values = dict(zip(('theta1', 'theta2', 'theta3', 'theta4', 'theta5', 'theta6'),
                      PIONEER.as_tuple()))
    values[field] = value
    with pytest.raises(ValueError, match=message):
        DynamicParameters(**values)


def test_bad_robot_parameters_refused():
    with pytest.raises(ValueError, match=r'mass must be > 0 kg'):
        RobotParameters(PIONEER, mass=0.0)
    with pytest.raises(ValueError, match=r'inertia must be > 0 kg m\^2'):
        RobotParameters(PIONEER, inertia=-1.0)
    with pytest.raises(ValueError, match=r'robot preset must be one of'):
        preset('roomba')
    with pytest.raises(ValueError, match=r'theta must have 6 elements'):
        DynamicParameters.from_sequence([1.0, 2.0])


def test_disturbance_models():
    state = RobotState()
    step = StepDisturbance(50.0, -0.5, 0.02)
    assert step(49.999, state) == (0.0, 0.0)
    assert step(50.0, state) == (-0.5, 0.02)
    ramp = RampDisturbance(10.0, 4.0, 1.0, -0.2)
    assert ramp(9.0, state) == (0.0, 0.0)
    assert ramp(12.0, state) == pytest.approx((0.5, -0.1))
    assert ramp(20.0, state) == pytest.approx((1.0, -0.2))
    sine = SinusoidDisturbance(0.0, 0.5, 1.0, 0.1, 0.2, 0.0)
    assert sine(0.5, state) == pytest.approx((0.2 + 1.0, 0.1))
    wind = WindDrag(0.0, wind_speed=4.0, wind_direction=math.pi, air_density=1.225,
                    drag_coefficient=1.0, area=0.05)
    # Robot at rest facing +x, wind blowing towards -x: a pure braking force 1/2 rho Cd A V^2.
    force, torque = wind(1.0, state)
    assert force == pytest.approx(-0.5 * 1.225 * 0.05 * 16.0)
    assert torque == pytest.approx(0.0, abs=1e-12)
    # Driving into the wind increases the drag (relative speed grows).
    moving, _ = wind(1.0, RobotState(u=1.0))
    assert moving == pytest.approx(-0.5 * 1.225 * 0.05 * 25.0)
    assert make_disturbance('none')(1.0, state) == (0.0, 0.0)
    assert make_disturbance('step', start_time=1.0).onset == 1.0


def test_bad_disturbances_refused():
    with pytest.raises(ValueError, match=r'disturbance must be one of none, step'):
        make_disturbance('earthquake')
    with pytest.raises(ValueError, match=r'unknown step disturbance field\(s\): speed'):
        make_disturbance('step', speed=1.0)
    with pytest.raises(ValueError, match=r'rise_time must be > 0 s'):
        RampDisturbance(rise_time=0.0)
    with pytest.raises(ValueError, match=r'wind_speed must be >= 0 m/s'):
        WindDrag(wind_speed=-1.0)
    with pytest.raises(ValueError, match=r'frequency must be > 0 Hz'):
        SinusoidDisturbance(frequency=0.0)
    with pytest.raises(ValueError, match=r'force must be a finite number'):
        StepDisturbance(force=float('nan'))
