"""The simulated robot of the pure simulator and sim_plant: actuators, sensors, brake."""

import math

import numpy as np
import pytest

from wmr_backstepping.core.disturbance import make_disturbance, PushedLoad
from wmr_backstepping.core.model import preset, rk4_step, RobotParameters, RobotState
from wmr_backstepping.runtime.plant import Plant, PlantConfig, PlantDiverged

ROBOT = RobotParameters(preset('pioneer3dx_laser'), 1.5, 0.03)


def make(**fields) -> Plant:
    return Plant(PlantConfig(robot=ROBOT, **fields))


def test_ideal_plant_integrates_the_model_with_rk4():
    plant = make(integration_step=0.001)
    measurement = plant.step((0.3, 0.2), 0.005)
    state = RobotState()
    for i in range(5):
        state = rk4_step(ROBOT, state, (0.3, 0.2), 0.001, i * 0.001, plant.config.disturbance)
    assert measurement.time == 0.005
    assert measurement.state == plant.state  # ideal sensors: the true state
    assert plant.state.u == pytest.approx(state.u, abs=1e-15)
    assert plant.state.x == pytest.approx(state.x, abs=1e-15)


def test_time_is_exact_over_long_runs():
    plant = make()
    for _ in range(10000):
        plant.advance(0.005)
    assert plant.time == 50.0  # integer nanoseconds: no drift, a step onset stays exact


def test_encoder_quantization_through_the_wheel_odometry():
    plant = make(encoder_ticks=600, wheel_radius=0.05, wheel_separation=0.3)
    step = 2 * math.pi / 600
    plant.command((0.3, 0.2))
    errors = []
    for _ in range(400):
        plant.advance(0.005)
        measurement = plant.measure()
        for angle in measurement.wheel_angles:
            assert angle / step == pytest.approx(round(angle / step), abs=1e-6)
        state = measurement.state
        errors.append(math.hypot(state.x - plant.state.x, state.y - plant.state.y))
    # Odometry from quantized ticks stays within a few ticks of the truth over 2 s.
    assert max(errors) < 5 * step * 0.05
    assert errors[-1] > 0.0  # it really is the encoder path, not the true state


def test_velocity_noise_has_the_configured_spread_and_follows_the_seed():
    plant = make(velocity_noise=(0.01, 0.02), seed=3)
    samples = np.array([(m.state.u - plant.state.u, m.state.w - plant.state.w)
                        for m in (plant.measure() for _ in range(4000))])
    assert samples.std(axis=0) == pytest.approx([0.01, 0.02], rel=0.1)
    assert np.abs(samples.mean(axis=0)).max() < 0.002
    again = make(velocity_noise=(0.01, 0.02), seed=3)
    assert again.measure().state.u - again.state.u == samples[0, 0]
    other = make(velocity_noise=(0.01, 0.02), seed=4)
    assert other.measure().state.u - other.state.u != samples[0, 0]


def test_actuator_limits_clip_commands():
    plant = make(max_linear=0.3, max_angular=0.5)
    assert plant.command((1.0, -2.0)) == (0.3, -0.5)
    assert plant.command((0.1, 0.2)) == (0.1, 0.2)
    assert make().command((5.0, 9.0)) == (5.0, 9.0)  # 0 = no limit


@pytest.mark.parametrize('bad', [(math.nan, 0.0), (0.0, math.inf), (-math.inf, 1.0)])
def test_non_finite_commands_are_refused_and_the_last_one_goes_on(bad):
    plant = make()
    plant.step((0.4, 0.1), 0.005)
    assert plant.command(bad) is None
    plant.advance(0.5)
    assert plant.state.u > 0.3  # still driven by (0.4, 0.1)
    assert math.isfinite(plant.state.x) and math.isfinite(plant.state.w)


def test_command_latency_delays_the_command_within_a_period():
    plant = make(command_latency=0.0125, integration_step=0.0005)
    plant.command((0.4, 0.1))
    plant.advance(0.01)
    assert plant.state.u == 0.0  # not acting yet
    plant.advance(0.0025)
    assert plant.state.u == 0.0  # due exactly now
    plant.advance(0.0005)
    assert plant.state.u > 0.0


def test_last_command_held_then_brake():
    plant = make(cmd_vel_timeout=0.1)
    plant.step((0.4, 0.1), 0.1)
    assert not plant.braking
    moving = plant.state.u
    plant.advance(0.05)
    assert plant.braking  # the command took effect 0.15 s ago: brake
    plant.advance(2.0)
    assert plant.state.u < 0.01 * moving


def test_measurement_carries_the_true_load():
    disturbance = make_disturbance('step', start_time=0.01, force=-0.5, torque=0.02)
    plant = make(disturbance=disturbance)
    assert plant.measure().load == (0.0, 0.0)
    plant.advance(0.01)
    assert plant.measure().load == (-0.5, 0.02)


def test_a_runaway_command_is_clamped_to_the_actuator_limits():
    plant = make(max_linear=1.2, max_angular=5.0)
    assert plant.command((1e300, -1e300)) == (1.2, -5.0)
    for _ in range(2000):
        plant.advance(0.005)
    assert abs(plant.state.u) <= 1.2 + 1e-9 and abs(plant.state.w) <= 5.0 + 1e-9


def test_a_push_adds_to_the_configured_load_from_the_next_integration_step():
    base = make_disturbance('step', start_time=1.0, force=-0.5, torque=0.02)
    load = PushedLoad(base)
    assert (load.onset, load.depends_on_state) == (1.0, False)
    plant = Plant(PlantConfig(robot=ROBOT, disturbance=load))
    plant.advance(0.5)
    assert plant.measure().load == (0.0, 0.0)
    load.push = (1.5, -0.1)
    plant.advance(1.0)  # past the step's onset: both act
    force, torque = plant.measure().load
    assert (force, torque) == pytest.approx((1.0, -0.08))
    load.push = (0.0, 0.0)  # zeros remove it
    assert load(2.0, RobotState()) == (-0.5, 0.02)


def test_a_diverging_model_raises_and_keeps_its_last_finite_state():
    plant = make()  # no limits: a finite but absurd command overflows the model
    plant.command((1e300, 1e300))
    with pytest.raises(PlantDiverged, match='diverged at t = '):
        for _ in range(100):
            plant.advance(0.005)
    assert all(math.isfinite(v) for v in (plant.state.x, plant.state.y, plant.state.yaw,
                                          plant.state.u, plant.state.w))


def test_a_non_finite_command_is_refused_and_the_last_one_acts():
    plant = make()
    plant.command((0.3, 0.1))
    assert plant.command((math.nan, 0.0)) is None
    assert plant.command((0.0, math.inf)) is None
    plant.advance(0.5)
    assert plant.state.u > 0.1  # still driven by (0.3, 0.1)
