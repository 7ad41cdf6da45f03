"""The simulated plant's sensor realism, actuator limits and command hold, in-process."""

import math
import sys
import types

from geometry_msgs.msg import Twist
from graph_helpers import domain_id
import numpy as np
import pytest
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.context import Context
from rclpy.parameter import Parameter

from wmr_backstepping.nodes.common import ConfigError, spin
from wmr_backstepping.nodes.sim_plant import SimPlant


@pytest.fixture
def make_plant():
    """Build SimPlant nodes on a private context (no spinning: methods are called)."""
    context = Context()
    rclpy.init(context=context, domain_id=domain_id(40))
    nodes = []

    def build(**parameters):
        overrides = [Parameter(name, value=value) for name, value in parameters.items()]
        node = SimPlant(context=context, parameter_overrides=overrides)
        nodes.append(node)
        return node

    yield build
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=context)


def command(linear, angular):
    msg = Twist()
    msg.linear.x, msg.angular.z = linear, angular
    return msg


def test_encoder_quantization(make_plant):
    plant = make_plant(encoder_ticks=600, wheel_radius=0.05, track=0.3, lock_step=True)
    plant._on_cmd(command(0.3, 0.2))
    step = 2 * math.pi / 600
    errors = []
    for _ in range(400):
        plant._integrate()
        measured, wheels = plant._measured(plant.sim_time)
        for angle in wheels:
            assert angle / step == pytest.approx(round(angle / step), abs=1e-6)
        errors.append(math.hypot(measured.x - plant.state.x, measured.y - plant.state.y))
    # Odometry from quantized ticks stays within a few ticks of the truth over 2 s.
    assert max(errors) < 5 * step * 0.05
    assert errors[-1] > 0.0  # it really is the encoder path, not the true state


def test_velocity_noise_has_the_configured_spread(make_plant):
    plant = make_plant(velocity_noise=[0.01, 0.02], seed=3)
    samples = np.array([(m.u - plant.state.u, m.w - plant.state.w)
                        for m, _ in (plant._measured(0.0) for _ in range(4000))])
    assert samples.std(axis=0) == pytest.approx([0.01, 0.02], rel=0.1)
    assert np.abs(samples.mean(axis=0)).max() < 0.002


def test_actuator_limits_clip_commands(make_plant):
    plant = make_plant(max_linear=0.3, max_angular=0.5)
    assert plant._limit((1.0, -2.0)) == (0.3, -0.5)
    assert plant._limit((0.1, 0.2)) == (0.1, 0.2)
    assert make_plant()._limit((5.0, 9.0)) == (5.0, 9.0)  # 0 = no limit


def test_command_latency_delays_the_command(make_plant):
    plant = make_plant(command_latency=0.05, control_period=0.005)
    plant._on_cmd(command(0.4, 0.1))
    assert plant._current_command(0.0) == (0.0, 0.0)
    assert plant._current_command(0.045) == (0.0, 0.0)
    assert plant._current_command(0.05) == (0.4, 0.1)


def test_last_command_held_then_brake(make_plant):
    plant = make_plant(cmd_timeout=0.1)
    plant._on_cmd(command(0.4, 0.1))
    assert plant._current_command(0.0) == (0.4, 0.1)
    assert plant._current_command(0.1) == (0.4, 0.1)
    assert plant._current_command(0.11) == (0.0, 0.0)  # braking after the timeout


def test_joint_states_at_their_own_period(make_plant):
    plant = make_plant(control_period=0.005, joint_states_period=0.02)
    sent = {'odom': [], 'joints': []}
    plant.odom_pub.publish = lambda msg: sent['odom'].append(msg.header.stamp)
    plant.joint_pub.publish = lambda msg: sent['joints'].append(msg.header.stamp)
    plant._publish()
    for _ in range(40):
        plant._integrate()
        plant._publish()
    stamps = [s.sec + s.nanosec * 1e-9 for s in sent['joints']]
    assert len(sent['odom']) == 41
    assert stamps == pytest.approx([0.02 * k for k in range(11)], abs=1e-9)
    every = make_plant(control_period=0.005)
    count = []
    every.joint_pub.publish = lambda msg: count.append(msg)
    for _ in range(5):
        every._integrate()
        every._publish()
    assert len(count) == 5


def test_events_executor_missing_from_rclpy_is_a_config_error(make_plant, monkeypatch):
    # Older Jazzy rclpy releases have no rclpy.experimental.EventsExecutor: asking for it
    # must give the one-line parameter error, not an ImportError traceback.
    monkeypatch.setitem(sys.modules, 'rclpy.experimental', types.ModuleType('rclpy.experimental'))
    with pytest.raises(ConfigError, match="parameter 'executor' is events"):
        spin(make_plant(executor='events'))


def _seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def test_clock_and_disturbance_at_their_own_periods(make_plant):
    # A 50 Hz /clock over a 200 Hz loop, like a simulator's clock rate; the true load at
    # 50 Hz too, but published at once when it changes (a step onset off the grid).
    plant = make_plant(control_period=0.005, clock_period=0.02, disturbance='step',
                       disturbance_start=0.013, disturbance_period=0.02)
    sent = {'clock': [], 'load': []}
    plant.clock_pub.publish = lambda msg: sent['clock'].append(_seconds(msg.clock))
    plant.disturbance_pub.publish = lambda msg: sent['load'].append(
        (_seconds(msg.header.stamp), msg.wrench.force.x))
    plant._publish()
    for _ in range(40):
        plant._advance()
    assert sent['clock'] == pytest.approx([0.02 * k for k in range(11)], abs=1e-9)
    times = [t for t, _ in sent['load']]
    assert times == pytest.approx([0.0, 0.015] + [0.02 * k for k in range(1, 11)], abs=1e-9)
    assert [force for _, force in sent['load']] == [0.0] + [-0.5] * 11
    every = make_plant(control_period=0.005)
    clock = []
    every.clock_pub.publish = lambda msg: clock.append(_seconds(msg.clock))
    every._publish()
    for _ in range(4):
        every._advance()
    assert clock == pytest.approx([0.0, 0.005, 0.01, 0.015, 0.02], abs=1e-9)


def test_spin_ends_quietly_when_a_signal_races_the_wait_set(make_plant, monkeypatch):
    # rclpy raises RCLError when a signal shuts the context down between its ok() check
    # and building the wait set: that is a stop (exit 0), while the same error with the
    # context still up is a real failure.
    plant = make_plant()

    def failing_spin(node):
        raise RCLError('failed to initialize wait set')

    def racing_spin(node):
        node.context.try_shutdown()
        raise RCLError('failed to initialize wait set: the given context is not valid')

    monkeypatch.setattr(rclpy, 'spin', failing_spin)
    with pytest.raises(RCLError):
        spin(plant)
    monkeypatch.setattr(rclpy, 'spin', racing_spin)
    spin(plant)
    assert not plant.context.ok()
