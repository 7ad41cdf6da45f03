"""
Kinematic position controller of the point h ahead of the axle (docs/derivation.md section 2).

::

    h      = p + a [cos psi, sin psi]
    e      = h_d - h
    [u_c]  = [ cos psi        sin psi     ] [ xd' + lx tanh(kx/lx e_x) ]
    [w_c]    [ -sin(psi)/a    cos(psi)/a  ] [ yd' + ly tanh(ky/ly e_y) ]

With v = v_c the error obeys e' = -L tanh(K L^-1 e), so e -> 0. The paper's eq. (2) is
the case a = 1, kx = ky = 1 and no saturation (``lx, ly -> inf``; use ``lx = ly = 0``).
"""

from dataclasses import dataclass
import math
from typing import Tuple

from wmr_backstepping.core.kernel import kernel
from wmr_backstepping.core.model import require_finite, require_positive

Vector2 = Tuple[float, float]


@dataclass(frozen=True)
class KinematicGains:
    """
    Gains of the position loop.

    :param a: distance of the controlled point ahead of the axle [m], > 0
    :param kx: error gain along x [1/s], > 0
    :param ky: error gain along y [1/s], > 0
    :param lx: saturation of the x correction [m/s], > 0, or 0 for none (linear law)
    :param ly: saturation of the y correction [m/s], > 0, or 0 for none (linear law)
    """

    a: float = 0.2
    kx: float = 1.0
    ky: float = 1.0
    lx: float = 0.4
    ly: float = 0.4

    def __post_init__(self) -> None:
        """Validate the fields."""
        require_positive('a', self.a, 'm')
        require_positive('kx', self.kx, '1/s')
        require_positive('ky', self.ky, '1/s')
        for name in ('lx', 'ly'):
            if require_finite(name, getattr(self, name)) < 0.0:
                raise ValueError('{} must be >= 0 m/s, 0 = no saturation (got {!r})'.format(
                    name, getattr(self, name)))


@kernel
def correction(gain: float, limit: float, error: float) -> float:
    """
    Return one axis' correction: ``limit tanh(gain / limit error)``, linear for no limit.

    :param gain: error gain [1/s]
    :param limit: saturation [m/s]; 0 = none
    :param error: position error [m]
    :returns: [m/s]
    """
    if limit == 0.0:
        return gain * error
    return limit * math.tanh(gain / limit * error)


@kernel
def position_error(a: float, x: float, y: float, yaw: float, desired_x: float,
                   desired_y: float) -> Vector2:
    """
    Return e = h_d - h from plain floats.

    :param a: offset of h [m]
    :param x: axle-centre x [m]
    :param y: axle-centre y [m]
    :param yaw: heading [rad]
    :param desired_x: h_d, x [m]
    :param desired_y: h_d, y [m]
    :returns: e [m]
    """
    return desired_x - x - a * math.cos(yaw), desired_y - y - a * math.sin(yaw)


@kernel
def position_law(a: float, kx: float, ky: float, lx: float, ly: float, x: float, y: float,
                 yaw: float, desired_x: float, desired_y: float, desired_vx: float,
                 desired_vy: float) -> Vector2:
    """
    Return the velocity reference of the point h's law, from plain floats.

    :param a: offset of h [m]; kx, ky [1/s] and lx, ly [m/s] as :class:`KinematicGains`
    :param x: axle-centre x [m]
    :param y: axle-centre y [m]
    :param yaw: heading [rad]
    :param desired_x: h_d, x [m] (desired_y: y)
    :param desired_vx: h_d', x [m/s] (desired_vy: y)
    :returns: (u_c [m/s], w_c [rad/s])
    """
    e_x, e_y = position_error(a, x, y, yaw, desired_x, desired_y)
    rx = desired_vx + correction(kx, lx, e_x)
    ry = desired_vy + correction(ky, ly, e_y)
    c, s = math.cos(yaw), math.sin(yaw)
    return c * rx + s * ry, (-s * rx + c * ry) / a


class KinematicController:
    """
    The position loop: pose and reference -> velocity reference v_c = (u_c, w_c).

    :param gains: the gains
    """

    def __init__(self, gains: KinematicGains = KinematicGains()) -> None:
        self.gains = gains

    def error(self, x: float, y: float, yaw: float, desired: Vector2) -> Vector2:
        """
        Return the position error of the point h.

        :param x: axle-centre x [m]
        :param y: axle-centre y [m]
        :param yaw: heading [rad]
        :param desired: h_d [m]
        :returns: e = h_d - h [m]
        """
        return position_error(self.gains.a, x, y, yaw, desired[0], desired[1])

    def compute(self, x: float, y: float, yaw: float, desired: Vector2,
                desired_velocity: Vector2) -> Tuple[float, float]:
        """
        Return the velocity reference.

        :param x: axle-centre x [m]
        :param y: axle-centre y [m]
        :param yaw: heading [rad]
        :param desired: h_d [m]
        :param desired_velocity: h_d' [m/s]
        :returns: (u_c [m/s], w_c [rad/s])
        """
        g = self.gains
        return position_law(g.a, g.kx, g.ky, g.lx, g.ly, x, y, yaw, desired[0], desired[1],
                            desired_velocity[0], desired_velocity[1])
