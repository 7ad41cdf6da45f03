"""
Velocity-loop controllers: backstepping with force estimator and the baselines.

All controllers take the velocity reference ``v_c`` of the kinematic loop and the measured
velocity ``v`` once per sample and return the command ``tau = (u_ref, w_ref)`` to send.

Backstepping with force estimator (docs/derivation.md section 3), per channel-vector::

    e1     = v_c - v
    a_hat  = phi(v) + Th^-1 tau + d_hat
    e2     = v_c' + K1 e1 - a_hat
    d_hat' = -G [e1 + (K1 + J(v))^T e2]
    tau'   = Th [v_c'' + K1 (e2 - K1 e1) - J(v) a_hat - d_hat' + e1 + K2 e2]

``tau`` is a controller state (the system is dynamically extended because the paper's law
contains ``u_ref''``). Discretization: ``v_c'`` and ``v_c''`` come from a critically damped
second-order command filter on ``v_c`` discretized exactly (command-filtered backstepping),
and ``tau`` and ``d_hat`` are advanced by forward Euler once per sample (a sample later than
the control period in sub-steps of at most the period: ``advance``); the command sent for the
coming period is the updated ``tau``. The sampled loop is stable only for a
bounded gain x period product: :mod:`wmr_backstepping.core.stability` checks it.
"""

from dataclasses import dataclass
import math
from typing import Dict, Optional, Tuple

from wmr_backstepping.core.kernel import kernel
from wmr_backstepping.core.model import (
    drift, drift_jacobian, DynamicParameters, require_finite, require_positive,
    RobotParameters)

Vector2 = Tuple[float, float]

#: Controller modes: the proposed one first, then the baselines.
MODES = ('backstepping', 'inverse_dynamics', 'adaptive_inverse_dynamics', 'kinematic')
#: Human names of the modes, for tables and legends.
MODE_NAMES = {
    'backstepping': 'backstepping + force estimator (proposed)',
    'inverse_dynamics': 'inverse dynamics, no estimator',
    'adaptive_inverse_dynamics': 'inverse dynamics + one-step estimator',
    'kinematic': 'kinematic loop only',
}
#: A ``dt`` within this share of a whole number of sub-steps takes that many (rounding).
SUB_STEP_TOLERANCE = 1e-6


def _pair(name: str, value, positive: bool = True) -> Vector2:
    values = tuple(value)
    if len(values) != 2:
        raise ValueError('{} must have 2 elements [linear, angular] (got {})'.format(
            name, len(values)))
    check = require_positive if positive else require_finite
    return tuple(check('{}[{}]'.format(name, i), v) for i, v in enumerate(values))


def _nonnegative_pair(name: str, value) -> Vector2:
    result = _pair(name, value, positive=False)
    for i, v in enumerate(result):
        if v < 0.0:
            raise ValueError('{}[{}] must be >= 0 (got {!r})'.format(name, i, v))
    return result


@dataclass(frozen=True)
class DynamicGains:
    """
    Gains of the velocity loop, each a pair [linear, angular].

    :param k1: first backstepping gain K1 [1/s] (the paper's K1u, K1w), > 0
    :param k2: second backstepping gain K2 [1/s] (the paper's K2u, K2w), > 0
    :param gamma: estimator gain G (the paper's beta), >= 0; 0 freezes the estimate
    :param k_id: error gain of the inverse-dynamics baselines [1/s], > 0
    :param gamma_id: estimator gain of the adaptive inverse-dynamics baseline, >= 0
    :param filter_frequency: natural frequency of the command filter [rad/s], > 0
    """

    k1: Vector2 = (120.0, 14.0)
    k2: Vector2 = (75.0, 2.0)
    gamma: Vector2 = (5.0, 5.0)
    k_id: Vector2 = (10.0, 10.0)
    gamma_id: Vector2 = (5.0, 5.0)
    filter_frequency: float = 20.0

    def __post_init__(self) -> None:
        """Validate the fields."""
        object.__setattr__(self, 'k1', _pair('k1', self.k1))
        object.__setattr__(self, 'k2', _pair('k2', self.k2))
        object.__setattr__(self, 'gamma', _nonnegative_pair('gamma', self.gamma))
        object.__setattr__(self, 'k_id', _pair('k_id', self.k_id))
        object.__setattr__(self, 'gamma_id', _nonnegative_pair('gamma_id', self.gamma_id))
        require_positive('filter_frequency', self.filter_frequency, 'rad/s')


class CommandFilter:
    """
    Critically damped second-order filter giving v_c, v_c' and v_c'' (exact discretization).

    ``p'' = wn^2 (r - p) - 2 wn p'`` for each channel, with the input ``r`` held over a
    sample. It starts at rest on the first input.

    :param frequency: natural frequency wn [rad/s]
    """

    def __init__(self, frequency: float) -> None:
        self.frequency = require_positive('filter_frequency', frequency, 'rad/s')
        self._state: Optional[list] = None
        self._dt = -1.0
        self._phi = (1.0, 0.0, 0.0, 1.0)

    def reset(self, value: Optional[Vector2] = None) -> None:
        """
        Restart the filter, at rest on ``value`` or on the next input.

        :param value: (u, w) to rest on, or None
        """
        self._state = None if value is None else [value[0], 0.0, value[1], 0.0]

    @property
    def started(self) -> bool:
        """Whether the filter holds a state."""
        return self._state is not None

    def transition(self, dt: float) -> Tuple[float, float, float, float]:
        """
        Return the transition matrix of one sample, row by row (kept for the last ``dt``).

        :param dt: sample period [s]
        :returns: (f11, f12, f21, f22)
        """
        if dt != self._dt:
            wn = self.frequency
            decay = math.exp(-wn * dt)
            self._phi = (decay * (1.0 + wn * dt), decay * dt,
                         -decay * wn * wn * dt, decay * (1.0 - wn * dt))
            self._dt = dt
        return self._phi

    def update(self, command: Vector2, dt: float) -> Tuple[Vector2, Vector2, Vector2]:
        """
        Advance one sample and return the filtered command and its two derivatives.

        :param command: raw v_c = (u_c, w_c)
        :param dt: sample period [s]
        :returns: (v_f, v_f', v_f'') after the step
        """
        if self._state is None:
            self._state = [command[0], 0.0, command[1], 0.0]
        f11, f12, f21, f22 = self.transition(dt)
        s = self._state
        s[0], s[1], u, u_dot, u_ddot = filter_step(f11, f12, f21, f22, self.frequency, s[0],
                                                   s[1], command[0])
        s[2], s[3], w, w_dot, w_ddot = filter_step(f11, f12, f21, f22, self.frequency, s[2],
                                                   s[3], command[1])
        return (u, w), (u_dot, w_dot), (u_ddot, w_ddot)


@kernel
def filter_step(f11: float, f12: float, f21: float, f22: float, frequency: float,
                value: float, rate: float,
                command: float) -> Tuple[float, float, float, float, float]:
    """
    Advance one channel of the command filter by one sample, from plain floats.

    :param f11: the sample's transition matrix, row by row (f12, f21, f22)
    :param frequency: natural frequency wn [rad/s]
    :param value: the filter's output before the sample (rate: its derivative)
    :param command: the input, held over the sample
    :returns: (value, rate) after the sample, then the output and its two derivatives
    """
    p, q = value - command, rate
    p, q = f11 * p + f12 * q, f21 * p + f22 * q
    return p + command, q, p + command, q, -frequency * frequency * p - 2.0 * frequency * q


class VelocityController:
    """
    Base of the velocity-loop controllers: ``step(v_c, v, dt) -> tau``.

    :param dynamics: model parameters the controller believes
    :param gains: the gains
    """

    mode = 'base'

    def __init__(self, dynamics: DynamicParameters, gains: DynamicGains = DynamicGains()) -> None:
        self.dynamics = dynamics
        self.gains = gains
        self.filter = CommandFilter(gains.filter_frequency)
        self.tau = (0.0, 0.0)
        self.d_hat = (0.0, 0.0)

    def reset(self, tau: Vector2 = (0.0, 0.0), d_hat: Vector2 = (0.0, 0.0)) -> None:
        """
        Restart the controller states.

        :param tau: command to start from (u_ref, w_ref)
        :param d_hat: disturbance estimate to start from [m/s^2, rad/s^2]
        """
        self.tau = (float(tau[0]), float(tau[1]))
        self.d_hat = (float(d_hat[0]), float(d_hat[1]))
        self.filter.reset()

    def step(self, v_c: Vector2, v: Vector2, dt: float) -> Vector2:
        """
        Compute the command for the coming sample period.

        :param v_c: velocity reference (u_c [m/s], w_c [rad/s])
        :param v: measured velocity (u [m/s], w [rad/s])
        :param dt: sample period [s], > 0
        :returns: tau = (u_ref [m/s], w_ref [rad/s])
        """
        raise NotImplementedError('subclasses implement step()')

    def advance(self, v_c: Vector2, v: Vector2, dt: float, max_step: float) -> Vector2:
        """
        Step over ``dt`` in equal sub-steps no longer than ``max_step``, the inputs held.

        The laws integrate forward-Euler: a late sample (a lost or delayed input, ``dt``
        several periods long) taken in one step would overshoot where ``step`` at the
        checked period does not.

        :param v_c: velocity reference (u_c [m/s], w_c [rad/s])
        :param v: measured velocity (u [m/s], w [rad/s])
        :param dt: time since the last sample [s], > 0
        :param max_step: longest sub-step [s], > 0 (the control period)
        :returns: tau after ``dt``
        """
        count = max(1, math.ceil(dt / max_step - SUB_STEP_TOLERANCE))
        for _ in range(count):
            tau = self.step(v_c, v, dt / count)
        return tau

    def _start_filter(self, v: Vector2) -> None:
        # Start the command filter at rest on the measured velocity, so that the first
        # reference is approached smoothly instead of as a step through K1 K2.
        if not self.filter.started:
            self.filter.reset(v)

    def force_estimate(self, robot: RobotParameters) -> Vector2:
        """
        Return the estimated physical disturbance.

        :param robot: gives mass and inertia
        :returns: (force [N], torque [N m])
        """
        return robot.acceleration_to_force(*self.d_hat)


class KinematicOnly(VelocityController):
    """Baseline: send the velocity reference unchanged (``cmd_vel = v_c``)."""

    mode = 'kinematic'

    def step(self, v_c: Vector2, v: Vector2, dt: float) -> Vector2:
        """Return ``v_c`` as the command."""
        self.tau = (v_c[0], v_c[1])
        return self.tau


class InverseDynamics(VelocityController):
    """
    Baseline (Martins 2008): ``tau = Th (v_c' + K e1) - Th phi(v)``, optionally adaptive.

    With ``adaptive`` the estimate of the one-step design is subtracted,
    ``tau = Th (v_c' + K e1 - phi(v) - d_hat)`` with ``d_hat' = -G e1``, which makes
    ``V = |e1|^2/2 + d_tilde^T G^-1 d_tilde/2`` non-increasing.

    :param dynamics: model parameters the controller believes
    :param gains: uses ``k_id`` and ``gamma_id``
    :param adaptive: add the one-step force estimator
    """

    def __init__(self, dynamics: DynamicParameters, gains: DynamicGains = DynamicGains(),
                 adaptive: bool = False) -> None:
        super().__init__(dynamics, gains)
        self.adaptive = adaptive
        self.mode = 'adaptive_inverse_dynamics' if adaptive else 'inverse_dynamics'

    def step(self, v_c: Vector2, v: Vector2, dt: float) -> Vector2:
        """Return the inverse-dynamics command for this sample."""
        p = self.dynamics
        g = self.gains
        self._start_filter(v)
        vf, vf_dot, _ = self.filter.update(v_c, dt)
        gamma = g.gamma_id if self.adaptive else (0.0, 0.0)
        d_hat = self.d_hat if self.adaptive else (0.0, 0.0)
        tau_u, tau_w, d_u, d_w = inverse_dynamics_law(
            p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6, g.k_id[0], g.k_id[1],
            gamma[0], gamma[1], vf[0], vf[1], vf_dot[0], vf_dot[1], v[0], v[1], d_hat[0],
            d_hat[1], dt)
        self.tau = (tau_u, tau_w)
        if self.adaptive:
            self.d_hat = (d_u, d_w)
        return self.tau


@kernel
def inverse_dynamics_law(th1: float, th2: float, th3: float, th4: float, th5: float,
                         th6: float, k_u: float, k_w: float, gamma_u: float, gamma_w: float,
                         vf_u: float, vf_w: float, vf_dot_u: float, vf_dot_w: float, u: float,
                         w: float, d_hat_u: float, d_hat_w: float,
                         dt: float) -> Tuple[float, float, float, float]:
    """
    Return the inverse-dynamics command and the one-step estimate after a sample.

    ``tau = Th (v_c' + K e1 - phi(v) - d_hat)`` with ``d_hat' = -G e1`` (forward Euler);
    with G = 0 (the non-adaptive baseline, whose estimate stays 0) it is Martins' law.

    :param k_u: error gain K [1/s] (k_w: angular)
    :param gamma_u: estimator gain G (gamma_w: angular)
    :param vf_u: filtered v_c (vf_w), vf_dot_u, vf_dot_w: its derivative
    :param u: measured velocity [m/s] (w [rad/s])
    :param d_hat_u: the estimate before the sample (d_hat_w)
    :param dt: sample period [s]
    :returns: (u_ref, w_ref, d_hat_u, d_hat_w)
    """
    drift_u, drift_w = drift(th1, th2, th3, th4, th5, th6, u, w)
    e1u, e1w = vf_u - u, vf_w - w
    tau_u = th1 * (vf_dot_u + k_u * e1u - drift_u - d_hat_u)
    tau_w = th2 * (vf_dot_w + k_w * e1w - drift_w - d_hat_w)
    return tau_u, tau_w, d_hat_u - dt * gamma_u * e1u, d_hat_w - dt * gamma_w * e1w


class Backstepping(VelocityController):
    """
    Backstepping velocity controller with force estimator (the paper's proposal).

    :param dynamics: model parameters the controller believes
    :param gains: uses ``k1``, ``k2``, ``gamma`` and ``filter_frequency``
    """

    mode = 'backstepping'

    def __init__(self, dynamics: DynamicParameters, gains: DynamicGains = DynamicGains()) -> None:
        super().__init__(dynamics, gains)
        self.e1 = (0.0, 0.0)
        self.e2 = (0.0, 0.0)

    def derivatives(self, vf: Vector2, vf_dot: Vector2, vf_ddot: Vector2, v: Vector2,
                    tau: Vector2, d_hat: Vector2) -> Tuple[Vector2, Vector2, Vector2, Vector2]:
        """
        Evaluate the continuous-time law.

        :param vf: v_c [m/s, rad/s]
        :param vf_dot: v_c'
        :param vf_ddot: v_c''
        :param v: measured velocity
        :param tau: current command state
        :param d_hat: current estimate [m/s^2, rad/s^2]
        :returns: (tau', d_hat', e1, e2)
        """
        p = self.dynamics
        k1, k2, gamma = self.gains.k1, self.gains.k2, self.gains.gamma
        tau_u, tau_w, dd_u, dd_w, e1u, e1w, e2u, e2w = backstepping_law(
            p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6, k1[0], k1[1], k2[0],
            k2[1], gamma[0], gamma[1], vf[0], vf[1], vf_dot[0], vf_dot[1], vf_ddot[0],
            vf_ddot[1], v[0], v[1], tau[0], tau[1], d_hat[0], d_hat[1])
        return (tau_u, tau_w), (dd_u, dd_w), (e1u, e1w), (e2u, e2w)

    def step(self, v_c: Vector2, v: Vector2, dt: float) -> Vector2:
        """Advance tau and d_hat by one forward-Euler sample and return the new tau."""
        self._start_filter(v)
        vf, vf_dot, vf_ddot = self.filter.update(v_c, dt)
        tau_dot, d_dot, self.e1, self.e2 = self.derivatives(
            vf, vf_dot, vf_ddot, v, self.tau, self.d_hat)
        self.tau = euler(self.tau, tau_dot, dt)
        self.d_hat = euler(self.d_hat, d_dot, dt)
        return self.tau

    def lyapunov(self, d_true: Vector2) -> float:
        """
        Return V = |e1|^2/2 + |e2|^2/2 + d_tilde^T G^-1 d_tilde / 2 at the last step.

        :param d_true: the true disturbance acceleration
        :returns: V (the estimator term is left out on a channel with G = 0)
        """
        value = 0.5 * sum(x * x for x in self.e1) + 0.5 * sum(x * x for x in self.e2)
        for i in range(2):
            if self.gains.gamma[i] > 0.0:
                value += 0.5 * (d_true[i] - self.d_hat[i]) ** 2 / self.gains.gamma[i]
        return value


@kernel
def euler(value: Vector2, rate: Vector2, dt: float) -> Vector2:
    """
    Return a pair advanced by one forward-Euler step.

    :param value: the pair
    :param rate: its derivative
    :param dt: step [s]
    :returns: ``value + dt rate``
    """
    return value[0] + dt * rate[0], value[1] + dt * rate[1]


@kernel
def backstepping_law(th1: float, th2: float, th3: float, th4: float, th5: float, th6: float,
                     k1_u: float, k1_w: float, k2_u: float, k2_w: float, gamma_u: float,
                     gamma_w: float, vf_u: float, vf_w: float, vf_dot_u: float,
                     vf_dot_w: float, vf_ddot_u: float, vf_ddot_w: float, u: float, w: float,
                     tau_u: float, tau_w: float, d_hat_u: float,
                     d_hat_w: float) -> Tuple[float, ...]:
    """
    Evaluate the continuous-time backstepping law from plain floats.

    :param k1_u: K1 [1/s] (k1_w: angular; k2_u, k2_w: K2; gamma_u, gamma_w: G)
    :param vf_u: v_c (vf_w), its derivative (vf_dot_u, vf_dot_w) and second derivative
    :param u: measured velocity [m/s] (w [rad/s])
    :param tau_u: the command state (tau_w)
    :param d_hat_u: the estimate [m/s^2] (d_hat_w [rad/s^2])
    :returns: (tau_u', tau_w', d_hat_u', d_hat_w', e1_u, e1_w, e2_u, e2_w)
    """
    drift_u, drift_w = drift(th1, th2, th3, th4, th5, th6, u, w)
    j11, j12, j21, j22 = drift_jacobian(th1, th2, th3, th4, th5, th6, u, w)
    e1u, e1w = vf_u - u, vf_w - w
    a_u = drift_u + tau_u / th1 + d_hat_u
    a_w = drift_w + tau_w / th2 + d_hat_w
    e2u = vf_dot_u + k1_u * e1u - a_u
    e2w = vf_dot_w + k1_w * e1w - a_w
    # (K1 + J)^T e2
    m_u = (k1_u + j11) * e2u + j21 * e2w
    m_w = j12 * e2u + (k1_w + j22) * e2w
    dd_u = -gamma_u * (e1u + m_u)
    dd_w = -gamma_w * (e1w + m_w)
    ja_u = j11 * a_u + j12 * a_w
    ja_w = j21 * a_u + j22 * a_w
    tau_dot_u = th1 * (vf_ddot_u + k1_u * (e2u - k1_u * e1u) - ja_u - dd_u + e1u + k2_u * e2u)
    tau_dot_w = th2 * (vf_ddot_w + k1_w * (e2w - k1_w * e1w) - ja_w - dd_w + e1w + k2_w * e2w)
    return tau_dot_u, tau_dot_w, dd_u, dd_w, e1u, e1w, e2u, e2w


def make_controller(mode: str, dynamics: DynamicParameters,
                    gains: DynamicGains = DynamicGains()) -> VelocityController:
    """
    Build the velocity-loop controller of a mode.

    :param mode: one of :data:`MODES`
    :param dynamics: model parameters the controller believes
    :param gains: the gains
    :returns: the controller
    :raises ValueError: unknown mode
    """
    builders: Dict[str, type] = {
        'backstepping': lambda: Backstepping(dynamics, gains),
        'inverse_dynamics': lambda: InverseDynamics(dynamics, gains, adaptive=False),
        'adaptive_inverse_dynamics': lambda: InverseDynamics(dynamics, gains, adaptive=True),
        'kinematic': lambda: KinematicOnly(dynamics, gains),
    }
    if mode not in builders:
        raise ValueError('mode must be one of {} (got {!r})'.format(', '.join(MODES), mode))
    return builders[mode]()
