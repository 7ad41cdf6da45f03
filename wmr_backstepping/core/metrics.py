"""
Performance metrics of a tracking run, the same for the simulator and for recorded bags.

All functions take sampled signals as numpy arrays over a common time vector ``t`` [s].
"""

import math
from typing import Any, Dict, List, Optional, Tuple

import numpy as np


#: Metric name -> (label, unit): summary.md of a run, and what ``simulate`` prints.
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


def window(t: np.ndarray, start: float, end: float) -> np.ndarray:
    """
    Return the mask of samples with ``start <= t <= end``.

    :param t: times [s]
    :param start: window start [s]
    :param end: window end [s]
    :returns: boolean mask
    """
    return (t >= start) & (t <= end)


def rms(values: np.ndarray) -> float:
    """
    Return the root mean square (nan for no samples).

    :param values: samples
    :returns: RMS
    """
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else math.nan


def settling_time(t: np.ndarray, inside: np.ndarray, start: float) -> Optional[float]:
    """
    Return how long after ``start`` a condition holds for good.

    :param t: times [s]
    :param inside: condition at each sample
    :param start: reference instant [s]
    :returns: seconds from ``start`` to the first sample after which ``inside`` always
        holds, or None when it does not hold at the end
    """
    after = t >= start
    if not np.any(after) or not inside[after][-1]:
        return None
    outside = np.nonzero(after & ~inside)[0]
    if len(outside) == 0:
        return 0.0
    last_bad = outside[-1]
    return float(t[min(last_bad + 1, len(t) - 1)] - start)


def convergence_time(t: np.ndarray, estimate: np.ndarray, truth: np.ndarray, start: float,
                     tolerance: float = 0.05) -> Optional[float]:
    """
    Return how long after ``start`` an estimate stays within a relative tolerance.

    :param t: times [s]
    :param estimate: estimated values
    :param truth: true values (same length)
    :param start: reference instant, e.g. the disturbance onset [s]
    :param tolerance: relative tolerance (0.05 = 5 %)
    :returns: seconds, or None when not converged at the end
    """
    scale = np.maximum(np.abs(truth), 1e-12)
    return settling_time(t, np.abs(estimate - truth) <= tolerance * scale, start)


def tracking_metrics(t: np.ndarray, error: np.ndarray, onset: float,
                     settle_time: float = 20.0, threshold: float = 0.005) -> Dict[str, object]:
    """
    Summarize the distance error before and after the disturbance.

    :param t: times [s]
    :param error: distance error |h_d - h| [m]
    :param onset: disturbance instant [s] (inf for none: everything is 'before')
    :param settle_time: the start-up transient excluded from 'before' [s]
    :param threshold: error bound defining recovery [m]
    :returns: ``rms_before``, ``max_before``, ``rms_after``, ``max_after`` [m],
        ``recovery_time`` [s] (None if never back under the threshold), ``final_error`` [m]
    """
    end = float(t[-1]) if len(t) else 0.0
    before = window(t, settle_time, min(onset, end)) & (t < onset)
    after = window(t, onset, end)
    return {
        'rms_before': rms(error[before]),
        'max_before': float(error[before].max()) if np.any(before) else math.nan,
        'rms_after': rms(error[after]),
        'max_after': float(error[after].max()) if np.any(after) else math.nan,
        'recovery_time': settling_time(t, error < threshold, onset) if math.isfinite(onset)
        else None,
        'final_error': float(error[-1]) if len(error) else math.nan,
    }


def effort_metrics(t: np.ndarray, u_ref: np.ndarray, w_ref: np.ndarray) -> Dict[str, float]:
    """
    Summarize the control effort.

    :param t: times [s]
    :param u_ref: linear command [m/s]
    :param w_ref: angular command [rad/s]
    :returns: RMS and peak of each command, and the RMS of their rates
    """
    result = {'u_ref_rms': rms(u_ref), 'w_ref_rms': rms(w_ref),
              'u_ref_max': float(np.max(np.abs(u_ref))) if len(u_ref) else math.nan,
              'w_ref_max': float(np.max(np.abs(w_ref))) if len(w_ref) else math.nan}
    if len(t) > 1:
        dt = np.maximum(np.diff(t), 1e-9)
        result['u_ref_rate_rms'] = rms(np.diff(u_ref) / dt)
        result['w_ref_rate_rms'] = rms(np.diff(w_ref) / dt)
    return result


def run_summary(t: np.ndarray, error: np.ndarray, onset: float,
                force_hat: Optional[np.ndarray] = None, torque_hat: Optional[np.ndarray] = None,
                force: Optional[np.ndarray] = None, torque: Optional[np.ndarray] = None,
                u_ref: Optional[np.ndarray] = None, w_ref: Optional[np.ndarray] = None,
                settle_time: float = 20.0) -> Dict[str, object]:
    """
    Return every metric of a run that its signals allow.

    :param t: times [s]
    :param error: distance error [m]
    :param onset: disturbance instant [s]
    :param force_hat: estimated force [N], or None
    :param torque_hat: estimated torque [N m], or None
    :param force: true force [N], or None
    :param torque: true torque [N m], or None
    :param u_ref: linear command [m/s], or None
    :param w_ref: angular command [rad/s], or None
    :param settle_time: start-up transient excluded from 'before' [s]
    :returns: metric name -> value (None where it does not apply)
    """
    summary: Dict[str, object] = {'duration': float(t[-1] - t[0]) if len(t) else 0.0,
                                  'disturbance_onset': onset if math.isfinite(onset) else None}
    summary.update(tracking_metrics(t, error, onset, settle_time))
    for name, estimate, truth in (('force', force_hat, force), ('torque', torque_hat, torque)):
        if estimate is None or truth is None or not math.isfinite(onset):
            continue
        summary[name + '_convergence_time'] = convergence_time(t, estimate, truth, onset)
        summary[name + '_final_error'] = float(estimate[-1] - truth[-1])
    if u_ref is not None and w_ref is not None:
        summary.update(effort_metrics(t, u_ref, w_ref))
    return summary


def gaps(t: np.ndarray, factor: float = 5.0, floor: float = 0.1) -> List[Tuple[float, float]]:
    """
    Find where a periodic signal stopped: intervals between samples far beyond its period.

    :param t: sample times, increasing [s]
    :param factor: a gap is longer than this many median intervals
    :param floor: and longer than this [s] (a jittery signal's late sample is no gap)
    :returns: (last sample before, first sample after) of each gap [s]
    """
    if len(t) < 3:
        return []
    steps = np.diff(t)
    limit = max(floor, factor * float(np.median(steps)))
    return [(float(t[i]), float(t[i + 1])) for i in np.nonzero(steps > limit)[0]]


def path_distance(points: np.ndarray, path: np.ndarray, chunk: int = 512) -> np.ndarray:
    """
    Return each point's distance to a path, the polyline through its points in order.

    :param points: (N, 2) positions [m]
    :param path: (M, 2) the path's points, M >= 1 (one point: the distance to it)
    :param chunk: points compared with every segment at once (memory: chunk x M)
    :returns: (N,) distances [m]
    """
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) == 0:
        raise ValueError('a path needs at least one point')
    start = path[:-1] if len(path) > 1 else path
    along = (path[1:] if len(path) > 1 else path) - start
    length2 = np.einsum('ij,ij->i', along, along)
    safe = np.where(length2 > 0.0, length2, 1.0)
    result = np.empty(len(points))
    for first in range(0, len(points), chunk):
        block = points[first:first + chunk, None, :] - start[None, :, :]
        # The nearest point of each segment: its start plus the clipped projection.
        share = np.clip(np.einsum('nmj,mj->nm', block, along) / safe, 0.0, 1.0)
        share[:, length2 == 0.0] = 0.0
        offset = block - share[:, :, None] * along[None, :, :]
        result[first:first + chunk] = np.sqrt(np.einsum('nmj,nmj->nm', offset,
                                                        offset).min(axis=1))
    return result


def corridor_excursion(distance: np.ndarray, width: float) -> Optional[float]:
    """
    Return how far a run strayed from its path once it was within a corridor around it.

    A robot that starts off its path (the paper's start at (2, 3), 1 m outside the circle)
    is held to the corridor only from the first sample within it.

    :param distance: the distance to the path of each sample, in time order [m]
    :param width: the corridor's half-width [m]
    :returns: the largest distance from the first sample within on [m], None when the run
        never came within the corridor
    """
    inside = np.nonzero(np.asarray(distance) <= width)[0]
    if len(inside) == 0:
        return None
    return float(np.max(distance[inside[0]:]))


def summary_lines(summary: Dict[str, object]) -> List[str]:
    """
    Format a run's metrics as aligned lines with units, leaving out those that do not apply.

    :param summary: from :func:`run_summary` (None where a metric does not apply)
    :returns: the lines; one of them says why the after-onset metrics are missing
    """
    width = max(len(label) for _, label, _ in LABELS)
    lines = ['  {:<{}}  {} {}'.format(label, width, format_value(summary[key]), unit)
             for key, label, unit in LABELS if format_value(summary.get(key)) != 'n/a']
    if summary.get('disturbance_onset') is None:
        lines.append('  (no disturbance in this scenario: nothing to recover from or '
                     'estimate)')
    return lines
