"""
Analyse a recorded run: ``analyze BAG [--out DIR] [--params FILE] [--onset S]``.

Reads a rosbag2 MCAP bag (ours or one written by ``ros2 bag record``), rebuilds the time
series of the topic contract and writes the paper's figures as PNG (trajectory, distance
error, velocities, commands, force estimate), ``metrics.json`` and ``summary.md``, with
the metrics of :mod:`wmr_backstepping.core.metrics`. No rclpy needed.

Times are the message header stamps (``cmd_vel`` is a plain Twist: its receive time is
used). Stamps that look like simulated time (below 1e6 s) are used as they are, so the
numbers line up with the pure simulator; wall-clock stamps are measured from the first
``odom`` message. The distance error is |h_d - h| at each ``odom`` stamp, with h the
point ``a`` ahead of the axle (``a`` from the kinematic_controller parameters) and h_d
the latest ``reference`` point at or before that stamp (preview points included: point i
of a message is for stamp + its time_from_start offset from point 0), carried to it.
The disturbance onset is the first nonzero ``disturbance`` message, else ``--onset``,
else the parameter file's ``sim_plant`` ``disturbance_start``. A missing topic is named
(stderr and summary) and whatever does not need it is still drawn.
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
import json
import math
import multiprocessing
import os
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from wmr_backstepping.bag.reader import BagReader
from wmr_backstepping.bag.schema import BagError
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.scenario import node_values, read_parameter_file
from wmr_backstepping.config.specs import KINEMATIC_CONTROLLER, SIM_PLANT
from wmr_backstepping.core.metrics import run_summary
from wmr_backstepping.core.trajectory import extrapolate, TrajectorySample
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

#: Stamps above this are wall-clock time [s] and are measured from the first odom.
WALL_CLOCK_STAMP = 1.0e6

#: Smallest distance error drawn on the log scale [m]; below it is numerical noise.
ERROR_FLOOR = 1e-8

#: Figure size [in] and resolution [dpi] of every PNG.
FIGURE_SIZE = (8.0, 5.0)
DPI = 120


@dataclass
class RunData:
    """
    Time series of one run, each a dict of numpy arrays (empty dict: topic absent).

    :param series: contract topic -> signal name -> array (``t`` [s] first)
    :param path: reference path points (x, y) [m], or None
    :param topics: contract topic -> bag topic name found
    :param problems: one line per missing topic or damage
    """

    series: Dict[str, Dict[str, np.ndarray]] = field(default_factory=dict)
    path: Optional[np.ndarray] = None
    topics: Dict[str, str] = field(default_factory=dict)
    problems: List[str] = field(default_factory=list)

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
    for signals in data.series.values():
        signals['t'] = signals['t'] - origin


def hold(t_source: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """
    Sample a signal at given times, holding the last value (zero-order hold).

    :param t_source: sample times of the signal [s], increasing
    :param values: the signal
    :param t: wanted times [s]
    :returns: values at ``t`` (the first value before the first sample)
    """
    index = np.clip(np.searchsorted(t_source, t + 1e-9) - 1, 0, len(t_source) - 1)
    return values[index]


def distance_error(odom: Dict[str, np.ndarray], reference: Dict[str, np.ndarray],
                   a: float) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Compute |h_d - h| at each odom stamp that has a reference at or before it.

    :param odom: odom series (t, x, y, yaw)
    :param reference: reference series (t, x, y, vx, vy, ax, ay)
    :param a: offset of the controlled point h [m]
    :returns: (times [s], errors [m], mask of the odom samples used)
    """
    ref_t = reference['t']
    index = np.searchsorted(ref_t, odom['t'] + 1e-9) - 1
    used = index >= 0
    errors = []
    for k in np.nonzero(used)[0]:
        i = index[k]
        sample = TrajectorySample(ref_t[i], (reference['x'][i], reference['y'][i]),
                                  (reference['vx'][i], reference['vy'][i]),
                                  (reference['ax'][i], reference['ay'][i]))
        desired = extrapolate(sample, odom['t'][k] - ref_t[i]).position
        hx = odom['x'][k] + a * math.cos(odom['yaw'][k])
        hy = odom['y'][k] + a * math.sin(odom['yaw'][k])
        errors.append(math.hypot(desired[0] - hx, desired[1] - hy))
    return odom['t'][used], np.asarray(errors, dtype=float), used


@dataclass
class Settings:
    """
    What the bag does not say: from a parameter file or the command line.

    :param a: offset of the controlled point [m]
    :param onset: disturbance instant when the bag has no disturbance topic [s]
    """

    a: float
    onset: float


def settings_from_parameters(params: Union[str, Path], onset: Optional[float] = None
                             ) -> Settings:
    """
    Read ``a`` and the disturbance onset from a ROS 2 parameter file.

    :param params: file path or a name in the package's ``config/``
    :param onset: explicit onset [s], overriding the file
    :returns: the settings
    :raises ConfigError: unreadable file or refused values
    """
    document = read_parameter_file(params)
    a = node_values(document, 'kinematic_controller', KINEMATIC_CONTROLLER)['a']
    if onset is None:
        plant = node_values(document, 'sim_plant', SIM_PLANT)
        onset = plant['disturbance_start'] if plant['disturbance'] != 'none' else math.inf
    return Settings(a=float(a), onset=float(onset))


def disturbance_onset(data: RunData, fallback: float) -> Tuple[float, str]:
    """
    Return the disturbance instant and where it came from.

    :param data: the run
    :param fallback: onset when the bag has no disturbance topic [s]
    :returns: (onset [s], inf for none; source description)
    """
    if data.has('disturbance'):
        series = data.series['disturbance']
        active = np.nonzero((series['force'] != 0.0) | (series['torque'] != 0.0))[0]
        if len(active):
            return float(series['t'][active[0]]), 'first nonzero disturbance message'
        return math.inf, 'disturbance topic (always zero: no disturbance)'
    return fallback, 'parameter (no disturbance topic)'


def compute_metrics(data: RunData, settings: Settings) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """
    Compute the run's metrics with :func:`wmr_backstepping.core.metrics.run_summary`.

    :param data: the run
    :param settings: offset and fallback onset
    :returns: (metrics, derived series: ``t`` and ``error`` for the error figure, or empty)
    """
    onset, source = disturbance_onset(data, settings.onset)
    derived: Dict[str, Any] = {'onset': onset}
    if not (data.has('odom') and data.has('reference')):
        return {'disturbance_onset': onset if math.isfinite(onset) else None,
                'onset_source': source}, derived
    t, error, _ = distance_error(data.series['odom'], data.series['reference'], settings.a)
    if len(t) == 0:
        return {'disturbance_onset': onset if math.isfinite(onset) else None,
                'onset_source': source}, derived
    derived.update(t=t, error=error)
    extra: Dict[str, Optional[np.ndarray]] = {}
    for name, keys in (('force_estimate', ('force_hat', 'torque_hat')),
                       ('disturbance', ('force', 'torque')), ('cmd_vel', ('u_ref', 'w_ref'))):
        series = data.series.get(name)
        columns = ('force', 'torque') if name != 'cmd_vel' else ('u_ref', 'w_ref')
        for key, column in zip(keys, columns):
            extra[key] = hold(series['t'], series[column], t) if data.has(name) else None
    metrics = run_summary(t, error, onset, **extra)
    metrics['onset_source'] = source
    return metrics, derived


def agg_pyplot():
    """Return ``matplotlib.pyplot`` on the Agg backend (imported on first use: it is slow)."""
    import matplotlib
    matplotlib.use('Agg')
    from matplotlib import pyplot
    return pyplot


def new_figure(rows: int = 1):
    """
    Start a figure of the standard size with ``rows`` axes sharing the time axis.

    :param rows: number of axes, stacked
    :returns: (pyplot, figure, [axes])
    """
    pyplot = agg_pyplot()
    figure, axes = pyplot.subplots(rows, 1, figsize=FIGURE_SIZE, sharex=rows > 1,
                                   squeeze=False)
    return pyplot, figure, [row[0] for row in axes]


def save_figure(pyplot, figure, path: Path) -> None:
    """
    Lay out, write as PNG at :data:`DPI` and close a figure.

    :param pyplot: ``matplotlib.pyplot``
    :param figure: the figure
    :param path: PNG to write
    """
    figure.tight_layout()
    figure.savefig(str(path), dpi=DPI)
    pyplot.close(figure)


def _mark_onset(axis, onset: float) -> None:
    if math.isfinite(onset):
        axis.axvline(onset, color='tab:red', linestyle='--', linewidth=1.0,
                     label='disturbance at {:g} s'.format(onset))


def plot_trajectory(data: RunData, settings: Settings, onset: float, path: Path) -> bool:
    """
    Draw the reference and the robot's point h in the plane (the paper's Fig. 5).

    :param data: the run
    :param settings: offset ``a``
    :param onset: disturbance instant [s]
    :param path: PNG to write
    :returns: False when there is nothing to draw
    """
    if not (data.has('odom') or data.has('reference') or data.path is not None):
        return False
    pyplot, figure, (axis,) = new_figure()
    if data.has('reference'):
        ref = data.series['reference']
        axis.plot(ref['x'], ref['y'], color='tab:gray', linewidth=2.5, alpha=0.6,
                  label='reference $h_d$')
    elif data.path is not None:
        axis.plot(data.path[:, 0], data.path[:, 1], color='tab:gray', linewidth=2.5,
                  alpha=0.6, label='reference path')
    if data.has('odom'):
        odom = data.series['odom']
        hx = odom['x'] + settings.a * np.cos(odom['yaw'])
        hy = odom['y'] + settings.a * np.sin(odom['yaw'])
        axis.plot(hx, hy, color='tab:blue', linewidth=1.0,
                  label='robot $h$ (a = {:g} m)'.format(settings.a))
        axis.plot(hx[0], hy[0], 'o', color='tab:green', label='start')
        if math.isfinite(onset) and odom['t'][-1] >= onset:
            k = int(np.searchsorted(odom['t'], onset))
            axis.plot(hx[k], hy[k], 'x', color='tab:red', markersize=9, mew=2,
                      label='disturbance at {:g} s'.format(onset))
    axis.set_aspect('equal', adjustable='datalim')
    axis.set_xlabel('x [m]')
    axis.set_ylabel('y [m]')
    axis.set_title('Trajectory in the plane')
    axis.grid(True, alpha=0.3)
    axis.legend(loc='best', fontsize=9)
    save_figure(pyplot, figure, path)
    return True


def plot_distance_error(derived: Dict[str, Any], path: Path, threshold: float = 0.005) -> bool:
    """
    Draw the distance error over time with the disturbance instant (the paper's Fig. 6).

    :param derived: ``t``, ``error`` and ``onset`` from :func:`compute_metrics`
    :param path: PNG to write
    :param threshold: recovery bound drawn as a line [m]
    :returns: False when there is nothing to draw
    """
    if 'error' not in derived:
        return False
    pyplot, figure, (axis,) = new_figure()
    axis.semilogy(derived['t'], np.maximum(derived['error'], ERROR_FLOOR), color='tab:blue',
                  linewidth=1.0, label='$|h_d - h|$ (under 10 nm drawn at 10 nm)')
    axis.axhline(threshold, color='tab:gray', linestyle=':',
                 label='{:g} mm recovery bound'.format(threshold * 1000.0))
    _mark_onset(axis, derived['onset'])
    axis.set_xlabel('time [s]')
    axis.set_ylabel('distance error [m] (log scale)')
    axis.set_title('Distance error')
    axis.grid(True, which='both', alpha=0.3)
    axis.legend(loc='best', fontsize=9)
    save_figure(pyplot, figure, path)
    return True


def _clip_outliers(axis, values: np.ndarray) -> None:
    """Keep brief spikes (e.g. a start-up kick) from flattening the rest of a plot."""
    values = values[np.isfinite(values)]
    if len(values) < 100:
        return
    low, high = np.percentile(values, [0.5, 99.5])
    margin = max(0.3 * (high - low), 1e-9)
    low, high = low - margin, high + margin
    if values.min() < low or values.max() > high:
        axis.set_ylim(low, high)
        axis.text(0.01, 0.97, 'brief peaks clipped: {:.3g} to {:.3g}'.format(
            values.min(), values.max()), transform=axis.transAxes, fontsize=8,
            verticalalignment='top', color='tab:red')


def _two_channel(path: Path, title: str, rows: Sequence[Tuple[str, Sequence[str]]],
                 curves: Sequence[Tuple[Dict[str, np.ndarray], str, Dict[str, Any]]],
                 onset: float) -> None:
    """
    Draw a two-row figure sharing the time axis.

    :param path: PNG to write
    :param title: figure title
    :param rows: per row: y-axis label and, per curve, the signal to draw
    :param curves: per curve: (series, legend label, plot style)
    :param onset: disturbance instant [s]
    """
    pyplot, figure, axes = new_figure(2)
    for axis, (ylabel, keys) in zip(axes, rows):
        for (series, label, style), key in zip(curves, keys):
            axis.plot(series['t'], series[key], label=label, **style)
        _clip_outliers(axis, np.concatenate([series[key] for (series, _, _), key
                                             in zip(curves, keys)]))
        _mark_onset(axis, onset)
        axis.set_ylabel(ylabel)
        axis.grid(True, alpha=0.3)
        axis.legend(loc='best', fontsize=9)
    axes[0].set_title(title)
    axes[-1].set_xlabel('time [s]')
    save_figure(pyplot, figure, path)


def plot_velocities(data: RunData, onset: float, path: Path) -> bool:
    """
    Draw linear and angular velocity, reference and measured (the paper's Fig. 7).

    :param data: the run
    :param onset: disturbance instant [s]
    :param path: PNG to write
    :returns: False when there is nothing to draw
    """
    curves, keys = [], []
    if data.has('velocity_reference'):
        curves.append((data.series['velocity_reference'], 'reference $v_c$',
                       {'color': 'tab:gray', 'linewidth': 2.0, 'alpha': 0.7}))
        keys.append(('u_c', 'w_c'))
    if data.has('odom'):
        curves.append((data.series['odom'], 'measured (odom)',
                       {'color': 'tab:blue', 'linewidth': 0.8}))
        keys.append(('u', 'w'))
    if not curves:
        return False
    rows = [('linear u [m/s]', [k[0] for k in keys]), ('angular w [rad/s]', [k[1] for k in keys])]
    _two_channel(path, 'Velocities: reference and measured', rows, curves, onset)
    return True


def plot_commands(data: RunData, onset: float, path: Path) -> bool:
    """
    Draw the commands sent on ``cmd_vel`` (the paper's Fig. 8).

    :param data: the run
    :param onset: disturbance instant [s]
    :param path: PNG to write
    :returns: False when there is nothing to draw
    """
    if not data.has('cmd_vel'):
        return False
    curves = [(data.series['cmd_vel'], 'cmd_vel', {'color': 'tab:purple', 'linewidth': 0.8})]
    rows = [('$u_{ref}$ [m/s]', ['u_ref']), ('$w_{ref}$ [rad/s]', ['w_ref'])]
    _two_channel(path, 'Control laws: commands sent (cmd_vel)', rows, curves, onset)
    return True


def plot_force_estimate(data: RunData, onset: float, path: Path) -> bool:
    """
    Draw the estimated force and torque against the true ones.

    :param data: the run
    :param onset: disturbance instant [s]
    :param path: PNG to write
    :returns: False when there is nothing to draw
    """
    curves = []
    if data.has('disturbance'):
        curves.append((data.series['disturbance'], 'true (disturbance)',
                       {'color': 'tab:gray', 'linewidth': 2.5, 'alpha': 0.7}))
    if data.has('force_estimate'):
        curves.append((data.series['force_estimate'], 'estimate (force_estimate)',
                       {'color': 'tab:orange', 'linewidth': 1.0}))
    if not curves:
        return False
    rows = [('force along heading [N]', ['force'] * len(curves)),
            ('yaw torque [N m]', ['torque'] * len(curves))]
    _two_channel(path, 'Disturbance: estimate and truth', rows, curves, onset)
    return True


#: Figure file and the topics it needs.
FIGURES = (
    ('trajectory.png', 'odom, reference or reference_path'),
    ('distance_error.png', 'odom and reference'),
    ('velocities.png', 'odom or velocity_reference'),
    ('commands.png', 'cmd_vel'),
    ('force_estimate.png', 'force_estimate or disturbance'),
)

#: Metric name -> (label, unit) for summary.md.
LABELS = (
    ('duration', 'duration', 's'), ('disturbance_onset', 'disturbance onset', 's'),
    ('rms_before', 'distance error RMS before (after the 20 s start-up)', 'm'),
    ('max_before', 'distance error max before', 'm'),
    ('rms_after', 'distance error RMS after', 'm'),
    ('max_after', 'distance error max after', 'm'),
    ('recovery_time', 'recovery time (back under 5 mm for good)', 's'),
    ('final_error', 'final distance error', 'm'),
    ('force_convergence_time', 'force estimate convergence (within 5 %)', 's'),
    ('force_final_error', 'force estimate final error', 'N'),
    ('torque_convergence_time', 'torque estimate convergence (within 5 %)', 's'),
    ('torque_final_error', 'torque estimate final error', 'N m'),
    ('u_ref_rms', 'linear command RMS', 'm/s'), ('w_ref_rms', 'angular command RMS', 'rad/s'),
    ('u_ref_max', 'linear command peak', 'm/s'), ('w_ref_max', 'angular command peak', 'rad/s'),
    ('u_ref_rate_rms', 'linear command rate RMS', 'm/s^2'),
    ('w_ref_rate_rms', 'angular command rate RMS', 'rad/s^2'),
)


def format_value(value: Any) -> str:
    """
    Format a metric for a table.

    :param value: number, None or text
    :returns: the text (``n/a`` for None or nan)
    """
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return 'n/a'
    if isinstance(value, float):
        return '{:.4g}'.format(value)
    return str(value)


def summary_text(bag: str, metrics: Dict[str, Any], figures: Sequence[str],
                 problems: Sequence[str]) -> str:
    """
    Write the Markdown summary.

    :param bag: the bag analysed
    :param metrics: metric name -> value
    :param figures: figure files written (relative to the summary)
    :param problems: explanation lines
    :returns: the Markdown text
    """
    lines = ['# Run summary', '', 'Bag: `{}`'.format(bag), '']
    if problems:
        lines += ['## What is missing', ''] + ['- ' + line for line in problems] + ['']
    lines += ['## Metrics', '', '| metric | value | unit |', '|---|---|---|']
    for key, label, unit in LABELS:
        if key in metrics:
            lines.append('| {} | {} | {} |'.format(label, format_value(metrics[key]), unit))
    if 'onset_source' in metrics:
        lines += ['', 'Disturbance onset from: {}.'.format(metrics['onset_source'])]
    if figures:
        lines += ['', '## Figures', '']
        lines += ['![{0}]({1})'.format(Path(name).stem.replace('_', ' '), name)
                  for name in figures]
    return '\n'.join(lines) + '\n'


def json_ready(value: Any) -> Any:
    """
    Make a metric valid JSON: nan and inf become null, numpy scalars plain numbers.

    :param value: the metric
    :returns: the value to dump
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, (np.floating, np.integer)):
        return json_ready(value.item())
    return value


def draw_figure(path: Path, data: RunData, settings: Settings, derived: Dict[str, Any]
                ) -> bool:
    """
    Draw one of :data:`FIGURES`, chosen by the file name.

    :param path: PNG to write (its name is one of :data:`FIGURES`)
    :param data: the run
    :param settings: offset ``a`` and the fallback onset
    :param derived: ``t``, ``error`` and ``onset`` from :func:`compute_metrics`
    :returns: False when the run lacks what the figure needs
    """
    onset = derived['onset']
    draw = {
        'trajectory.png': lambda: plot_trajectory(data, settings, onset, path),
        'distance_error.png': lambda: plot_distance_error(derived, path),
        'velocities.png': lambda: plot_velocities(data, onset, path),
        'commands.png': lambda: plot_commands(data, onset, path),
        'force_estimate.png': lambda: plot_force_estimate(data, onset, path),
    }[Path(path).name]
    return draw()


def draw_figures(paths: Sequence[Path], data: RunData, settings: Settings,
                 derived: Dict[str, Any]) -> List[bool]:
    """
    Draw figures, in forked worker processes when there are cores to spare.

    Rendering is CPU-bound matplotlib work, about half a second per figure here, so two
    cores halve it.

    :param paths: PNGs to write (names from :data:`FIGURES`)
    :param data: the run
    :param settings: offset ``a`` and the fallback onset
    :param derived: from :func:`compute_metrics`
    :returns: per path, whether it was drawn
    """
    workers = min(len(paths), os.cpu_count() or 1)
    if workers < 2 or 'fork' not in multiprocessing.get_all_start_methods():
        return [draw_figure(path, data, settings, derived) for path in paths]
    agg_pyplot()  # imported once here, inherited by every worker
    context = multiprocessing.get_context('fork')
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        jobs = [pool.submit(draw_figure, path, data, settings, derived) for path in paths]
        return [job.result() for job in jobs]


def analyze(bag: Union[str, Path], out: Union[str, Path], settings: Settings,
            figures_dir: Optional[Union[str, Path]] = None) -> Dict[str, Any]:
    """
    Analyse one bag: figures, ``metrics.json`` and ``summary.md``.

    :param bag: bag folder or ``.mcap`` file
    :param out: folder for ``metrics.json`` and ``summary.md`` (created)
    :param settings: offset ``a`` and the fallback onset
    :param figures_dir: folder for the PNGs (``out`` when None)
    :returns: ``metrics``, ``figures`` (paths written), ``problems`` (lines)
    :raises BagError: the path is not a readable bag
    """
    data = read_run(bag)
    out = Path(out)
    figures_path = Path(figures_dir) if figures_dir is not None else out
    out.mkdir(parents=True, exist_ok=True)
    figures_path.mkdir(parents=True, exist_ok=True)
    metrics, derived = compute_metrics(data, settings)
    targets = [figures_path / name for name, _ in FIGURES]
    written: List[Path] = []
    problems = list(data.problems)
    for (name, needs), target, drawn in zip(FIGURES, targets,
                                            draw_figures(targets, data, settings, derived)):
        if drawn:
            written.append(target)
        else:
            problems.append('{} not drawn: it needs {}'.format(name, needs))
    if 'rms_after' not in metrics:
        problems.append('no distance-error metrics: they need odom and reference')
    metrics['topics'] = dict(data.topics)
    metrics['problems'] = problems
    with open(out / 'metrics.json', 'w', encoding='utf-8') as stream:
        json.dump({key: json_ready(value) for key, value in metrics.items()}, stream,
                  indent=2)
    relative = [str(Path(path).resolve().relative_to(out.resolve()))
                if Path(path).resolve().is_relative_to(out.resolve()) else str(path)
                for path in written]
    (out / 'summary.md').write_text(summary_text(str(bag), metrics, relative, problems),
                                    encoding='utf-8')
    return {'metrics': metrics, 'figures': written, 'problems': problems}


def main(args: Optional[List[str]] = None) -> int:
    """
    Run the command line.

    :param args: arguments (``sys.argv[1:]`` when None)
    :returns: 0 when something was drawn, 1 when the bag holds none of the contract's
        topics (explained), 2 for an unreadable bag or parameter file
    """
    parser = argparse.ArgumentParser(prog='analyze', description=__doc__.split('\n\n')[0])
    parser.add_argument('bag', help='bag folder or .mcap file')
    parser.add_argument('--out', help='output folder (default: <bag>_analysis)')
    parser.add_argument('--params', default='paper_circle.yaml',
                        help='parameter file giving a and the fallback disturbance onset '
                        '(default: paper_circle.yaml)')
    parser.add_argument('--onset', type=float,
                        help='disturbance instant [s] when the bag has no disturbance topic')
    options = parser.parse_args(args)
    out = Path(options.out) if options.out else Path(str(Path(options.bag)) + '_analysis')
    try:
        settings = settings_from_parameters(options.params, options.onset)
        result = analyze(options.bag, out, settings)
    except (BagError, ConfigError, OSError) as exc:
        print('analyze: error: {}'.format(exc), file=sys.stderr)
        return 2
    for line in result['problems']:
        print('analyze: {}'.format(line), file=sys.stderr)
    for path in result['figures']:
        print('wrote {}'.format(path))
    print('wrote {} and {}'.format(out / 'metrics.json', out / 'summary.md'))
    if not result['figures']:
        print('analyze: nothing to draw: the bag holds none of the topics odom, reference, '
              'velocity_reference, cmd_vel, force_estimate, disturbance', file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
