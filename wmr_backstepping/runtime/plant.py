"""
The simulated robot: the model with its actuators and sensors, stepped by its caller.

One implementation serves the pure simulator and ``sim_plant``: the model of
:mod:`wmr_backstepping.core.model` integrated with RK4 at ``integration_step`` or finer,
the external load, actuator limits, a command latency, a brake when commands stop, and the
measurement path (encoder quantization through the wheel odometry, velocity noise from a
seeded generator). Time is the plant's own: it starts at 0 and moves by the ``dt`` given to
:meth:`Plant.advance`.
"""

from collections import deque
from dataclasses import dataclass, field
import math
from typing import Any, Deque, List, Optional, Tuple

import numpy as np

from wmr_backstepping.core.disturbance import Disturbance
from wmr_backstepping.core.kernel import kernel
from wmr_backstepping.core.model import rk4_floats, RobotParameters, RobotState
from wmr_backstepping.core.odometry import DiffDriveKinematics, DiffDriveOdometry

Command = Tuple[float, float]

#: Commands that become due within this of an integration instant act from it [s].
_DUE = 1e-12

#: Standard normals of the velocity noise drawn at once.
NORMALS_BLOCK = 512


def clamp(command: Command, max_linear: float, max_angular: float) -> Command:
    """
    Clamp a command to actuator limits.

    :param command: (u_ref [m/s], w_ref [rad/s])
    :param max_linear: limit on u_ref [m/s]; 0 = none
    :param max_angular: limit on w_ref [rad/s]; 0 = none
    :returns: the command the actuators can follow
    """
    return saturate(command[0], max_linear), saturate(command[1], max_angular)


@kernel
def saturate(value: float, limit: float) -> float:
    """
    Return a value within +-limit.

    :param value: the value
    :param limit: > 0; 0 = none
    :returns: the value clamped
    """
    return max(-limit, min(limit, value)) if limit > 0.0 else value


@kernel
def wheel_advance(left: float, right: float, u0: float, w0: float, u1: float, w1: float,
                  h: float, radius: float, half_track: float) -> Tuple[float, float]:
    """
    Advance the wheel angles over a substep, from the mean body velocities over it.

    :param left: left wheel angle [rad] (right: the right one)
    :param u0: body velocities at the substep's start [m/s] (w0 [rad/s]); u1, w1 at its end
    :param h: substep [s]
    :param radius: wheel radius [m]
    :param half_track: half the distance between the wheels [m]
    :returns: (left, right) [rad]
    """
    u = 0.5 * (u0 + u1)
    w = 0.5 * (w0 + w1)
    return left + h * (u - half_track * w) / radius, right + h * (u + half_track * w) / radius


@kernel
def quantize(angle: float, counts_per_rad: float) -> float:
    """
    Return the angle an encoder reports: its whole counts below ``angle``.

    :param angle: the wheel's angle [rad]
    :param counts_per_rad: encoder counts per radian
    :returns: [rad]
    """
    return math.floor(angle * counts_per_rad) / counts_per_rad


def substep_starts(t0: float, dt: float, integration_step: float) -> Tuple[List[float], float]:
    """
    Return how the plant divides a step: no substep longer than ``integration_step``.

    :param t0: the step's start [s]
    :param dt: the step [s]
    :param integration_step: the longest substep [s]
    :returns: (each substep's start [s], their length [s])
    """
    count = max(1, int(math.ceil(dt / integration_step - 1e-9)))
    h = dt / count
    return [t0 + i * h for i in range(count)], h


class CommandQueue:
    """
    Commands in flight to the actuators: each is due ``latency`` after it is taken.

    :param latency: delay between a command's arrival and its action [s]
    """

    def __init__(self, latency: float) -> None:
        self.latency = latency
        self._pending: Deque[Tuple[float, Any]] = deque()  # (due time, command)

    def push(self, now: float, command: Any) -> None:
        """
        Take a command at ``now``.

        :param now: [s]
        :param command: what acts once it is due
        """
        self._pending.append((now + self.latency, command))

    def due(self, t: float) -> List[Any]:
        """
        Return the commands that have become due by ``t``, in order, and forget them.

        :param t: [s] (a command due within :data:`_DUE` after it counts)
        :returns: the commands; the last one acts from ``t``
        """
        due = []
        while self._pending and self._pending[0][0] <= t + _DUE:
            due.append(self._pending.popleft()[1])
        return due


class PlantDiverged(ArithmeticError):
    """The model's state left the finite numbers: the run cannot go on."""


@dataclass(frozen=True)
class PlantConfig:
    """
    What the simulated robot is.

    :param robot: true model parameters, mass and inertia
    :param initial_state: state at t = 0 (axle-centre pose, velocities)
    :param disturbance: external load as a function of time and state
    :param integration_step: largest RK4 step [s]
    :param command_latency: delay between a command's arrival and its action [s]
    :param max_linear: actuator limit on u_ref [m/s]; 0 = none
    :param max_angular: actuator limit on w_ref [rad/s]; 0 = none
    :param cmd_vel_timeout: the last command acts at most this long, then the robot brakes
        (commands zero) [s]
    :param encoder_ticks: encoder pulses per wheel turn of the quantized odometry; 0 = the
        true state is measured
    :param wheel_radius: [m]
    :param wheel_separation: distance between the wheels [m]
    :param velocity_noise: standard deviations of the measured u [m/s] and w [rad/s]
    :param seed: seed of the noise generator
    """

    robot: RobotParameters
    initial_state: RobotState = field(default_factory=RobotState)
    disturbance: Disturbance = field(default_factory=Disturbance)
    integration_step: float = 0.001
    command_latency: float = 0.0
    max_linear: float = 0.0
    max_angular: float = 0.0
    cmd_vel_timeout: float = 0.5
    encoder_ticks: int = 0
    wheel_radius: float = 0.0975
    wheel_separation: float = 0.33
    velocity_noise: Tuple[float, float] = (0.0, 0.0)
    seed: int = 0


@dataclass(frozen=True)
class Measurement:
    """
    What the sensors report at one instant.

    :param time: the instant [s]
    :param state: the measured state (what ``odom`` carries)
    :param wheel_angles: reported wheel angles (left, right) [rad]
    :param wheel_speeds: wheel speeds of the measured body velocities [rad/s]
    :param load: the true external force [N] and torque [N m] (ground truth)
    """

    time: float
    state: RobotState
    wheel_angles: Tuple[float, float]
    wheel_speeds: Tuple[float, float]
    load: Tuple[float, float]


class Plant:
    """
    The simulated robot.

    :param config: what it is
    """

    def __init__(self, config: PlantConfig) -> None:
        self.config = config
        self.state = config.initial_state
        self._time_ns = 0  # plant time in integer nanoseconds: no drift over long runs
        self.kinematics = DiffDriveKinematics(config.wheel_radius, config.wheel_separation,
                                              max(1, config.encoder_ticks), 1)
        self._wheels = [0.0, 0.0]  # true wheel angles [rad]
        self._encoder: Optional[DiffDriveOdometry] = None
        if config.encoder_ticks > 0:
            self._encoder = DiffDriveOdometry(self.kinematics)
            self._encoder.reset_pose(self.state.x, self.state.y, self.state.yaw)
        self._rng = np.random.default_rng(config.seed)
        self._normals: List[float] = []  # standard normals drawn ahead, next one last
        self._pending = CommandQueue(config.command_latency)
        self._command: Command = (0.0, 0.0)
        self._command_since: Optional[float] = None  # when the acting command took effect
        self.braking = False

    @property
    def time(self) -> float:
        """Return the plant's time [s]."""
        return self._time_ns / 1e9

    # -- commands -------------------------------------------------------------------------

    def limit(self, command: Command) -> Command:
        """
        Clamp a command to the actuator limits.

        :param command: (u_ref [m/s], w_ref [rad/s])
        :returns: the command the actuators can follow
        """
        return clamp(command, self.config.max_linear, self.config.max_angular)

    def command(self, command: Command) -> Optional[Command]:
        """
        Take a command now; it acts ``command_latency`` later.

        :param command: (u_ref [m/s], w_ref [rad/s])
        :returns: the command as it will act (clamped), or None when it is refused because
            it is not finite
        """
        if not all(math.isfinite(value) for value in command):
            return None
        limited = self.limit((float(command[0]), float(command[1])))
        self._pending.push(self.time, limited)
        return limited

    def _acting(self, t: float) -> Command:
        """Return the command acting from ``t`` on (taking due commands, braking)."""
        for command in self._pending.due(t):
            self._command = command
            self._command_since = t
        if self._command_since is None:
            return (0.0, 0.0)
        self.braking = t - self._command_since > self.config.cmd_vel_timeout
        return (0.0, 0.0) if self.braking else self._command

    # -- stepping -------------------------------------------------------------------------

    def advance(self, dt: float) -> None:
        """
        Integrate the model over ``dt``.

        :param dt: time step [s], > 0
        :raises PlantDiverged: the state is no longer finite (it stays the last finite one)
        """
        starts, h = substep_starts(self.time, dt, self.config.integration_step)
        r = self.kinematics.wheel_radius
        half_track = 0.5 * self.kinematics.track
        robot, disturbance = self.config.robot, self.config.disturbance
        start = self.state  # also what a load of time alone is given: it ignores the state
        state = (start.x, start.y, start.yaw, start.u, start.w)
        left, right = self._wheels
        try:
            for t in starts:
                try:
                    after = rk4_floats(robot, state, self._acting(t), h, t, disturbance,
                                       start)
                except (OverflowError, ValueError) as exc:  # math.cos(inf): domain error
                    raise PlantDiverged('the model diverged at t = {:.3f} s: {}'.format(
                        t, exc)) from None
                # One test for the five: a nan or an inf anywhere makes the sum so (and
                # so do finite values near 1e308, a divergence too).
                if not math.isfinite(sum(after)):
                    raise PlantDiverged('the model diverged at t = {:.3f} s (state {})'.format(
                        t, RobotState(*after)))
                left, right = wheel_advance(left, right, state[3], state[4], after[3],
                                            after[4], h, r, half_track)
                state = after
        finally:  # after a divergence: the last finite state and the wheels up to it
            self.state = RobotState(*state)
            self._wheels = [left, right]
        self._time_ns += int(round(dt * 1e9))

    def measure(self) -> Measurement:
        """
        Read the sensors at the current time (each call draws new noise).

        :returns: the measurement
        :raises PlantDiverged: the wheel angles left the finite numbers (a diverged run whose
            state is still finite)
        """
        wheels = (self._wheels[0], self._wheels[1])
        per_rad = self.kinematics.counts_per_rad
        if not all(math.isfinite(angle * per_rad) for angle in wheels):
            raise PlantDiverged('the measurement diverged at t = {:.3f} s: wheel angles '
                                '{} rad'.format(self.time, wheels))
        true = self.state
        x, y, yaw, u, w = true.x, true.y, true.yaw, true.u, true.w
        encoder = self._encoder
        if encoder is not None:
            wheels = (quantize(wheels[0], per_rad), quantize(wheels[1], per_rad))
            encoder.update(self.time, wheels[0], wheels[1])
            x, y, yaw, u, w = encoder.x, encoder.y, encoder.yaw, encoder.linear, encoder.angular
        noise = self.config.velocity_noise
        if noise[0] > 0.0 or noise[1] > 0.0:
            u += noise[0] * self._normal()
            w += noise[1] * self._normal()
        measured = true if encoder is None and u == true.u and w == true.w else \
            RobotState(x, y, yaw, u, w)
        return Measurement(self.time, measured, wheels,
                           self.kinematics.body_to_wheels(measured.u, measured.w),
                           self.config.disturbance(self.time, self.state))

    def _normal(self) -> float:
        """
        Return the next standard normal of the plant's generator.

        Drawn in blocks, the very numbers one draw at a time gives (``normal(0, s)`` is
        ``s`` times the standard normal of the same draw), at a fraction of the cost.
        """
        if not self._normals:
            self._normals = self._rng.standard_normal(NORMALS_BLOCK)[::-1].tolist()
        return self._normals.pop()

    def step(self, command: Command, dt: float) -> Measurement:
        """
        Take a command, integrate over ``dt`` and measure.

        :param command: (u_ref [m/s], w_ref [rad/s]); a non-finite one is refused and the
            previous command goes on acting
        :param dt: time step [s], > 0
        :returns: the measurement at the end of the step
        :raises PlantDiverged: the model or the measurement diverged
        """
        self.command(command)
        self.advance(dt)
        return self.measure()
