"""
The bring-up on the physics engine's robot, ROS-free: excite it, identify it, track with it.

What a user does through the graph (``wmr_launch excite --engine mujoco --record BAG``,
``identify BAG``, ``wmr_launch sim --engine mujoco``), here through the pure simulator and
the same pieces: the excitation of ``config/excite_mujoco.yaml`` drives the engine's robot
open-loop, identification finds its model, and ``config/mujoco_circle.yaml`` tracks the
paper's circle with it under the push. The graph runs the same simulator to the bit
(test_lock_step) and the bring-up once through the graph (test_identification_graph).

The engine's robot is not the model: wheels on a floor under the firmware's PI speed loop.
The errors are measured on its ground truth (the chassis in the engine), which includes
what its odometry cannot see (the tyres' slip under the push), and on its odometry, as the
package's recorded-run metrics are.
"""

from typing import Dict

import numpy as np
import pytest

from wmr_backstepping.config.parameters import build_from
from wmr_backstepping.config.scenario import (
    load_scenario, node_values, plant_config, read_parameter_file)
from wmr_backstepping.config.specs import DYNAMIC_CONTROLLER, EXCITATION, SIM_PLANT
from wmr_backstepping.core.dynamic import MODES
from wmr_backstepping.core.excitation import Excitation, ExcitationConfig
from wmr_backstepping.core.identification import IdentificationResult, identify
from wmr_backstepping.core.model import carried_yaw, DynamicParameters
from wmr_backstepping.core.stability import check_gain_rate
from wmr_backstepping.messages.conversions import quaternion_to_yaw, yaw_to_quaternion
from wmr_backstepping.runtime import simulator
from wmr_backstepping.runtime.engine import engine_config, EnginePlant, make_plant

#: The push of mujoco_circle.yaml: force along the heading [N], torque [N m], onset [s].
PUSH = (-0.5, 0.02, 50.0)
#: The window of the estimates and the wheel loop's traction after the push [s].
LATE = 70.0


@pytest.fixture(scope='module')
def identified() -> IdentificationResult:
    """Excite the engine's robot as excite_mujoco.yaml does and identify it."""
    document = read_parameter_file('excite_mujoco.yaml')
    excitation = node_values(document, 'excitation', EXCITATION)
    config = build_from(ExcitationConfig, excitation)
    values = node_values(document, 'sim_plant', SIM_PLANT)
    plant = make_plant(plant_config(values), values['engine'], values['control_period'])
    period = values['control_period']
    t = period * np.arange(int(round((config.duration + excitation['settle_time']) / period)) + 1)
    u_ref, w_ref = Excitation(config).commands(t)
    u, w = np.empty(len(t)), np.empty(len(t))
    measurement = plant.measure()
    for k in range(len(t)):
        u[k], w[k] = measurement.state.u, measurement.state.w
        measurement = plant.step((float(u_ref[k]), float(w_ref[k])), period)
    return identify(t, u_ref, w_ref, t, u, w)


class TractionProbe(EnginePlant):
    """The engine's robot, recording the motors' force at the floor after each period."""

    def __init__(self, *args) -> None:
        super().__init__(*args)
        self.traction = []  # (t [s], the wheels' torques / radius [N])

    def advance(self, dt: float) -> None:
        """Advance, then record the traction."""
        super().advance(dt)
        torque = float(np.sum(self.data.actuator_force[0:2]))
        self.traction.append((self.time, torque / self.config.wheel_radius))


@pytest.fixture(scope='module')
def runs() -> Dict[str, tuple]:
    """Run mujoco_circle.yaml in every mode: (result, traction (t, F))."""
    results = {}
    with pytest.MonkeyPatch.context() as patch:
        probes = []

        def probed(config, engine, period):
            assert engine == 'mujoco'
            probes.append(TractionProbe(engine_config(config, period)))
            return probes[-1]

        patch.setattr(simulator, 'make_plant', probed)
        for mode in MODES:
            scenario = load_scenario('mujoco_circle.yaml')
            scenario.mode = mode
            result = simulator.simulate(scenario)
            results[mode] = (result, np.array(probes[-1].traction))
    return results


def _rms_after(result, error: np.ndarray) -> float:
    after = result['t'] >= PUSH[2]
    return float(np.sqrt(np.mean(error[after] ** 2)))


def _odometry_error(result, a: float) -> np.ndarray:
    hx = result['odom_x'] + a * np.cos(result['odom_yaw'])
    hy = result['odom_y'] + a * np.sin(result['odom_yaw'])
    return np.hypot(result['hdx'] - hx, result['hdy'] - hy)


def test_identification_fits_the_held_out_data(identified):
    assert min(identified.fit) >= 85.0, identified.fit
    # The wheel loop answers within a sample behind a dead time of about two.
    assert 0.02 <= identified.dead_time <= 0.06, identified.dead_time
    theta = identified.theta
    assert theta[3] == pytest.approx(1.0, abs=0.01)  # no loss of speed at steady state
    assert theta[5] == pytest.approx(1.0, abs=0.03)


def test_the_circle_file_holds_what_identification_finds(identified):
    values = node_values(read_parameter_file('mujoco_circle.yaml'), 'dynamic_controller',
                         DYNAMIC_CONTROLLER)
    # th3..th6 as identified, within three of their (Newey-West) standard errors.
    for index in range(2, 6):
        assert abs(values['theta'][index] - identified.theta[index]) <= \
            3.0 * identified.robust_errors[index], (index, values['theta'], identified.theta)
    assert values['stability_command_latency'] == pytest.approx(identified.dead_time,
                                                                abs=0.005)


def test_the_check_refuses_the_identified_lags_and_accepts_the_files(identified):
    values = node_values(read_parameter_file('mujoco_circle.yaml'), 'dynamic_controller',
                         DYNAMIC_CONTROLLER)
    scenario = load_scenario('mujoco_circle.yaml')
    path = {'latency': values['stability_command_latency'], 'measurement': 'encoder'}
    linear, angular = scenario.stability_velocity_range
    # Behind the wheel loop's dead time, lags as short as identified make the law's
    # inversion of them a loop that diverges: the check says so and what to change.
    with pytest.raises(ValueError, match='diverge at control_period 0.02 s'):
        check_gain_rate('backstepping', identified.parameters(), scenario.dynamic,
                        scenario.control_period, linear, angular, **path)
    assert check_gain_rate('backstepping', DynamicParameters.from_sequence(values['theta']),
                           scenario.dynamic, scenario.control_period, linear, angular,
                           **path) < 1.0


def test_backstepping_tracks_within_a_centimetre_and_best_of_every_mode(runs):
    a = load_scenario('mujoco_circle.yaml').kinematic.a
    truth = {mode: _rms_after(result, result.distance_error)
             for mode, (result, _) in runs.items()}
    odometry = {mode: _rms_after(result, _odometry_error(result, a))
                for mode, (result, _) in runs.items()}
    assert truth['backstepping'] <= 0.01, truth
    assert odometry['backstepping'] <= 0.01, odometry
    for mode in MODES:
        if mode != 'backstepping':
            assert truth['backstepping'] < truth[mode], truth
    # The ground truth departs from the odometry by the tyres' slip (the start's turns, the
    # push): what no controller that reads the odometry can correct.
    result, _ = runs['backstepping']
    drift = np.hypot(result['x'] - result['odom_x'], result['y'] - result['odom_y'])
    assert drift.max() < 0.006


def test_the_wheel_loop_takes_the_push_and_the_estimator_sees_what_it_leaves(runs):
    result, traction = runs['backstepping']
    force, torque, onset = PUSH
    # The firmware's PI speed loop holds the wheels' speed against the push: the motors
    # add the push's force at the floor (same circle, same speed before and after)...
    before = traction[(traction[:, 0] >= 20.0) & (traction[:, 0] < onset), 1].mean()
    after = traction[traction[:, 0] >= LATE, 1].mean()
    assert after - before == pytest.approx(-force, rel=0.1)
    # ... so the velocity the model sees is not slowed: the estimate of the force along
    # the heading stays under a tenth of the push. The model has no wheel loop with an
    # integral; the estimator estimates what acts on the velocities it is told.
    late = result['t'] >= LATE
    assert abs(result['force_hat'][late].mean()) < 0.1 * abs(force)
    assert abs(result['torque_hat'][late].mean()) < 0.1 * abs(torque)
    assert np.all(result['force'][late] == force)


def test_the_simulator_passes_the_controllers_the_yaw_odom_carries():
    # The graph's controllers read the yaw out of odom's quaternion; the simulator gives
    # them the same bits (test_lock_step holds the graph's engine runs equal to it).
    yaws = np.random.default_rng(5).uniform(-np.pi, np.pi, 2000)
    carried = [carried_yaw(yaw) for yaw in yaws]
    assert carried == [quaternion_to_yaw(yaw_to_quaternion(yaw)) for yaw in yaws]
    assert any(value != yaw for value, yaw in zip(carried, yaws))  # the round trip rounds
    assert np.max(np.abs(np.array(carried) - yaws)) < 1e-14
