"""
Bag to time series: the topic contract of a recorded run read into numpy arrays.

Reads a rosbag2 MCAP bag (ours or one written by ``ros2 bag record``); no rclpy needed.
Times are the message header stamps (``cmd_vel`` is a plain Twist: its receive time is
used). Stamps that look like simulated time (below 1e6 s) are used as they are, so the
numbers line up with the pure simulator; wall-clock stamps are measured from the first
``odom`` message. A missing topic is named in :attr:`RunData.problems`.
"""

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple, Union

import numpy as np

from wmr_backstepping.bag.reader import BagReader
from wmr_backstepping.messages.fields import quaternion_to_yaw, reference_samples, to_seconds

#: Contract topic -> (accepted types, what is lost without it).
CONTRACT: Dict[str, Tuple[Tuple[str, ...], str]] = {
    'odom': (('nav_msgs/msg/Odometry',),
             'no robot trajectory, distance error, measured velocities or metrics'),
    'reference': (('trajectory_msgs/msg/MultiDOFJointTrajectory',),
                  'no distance error (trajectory drawn from reference_path if present)'),
    'reference_path': (('nav_msgs/msg/Path',), 'reference drawn from the reference topic'),
    'velocity_reference': (('geometry_msgs/msg/TwistStamped',),
                           'no reference velocities in velocities.png'),
    'cmd_vel': (('geometry_msgs/msg/Twist', 'geometry_msgs/msg/TwistStamped'),
                'no commands figure, no control-effort metrics'),
    'force_estimate': (('geometry_msgs/msg/WrenchStamped',),
                       'no estimate in force_estimate.png, no convergence metrics'),
    'disturbance': (('geometry_msgs/msg/WrenchStamped',),
                    'no true force/torque, no convergence metrics; onset from parameters'),
}

#: Series whose repeated stamps are by design: reference preview points overlap the next
#: message's. Unstamped commands (receive time) are not deduplicated either.
REPEATS_KEPT = ('reference',)
#: Stamps above this are wall-clock time [s] and are measured from the first odom.
WALL_CLOCK_STAMP = 1.0e6


@dataclass
class RunData:
    """
    Time series of one run, each a dict of numpy arrays (empty dict: topic absent).

    :param series: contract topic -> signal name -> array (``t`` [s] first)
    :param path: reference path points (x, y) [m], or None
    :param topics: contract topic -> bag topic name found
    :param problems: one line per missing topic or damage
    :param origin: wall-clock stamp [s] that the times are measured from (0: sim time)
    """

    series: Dict[str, Dict[str, np.ndarray]] = field(default_factory=dict)
    path: Optional[np.ndarray] = None
    topics: Dict[str, str] = field(default_factory=dict)
    problems: List[str] = field(default_factory=list)
    origin: float = 0.0

    def has(self, name: str) -> bool:
        """Return True when the topic has at least one sample."""
        signals = self.series.get(name)
        return bool(signals) and len(signals['t']) > 0


def match_topics(available: Dict[str, str]) -> Tuple[Dict[str, str], List[str]]:
    """
    Find the contract topics among a bag's topics (any namespace).

    :param available: bag topic name -> type name
    :returns: (contract name -> bag topic, explanation lines for what is missing)
    """
    found: Dict[str, str] = {}
    problems: List[str] = []
    for name, (types, lost) in CONTRACT.items():
        candidates = [topic for topic in available
                      if topic.strip('/') == name or topic.endswith('/' + name)]
        typed = [topic for topic in candidates if available[topic] in types]
        if typed:
            found[name] = sorted(typed, key=len)[0]
        elif candidates:
            problems.append('topic {} has type {}, expected {}: {}'.format(
                candidates[0], available[candidates[0]], ' or '.join(types), lost))
        else:
            problems.append('missing topic {} ({}): {}'.format(name, types[0], lost))
    return found, problems


def _append(rows: Dict[str, List[float]], **values: float) -> None:
    for key, value in values.items():
        rows.setdefault(key, []).append(value)


def read_run(bag: Union[str, Path]) -> RunData:
    """
    Read the contract topics of a bag into time series.

    :param bag: bag folder or ``.mcap`` file
    :returns: the series and the problems found
    :raises BagError: the path is not a readable bag
    """
    reader = BagReader(bag, tolerant=True)
    available = {name: info.type_name for name, info in reader.topics().items()}
    data = RunData()
    data.topics, data.problems = match_topics(available)
    by_topic = {topic: name for name, topic in data.topics.items()}
    rows: Dict[str, Dict[str, List[float]]] = {name: {} for name in data.topics}
    failed: Dict[str, str] = {}
    for message in reader.messages(list(by_topic)):
        name = by_topic[message.topic]
        if name in failed:
            continue
        try:
            _collect(name, message, rows[name], data)
        except (AttributeError, IndexError, TypeError, ValueError) as exc:
            failed[name] = 'unexpected {} content ({}: {})'.format(
                name, type(exc).__name__, exc)
    data.problems += ['topic {}: {}; ignored'.format(name, text) for name, text in failed.items()]
    data.problems += reader.damage
    for name, signals in rows.items():
        if name in failed or name == 'reference_path':
            continue
        arrays = {key: np.asarray(values, dtype=float) for key, values in signals.items()}
        if not arrays or len(arrays['t']) == 0:
            data.problems.append('topic {} is in the bag but holds no message'.format(name))
            continue
        order = np.argsort(arrays['t'], kind='stable')
        if name not in REPEATS_KEPT and not (name == 'cmd_vel' and 'sent' in arrays):
            # A lock-step plant sends an odom again when its answer is late, and the nodes
            # answer it again: the same message, kept once.
            stamps = arrays['t'][order]
            order = order[np.concatenate(([True], np.diff(stamps) != 0.0))]
        data.series[name] = {key: values[order] for key, values in arrays.items()}
    if data.path is None and 'reference_path' in data.topics and 'reference_path' not in failed:
        data.problems.append('topic reference_path is in the bag but holds no message')
    _stamp_commands(data)
    _shift_wall_clock(data)
    return data


def _stamp_commands(data: RunData) -> None:
    """
    Give each unstamped ``cmd_vel`` the stamp of the ``odom`` it answers.

    A Twist carries no stamp and the recorder's receive time (its own clock, which under
    load lags the plant's) is a poor stand-in. The command answers the last odom sent
    before it, which the source times (both from the sender's wall clock) tell; commands
    sent before the first odom are dropped. Without odom the receive time stays.
    """
    commands, odom = data.series.get('cmd_vel'), data.series.get('odom')
    if commands is None or 'sent' not in commands or odom is None:
        return
    if np.array_equal(commands['sent'], commands['t']):
        data.problems.append('cmd_vel is an unstamped Twist and the bag has no source times '
                             '(publish_time = log_time): commands are placed at their '
                             'receive times')
        return
    order = np.argsort(odom['sent'], kind='stable')
    index = np.searchsorted(odom['sent'][order], commands['sent'], side='right') - 1
    keep = index >= 0
    stamped = {key: values[keep] for key, values in commands.items()}
    stamped['t'] = odom['t'][order][index[keep]]
    resort = np.argsort(stamped['t'], kind='stable')
    data.series['cmd_vel'] = {key: values[resort] for key, values in stamped.items()}


def _collect(name: str, message: Any, rows: Dict[str, List[float]], data: RunData) -> None:
    """Append one decoded message to its topic's rows."""
    msg = message.message
    if name == 'odom':
        pose, twist = msg.pose.pose, msg.twist.twist
        _append(rows, t=to_seconds(msg.header.stamp), x=pose.position.x, y=pose.position.y,
                yaw=quaternion_to_yaw(pose.orientation), u=twist.linear.x, w=twist.angular.z,
                sent=message.publish_time_ns * 1e-9)
    elif name == 'reference':
        # Every point: the preview ones cover the instants until the next message (a coarse
        # sim clock).
        for time, sample in reference_samples(msg):
            _append(rows, t=time, x=sample.position[0], y=sample.position[1],
                    vx=sample.velocity[0], vy=sample.velocity[1],
                    ax=sample.acceleration[0], ay=sample.acceleration[1])
    elif name == 'reference_path':
        if len(msg.poses):
            data.path = np.array([(p.pose.position.x, p.pose.position.y) for p in msg.poses])
    elif name == 'velocity_reference':
        _append(rows, t=to_seconds(msg.header.stamp), u_c=msg.twist.linear.x,
                w_c=msg.twist.angular.z)
    elif name == 'cmd_vel':
        if hasattr(msg, 'header'):
            _append(rows, t=to_seconds(msg.header.stamp), u_ref=msg.twist.linear.x,
                    w_ref=msg.twist.angular.z)
        else:  # a plain Twist has no stamp: see _stamp_commands
            _append(rows, t=message.log_time_ns * 1e-9, u_ref=msg.linear.x,
                    w_ref=msg.angular.z, sent=message.publish_time_ns * 1e-9)
    else:  # force_estimate, disturbance
        _append(rows, t=to_seconds(msg.header.stamp), force=msg.wrench.force.x,
                torque=msg.wrench.torque.z)


def _shift_wall_clock(data: RunData) -> None:
    """Measure wall-clock stamps from the first odom (or first sample) instead of 1970."""
    starts = [signals['t'][0] for signals in data.series.values()]
    if not starts:
        return
    origin_series = data.series.get('odom')
    origin = origin_series['t'][0] if origin_series else min(starts)
    if origin < WALL_CLOCK_STAMP:
        return
    data.origin = float(origin)
    for signals in data.series.values():
        signals['t'] = signals['t'] - origin
