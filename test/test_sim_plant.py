"""The sim_plant node's wiring in-process: refused configurations, publication grids."""

import math
import subprocess
import sys
import types

from geometry_msgs.msg import TwistStamped, WrenchStamped
from graph_helpers import (
    domain_id, environment, kill_tree, Observer, python_module, refused_start)
import pytest
import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.parameter import Parameter

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.nodes.process import spin


#: The private ROS domain of this module's in-process plants (conftest's make_plant).
PLANT_DOMAIN_OFFSET = 40


def test_lock_step_needs_a_stamped_cmd_vel(make_plant):
    with pytest.raises(ConfigError, match='lock_step needs cmd_vel_stamped: true'):
        make_plant(lock_step=True, cmd_vel_stamped=False)


def test_old_parameter_names_are_refused_with_the_new_one(make_plant):
    with pytest.raises(ConfigError, match="'track' was renamed: use wheel_separation"):
        make_plant(track=0.3)


def test_joint_states_at_their_own_period(make_plant):
    plant = make_plant(control_period=0.005, joint_states_period=0.02)
    sent = {'odom': [], 'joints': []}
    plant.channels[0].odom_pub.publish = lambda msg: sent['odom'].append(msg.header.stamp)
    plant.channels[0].joint_pub.publish = lambda msg: sent['joints'].append(msg.header.stamp)
    plant.publish_measurement()
    for _ in range(40):
        plant.advance()
    stamps = [s.sec + s.nanosec * 1e-9 for s in sent['joints']]
    assert len(sent['odom']) == 41
    assert stamps == pytest.approx([0.02 * k for k in range(11)], abs=1e-9)
    every = make_plant(control_period=0.005)
    count = []
    every.channels[0].joint_pub.publish = lambda msg: count.append(msg)
    for _ in range(5):
        every.advance()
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
    plant.channels[0].disturbance_pub.publish = lambda msg: sent['load'].append(
        (_seconds(msg.header.stamp), msg.wrench.force.x))
    plant.publish_measurement()
    for _ in range(40):
        plant.advance()
    assert sent['clock'] == pytest.approx([0.02 * k for k in range(11)], abs=1e-9)
    times = [t for t, _ in sent['load']]
    assert times == pytest.approx([0.0, 0.015] + [0.02 * k for k in range(1, 11)], abs=1e-9)
    assert [force for _, force in sent['load']] == [0.0] + [-0.5] * 11
    every = make_plant(control_period=0.005)
    clock = []
    every.clock_pub.publish = lambda msg: clock.append(_seconds(msg.clock))
    every.publish_measurement()
    for _ in range(4):
        every.advance()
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


def test_an_integer_for_a_double_is_taken_at_start_up_and_at_run_time(make_plant):
    plant = make_plant(initial_x=2, lock_step_timeout=3)  # as `initial_x: 2` in a file
    assert plant.channels[0].plant.state.x == 2.0
    assert isinstance(plant.params['lock_step_timeout'], float)
    result = plant.set_parameters([Parameter('cmd_vel_timeout', value=1)])[0]
    assert result.successful, result.reason
    assert plant.get_parameter('cmd_vel_timeout').value == 1.0
    assert plant.get_parameter('cmd_vel_timeout').type_ == Parameter.Type.DOUBLE
    refused = plant.set_parameters([Parameter('cmd_vel_timeout', value=-1)])[0]
    assert not refused.successful and 'cmd_vel_timeout' in refused.reason


def _command(u: float, w: float) -> TwistStamped:
    msg = TwistStamped()
    msg.twist.linear.x, msg.twist.angular.z = u, w
    return msg


def test_non_finite_and_runaway_commands_never_raise_out_of_the_callback(make_plant):
    plant = make_plant(lock_step=False)
    warnings = []
    plant.get_logger().warning = lambda text, **kwargs: warnings.append(text)
    plant._on_cmd(_command(float('nan'), 0.0))
    plant._on_cmd(_command(0.0, float('inf')))
    assert len(warnings) == 2 and 'non-finite' in warnings[0]
    plant._on_cmd(_command(1e300, 1e300))  # finite: taken, and no actuator limit here
    plant.get_logger().error = lambda text, **kwargs: warnings.append(text)
    plant.get_logger().info = lambda text, **kwargs: None
    for _ in range(100):
        plant.advance()  # the model overflows: the run stops with status 1, no exception
        if plant.finished:
            break
    assert plant.finished and plant.exit_status == 1
    assert 'diverged' in warnings[-1]


def test_a_typo_in_the_nodes_own_section_is_refused_with_the_closest_name(tmp_path):
    params = tmp_path / 'typo.yaml'
    params.write_text('/**:\n  ros__parameters:\n    lock_step: false\n    radius: 2.0\n'
                      '/**/sim_plant:\n  ros__parameters:\n    inital_x: 2.0\n')
    line = refused_start(python_module('wmr_backstepping.nodes.sim_plant', '--ros-args',
                                       '--params-file', str(params)), domain_id(41))
    assert line == '[sim_plant] error: unknown parameter(s): inital_x (did you mean initial_x?)'
    line = refused_start(python_module('wmr_backstepping.nodes.sim_plant', '--ros-args',
                                       '-p', 'durration:=3.0'), domain_id(41))
    assert 'durration (did you mean duration?)' in line


def test_a_diverged_model_ends_the_process_with_status_1():
    # A runaway cmd_vel with no actuator limit: the plant logs why, stops, exits 1.
    domain = domain_id(42)
    observer = Observer(domain)
    publisher = observer.node.create_publisher(TwistStamped, 'cmd_vel', 10)
    timer = observer.node.create_timer(0.02, lambda: publisher.publish(_command(1e300, 1e300)))
    process = subprocess.Popen(
        python_module('wmr_backstepping.nodes.sim_plant', '--ros-args', '-p', 'duration:=30.0'),
        env=environment(domain), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    try:
        output, _ = process.communicate(timeout=60)
    finally:
        kill_tree(process)
        timer.cancel()
        observer.close()
    assert process.returncode == 1, output
    assert 'the model diverged at t = ' in output and 'scenario stopped' in output, output
    assert 'Traceback' not in output


def _push(force: float, torque: float) -> WrenchStamped:
    msg = WrenchStamped()
    msg.wrench.force.x, msg.wrench.torque.z = force, torque
    return msg


def test_a_push_adds_to_the_configured_load_from_the_next_step_on_its_own_robot(make_plant):
    # Two robots at rest under a step load from t = 0: a push on robot1 (its relative
    # `robot1/push`) adds to the load of robot1 only, in the dynamics and on `disturbance`.
    plant = make_plant(robots=['robot1', 'robot2'], control_period=0.01, disturbance='step',
                       disturbance_start=0.0, disturbance_force=0.1, disturbance_torque=0.0)
    first, second = plant.channels
    assert first.push_subscription.topic_name == '/robot1/push'
    assert second.push_subscription.topic_name == '/robot2/push'
    loads = {channel.name: [] for channel in plant.channels}
    for channel in plant.channels:
        channel.disturbance_pub.publish = lambda msg, name=channel.name: loads[name].append(
            (msg.wrench.force.x, msg.wrench.torque.z))
    plant.publish_measurement()
    for _ in range(10):
        plant.advance()
    assert first.plant.state == second.plant.state  # same pose, same load so far
    first._on_push(_push(1.5, 0.05))
    first._on_push(_push(float('nan'), 0.0))  # refused: the push stays
    for _ in range(10):
        plant.advance()
    assert loads['robot1'][-1] == pytest.approx((1.6, 0.05))
    assert loads['robot2'][-1] == pytest.approx((0.1, 0.0))
    # 0.1 s under 1.5 N more: faster along the heading, and turning; robot2 neither.
    assert first.plant.state.u > second.plant.state.u + 0.05
    assert first.plant.state.w > 0.01 and second.plant.state.w == 0.0
    first._on_push(_push(0.0, 0.0))  # removed
    plant.advance()
    assert loads['robot1'][-1] == pytest.approx((0.1, 0.0))


def test_the_engine_plant_drives_from_the_nodes_parameters(make_plant):
    from wmr_backstepping.runtime.engine import EnginePlant

    plant = make_plant(engine='mujoco', control_period=0.02, initial_x=2.0, initial_y=3.0,
                       initial_yaw=0.5, disturbance='step', disturbance_start=0.5,
                       disturbance_force=-0.5, disturbance_torque=0.0)
    channel = plant.channels[0]
    assert isinstance(channel.plant, EnginePlant)
    sent = []
    channel.odom_pub.publish = lambda msg: sent.append(msg.pose.pose.position.x)
    plant.publish_measurement()
    for _ in range(100):  # 2 s
        plant._take(channel, (0.3, 0.0))
        plant.advance()
    truth = channel.plant.truth()
    # The pose it started from, the heading it drives along, the node's odometry from its
    # encoders, the configured push (with the page's on top) in the engine.
    distance = math.hypot(truth.x - 2.0, truth.y - 3.0)
    assert 0.5 < distance < 0.6  # 0.3 m/s for 2 s, less the wheel loop's start
    assert math.atan2(truth.y - 3.0, truth.x - 2.0) == pytest.approx(0.5, abs=0.01)
    assert truth.yaw == pytest.approx(0.5, abs=0.01)
    assert sent[-1] == pytest.approx(truth.x, abs=0.005)
    assert channel.plant.measure().load == (-0.5, 0.0)


def test_each_robot_of_the_engine_plant_is_its_own_engine(make_plant):
    plant = make_plant(engine='mujoco', robots=['robot1', 'robot2'], control_period=0.02,
                       initial_poses=[1.0, 2.0, 0.5, -1.0, -2.0, 0.0])
    first, second = plant.channels
    assert first.plant.model is not second.plant.model
    plant.publish_measurement()
    for _ in range(50):  # 1 s: only the first robot is commanded
        plant._take(first, (0.3, 0.0))
        plant._take(second, (0.0, 0.0))
        plant.advance()
    moved, still = first.plant.truth(), second.plant.truth()
    assert math.hypot(moved.x - 1.0, moved.y - 2.0) > 0.2
    assert math.hypot(still.x + 1.0, still.y + 2.0) < 1e-3 and abs(still.yaw) < 1e-6


@pytest.mark.parametrize('fields,message', [
    ({'velocity_noise': [0.01, 0.0]}, 'engine mujoco has no velocity_noise of its own'),
    ({'command_latency': 0.01}, 'engine mujoco has no command_latency of its own'),
    ({'encoder_ticks': 100}, "engine mujoco has the firmware's encoders"),
])
def test_the_engine_plant_refuses_what_only_the_model_has(make_plant, fields, message):
    with pytest.raises(ConfigError, match=message):
        make_plant(engine='mujoco', **fields)


def test_lock_step_waits_until_every_clock_reader_shown_is_matched(make_plant, monkeypatch):
    plant = make_plant(lock_step=True, cmd_vel_stamped=True)
    channel = plant.channels[0]
    reader = types.SimpleNamespace(node_name='observer')
    shown = {channel.odom_topic: [reader], '/clock': [reader]}
    monkeypatch.setattr(plant, 'get_subscriptions_info_by_topic',
                        lambda topic: shown.get(topic, []))
    monkeypatch.setattr(plant, 'count_publishers', lambda topic: 1)
    monkeypatch.setattr(channel.odom_pub, 'get_subscription_count', lambda: 1)
    clock_matched = [0]
    monkeypatch.setattr(plant.clock_pub, 'get_subscription_count', lambda: clock_matched[0])
    # The observer's odom reader is matched, its /clock reader only shown: not yet.
    assert not plant._ready()
    clock_matched[0] = 1
    assert plant._ready()
