"""
Physical disturbance models: a force along the heading [N] and a yaw torque [N m].

Each model is a callable ``(t, state) -> (force, torque)`` usable by
:func:`wmr_backstepping.core.model.rk4_step`; the plant converts them into the model's
accelerations with the robot's mass and inertia.
"""

from dataclasses import dataclass
import math
from typing import Any, Dict, Sequence, Tuple

from wmr_backstepping.core.model import require_finite, require_positive, RobotState

Vector2 = Tuple[float, float]


class Disturbance:
    """Base class: no disturbance at all."""

    #: Whether the load depends on the robot's state (else only on time).
    depends_on_state = False

    def __call__(self, t: float, state: RobotState) -> Vector2:
        """
        Return the load at a time and state.

        :param t: time [s]
        :param state: robot state
        :returns: (force [N], torque [N m])
        """
        return 0.0, 0.0

    @property
    def onset(self) -> float:
        """Time the disturbance starts [s] (inf when there is none)."""
        return math.inf


@dataclass(frozen=True)
class StepDisturbance(Disturbance):
    """
    A constant force and torque from ``start_time`` on (the paper's experiment).

    :param start_time: onset [s]
    :param force: force along the heading [N]
    :param torque: yaw torque [N m]
    """

    start_time: float = 50.0
    force: float = -0.5
    torque: float = 0.02

    def __post_init__(self) -> None:
        """Validate the fields."""
        for name in ('start_time', 'force', 'torque'):
            require_finite(name, getattr(self, name))

    def __call__(self, t: float, state: RobotState) -> Vector2:
        """Return (force, torque) at time ``t``."""
        if t < self.start_time:
            return 0.0, 0.0
        return self.force, self.torque

    @property
    def onset(self) -> float:
        """Time the disturbance starts [s]."""
        return self.start_time


@dataclass(frozen=True)
class RampDisturbance(Disturbance):
    """
    A load rising linearly from zero at ``start_time`` to its final value over ``rise_time``.

    :param start_time: onset [s]
    :param rise_time: duration of the ramp [s], > 0
    :param force: final force [N]
    :param torque: final torque [N m]
    """

    start_time: float = 50.0
    rise_time: float = 5.0
    force: float = -0.5
    torque: float = 0.02

    def __post_init__(self) -> None:
        """Validate the fields."""
        for name in ('start_time', 'force', 'torque'):
            require_finite(name, getattr(self, name))
        require_positive('rise_time', self.rise_time, 's')

    def __call__(self, t: float, state: RobotState) -> Vector2:
        """Return (force, torque) at time ``t``."""
        ratio = min(max((t - self.start_time) / self.rise_time, 0.0), 1.0)
        return ratio * self.force, ratio * self.torque

    @property
    def onset(self) -> float:
        """Time the disturbance starts [s]."""
        return self.start_time


@dataclass(frozen=True)
class SinusoidDisturbance(Disturbance):
    """
    A sinusoidal load from ``start_time`` on: offset + amplitude sin(2 pi f (t - t0)).

    :param start_time: onset [s]
    :param frequency: frequency [Hz], > 0
    :param force: force amplitude [N]
    :param torque: torque amplitude [N m]
    :param force_offset: constant part of the force [N]
    :param torque_offset: constant part of the torque [N m]
    """

    start_time: float = 50.0
    frequency: float = 0.1
    force: float = -0.5
    torque: float = 0.02
    force_offset: float = 0.0
    torque_offset: float = 0.0

    def __post_init__(self) -> None:
        """Validate the fields."""
        for name in ('start_time', 'force', 'torque', 'force_offset', 'torque_offset'):
            require_finite(name, getattr(self, name))
        require_positive('frequency', self.frequency, 'Hz')

    def __call__(self, t: float, state: RobotState) -> Vector2:
        """Return (force, torque) at time ``t``."""
        if t < self.start_time:
            return 0.0, 0.0
        s = math.sin(2.0 * math.pi * self.frequency * (t - self.start_time))
        return self.force_offset + self.force * s, self.torque_offset + self.torque * s

    @property
    def onset(self) -> float:
        """Time the disturbance starts [s]."""
        return self.start_time


@dataclass(frozen=True)
class WindDrag(Disturbance):
    """
    Aerodynamic drag of a steady wind: F = 1/2 rho Cd A |v_rel| v_rel, along the heading.

    ``v_rel`` is the wind velocity relative to the robot; the torque is the drag's lateral
    component times ``lever_arm`` (the centre of pressure ahead of the axle).

    :param start_time: onset [s]
    :param wind_speed: wind speed [m/s], >= 0
    :param wind_direction: direction the wind blows towards, in the odom frame [rad]
    :param air_density: rho [kg/m^3] (the paper's 1.225)
    :param drag_coefficient: Cd [1], > 0
    :param area: frontal area [m^2], > 0
    :param lever_arm: centre of pressure ahead of the axle [m]
    """

    depends_on_state = True  # the relative air speed depends on the robot's velocity

    start_time: float = 50.0
    wind_speed: float = 5.0
    wind_direction: float = math.pi
    air_density: float = 1.225
    drag_coefficient: float = 1.05
    area: float = 0.04
    lever_arm: float = 0.0

    def __post_init__(self) -> None:
        """Validate the fields."""
        for name in ('start_time', 'wind_direction', 'lever_arm'):
            require_finite(name, getattr(self, name))
        if require_finite('wind_speed', self.wind_speed) < 0.0:
            raise ValueError('wind_speed must be >= 0 m/s (got {!r})'.format(self.wind_speed))
        require_positive('air_density', self.air_density, 'kg/m^3')
        require_positive('drag_coefficient', self.drag_coefficient)
        require_positive('area', self.area, 'm^2')

    def __call__(self, t: float, state: RobotState) -> Vector2:
        """Return (force, torque) for the robot's current velocity."""
        if t < self.start_time:
            return 0.0, 0.0
        c, s = math.cos(state.yaw), math.sin(state.yaw)
        rel_x = self.wind_speed * math.cos(self.wind_direction) - state.u * c
        rel_y = self.wind_speed * math.sin(self.wind_direction) - state.u * s
        gain = 0.5 * self.air_density * self.drag_coefficient * self.area * \
            math.hypot(rel_x, rel_y)
        along = gain * (rel_x * c + rel_y * s)
        lateral = gain * (-rel_x * s + rel_y * c)
        return along, lateral * self.lever_arm

    @property
    def onset(self) -> float:
        """Time the disturbance starts [s]."""
        return self.start_time


#: Disturbance kinds and their classes, for parameter files.
class PushedLoad(Disturbance):
    """
    The configured disturbance plus a push set at run time (the ``push`` topic).

    The plant reads its load at every integration substep, so a push set between two
    control periods (``sim_plant``'s ``push`` callback) acts from the next integration step
    on, and the measured load includes it.

    :param base: the configured disturbance
    """

    def __init__(self, base: Disturbance) -> None:
        self.base = base
        self.push = (0.0, 0.0)  # (force along the heading [N], yaw torque [N m])

    @property
    def depends_on_state(self) -> bool:
        """Return whether the configured load depends on the state (the push does not)."""
        return self.base.depends_on_state

    @property
    def onset(self) -> float:
        """Return the configured disturbance's onset [s]."""
        return self.base.onset

    def __call__(self, t: float, state: RobotState):
        """Return (force, torque): the configured load plus the push."""
        force, torque = self.base(t, state)
        return force + self.push[0], torque + self.push[1]


KINDS: Dict[str, type] = {
    'none': Disturbance,
    'step': StepDisturbance,
    'ramp': RampDisturbance,
    'sinusoid': SinusoidDisturbance,
    'wind': WindDrag,
}


def make_disturbance(kind: str, **params: Any) -> Disturbance:
    """
    Build a disturbance model by name.

    :param kind: one of :data:`KINDS`
    :param params: the model's fields
    :returns: the model
    :raises ValueError: unknown kind or field, or a bad value
    """
    if kind not in KINDS:
        raise ValueError('disturbance must be one of {} (got {!r})'.format(
            ', '.join(KINDS), kind))
    cls = KINDS[kind]
    if cls is Disturbance:
        return Disturbance()
    allowed = set(cls.__dataclass_fields__)
    unknown = sorted(set(params) - allowed)
    if unknown:
        raise ValueError('unknown {} disturbance field(s): {}'.format(kind, ', '.join(unknown)))
    return cls(**params)


def fields_of(kind: str) -> Sequence[str]:
    """
    List the fields a disturbance kind takes.

    :param kind: one of :data:`KINDS`
    :returns: field names
    """
    cls = KINDS[kind]
    return tuple(getattr(cls, '__dataclass_fields__', {}))
