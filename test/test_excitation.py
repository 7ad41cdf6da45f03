"""The excitation node in-process (conftest's make_excitation): limits, lock-step, end, stop."""

from geometry_msgs.msg import TwistStamped
from graph_helpers import domain_id, python_module, refused_start
from nav_msgs.msg import Odometry
import pytest

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.core.excitation import Excitation
from wmr_backstepping.nodes.excitation import excitation_config


def _odom(seconds: float) -> Odometry:
    msg = Odometry()
    msg.header.stamp.sec = int(seconds)
    msg.header.stamp.nanosec = int(round((seconds - int(seconds)) * 1e9))
    msg.child_frame_id = 'base_link'
    return msg


def test_an_excitation_beyond_the_robots_limits_is_refused(make_excitation):
    with pytest.raises(ConfigError, match=r'exceeds linear\.x\.max_velocity 0\.4 m/s'):
        make_excitation(offset=[0.3, 0.0], amplitude=[0.2, 0.5], **{'linear.x.max_velocity': 0.4})
    with pytest.raises(ConfigError, match=r'exceeds angular\.z\.max_velocity 1 rad/s'):
        make_excitation(offset=[0.3, 0.3], amplitude=[0.2, 0.8], **{'angular.z.max_velocity': 1.0})
    node = make_excitation(offset=[0.3, 0.3], amplitude=[0.2, 0.8],
                           **{'linear.x.max_velocity': 0.51, 'angular.z.max_velocity': 1.11})
    assert node.signal.peak()[0] <= 0.51 and node.signal.peak()[1] <= 1.11


def test_the_refusal_is_one_line_at_start_up():
    line = refused_start(python_module(
        'wmr_backstepping.nodes.excitation', '--ros-args', '-p', 'linear.x.max_velocity:=0.2'),
        domain_id(71))
    assert 'exceeds linear.x.max_velocity 0.2 m/s' in line and 'lower' in line, line


def test_lock_step_answers_each_odom_with_the_command_of_its_instant(make_excitation):
    node = make_excitation(lock_step=True, duration=3.0, ramp_time=0.5, settle_time=0.5,
                           control_period=0.005)
    expected = Excitation(excitation_config(node.params.as_dict()))
    stamps = [10.0 + 0.005 * k for k in range(400)]  # the plant's time need not start at 0
    for stamp in stamps[:200]:
        node._on_odom(_odom(stamp))
    assert [s[0] for s in node.sent] == pytest.approx(stamps[:200], abs=1e-9)
    for (stamp, u, w) in node.sent:
        assert (u, w) == pytest.approx(expected.command(stamp - 10.0), abs=1e-12)
    assert max(abs(s[1] - 0.3) for s in node.sent[100:]) > 0.05  # it does vary
    assert node.context.ok()


def test_the_run_ends_at_rest_after_the_settle_time(make_excitation):
    node = make_excitation(lock_step=True, duration=2.0, ramp_time=0.5, settle_time=0.5)
    for k in range(1000):
        if not node.context.ok():
            break
        node._on_odom(_odom(0.005 * k))
    assert not node.context.ok()  # the node ended its run
    last = node.sent[-1][0]
    assert last == pytest.approx(2.5, abs=0.006)
    settled = [s for s in node.sent if s[0] > 2.0]
    assert len(settled) >= 99 and all(s[1] == 0.0 and s[2] == 0.0 for s in settled)


def test_real_time_waits_for_the_robot_and_stops_it_on_ctrl_c(make_excitation):
    node = make_excitation(lock_step=False, duration=5.0)
    node._on_timer()
    assert node.sent == []  # no odom yet: no robot to excite
    node._on_odom(_odom(0.0))
    node._on_timer()
    node._on_timer()
    assert len(node.sent) == 2
    node.destroy_node()  # what a stop (Ctrl-C) does: the robot gets zero at once
    assert node.sent[-1][1:] == (0.0, 0.0)
    assert len(node.sent) == 3


def test_a_plain_twist_cmd_vel(make_excitation):
    node = make_excitation(cmd_vel_stamped=False)
    assert node.publisher.msg_type is not TwistStamped
