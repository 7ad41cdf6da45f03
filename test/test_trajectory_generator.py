"""
The trajectory generator in-process: its ticks, and plans given while it runs.

Ticks under a sim clock coarser than its period; plans (plan, goal_pose, clicked_point and
the execute / stop / clear services) switching the reference without a jump.
"""

import copy
import math

from geometry_msgs.msg import PointStamped, PoseStamped
from graph_helpers import domain_id
from nav_msgs.msg import Path
import pytest
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy
from rclpy.time import Time
from std_msgs.msg import String
from std_srvs.srv import Trigger

from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.core.kinematic import KinematicGains
from wmr_backstepping.core.model import RobotState
from wmr_backstepping.core.trajectory import Circle, Figure8
from wmr_backstepping.messages.conversions import reference_samples
from wmr_backstepping.nodes.trajectory_generator import TrajectoryGenerator
from wmr_backstepping.runtime.stages import PositionStage


class StoppedClock:
    """A node clock that reads a settable time (what a /clock-driven ROS clock gives)."""

    def __init__(self) -> None:
        self.nanoseconds = 0

    def now(self) -> Time:
        return Time(nanoseconds=self.nanoseconds)


@pytest.fixture
def generator():
    context = Context()
    rclpy.init(context=context, domain_id=domain_id(41))
    node = TrajectoryGenerator(context=context, parameter_overrides=[
        Parameter('control_period', value=0.005), Parameter('preview_steps', value=4)])
    clock = StoppedClock()
    node.get_clock = lambda: clock
    sent = []
    # What a publication serializes: the node refills one message in place.
    node.reference_pub.publish = lambda msg: sent.append(copy.deepcopy(msg))
    yield node, clock, sent
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def test_one_reference_per_clock_value_with_a_preview_over_the_jump(generator):
    node, clock, sent = generator
    node._tick()
    node._tick()  # the timer catching up at the same clock time: nothing new
    clock.nanoseconds = 20_000_000  # a 20 ms clock step over a 5 ms period
    node._tick()
    node._tick()
    assert len(sent) == 2
    times = [[t for t, _ in reference_samples(msg)] for msg in sent]
    assert times[0] == pytest.approx([0.0, 0.005, 0.01, 0.015, 0.02], abs=1e-12)
    assert times[1] == pytest.approx([0.02, 0.025, 0.03, 0.035, 0.04], abs=1e-12)
    # The preview point of the jumped-to instant is the sample the next message starts with.
    first, second = reference_samples(sent[0])[-1][1], reference_samples(sent[1])[0][1]
    assert first.position == pytest.approx(second.position, abs=1e-12)
    assert first.velocity == pytest.approx(second.velocity, abs=1e-12)


def test_new_subscribers_get_the_waiting_reference_until_the_first_tick(generator):
    # Under sim time the clock stands at 0 until the lock-step plant starts, and the
    # first tick would come only once it moved: each new subscriber is sent the
    # reference of the instant time stands at, so the first odoms are answered.
    node, clock, sent = generator
    subscribers = [0]
    node.reference_pub.get_subscription_count = lambda: subscribers[0]
    node._greet()
    assert sent == []
    subscribers[0] = 1
    node._greet()
    node._greet()  # nobody new
    assert len(sent) == 1
    assert [t for t, _ in reference_samples(sent[0])] == \
        pytest.approx([0.0, 0.005, 0.01, 0.015, 0.02], abs=1e-12)
    clock.nanoseconds = 20_000_000
    node._tick()
    assert node._greet_timer is None  # time runs: the ticks take over
    subscribers[0] = 2
    node._greet()
    assert len(sent) == 2  # the tick's reference only


# -- plans at run time ----------------------------------------------------------------

PERIOD = 0.005
STEP_NS = 5_000_000


class Recorder:
    """Stands in for the node's logger: counts the warnings."""

    def __init__(self) -> None:
        self.warnings = []

    def warning(self, text, **kwargs) -> None:
        self.warnings.append(text)

    def info(self, text, **kwargs) -> None:
        pass


@pytest.fixture
def planner():
    context = Context()
    rclpy.init(context=context, domain_id=domain_id(50))
    node = TrajectoryGenerator(context=context, parameter_overrides=[
        Parameter('control_period', value=PERIOD), Parameter('preview_steps', value=1),
        Parameter('trajectory', value='figure8'), Parameter('radius', value=1.0),
        Parameter('plan_max_points', value=5), Parameter('plan_max_speed', value=0.6),
        Parameter('workspace', value=[-3.0, -3.0, 3.0, 3.0]),
        Parameter('plan_max_acceleration', value=0.3)])
    clock = StoppedClock()
    node.get_clock = lambda: clock
    logger = Recorder()
    node.get_logger = lambda: logger
    out = {'reference': [], 'state': [], 'path': [], 'pending': [], 'logger': logger}
    node.reference_pub.publish = lambda msg: out['reference'].append(copy.deepcopy(msg))
    node.state_pub.publish = lambda msg: out['state'].append(msg.data)
    node.path_pub.publish = lambda msg: out['path'].append(msg)
    node.pending_pub.publish = lambda msg: out['pending'].append(msg)
    yield node, clock, out
    node.destroy_node()
    rclpy.try_shutdown(context=context)


def _path(points, frame='odom', stamps=None):
    msg = Path()
    msg.header.frame_id = frame
    for index, (x, y) in enumerate(points):
        pose = PoseStamped()
        pose.header.frame_id = frame
        if stamps is not None:
            pose.header.stamp = Time(nanoseconds=int(round(stamps[index] * 1e9))).to_msg()
        pose.pose.position.x, pose.pose.position.y = x, y
        pose.pose.orientation.w = 1.0
        msg.poses.append(pose)
    return msg


def _point(x, y, frame='odom'):
    msg = PointStamped()
    msg.header.frame_id = frame
    msg.point.x, msg.point.y = x, y
    return msg


def _call(callback):
    return callback(Trigger.Request(), Trigger.Response())


def _run_until(node, clock, seconds):
    while clock.nanoseconds < int(round(seconds * 1e9)):
        clock.nanoseconds += STEP_NS
        node._tick()


def _now_sample(node, out):
    return reference_samples(out['reference'][-1])[0][1]


def test_a_plan_switches_the_reference_seamlessly(planner):
    # The generator's references drive the position stage of a robot that follows its
    # velocity reference exactly (unicycle): v_c must not step at the switch.
    node, clock, out = planner
    stage = PositionStage(KinematicGains(), input_timeout=0.5, lock_step=True)
    first = Figure8().sample(0.0)
    yaw = math.atan2(first.velocity[1], first.velocity[0])
    robot = [first.position[0] - 0.2 * math.cos(yaw), first.position[1] - 0.2 * math.sin(yaw),
             yaw]
    commands = []  # (time, u_c, w_c)
    seen = {}  # instant -> h_d, h_d', h_d'' sent: a later message never changes them
    plan = [(1.0, -0.5), (1.5, 0.5), (0.5, 1.0)]
    switched_at = None
    node._tick()
    for k in range(1, 700):
        if k == 300:
            node._on_plan(_path(plan))
            switched_at = node.schedule.trajectory.at
        points = reference_samples(out['reference'][-1])
        for time, sample in points:
            key = round(time * 1e9)
            state = (sample.position, sample.velocity, sample.acceleration)
            if key in seen:
                assert seen[key] == state
            seen[key] = state
        stage.add_reference(points)
        (answer,) = stage.add_odom(points[0][0], RobotState(*robot))
        assert not answer.stopped
        u, w = answer.command
        commands.append((answer.time, u, w))
        robot[0] += u * math.cos(robot[2]) * PERIOD
        robot[1] += u * math.sin(robot[2]) * PERIOD
        robot[2] += w * PERIOD
        clock.nanoseconds += STEP_NS
        node._tick()
    assert out['state'][-1] == 'executing'
    # The switch is at the farthest instant sent (the preview point), from that sample on.
    assert switched_at == pytest.approx(1.5, abs=1e-12)
    deltas = [(t1, abs(u1 - u0), abs(w1 - w0))
              for (t0, u0, w0), (t1, u1, w1) in zip(commands, commands[1:])]
    before = [d for d in deltas if 0.2 <= d[0] < switched_at]
    around = [d for d in deltas if abs(d[0] - switched_at) <= 2.5 * PERIOD]
    assert len(around) == 5
    limit_u = max(d[1] for d in before)
    limit_w = max(d[2] for d in before)
    print(f'max |du_c| per period before {limit_u:.3e}, around the switch '
          f'{max(d[1] for d in around):.3e}; |dw_c| {limit_w:.3e}, '
          f'{max(d[2] for d in around):.3e}')
    # Within 5 % of the old trajectory's own per-period change: the plan's acceleration is
    # continuous with the old one's, so it changes v_c at the same rate across the switch
    # (measured: du_c 7.66e-4 at the last step before, 7.68e-4 across, 7.72e-4 after; only
    # its jerk differs, which makes the steps grow a little faster afterwards).
    assert max(d[1] for d in around) <= 1.05 * limit_u
    assert max(d[2] for d in around) <= 1.05 * limit_w
    # A switch that restarted from rest would have stepped u_c by the whole speed.
    assert commands[0][1] > 10 * limit_u
    # The new reference_path is the plan, from the switch to the last waypoint.
    path = out['path'][-1]
    assert path.header.frame_id == 'odom'
    last = path.poses[-1].pose.position
    assert (last.x, last.y) == pytest.approx(plan[-1])


def test_the_interface_names(planner):
    node, _, _ = planner
    services = {name for name, _ in node.get_service_names_and_types_by_node(
        'trajectory_generator', '/')}
    for name in ('execute', 'stop', 'clear'):
        assert f'/trajectory_generator/{name}' in services
    subscribed = {sub.topic_name: sub.msg_type for sub in node.subscriptions}
    assert subscribed['/plan'] is Path
    assert subscribed['/goal_pose'] is PoseStamped
    assert subscribed['/clicked_point'] is PointStamped
    published = {pub.topic_name: pub for pub in node.publishers}
    for name in ('execution_state', 'pending_waypoints', 'reference_path'):
        assert published['/' + name].qos_profile.durability == \
            DurabilityPolicy.TRANSIENT_LOCAL
    assert node.schedule.state == 'idle'


def test_a_plan_runs_to_done_and_holds_its_last_point(planner):
    node, clock, out = planner
    _run_until(node, clock, 0.5)
    node._on_plan(_path([(0.5, 0.0), (1.0, 0.5)]))
    assert out['state'][-1] == 'executing'
    end = node.schedule.trajectory.after.duration
    _run_until(node, clock, end - 0.5)
    assert out['state'][-1] == 'executing'
    _run_until(node, clock, end + 1.0)
    assert out['state'][-1] == 'done' and out['state'].count('done') == 1
    held = _now_sample(node, out)
    assert held.position == pytest.approx((1.0, 0.5), abs=1e-12)
    assert held.velocity == (0.0, 0.0) and held.acceleration == (0.0, 0.0)
    assert out['logger'].warnings == []


def test_a_stamped_plan_reaches_each_waypoint_at_its_stamp(planner):
    node, clock, out = planner
    _run_until(node, clock, 1.0)
    stamps = [9.0, 17.0]
    node._on_plan(_path([(0.5, 0.5), (-0.5, 0.5)], stamps=stamps))
    assert out['state'][-1] == 'executing'
    for stamp, point in zip(stamps, [(0.5, 0.5), (-0.5, 0.5)]):
        _run_until(node, clock, stamp)
        assert _now_sample(node, out).position == pytest.approx(point, abs=1e-9)
    _run_until(node, clock, 17.1)
    assert out['state'][-1] == 'done'


def test_stop_brakes_smoothly_to_rest(planner):
    node, clock, out = planner
    _run_until(node, clock, 1.0)
    node._on_plan(_path([(1.0, -0.5), (1.5, 0.5), (0.5, 1.0)]))
    _run_until(node, clock, 4.0)
    moving = _now_sample(node, out)
    assert math.hypot(*moving.velocity) > 0.05
    response = _call(node._on_stop)
    assert response.success and out['state'][-1] == 'stopped'
    count = len(out['reference'])
    _run_until(node, clock, 10.0)
    samples = [reference_samples(msg)[0][1] for msg in out['reference'][count - 1:]]
    accelerations = [math.hypot(*s.acceleration) for s in samples]
    assert max(accelerations) <= 0.3  # plan_max_acceleration
    steps = [math.dist(a.velocity, b.velocity) for a, b in zip(samples, samples[1:])]
    assert max(steps) <= 0.3 * PERIOD * 1.01  # no jump in h_d'
    assert samples[-1].velocity == (0.0, 0.0) and samples[-1].acceleration == (0.0, 0.0)
    assert samples[-1].position == samples[-50].position
    assert out['state'][-1] == 'stopped'  # a stop is not done


def test_clicked_points_then_execute_run_them(planner):
    node, clock, out = planner
    _run_until(node, clock, 0.2)
    clicks = [(1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    for x, y in clicks:
        node._on_point(_point(x, y))
    pending = out['pending'][-1]
    assert [(p.pose.position.x, p.pose.position.y) for p in pending.poses] == clicks
    assert pending.header.frame_id == 'odom'
    response = _call(node._on_execute)
    assert response.success, response.message
    assert out['state'][-1] == 'executing' and out['pending'][-1].poses == []
    plan = node.schedule.trajectory.after
    _run_until(node, clock, plan.duration + 0.1)
    for time, point in zip(plan.knot_times[1:], clicks):
        assert plan.sample(time).position == pytest.approx(point, abs=1e-12)
    assert _now_sample(node, out).position == pytest.approx(clicks[-1], abs=1e-12)
    assert out['state'][-1] == 'done'
    # clear empties the pending list; execute with nothing pending is refused.
    node._on_point(_point(2.0, 2.0))
    assert len(out['pending'][-1].poses) == 1
    assert _call(node._on_clear).success and out['pending'][-1].poses == []
    response = _call(node._on_execute)
    assert not response.success and response.message == 'no pending waypoints'
    assert out['state'][-1] == 'refused: no pending waypoints'


def test_a_goal_pose_arrives_at_its_heading(planner):
    node, clock, out = planner
    _run_until(node, clock, 0.5)
    goal = PoseStamped()
    goal.header.frame_id = 'odom'
    goal.pose.position.x, goal.pose.position.y = -1.0, 1.0
    goal.pose.orientation.z, goal.pose.orientation.w = math.sin(0.75), math.cos(0.75)  # 1.5 rad
    node._on_goal(goal)
    assert out['state'][-1] == 'executing'
    end = node.schedule.trajectory.after.duration
    _run_until(node, clock, end - 0.2)
    velocity = _now_sample(node, out).velocity
    assert math.atan2(velocity[1], velocity[0]) == pytest.approx(1.5, abs=1e-9)
    _run_until(node, clock, end + 0.1)
    assert _now_sample(node, out).position == pytest.approx((-1.0, 1.0), abs=1e-12)


REFUSED = [
    ('nan', _path([(1.0, 0.0), (math.nan, 1.0)]), 'waypoint 1 is not finite'),
    ('single', _path([(1.0, 0.0)]), 'a single point'),
    ('empty', _path([]), 'no waypoints'),
    ('repeated', _path([(1.0, 0.0), (1.0, 0.0), (0.0, 1.0)]), 'waypoints 0 and 1 repeat'),
    ('too_many', _path([(0.1 * i, 0.0) for i in range(6)]), 'more than plan_max_points = 5'),
    ('outside', _path([(1.0, 0.0), (4.0, 0.0)]), 'is outside the workspace'),
    ('backwards', _path([(1.0, 0.0), (0.0, 1.0)], stamps=[9.0, 8.0]), 'times go backwards'),
    ('past', _path([(1.0, 0.0), (0.0, 1.0)], stamps=[0.5, 8.0]), 'not after the switch'),
    ('too_fast', _path([(1.0, 0.0), (0.0, 1.0)], stamps=[2.0, 2.5]), 'plan_max_speed'),
    ('mixed', _path([(1.0, 0.0), (0.0, 1.0)], stamps=[0.0, 8.0]), 'some poses are stamped'),
    ('frame', _path([(1.0, 0.0), (0.0, 1.0)], frame='map'),
     "frame 'map' is not the reference frame 'odom'"),
]


@pytest.mark.parametrize('kind, msg, reason', REFUSED, ids=[r[0] for r in REFUSED])
def test_a_bad_plan_is_refused_and_the_trajectory_continues(planner, kind, msg, reason):
    node, clock, out = planner
    _run_until(node, clock, 1.0)
    running = node.schedule.trajectory
    paths = len(out['path'])
    node._on_plan(msg)
    assert node.schedule.trajectory is running and len(out['path']) == paths
    assert out['state'][-1].startswith('refused: ') and reason in out['state'][-1]
    assert len(out['logger'].warnings) == 1 and reason in out['logger'].warnings[0]
    _run_until(node, clock, 1.1)
    time, sample = reference_samples(out['reference'][-1])[0]
    assert sample.position == pytest.approx(Figure8().sample(time).position, abs=1e-12)
    assert node.schedule.state == 'idle'  # what the reference does is unchanged


def test_foreign_frames_are_refused_everywhere(planner):
    node, clock, out = planner
    _run_until(node, clock, 0.5)
    running = node.schedule.trajectory
    goal = PoseStamped()
    goal.header.frame_id = 'map'
    goal.pose.position.x = 1.0
    goal.pose.orientation.w = 1.0
    node._on_goal(goal)
    node._on_point(_point(1.0, 1.0, frame='base_link'))
    node._on_plan(_path([(1.0, 0.0), (0.0, 1.0)], frame=''))
    assert node.schedule.trajectory is running and node.schedule.pending == []
    assert out['state'][-3:] == [
        "refused: frame 'map' is not the reference frame 'odom'",
        "refused: frame 'base_link' is not the reference frame 'odom'",
        "refused: frame '' is not the reference frame 'odom'"]
    assert len(out['logger'].warnings) == 3
    # A bad click is refused alone; the good ones stay pending.
    node._on_point(_point(1.0, 1.0))
    node._on_point(_point(1.0, 1.0))
    node._on_point(_point(9.0, 1.0))
    assert node.schedule.pending == [(1.0, 1.0)] and len(out['logger'].warnings) == 5


def test_under_a_coarse_clock_the_switch_waits_for_the_previewed_instants(generator):
    # Lock-step with a 20 ms clock and 4 preview points: the points already sent up to
    # 20 ms ahead stay valid, the plan takes over at the farthest of them.
    node, clock, sent = generator
    node.state_pub.publish = lambda msg: None
    node.path_pub.publish = lambda msg: None
    clock.nanoseconds = 100_000_000
    node._tick()
    node._on_plan(_path([(1.0, 1.0), (0.0, 1.5)]))
    assert node.schedule.trajectory.at == pytest.approx(0.12, abs=1e-12)
    clock.nanoseconds = 120_000_000
    node._tick()
    old, new = reference_samples(sent[0]), reference_samples(sent[1])
    assert old[-1][1].position == new[0][1].position
    assert old[-1][1].velocity == new[0][1].velocity
    assert old[-1][1].acceleration == new[0][1].acceleration
    # From there on it is the plan, not the circle.
    circle = Circle().sample(new[-1][0])
    assert new[-1][1].acceleration != pytest.approx(circle.acceleration, abs=1e-6)


@pytest.mark.parametrize('overrides, reason', [
    ([Parameter('plan_speed', value=0.8)], 'plan_speed 0.8 m/s must be <= plan_max_speed'),
    ([Parameter('workspace', value=[1.0, 0.0, 0.0, 1.0])], 'workspace must be'),
])
def test_bad_plan_limits_are_refused_at_start_up(overrides, reason):
    context = Context()
    rclpy.init(context=context, domain_id=domain_id(51))
    try:
        with pytest.raises(ConfigError, match=reason):
            TrajectoryGenerator(context=context, parameter_overrides=overrides)
    finally:
        rclpy.try_shutdown(context=context)


def test_the_reference_waits_while_the_robots_supervision_holds_it(generator):
    node, clock, sent = generator
    original, start = node.schedule.trajectory, node.params['start_time']

    def position_at(seconds):
        clock.nanoseconds = int(round(seconds * 1e9))
        node._tick()
        return reference_samples(sent[-1])[0][1].position

    position_at(1.0)
    node._on_supervision(String(data='loop out of its checked envelope: ...'))
    held_at = node.switch_time()  # the farthest instant sent: 1.0 s and 4 previews of 5 ms
    assert held_at == pytest.approx(1.02) and node.schedule.hold.holding
    stood = original.sample(held_at - start).position
    assert position_at(1.5) == pytest.approx(stood) and position_at(3.0) == pytest.approx(stood)
    assert reference_samples(sent[-1])[0][1].velocity == (0.0, 0.0)  # at rest
    node._on_supervision(String(data='loop back within its checked envelope: ...'))
    shift = node.switch_time() - held_at  # resumed at 3.02 s: 2 s later
    assert shift == pytest.approx(2.0) and not node.schedule.hold.holding
    # On from where it stood, along the same path, later by the time held.
    for seconds in (3.02, 4.0, 9.0):
        want = original.sample(seconds - start - shift)
        assert position_at(seconds) == pytest.approx(want.position)
        assert reference_samples(sent[-1])[0][1].velocity == pytest.approx(want.velocity)
