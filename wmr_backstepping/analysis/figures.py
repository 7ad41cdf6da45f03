"""
Figures of a run: the paper's plots as PNG, drawn in forked workers when cores allow.

Trajectory, distance error, velocities, commands and force estimate (:data:`FIGURES`),
each skipped (False) when the run lacks the topics it needs; matplotlib (Agg) is
imported on first use.
"""

from concurrent.futures import ProcessPoolExecutor
import math
import multiprocessing
import os
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np

from wmr_backstepping.analysis.metrics import Settings
from wmr_backstepping.analysis.series import RunData

#: Smallest distance error drawn on the log scale [m]; below it is numerical noise.
ERROR_FLOOR = 1e-8

#: Figure size [in] and resolution [dpi] of every PNG.
FIGURE_SIZE = (8.0, 5.0)
DPI = 120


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

    :param derived: ``t``, ``error`` and ``onset`` from
        :func:`~wmr_backstepping.analysis.metrics.compute_metrics`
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


def draw_figure(path: Path, data: RunData, settings: Settings, derived: Dict[str, Any]
                ) -> bool:
    """
    Draw one of :data:`FIGURES`, chosen by the file name.

    :param path: PNG to write (its name is one of :data:`FIGURES`)
    :param data: the run
    :param settings: offset ``a`` and the fallback onset
    :param derived: ``t``, ``error`` and ``onset`` from
        :func:`~wmr_backstepping.analysis.metrics.compute_metrics`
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
    :param derived: from :func:`~wmr_backstepping.analysis.metrics.compute_metrics`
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
