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

from wmr_backstepping.core.kernel import kernel

Vector2 = Tuple[float, float]
#: A state as plain floats: (x [m], y [m], yaw [rad], u [m/s], w [rad/s]).
State5 = Tuple[float, float, float, float, float]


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


@kernel
def drift(th1: float, th2: float, th3: float, th4: float, th5: float, th6: float, u: float,
          w: float) -> Vector2:
    """
    Return the drift term of the velocity dynamics, phi(v), from th1..th6.

    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :returns: (phi_u [m/s^2], phi_w [rad/s^2])
    """
    return (th3 * w * w - th4 * u) / th1, (-th5 * u * w - th6 * w) / th2


def phi(p: DynamicParameters, u: float, w: float) -> Vector2:
    """
    Return the drift term of the velocity dynamics.

    :param p: model parameters
    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :returns: (phi_u [m/s^2], phi_w [rad/s^2])
    """
    return drift(p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6, u, w)


@kernel
def drift_jacobian(th1: float, th2: float, th3: float, th4: float, th5: float, th6: float,
                   u: float, w: float) -> Tuple[float, float, float, float]:
    """
    Return J(v) = d phi / d v from th1..th6, row by row.

    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :returns: (J11, J12, J21, J22)
    """
    return (-th4 / th1, 2.0 * th3 * w / th1, -th5 * w / th2, -(th5 * u + th6) / th2)


def phi_jacobian(p: DynamicParameters, u: float, w: float) -> Tuple[Vector2, Vector2]:
    """
    Return J(v) = d phi / d v as rows.

    :param p: model parameters
    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :returns: ((J11, J12), (J21, J22))
    """
    j11, j12, j21, j22 = drift_jacobian(p.theta1, p.theta2, p.theta3, p.theta4, p.theta5,
                                        p.theta6, u, w)
    return (j11, j12), (j21, j22)


@kernel
def yaw_quaternion(yaw: float) -> Tuple[float, float, float, float]:
    """
    Return the quaternion of a rotation about z.

    :param yaw: [rad]
    :returns: (w, x, y, z)
    """
    return math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)


@kernel
def carried_yaw(yaw: float) -> float:
    """
    Return a yaw as a reader of ``odom`` gets it back: through its quaternion.

    The round trip changes the last bits; the pure simulator passes the controllers what
    the message would, so that its runs and the graph's are the same to the bit.

    :param yaw: [rad]
    :returns: yaw [rad] in (-pi, pi]
    """
    w, x, y, z = yaw_quaternion(yaw)
    return quaternion_yaw(w, x, y, z)


@kernel
def quaternion_yaw(w: float, x: float, y: float, z: float) -> float:
    """
    Return the yaw of a rotation quaternion (about z, as REP-103 has it).

    :param w: scalar part
    :param x: vector part, x
    :param y: vector part, y
    :param z: vector part, z
    :returns: yaw [rad] in (-pi, pi]
    """
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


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
        return point_ahead(self.x, self.y, self.yaw, a)


@kernel
def point_ahead(x: float, y: float, yaw: float, a: float) -> Vector2:
    """
    Return the point h at distance ``a`` ahead of the axle centre at (x, y, yaw).

    :param x: [m]
    :param y: [m]
    :param yaw: heading [rad]
    :param a: offset [m]
    :returns: (x, y) of h [m]
    """
    return x + a * math.cos(yaw), y + a * math.sin(yaw)


#: Disturbance as a function of time [s] and state: (force [N], torque [N m]).
DisturbanceFunction = Callable[[float, RobotState], Vector2]


@kernel
def slope(th1: float, th2: float, th3: float, th4: float, th5: float, th6: float, mass: float,
          inertia: float, yaw: float, u: float, w: float, input_u: float, input_w: float,
          force: float, torque: float) -> State5:
    """
    Return the model's time derivative from plain floats.

    :param mass: [kg]
    :param inertia: [kg m^2]
    :param yaw: heading [rad]
    :param u: linear velocity [m/s]
    :param w: angular velocity [rad/s]
    :param input_u: u_ref / th1 [m/s^2]
    :param input_w: w_ref / th2 [rad/s^2]
    :param force: external force along the heading [N]
    :param torque: external yaw torque [N m]
    :returns: (x', y', yaw', u', w')
    """
    drift_u, drift_w = drift(th1, th2, th3, th4, th5, th6, u, w)
    return (u * math.cos(yaw), u * math.sin(yaw), w, drift_u + input_u + force / mass,
            drift_w + input_w + torque / inertia)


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
    return slope(p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6, robot.mass,
                 robot.inertia, state.yaw, state.u, state.w, command[0] / p.theta1,
                 command[1] / p.theta2, force_torque[0], force_torque[1])


def rk4_step(robot: RobotParameters, state: RobotState, command: Vector2, dt: float,
             t: float = 0.0, disturbance: Optional[DisturbanceFunction] = None) -> RobotState:
    """
    Advance the model by ``dt`` with the command held (zero-order hold), classic RK4.

    :param robot: robot parameters
    :param state: state at time ``t``
    :param command: (u_ref [m/s], w_ref [rad/s]) held over the step
    :param dt: step [s], > 0
    :param t: time at the start of the step [s], passed to the disturbance
    :param disturbance: external (force, torque) as a function of (t, state), or None
    :returns: state at ``t + dt``
    """
    return RobotState(*rk4_floats(robot, (state.x, state.y, state.yaw, state.u, state.w),
                                  command, dt, t, disturbance))


def rk4_floats(robot: RobotParameters, state: State5, command: Vector2, dt: float,
               t: float, disturbance: Optional[DisturbanceFunction],
               time_only_state: Optional[RobotState] = None) -> State5:
    """
    Do what :func:`rk4_step` does, on a state of plain floats (x, y, yaw, u, w).

    :param time_only_state: what a load of time alone (``depends_on_state`` false) is
        given as the state; None: ``state`` as a :class:`RobotState`
    """
    p = robot.dynamics
    th = (p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6)
    body = (robot.mass, robot.inertia)
    half = 0.5 * dt
    x0, y0, yaw0, u0, w0 = state
    if disturbance is None:
        return rk4_loaded(p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6,
                          robot.mass, robot.inertia, x0, y0, yaw0, u0, w0, command[0],
                          command[1], dt, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if not getattr(disturbance, 'depends_on_state', True):
        f1, t1, f2, t2, f3, t3, f4, t4 = stage_loads(
            disturbance, t, dt, time_only_state or RobotState(x0, y0, yaw0, u0, w0))
        return rk4_loaded(p.theta1, p.theta2, p.theta3, p.theta4, p.theta5, p.theta6,
                          robot.mass, robot.inertia, x0, y0, yaw0, u0, w0, command[0],
                          command[1], dt, f1, t1, f2, t2, f3, t3, f4, t4)
    # A load of the state: each stage's load at that stage's state.
    input_u, input_w = command[0] / th[0], command[1] / th[1]
    slopes = []
    stage = state
    for offset, weight in ((0.0, 0.0), (half, half), (half, half), (dt, dt)):
        if slopes:
            k = slopes[-1]
            stage = (x0 + weight * k[0], y0 + weight * k[1], yaw0 + weight * k[2],
                     u0 + weight * k[3], w0 + weight * k[4])
        force, torque = disturbance(t + offset, RobotState(*stage))
        slopes.append(slope(*th, *body, stage[2], stage[3], stage[4], input_u, input_w,
                            force, torque))
    return rk4_combine(state, slopes[0], slopes[1], slopes[2], slopes[3], dt)


def stage_loads(disturbance: DisturbanceFunction, t: float, dt: float,
                state: RobotState) -> Tuple[float, ...]:
    """
    Return a load of time alone at RK4's four stages of a step: start, middle twice, end.

    :param disturbance: the load (its ``depends_on_state`` false: ``state`` is ignored)
    :param t: the step's start [s]
    :param dt: the step [s]
    :param state: what the load is given as the state
    :returns: (f1, t1, f2, t2, f3, t3, f4, t4) [N, N m]
    """
    f1, t1 = disturbance(t, state)
    f2, t2 = disturbance(t + 0.5 * dt, state)
    f4, t4 = disturbance(t + dt, state)
    return f1, t1, f2, t2, f2, t2, f4, t4


@kernel
def rk4_combine(state: State5, k1: State5, k2: State5, k3: State5, k4: State5,
                dt: float) -> State5:
    """
    Return RK4's step from the four stages' slopes.

    :param state: the state at the start (x, y, yaw, u, w)
    :param dt: step [s]
    :returns: the state at the end
    """
    return (state[0] + dt * ((k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]) / 6.0),
            state[1] + dt * ((k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]) / 6.0),
            state[2] + dt * ((k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]) / 6.0),
            state[3] + dt * ((k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]) / 6.0),
            state[4] + dt * ((k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]) / 6.0))


@kernel
def rk4_loaded(th1: float, th2: float, th3: float, th4: float, th5: float, th6: float,
               mass: float, inertia: float, x0: float, y0: float, yaw0: float, u0: float,
               w0: float, u_ref: float, w_ref: float, dt: float, f1: float, t1: float,
               f2: float, t2: float, f3: float, t3: float, f4: float, t4: float) -> State5:
    """
    Return one RK4 step of the model under given loads, from plain floats.

    :param mass: [kg]
    :param inertia: [kg m^2]
    :param u_ref: commanded linear velocity, held [m/s]
    :param w_ref: commanded angular velocity, held [rad/s]
    :param dt: step [s]
    :param f1: force at the start [N] (t1: torque [N m]); f2, t2 and f3, t3 at the two
        middle stages, f4, t4 at the end
    :returns: (x, y, yaw, u, w) at the end
    """
    # The four stages written out (the slope of :func:`slope` at each): with a function per
    # stage the step costs 1.4 to 1.8 times as much in Python, where the plant runs it
    # several times per control period.
    input_u, input_w = u_ref / th1, w_ref / th2
    half = 0.5 * dt
    cos, sin = math.cos(yaw0), math.sin(yaw0)
    kx1, ky1, kp1 = u0 * cos, u0 * sin, w0
    ku1 = (th3 * w0 * w0 - th4 * u0) / th1 + input_u + f1 / mass
    kw1 = (-th5 * u0 * w0 - th6 * w0) / th2 + input_w + t1 / inertia
    yaw, u, w = yaw0 + half * kp1, u0 + half * ku1, w0 + half * kw1
    kx2, ky2, kp2 = u * math.cos(yaw), u * math.sin(yaw), w
    ku2 = (th3 * w * w - th4 * u) / th1 + input_u + f2 / mass
    kw2 = (-th5 * u * w - th6 * w) / th2 + input_w + t2 / inertia
    yaw, u, w = yaw0 + half * kp2, u0 + half * ku2, w0 + half * kw2
    kx3, ky3, kp3 = u * math.cos(yaw), u * math.sin(yaw), w
    ku3 = (th3 * w * w - th4 * u) / th1 + input_u + f3 / mass
    kw3 = (-th5 * u * w - th6 * w) / th2 + input_w + t3 / inertia
    yaw, u, w = yaw0 + dt * kp3, u0 + dt * ku3, w0 + dt * kw3
    kx4, ky4, kp4 = u * math.cos(yaw), u * math.sin(yaw), w
    ku4 = (th3 * w * w - th4 * u) / th1 + input_u + f4 / mass
    kw4 = (-th5 * u * w - th6 * w) / th2 + input_w + t4 / inertia
    return (x0 + dt * ((kx1 + 2.0 * kx2 + 2.0 * kx3 + kx4) / 6.0),
            y0 + dt * ((ky1 + 2.0 * ky2 + 2.0 * ky3 + ky4) / 6.0),
            yaw0 + dt * ((kp1 + 2.0 * kp2 + 2.0 * kp3 + kp4) / 6.0),
            u0 + dt * ((ku1 + 2.0 * ku2 + 2.0 * ku3 + ku4) / 6.0),
            w0 + dt * ((kw1 + 2.0 * kw2 + 2.0 * kw3 + kw4) / 6.0))
