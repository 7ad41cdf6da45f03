"""
Metrics of a run: the distance error, the disturbance onset and the summary numbers.

The distance error is |h_d - h| at each ``odom`` stamp, with h the point ``a`` ahead of
the axle (``a`` from the kinematic_controller parameters) and h_d the latest
``reference`` point at or before that stamp (preview points included: point i of a
message is for stamp + its time_from_start offset from point 0), carried to it. The
disturbance onset is the first nonzero ``disturbance`` message, else the explicit onset
(``--onset``), else the parameter file's ``sim_plant`` ``disturbance_start``. The numbers
are those of :func:`wmr_backstepping.core.metrics.run_summary`.
"""

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Any, Dict, Optional, Tuple, Union

import numpy as np

from wmr_backstepping.analysis.series import RunData
from wmr_backstepping.config.scenario import node_values, read_parameter_file
from wmr_backstepping.config.specs import KINEMATIC_CONTROLLER, SIM_PLANT
from wmr_backstepping.core.metrics import gaps, run_summary
from wmr_backstepping.core.trajectory import TrajectorySample
from wmr_backstepping.runtime.reference import ReferenceBuffer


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
    # The kinematic controller's reference buffer: each odom instant gets the point of its
    # own instant (or the newest before it, carried forward), exactly as in the graph.
    ref_t = reference['t']
    buffer = ReferenceBuffer(keep=max(1, len(ref_t)))
    buffer.add([(ref_t[i], TrajectorySample(ref_t[i], (reference['x'][i], reference['y'][i]),
                                            (reference['vx'][i], reference['vy'][i]),
                                            (reference['ax'][i], reference['ay'][i])))
                for i in range(len(ref_t))])
    used = np.zeros(len(odom['t']), dtype=bool)
    errors = []
    for k, time in enumerate(odom['t']):
        found = buffer.desired(time)
        if found is None:
            continue
        used[k] = True
        desired = found[1].position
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
    # Where the robot's odometry stopped arriving: a link cut, a stalled bridge.
    odom_gaps = [[start, end] for start, end in gaps(data.series['odom']['t'])]
    extra: Dict[str, Optional[np.ndarray]] = {}
    for name, keys in (('force_estimate', ('force_hat', 'torque_hat')),
                       ('disturbance', ('force', 'torque')), ('cmd_vel', ('u_ref', 'w_ref'))):
        series = data.series.get(name)
        columns = ('force', 'torque') if name != 'cmd_vel' else ('u_ref', 'w_ref')
        for key, column in zip(keys, columns):
            extra[key] = hold(series['t'], series[column], t) if data.has(name) else None
    metrics = run_summary(t, error, onset, **extra)
    metrics['onset_source'] = source
    metrics['odom_gaps'] = odom_gaps
    return metrics, derived
