"""
Gain/rate check of the sampled velocity loop, with its command latency and measurement path.

The backstepping law is proven for continuous time; sampled once per period with forward
Euler it is stable only while gains x period stay small, and a delay in the loop lowers
that bound further. This module linearizes the exact one-period map of the sampled loop at
equilibria spanning the velocity range and refuses a gain/period pair whose spectral radius
is not below 1, saying which period, estimator gain or gains would do.

The sampled loop at control instant ``t_k = k T``: the velocity measured at ``t_k`` is
either the true ``v(t_k)`` (``'exact'``) or, from wheel encoders read once per period, the
mean of ``v`` over the last period (``'encoder'``: the encoder difference over the period
divided by it); the controller answers it with ``tau_k``; a command latency ``L = (n + f) T``
(``n`` whole periods, ``0 <= f < 1``) makes the plant integrate ``[t_k, t_k + f T)`` with
``tau_(k-n-1)`` and ``[t_k + f T, t_(k+1))`` with ``tau_(k-n)``. The state of the map is
``(v, measured v (encoder only), tau_(k-1), d_hat, tau_(k-2) .. tau_(k-m))``: the held past
commands are the few more states a delay adds. Quantization and noise are not linear
dynamics and are left out.
"""

from dataclasses import replace
import math
from typing import Iterable, List, Sequence, Tuple

import numpy as np

from wmr_backstepping.core.cache import RecentCache
from wmr_backstepping.core.dynamic import DynamicGains, make_controller
from wmr_backstepping.core.model import DynamicParameters, phi

Vector2 = Tuple[float, float]

#: Spectral radius refused from here on (just below 1: the finite-difference Jacobian is
#: accurate to ~1e-8, and slow but stable modes must not be refused at long periods).
SPECTRAL_LIMIT = 1.0 - 1e-6

#: How the velocity is measured: the true state, or the encoder mean over the last period.
MEASUREMENTS = ('exact', 'encoder')

#: Largest command latency the check evaluates, in control periods (each period of delay
#: adds two states to the map).
MAX_DELAY_PERIODS = 200

#: Shortest period the period advice searches down to [s], and the most periods of delay it
#: evaluates there (the eigenvalues of the larger maps cost too much for a start-up check).
_MIN_PERIOD = 1e-4
_ADVICE_DELAY_PERIODS = 40


def _operating_points(max_linear: float, max_angular: float) -> List[Vector2]:
    return [(0.0, 0.0), (max_linear, 0.0), (0.0, max_angular), (max_linear, max_angular),
            (max_linear, -max_angular), (-max_linear, max_angular)]


def _delay(latency: float, period: float) -> Tuple[int, float]:
    """Split a latency into whole periods and the fraction of one (n, f)."""
    ratio = latency / period
    whole = int(math.floor(ratio + 1e-9))
    fraction = ratio - whole
    if fraction < 1e-9 or fraction > 1.0 - 1e-9:
        return int(round(ratio)), 0.0
    return whole, fraction


def _check_path(latency: float, measurement: str) -> None:
    if not (math.isfinite(latency) and latency >= 0.0):
        raise ValueError('command latency must be a finite number >= 0 s (got {!r})'.format(
            latency))
    if measurement not in MEASUREMENTS:
        raise ValueError('measurement must be one of {} (got {!r})'.format(
            ', '.join(MEASUREMENTS), measurement))


def _plant_velocities(p: DynamicParameters, v: np.ndarray, segments,
                      substeps: int) -> np.ndarray:
    """
    Integrate the velocity dynamics of several starts over the period's segments, unloaded.

    Each row is integrated on its own, with the very arithmetic one row alone would get.

    :param p: model parameters
    :param v: (k, 2) velocities (u [m/s], w [rad/s]) at the period's start
    :param segments: ``[(duration [s], taus (k, 2) held over it), ...]``
    :param substeps: RK4 steps over the whole period (each segment takes its share)
    :returns: (k, 4): (u, w) at the end and the integrals of u and w over the period
    """
    u, w = v[:, 0].copy(), v[:, 1].copy()
    iu = np.zeros(len(u))
    iw = np.zeros(len(u))
    th1, th2, th3, th4, th5, th6 = p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6
    total = sum(duration for duration, _ in segments)
    for duration, taus in segments:
        if duration <= 0.0:
            continue
        steps = max(1, int(math.ceil(substeps * duration / total - 1e-9)))
        h = duration / steps
        input_u, input_w = taus[:, 0] / th1, taus[:, 1] / th2

        def f(u_: np.ndarray, w_: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
            # phi(p, u, w) plus the input, as model.phi writes it
            return ((th3 * w_ * w_ - th4 * u_) / th1 + input_u + 0.0,
                    (-th5 * u_ * w_ - th6 * w_) / th2 + input_w + 0.0)

        for _ in range(steps):
            a1 = f(u, w)
            b2 = (u + 0.5 * h * a1[0], w + 0.5 * h * a1[1])
            a2 = f(*b2)
            b3 = (u + 0.5 * h * a2[0], w + 0.5 * h * a2[1])
            a3 = f(*b3)
            b4 = (u + h * a3[0], w + h * a3[1])
            a4 = f(*b4)
            # The integral of v: RK4 of the augmented system (its derivative is v).
            iu += h * (u + 2 * b2[0] + 2 * b3[0] + b4[0]) / 6.0
            iw += h * (w + 2 * b2[1] + 2 * b3[1] + b4[1]) / 6.0
            u = u + h * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0]) / 6.0
            w = w + h * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1]) / 6.0
    return np.column_stack([u, w, iu, iw])


def _central_steps(x0: np.ndarray) -> np.ndarray:
    """Return the central-difference step of each coordinate of ``x0``."""
    return np.array([1e-6 * max(1.0, abs(value)) for value in x0])


def _jacobian(function, x0: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of ``function`` at ``x0``."""
    f0 = function(x0)
    result = np.zeros((len(f0), len(x0)))
    for i, step in enumerate(_central_steps(x0)):
        dx = np.zeros(len(x0))
        dx[i] = step
        result[:, i] = (function(x0 + dx) - function(x0 - dx)) / (2.0 * step)
    return result


#: Plant Jacobians kept (each 4 x 6): the checks of one model's modes and the gain searches
#: of the advice share them.
_PLANT_CACHE = RecentCache(1024)


def _plant_jacobians(dynamics: DynamicParameters, period: float,
                     operating_points: Sequence[Vector2], fraction: float) -> List[np.ndarray]:
    """
    Return the Jacobian of the plant's one-period map at each equilibrium, read-only.

    The map takes (v_k, the older command, the newer command) to (v_(k+1), the mean of v
    over the period); the older command acts over the first ``fraction`` of the period. It
    does not depend on the gains or the law. The points not kept yet are integrated
    together, each row with the arithmetic it would get alone.
    """
    keys = [(dynamics, period, (float(u), float(w)), fraction) for u, w in operating_points]
    missing = [key for key in dict.fromkeys(keys) if key not in _PLANT_CACHE]
    if missing:
        rows, all_steps = [], []
        for _, _, point, _ in missing:
            v0 = np.array(point, dtype=float)
            drift = phi(dynamics, *v0)
            tau0 = np.array([-dynamics.theta1 * drift[0], -dynamics.theta2 * drift[1]])
            x0 = np.concatenate([v0, tau0, tau0])
            steps = _central_steps(x0)
            rows += [x0] + [x0 + step * np.eye(6)[i] for i, step in enumerate(steps)] + \
                [x0 - step * np.eye(6)[i] for i, step in enumerate(steps)]
            all_steps.append(steps)
        points = np.vstack(rows)
        segments = [(fraction * period, points[:, 2:4]),
                    ((1.0 - fraction) * period, points[:, 4:6])]
        substeps = max(4, int(math.ceil(period / 2.5e-4)))  # RK4 steps of at most 0.25 ms
        values = _plant_velocities(dynamics, points[:, 0:2], segments, substeps)
        values[:, 2:4] /= period
        for j, (key, steps) in enumerate(zip(missing, all_steps)):
            block = values[13 * j:13 * (j + 1)]
            result = ((block[1:7] - block[7:13]) / (2.0 * steps[:, None])).T
            result.flags.writeable = False
            _PLANT_CACHE.put(key, result)
    return [_PLANT_CACHE.get(key) for key in keys]


def loop_matrix(mode: str, dynamics: DynamicParameters, gains: DynamicGains, period: float,
                operating_point: Vector2, latency: float = 0.0,
                measurement: str = 'exact') -> np.ndarray:
    """
    Return the linearized one-period map of the sampled loop at an equilibrium.

    The equilibrium has a constant velocity reference equal to the operating point and no
    disturbance. The state is ``(v, measured v (encoder only), tau_(k-1), d_hat (when the
    law estimates), tau_(k-2) .. tau_(k-m))``, ``m`` the number of past commands the
    latency needs.

    :param mode: controller mode
    :param dynamics: model parameters (plant and controller agree)
    :param gains: the gains
    :param period: control period [s]
    :param operating_point: (u [m/s], w [rad/s])
    :param latency: command latency [s], >= 0
    :param measurement: ``'exact'`` or ``'encoder'`` (see :data:`MEASUREMENTS`)
    :returns: the square matrix
    :raises ValueError: a bad latency or measurement, or a latency of more than
        :data:`MAX_DELAY_PERIODS` periods
    """
    _check_path(latency, measurement)
    whole, fraction = _delay(latency, period)
    if whole + 1 > MAX_DELAY_PERIODS:
        raise ValueError(
            'command latency {:g} s is {:.0f} control periods of {:g} s: the check evaluates '
            'at most {}'.format(latency, latency / period, period, MAX_DELAY_PERIODS))
    v0 = np.array(operating_point, dtype=float)
    drift = phi(dynamics, *v0)
    tau0 = np.array([-dynamics.theta1 * drift[0], -dynamics.theta2 * drift[1]])
    controller = make_controller(mode, dynamics, gains)

    def control(x: np.ndarray) -> np.ndarray:
        # (measured v, tau_(k-1), d_hat) -> (tau_k, d_hat after the step)
        controller.reset(tau=x[2:4], d_hat=x[4:6])
        controller.filter.reset(tuple(v0))
        tau = controller.step(tuple(v0), tuple(x[0:2]), period)
        return np.concatenate([tau, controller.d_hat])

    c_jac = _jacobian(control, np.concatenate([v0, tau0, np.zeros(2)]))
    (p_jac,) = _plant_jacobians(dynamics, period, [operating_point], fraction)
    estimates = mode != 'inverse_dynamics'  # that law holds d_hat constant: not a state
    encoder = measurement == 'encoder'
    # Past commands held: c[j] = tau_(k-j); c[1] is a state, c[2..m] the buffer.
    held = whole + 1 if fraction > 0.0 else whole
    names = ['v', 'y'] if encoder else ['v']
    names += ['tau'] + (['d'] if estimates else [])
    names += ['c{}'.format(j) for j in range(2, held + 1)]
    index = {name: 2 * i for i, name in enumerate(names)}
    size = 2 * len(names)

    def block(name: str) -> np.ndarray:
        """Return the selection matrix (2 x size) of one state block."""
        selection = np.zeros((2, size))
        selection[:, index[name]:index[name] + 2] = np.eye(2)
        return selection

    measured = block('y' if encoder else 'v')
    tau_prev = block('tau')
    d_prev = block('d') if estimates else np.zeros((2, size))
    tau_new = c_jac[0:2, 0:2] @ measured + c_jac[0:2, 2:4] @ tau_prev + \
        c_jac[0:2, 4:6] @ d_prev
    d_new = c_jac[2:4, 0:2] @ measured + c_jac[2:4, 2:4] @ tau_prev + c_jac[2:4, 4:6] @ d_prev

    def command(j: int) -> np.ndarray:
        if j == 0:
            return tau_new
        return tau_prev if j == 1 else block('c{}'.format(j))

    older = command(whole + 1) if fraction > 0.0 else np.zeros((2, size))
    newer = command(whole)
    after = p_jac[:, 0:2] @ block('v') + p_jac[:, 2:4] @ older + p_jac[:, 4:6] @ newer
    rows = {'v': after[0:2], 'y': after[2:4], 'tau': tau_new, 'd': d_new}
    for j in range(2, held + 1):
        rows['c{}'.format(j)] = command(j - 1)
    return np.vstack([rows[name] for name in names])


def spectral_radius(mode: str, dynamics: DynamicParameters, gains: DynamicGains,
                    period: float, operating_point: Vector2, latency: float = 0.0,
                    measurement: str = 'exact') -> float:
    """
    Return the spectral radius of the linearized one-period map at an equilibrium.

    :param mode: controller mode
    :param dynamics: model parameters (plant and controller agree)
    :param gains: the gains
    :param period: control period [s]
    :param operating_point: (u [m/s], w [rad/s])
    :param latency: command latency [s] (0 = the command acts at once)
    :param measurement: ``'exact'`` (the true velocity) or ``'encoder'`` (the mean over the
        last period)
    :returns: the largest eigenvalue modulus
    """
    matrix = loop_matrix(mode, dynamics, gains, period, operating_point, latency,
                         measurement)
    return float(max(abs(np.linalg.eigvals(matrix))))


def worst_spectral_radius(mode: str, dynamics: DynamicParameters, gains: DynamicGains,
                          period: float, max_linear: float = 0.75,
                          max_angular: float = 1.745,
                          points: Iterable[Vector2] = (), latency: float = 0.0,
                          measurement: str = 'exact') -> float:
    """
    Return the largest spectral radius over the operating range.

    :param mode: controller mode
    :param dynamics: model parameters
    :param gains: the gains
    :param period: control period [s]
    :param max_linear: velocity range [m/s]
    :param max_angular: velocity range [rad/s]
    :param points: extra operating points
    :param latency: command latency [s]
    :param measurement: ``'exact'`` or ``'encoder'``
    :returns: the worst spectral radius
    """
    _check_path(latency, measurement)
    candidates = _operating_points(max_linear, max_angular) + list(points)
    _plant_jacobians(dynamics, period, candidates, _delay(latency, period)[1])  # at once
    return max(spectral_radius(mode, dynamics, gains, period, point, latency, measurement)
               for point in candidates)


def _largest_stable(is_stable, low: float, high: float, iterations: int = 30) -> float:
    """Bisect for the largest value in [low, high] that is stable (0 if none)."""
    if not is_stable(low):
        return 0.0
    if is_stable(high):
        return high
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        if is_stable(middle):
            low = middle
        else:
            high = middle
    return low


def _largest_stable_scale(is_stable, iterations: int = 12) -> float:
    """
    Return the largest stable scale below 1 (0 if none down to 1/1000).

    Stability is not monotonic in a gain scale (very low error gains leave the estimator
    and the ``e1`` coupling of the law underdamped), so the scales are walked down a
    geometric grid to the first stable one, then refined between it and the grid point
    above.
    """
    high = 1.0
    for _ in range(31):  # 0.8 ** 31 ~ 1e-3
        low = 0.8 * high
        if is_stable(low):
            return _largest_stable(is_stable, low, high, iterations)
        high = low
    return 0.0


def _scaled_gains(mode: str, gains: DynamicGains, scale: float) -> DynamicGains:
    """Scale every loop gain, the estimator's too (it needs the error gains behind it)."""
    def times(values: Vector2) -> Vector2:
        return tuple(scale * value for value in values)

    if mode == 'backstepping':
        return replace(gains, k1=times(gains.k1), k2=times(gains.k2), gamma=times(gains.gamma))
    return replace(gains, k_id=times(gains.k_id), gamma_id=times(gains.gamma_id))


def _path_label(latency: float, measurement: str) -> str:
    parts = []
    if latency > 0.0:
        parts.append('command latency {:g} s'.format(latency))
    if measurement == 'encoder':
        parts.append('encoder-mean velocity')
    return ' with {}'.format(' and '.join(parts)) if parts else ''


def check_gain_rate(mode: str, dynamics: DynamicParameters, gains: DynamicGains,
                    period: float, max_linear: float = 0.75,
                    max_angular: float = 1.745, latency: float = 0.0,
                    measurement: str = 'exact') -> float:
    """
    Refuse a gain/period combination whose sampled loop would diverge.

    :param mode: controller mode
    :param dynamics: model parameters
    :param gains: the gains
    :param period: control period [s]
    :param max_linear: velocity range checked [m/s]
    :param max_angular: velocity range checked [rad/s]
    :param latency: command latency of the actuation path [s] (0 = none)
    :param measurement: velocity measurement path: ``'exact'`` (the true velocity) or
        ``'encoder'`` (the wheel-encoder difference over the last period)
    :returns: the worst spectral radius (below :data:`SPECTRAL_LIMIT`)
    :raises ValueError: the combination is unstable; the message says what to change
    """
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError('control_period must be > 0 s (got {!r})'.format(period))
    _check_path(latency, measurement)
    if mode == 'kinematic':
        return 0.0

    def worst(gains_: DynamicGains, dt: float) -> float:
        return worst_spectral_radius(mode, dynamics, gains_, dt, max_linear, max_angular,
                                     latency=latency, measurement=measurement)

    radius = worst(gains, period)
    if radius < SPECTRAL_LIMIT:
        return radius

    shortest = max(_MIN_PERIOD, latency / _ADVICE_DELAY_PERIODS)
    best_period = _largest_stable(lambda dt: worst(gains, dt) < SPECTRAL_LIMIT,
                                  min(shortest, period), period)
    advice = []
    if best_period > 0.0:
        advice.append('use control_period <= {:.4f} s'.format(best_period))
    if mode in ('backstepping', 'adaptive_inverse_dynamics'):
        name = 'gamma' if mode == 'backstepping' else 'gamma_id'
        values = gains.gamma if mode == 'backstepping' else gains.gamma_id
        if max(values) > 0.0:
            def stable_gamma(scale: float) -> bool:
                scaled = replace(gains, **{name: tuple(scale * g for g in values)})
                return worst(scaled, period) < SPECTRAL_LIMIT

            scale = _largest_stable_scale(stable_gamma)
            if scale > 0.0:
                advice.append('lower {} to <= [{:.3g}, {:.3g}]'.format(
                    name, *(scale * g for g in values)))
    scale = _largest_stable_scale(
        lambda s: worst(_scaled_gains(mode, gains, s), period) < SPECTRAL_LIMIT)
    if scale > 0.0:
        scaled = _scaled_gains(mode, gains, scale)
        if mode == 'backstepping':
            advice.append('lower the gains to k1 <= [{:.3g}, {:.3g}], k2 <= [{:.3g}, {:.3g}], '
                          'gamma <= [{:.3g}, {:.3g}]'.format(*scaled.k1, *scaled.k2,
                                                             *scaled.gamma))
        else:
            advice.append('lower the gains to k_id <= [{:.3g}, {:.3g}], gamma_id <= '
                          '[{:.3g}, {:.3g}]'.format(*scaled.k_id, *scaled.gamma_id))
    if not advice:
        advice.append('lower the gains (no period down to {:g} s and no gain scale down to '
                      '1/1000 is stable)'.format(min(shortest, period)))
    if mode == 'backstepping':
        label = 'k1={}, k2={}, gamma={}'.format(
            list(gains.k1), list(gains.k2), list(gains.gamma))
    else:
        label = 'k_id={}, gamma_id={}'.format(list(gains.k_id), list(gains.gamma_id))
    raise ValueError(
        '{} gains {} diverge at control_period {:g} s{} (sampled-loop spectral radius '
        '{:.3f} >= 1): {}'.format(mode, label, period, _path_label(latency, measurement),
                                  radius, ', or '.join(advice)))
