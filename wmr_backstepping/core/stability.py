"""
Gain/rate check of the sampled velocity loop.

The backstepping law is proven for continuous time; sampled once per period with forward
Euler it is stable only while gains x period stay small. This module linearizes the exact
one-period map of the sampled loop (plant integrated over the period with the command
held, controller advanced by one sample) at equilibria spanning the velocity range, and
refuses a gain/period pair whose spectral radius is not below 1, saying which period or
estimator gain would do.
"""

from dataclasses import replace
import math
from typing import Iterable, List, Sequence, Tuple

import numpy as np

from wmr_backstepping.core.dynamic import DynamicGains, make_controller
from wmr_backstepping.core.model import DynamicParameters, phi

Vector2 = Tuple[float, float]

#: Spectral radius refused from here on (just below 1: the finite-difference Jacobian is
#: accurate to ~1e-8, and slow but stable modes must not be refused at long periods).
SPECTRAL_LIMIT = 1.0 - 1e-6


def _operating_points(max_linear: float, max_angular: float) -> List[Vector2]:
    return [(0.0, 0.0), (max_linear, 0.0), (0.0, max_angular), (max_linear, max_angular),
            (max_linear, -max_angular), (-max_linear, max_angular)]


def _plant_velocity(p: DynamicParameters, v: Sequence[float], tau: Sequence[float],
                    d: Sequence[float], dt: float, substeps: int) -> Tuple[float, float]:
    h = dt / substeps
    u, w = v

    def f(u_: float, w_: float) -> Tuple[float, float]:
        drift = phi(p, u_, w_)
        return (drift[0] + tau[0] / p.theta1 + d[0], drift[1] + tau[1] / p.theta2 + d[1])

    for _ in range(substeps):
        a1 = f(u, w)
        a2 = f(u + 0.5 * h * a1[0], w + 0.5 * h * a1[1])
        a3 = f(u + 0.5 * h * a2[0], w + 0.5 * h * a2[1])
        a4 = f(u + h * a3[0], w + h * a3[1])
        u += h * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0]) / 6.0
        w += h * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1]) / 6.0
    return u, w


def spectral_radius(mode: str, dynamics: DynamicParameters, gains: DynamicGains,
                    period: float, operating_point: Vector2) -> float:
    """
    Return the spectral radius of the linearized one-period map at an equilibrium.

    The state is (v, tau, d_hat) with a constant velocity reference equal to the
    operating point and no disturbance.

    :param mode: controller mode
    :param dynamics: model parameters (plant and controller agree)
    :param gains: the gains
    :param period: control period [s]
    :param operating_point: (u [m/s], w [rad/s])
    :returns: the largest eigenvalue modulus
    """
    substeps = max(4, int(math.ceil(period / 2.5e-4)))
    v0 = np.array(operating_point, dtype=float)
    drift = phi(dynamics, *v0)
    tau0 = np.array([-dynamics.theta1 * drift[0], -dynamics.theta2 * drift[1]])
    z0 = np.concatenate([v0, tau0, np.zeros(2)])
    controller = make_controller(mode, dynamics, gains)

    def one_period(z: np.ndarray) -> np.ndarray:
        controller.reset(tau=z[2:4], d_hat=z[4:6])
        controller.filter.reset(tuple(v0))
        tau = controller.step(tuple(v0), tuple(z[0:2]), period)
        v_next = _plant_velocity(dynamics, z[0:2], tau, (0.0, 0.0), period, substeps)
        return np.concatenate([v_next, controller.tau, controller.d_hat])

    jacobian = np.zeros((6, 6))
    for i in range(6):
        step = 1e-6 * max(1.0, abs(z0[i]))
        dz = np.zeros(6)
        dz[i] = step
        jacobian[:, i] = (one_period(z0 + dz) - one_period(z0 - dz)) / (2.0 * step)
    if mode == 'inverse_dynamics':
        jacobian = jacobian[:4, :4]  # d_hat is held constant, not a state of this law
    return float(max(abs(np.linalg.eigvals(jacobian))))


def worst_spectral_radius(mode: str, dynamics: DynamicParameters, gains: DynamicGains,
                          period: float, max_linear: float = 0.75,
                          max_angular: float = 1.745,
                          points: Iterable[Vector2] = ()) -> float:
    """
    Return the largest spectral radius over the operating range.

    :param mode: controller mode
    :param dynamics: model parameters
    :param gains: the gains
    :param period: control period [s]
    :param max_linear: velocity range [m/s]
    :param max_angular: velocity range [rad/s]
    :param points: extra operating points
    :returns: the worst spectral radius
    """
    candidates = _operating_points(max_linear, max_angular) + list(points)
    return max(spectral_radius(mode, dynamics, gains, period, point) for point in candidates)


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


def check_gain_rate(mode: str, dynamics: DynamicParameters, gains: DynamicGains,
                    period: float, max_linear: float = 0.75,
                    max_angular: float = 1.745) -> float:
    """
    Refuse a gain/period combination whose sampled loop would diverge.

    :param mode: controller mode
    :param dynamics: model parameters
    :param gains: the gains
    :param period: control period [s]
    :param max_linear: velocity range checked [m/s]
    :param max_angular: velocity range checked [rad/s]
    :returns: the worst spectral radius (below :data:`SPECTRAL_LIMIT`)
    :raises ValueError: the combination is unstable; the message says what to change
    """
    if not (math.isfinite(period) and period > 0.0):
        raise ValueError('control_period must be > 0 s (got {!r})'.format(period))
    if mode == 'kinematic':
        return 0.0
    radius = worst_spectral_radius(mode, dynamics, gains, period, max_linear, max_angular)
    if radius < SPECTRAL_LIMIT:
        return radius

    def stable_period(dt: float) -> bool:
        return worst_spectral_radius(
            mode, dynamics, gains, dt, max_linear, max_angular) < SPECTRAL_LIMIT

    best_period = _largest_stable(stable_period, 1e-4, period)
    advice = ['use control_period <= {:.4f} s'.format(best_period) if best_period > 0.0
              else 'lower the gains (no period down to 0.1 ms is stable)']
    if mode == 'backstepping' and max(gains.gamma) > 0.0:
        def stable_gamma(scale: float) -> bool:
            scaled = replace(gains, gamma=tuple(scale * g for g in gains.gamma))
            return worst_spectral_radius(
                mode, dynamics, scaled, period, max_linear, max_angular) < SPECTRAL_LIMIT

        scale = _largest_stable(stable_gamma, 1e-3, 1.0, iterations=20)
        if scale > 0.0:
            advice.append('or lower gamma to <= [{:.3g}, {:.3g}]'.format(
                *(scale * g for g in gains.gamma)))
    if mode == 'backstepping':
        label = 'k1={}, k2={}, gamma={}'.format(
            list(gains.k1), list(gains.k2), list(gains.gamma))
    else:
        label = 'k_id={}, gamma_id={}'.format(list(gains.k_id), list(gains.gamma_id))
    raise ValueError(
        '{} gains {} diverge at control_period {:g} s (sampled-loop spectral radius '
        '{:.3f} >= 1): {}'.format(mode, label, period, radius, ', '.join(advice)))
