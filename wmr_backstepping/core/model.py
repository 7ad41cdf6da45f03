"""
Dynamic model of a differential-drive robot (De La Cruz & Carelli 2006).

The inputs are the velocity commands ``u_ref`` [m/s] and ``w_ref`` [rad/s] sent to the
robot's own wheel-speed loops (what ``cmd_vel`` carries); the state is the pose of the
wheel-axle centre and the body velocities::

    x'   = u cos(psi)                 (axle centre; the point h = p + a [cos, sin])
    y'   = u sin(psi)
    psi' = w
    u'   =  (th3/th1) w^2 - (th4/th1) u + u_ref/th1 + d_u
    w'   = -(th5/th2) u w - (th6/th2) w + w_ref/th2 + d_w

``d_u = F/m`` and ``d_w = T/Iz`` are the accelerations caused by an external force ``F``
[N] along the heading and a yaw torque ``T`` [N m].
"""

from dataclasses import dataclass, fields
import math
from typing import Callable, Dict, Optional, Tuple

Vector2 = Tuple[float, float]


def require_finite(name: str, value: float) -> float:
    """
    Refuse a non-finite number.

    :param name: field name for the message
    :param value: the value
    :returns: the value as float
    :raises ValueError: when not a finite number
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError('{} must be a finite number (got {!r})'.format(name, value)) from None
    if not math.isfinite(number):
        raise ValueError('{} must be a finite number (got {!r})'.format(name, value))
    return number


def require_positive(name: str, value: float, unit: str = '') -> float:
    """
    Refuse a value that is not a finite number > 0.

    :param name: field name for the message
    :param value: the value
    :param unit: unit for the message
    :returns: the value as float
    :raises ValueError: when not finite or not > 0
    """
    number = require_finite(name, value)
    if number <= 0.0:
        suffix = ' ' + unit if unit else ''
        raise ValueError('{} must be > 0{} (got {!r})'.format(name, suffix, value))
    return number


@dataclass(frozen=True)
class DynamicParameters:
    """
    Identified parameters th1..th6 of the model (units as in Martins et al. 2008).

    th1 [s], th2 [s], th4 and th6 [1] must be > 0 (they are the inertia and damping of
    the velocity loops); th3 [s m/rad^2] and th5 [s/m] may have either sign.
    """

    theta1: float
    theta2: float
    theta3: float
    theta4: float
    theta5: float
    theta6: float

    def __post_init__(self) -> None:
        """Validate every field."""
        for field in fields(self):
            value = getattr(self, field.name)
            if field.name in ('theta1', 'theta2', 'theta4', 'theta6'):
                require_positive(field.name, value)
            else:
                require_finite(field.name, value)
            object.__setattr__(self, field.name, float(value))

    @classmethod
    def from_sequence(cls, values) -> 'DynamicParameters':
        """
        Build from six numbers.

        :param values: th1..th6
        :returns: the parameters
        :raises ValueError: not six finite numbers, or out of range
        """
        values = list(values)
        if len(values) != 6:
            raise ValueError('theta must have 6 elements th1..th6 (got {})'.format(len(values)))
        return cls(*values)

    def as_tuple(self) -> Tuple[float, ...]:
        """Return (th1, ..., th6)."""
        return (self.theta1, self.theta2, self.theta3, self.theta4, self.theta5, self.theta6)


#: Identified parameter sets (Martins' published model package).
PRESETS: Dict[str, DynamicParameters] = {
    'pioneer3dx_laser': DynamicParameters(0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768),
    'pioneer3dx': DynamicParameters(0.5338, 0.2168, -0.0134, 0.9560, -0.0843, 1.0590),
    'khepera3': DynamicParameters(0.0228, 0.0568, -0.0001, 1.0030, 0.0732, 0.9981),
}


def preset(name: str) -> DynamicParameters:
    """
    Return a named parameter set.

    :param name: one of :data:`PRESETS`
    :returns: the parameters
    :raises ValueError: unknown name
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError('robot preset must be one of {} (got {!r})'.format(
            ', '.join(sorted(PRESETS)), name)) from None


@dataclass(frozen=True)
class RobotParameters:
    """
    Everything the plant needs: the dynamics and the physical mass and inertia.

    :param dynamics: th1..th6
    :param mass: robot mass [kg], converts a force into ``d_u``
    :param inertia: yaw moment of inertia Iz [kg m^2], converts a torque into ``d_w``
    """

    dynamics: DynamicParameters
    mass: float = 1.5
    inertia: float = 0.03

    def __post_init__(self) -> None:
        """Validate mass and inertia."""
        object.__setattr__(self, 'mass', require_positive('mass', self.mass, 'kg'))
        object.__setattr__(self, 'inertia', require_positive('inertia', self.inertia, 'kg m^2'))

    def force_to_acceleration(self, force: float, torque: float) -> Vector2:
        """
        Convert a physical disturbance into model accelerations.

        :param force: force along the heading [N]
        :param torque: yaw torque [N m]
        :returns: (d_u [m/s^2], d_w [rad/s^2])
        """
        return force / self.mass, torque / self.inertia

    def acceleration_to_force(self, d_u: float, d_w: float) -> Vector2:
        """
        Convert model accelerations into a physical force and torque.

        :param d_u: linear disturbance acceleration [m/s^2]
        :param d_w: angular disturbance acceleration [rad/s^2]
        :returns: (force [N], torque [N m])
        """
        return d_u * self.mass, d_w * self.inertia


def phi(p: DynamicParameters, u: float, w: float) -> Vector2:
    """
    Return the drift term of the velocity dynamics.

    :param p: model parameters
    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :returns: (phi_u [m/s^2], phi_w [rad/s^2])
    """
    return ((p.theta3 * w * w - p.theta4 * u) / p.theta1,
            (-p.theta5 * u * w - p.theta6 * w) / p.theta2)


def phi_jacobian(p: DynamicParameters, u: float, w: float) -> Tuple[Vector2, Vector2]:
    """
    Return J(v) = d phi / d v as rows.

    :param p: model parameters
    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :returns: ((J11, J12), (J21, J22))
    """
    return ((-p.theta4 / p.theta1, 2.0 * p.theta3 * w / p.theta1),
            (-p.theta5 * w / p.theta2, -(p.theta5 * u + p.theta6) / p.theta2))


@dataclass(frozen=True)
class RobotState:
    """
    Pose of the axle centre in the odom frame and body velocities.

    :param x: position [m]
    :param y: position [m]
    :param yaw: heading psi [rad]
    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    """

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    u: float = 0.0
    w: float = 0.0

    def point_ahead(self, a: float) -> Vector2:
        """
        Return the point h at distance ``a`` ahead of the axle centre.

        :param a: offset [m]
        :returns: (x, y) [m]
        """
        return self.x + a * math.cos(self.yaw), self.y + a * math.sin(self.yaw)


#: Disturbance as a function of time [s] and state: (force [N], torque [N m]).
DisturbanceFunction = Callable[[float, RobotState], Vector2]


def derivative(robot: RobotParameters, state: RobotState, command: Vector2,
               force_torque: Vector2) -> Tuple[float, float, float, float, float]:
    """
    Return the time derivative of the state.

    :param robot: robot parameters
    :param state: current state
    :param command: (u_ref [m/s], w_ref [rad/s])
    :param force_torque: external (force [N], torque [N m])
    :returns: (x', y', yaw', u', w')
    """
    p = robot.dynamics
    drift_u, drift_w = phi(p, state.u, state.w)
    d_u, d_w = robot.force_to_acceleration(*force_torque)
    return (state.u * math.cos(state.yaw), state.u * math.sin(state.yaw), state.w,
            drift_u + command[0] / p.theta1 + d_u,
            drift_w + command[1] / p.theta2 + d_w)


def rk4_step(robot: RobotParameters, state: RobotState, command: Vector2, dt: float,
             t: float = 0.0, disturbance: Optional[DisturbanceFunction] = None) -> RobotState:
    """
    Advance the model by ``dt`` with the command held (zero-order hold), classic RK4.

    The same arithmetic as :func:`derivative` at each stage, on plain floats: the plant
    runs this several times per control period on the lock-step path.

    :param robot: robot parameters
    :param state: state at time ``t``
    :param command: (u_ref [m/s], w_ref [rad/s]) held over the step
    :param dt: step [s], > 0
    :param t: time at the start of the step [s], passed to the disturbance
    :param disturbance: external (force, torque) as a function of (t, state), or None
    :returns: state at ``t + dt``
    """
    p = robot.dynamics
    th1, th2, th3, th4, th5, th6 = p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6
    mass, inertia = robot.mass, robot.inertia
    input_u, input_w = command[0] / th1, command[1] / th2
    # A load of time alone needs no state object per stage.
    needs_state = getattr(disturbance, 'depends_on_state', True)

    def f(time: float, x: float, y: float, yaw: float, u: float, w: float) -> Tuple[float, ...]:
        if disturbance is None:
            d_u = d_w = 0.0
        else:
            force, torque = disturbance(
                time, RobotState(x, y, yaw, u, w) if needs_state else state)
            d_u, d_w = force / mass, torque / inertia
        return (u * math.cos(yaw), u * math.sin(yaw), w,
                (th3 * w * w - th4 * u) / th1 + input_u + d_u,
                (-th5 * u * w - th6 * w) / th2 + input_w + d_w)

    x0, y0, yaw0, u0, w0 = state.x, state.y, state.yaw, state.u, state.w
    half = 0.5 * dt
    k1 = f(t, x0, y0, yaw0, u0, w0)
    k2 = f(t + half, x0 + half * k1[0], y0 + half * k1[1], yaw0 + half * k1[2],
           u0 + half * k1[3], w0 + half * k1[4])
    k3 = f(t + half, x0 + half * k2[0], y0 + half * k2[1], yaw0 + half * k2[2],
           u0 + half * k2[3], w0 + half * k2[4])
    k4 = f(t + dt, x0 + dt * k3[0], y0 + dt * k3[1], yaw0 + dt * k3[2], u0 + dt * k3[3],
           w0 + dt * k3[4])
    slope = [(a + 2.0 * b + 2.0 * c + d) / 6.0 for a, b, c, d in zip(k1, k2, k3, k4)]
    return RobotState(x0 + dt * slope[0], y0 + dt * slope[1], yaw0 + dt * slope[2],
                      u0 + dt * slope[3], w0 + dt * slope[4])
