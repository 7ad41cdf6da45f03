"""
The two control stages as the nodes and the simulator run them, inputs paired by instant.

:class:`PositionStage` (the kinematic controller) answers each odometry instant with the
velocity reference of that instant, from the reference buffer. :class:`VelocityStage` (the
dynamic controller) answers each velocity reference with the command of its instant, from
the odometry of the same stamp, with ``dt`` from successive stamps. In lock-step an input
whose partner has not reached its instant is held until it does (no wall-clock give-up: the
simulated clock stands still while the plant waits); held inputs expire only by the node
clock, after ``input_timeout``.
"""

from dataclasses import dataclass
from typing import Callable, List, Optional, Sequence, Tuple

from wmr_backstepping.core.dynamic import VelocityController
from wmr_backstepping.core.kinematic import KinematicController, KinematicGains
from wmr_backstepping.core.model import RobotParameters, RobotState
from wmr_backstepping.core.trajectory import TrajectorySample
from wmr_backstepping.runtime.pairing import Held, SAME_INSTANT, StampedSeries
from wmr_backstepping.runtime.reference import ReferenceBuffer, ReferencePoint

Vector2 = Tuple[float, float]

#: Odometry instants the velocity stage keeps for pairing.
ODOM_HISTORY = 50

#: Reference instants the position stage keeps.
REFERENCE_HISTORY = 200


@dataclass(frozen=True)
class Answer:
    """
    A stage's output for one instant.

    :param time: the instant answered [s] (the stamp of the output)
    :param command: the output (v_c, or the velocity command), zero when stopped
    :param reason: why the stage stopped (sends zero); empty when it controls
    :param force: the force estimate [N, N m] (velocity stage only)
    """

    time: float
    command: Vector2
    reason: str = ''
    force: Vector2 = (0.0, 0.0)

    @property
    def stopped(self) -> bool:
        """Return whether this is a stop (zero sent for a reason)."""
        return bool(self.reason)


class PositionStage:
    """
    Odometry + reference -> velocity reference, each odometry instant with its reference.

    :param gains: position-loop gains
    :param input_timeout: a reference older than this at an odometry instant, or an
        odometry held longer than this, stops the robot [s]
    :param lock_step: hold an odometry until a reference point of its very instant is
        there (the preview covers every instant between clock values); otherwise answer at
        once with the newest reference carried forward
    """

    def __init__(self, gains: KinematicGains, input_timeout: float, lock_step: bool) -> None:
        self.controller = KinematicController(gains)
        self.input_timeout = input_timeout
        self.lock_step = lock_step
        self.references = ReferenceBuffer(REFERENCE_HISTORY)
        self._held: Held[RobotState] = Held()

    def add_reference(self, points: Sequence[ReferencePoint]) -> List[Answer]:
        """
        Take the points of one reference message.

        :param points: [(instant, sample)]
        :returns: answers to the odometry it releases
        """
        self.references.add(points)
        return [self._answer(t, state) for t, state in self._held.release(
            self.references.has)]

    def add_odom(self, time: float, state: RobotState) -> List[Answer]:
        """
        Take one odometry sample.

        :param time: its stamp [s]
        :param state: the measured state
        :returns: its answer, or nothing while it waits for its reference
        """
        if self.lock_step and not self.references.has(time):
            self._held.hold(time, state)
            return []
        return [self._answer(time, state)]

    def expire(self, now: float) -> List[Answer]:
        """
        Answer the odometry held longer than ``input_timeout``.

        :param now: the node clock [s]
        :returns: their answers (stops when no reference covers them)
        """
        return [self._answer(t, state) for t, state in self._held.expire(
            now, self.input_timeout)]

    def reference_at(self, time: float) -> Tuple[Optional[TrajectorySample], str]:
        """
        Return the reference an odometry instant is answered with, or why there is none.

        :param time: the instant [s]
        :returns: (the reference, ''), or (None, why the stage stops)
        """
        found = self.references.desired(time)
        if found is None:
            return None, 'no reference yet'
        instant, desired = found
        if time - instant > self.input_timeout:
            return None, 'no reference for {:.2f} s'.format(self.input_timeout)
        return desired, ''

    def _answer(self, time: float, state: RobotState) -> Answer:
        desired, reason = self.reference_at(time)
        if desired is None:
            return Answer(time, (0.0, 0.0), reason)
        return Answer(time, self.controller.compute(state.x, state.y, state.yaw,
                                                    desired.position, desired.velocity))


#: Why a stage with command feedback stops: the robot applied none of its recent commands.
NOT_APPLIED = 'the robot applies no cmd_vel (no cmd_vel_applied within input_timeout)'
#: ... or none yet: the usual start, until the robot's first word.
NOT_YET_APPLIED = 'waiting for the robot to apply cmd_vel (cmd_vel_applied)'


class VelocityStage:
    """
    Velocity reference + odometry -> command, each velocity reference with its odometry.

    :param controller: the velocity-loop law
    :param robot: the model the controller believes (for the reported force estimate)
    :param control_period: ``dt`` of a first sample or after a gap [s]
    :param input_timeout: an odometry older than this at a velocity-reference instant, a
        gap longer than this between instants, or a hold longer than this stops or
        restarts the loop [s]
    :param veto: asked before each step; a reason it returns makes the step a stop (the
        node's stale-input watchdog)
    :param command_feedback: step only while the robot says it applies the commands
        (:meth:`applied`, stamped like the odometry): otherwise the answer is a stop, so that
        no state of the law winds up against a robot that does not get its commands (a link
        one way only, a driver not yet listening)
    """

    def __init__(self, controller: VelocityController, robot: RobotParameters,
                 control_period: float, input_timeout: float,
                 veto: Callable[[], Optional[str]] = lambda: None,
                 command_feedback: bool = False) -> None:
        self.controller = controller
        self.robot = robot
        self.control_period = control_period
        self.input_timeout = input_timeout
        self._veto = veto
        self.command_feedback = command_feedback
        self._applied: Optional[float] = None  # stamp of the newest command applied [s]
        self._odoms: StampedSeries[Vector2] = StampedSeries(ODOM_HISTORY)
        self._held: Held[Vector2] = Held()
        self._last: Optional[float] = None
        self._last_answer: Optional[Answer] = None

    def add_odom(self, time: float, velocity: Vector2) -> List[Answer]:
        """
        Take one odometry sample.

        :param time: its stamp [s]
        :param velocity: measured (u [m/s], w [rad/s])
        :returns: the answers to the velocity references it releases
        """
        self._odoms.add(time, velocity)
        return self._steps(self._held.release(self._odoms.reaches))

    def add_velocity_reference(self, time: float, v_c: Vector2) -> List[Answer]:
        """
        Take one velocity reference (stamped with the odometry it answers).

        :param time: its stamp [s]
        :param v_c: (u_c [m/s], w_c [rad/s])
        :returns: its answer, or nothing while it waits for the odometry of its stamp
        """
        if not self._odoms.reaches(time):
            self._held.hold(time, v_c)
            return []
        return self._steps([(time, v_c)])

    def applied(self, time: float) -> None:
        """
        Take the robot's word that it applied the command of a stamp.

        :param time: the command's stamp (that of the odometry it answered) [s]
        """
        if self._applied is None or time > self._applied:
            self._applied = time

    def expire(self, now: float) -> List[Answer]:
        """
        Answer the velocity references held longer than ``input_timeout``.

        :param now: the node clock [s]
        :returns: their answers
        """
        return self._steps(self._held.expire(now, self.input_timeout))

    def stop(self, time: float, reason: str) -> Answer:
        """
        Stop the loop: zero command, and a clean restart when inputs return.

        :param time: stamp of the stop [s]
        :param reason: why
        :returns: the stop
        """
        self._last = None
        self._last_answer = Answer(time, (0.0, 0.0), reason, self.force())
        return self._last_answer

    def force(self) -> Vector2:
        """Return the current force estimate (force [N], torque [N m])."""
        return self.controller.force_estimate(self.robot)

    def _steps(self, inputs: Sequence[Tuple[float, Vector2]]) -> List[Answer]:
        answers = (self._step(time, v_c) for time, v_c in inputs)
        return [answer for answer in answers if answer is not None]

    def _step(self, time: float, v_c: Vector2) -> Optional[Answer]:
        odom = self._odoms.at(time)
        if odom is None or time - odom[0] > self.input_timeout:
            return self.stop(time, 'no odom matching velocity_reference')
        reason = self._veto()
        if reason is not None:  # stamps can still pair after the watchdog stopped the robot
            return self.stop(time, reason)
        if self.command_feedback:
            if self._applied is None:
                return self.stop(time, NOT_YET_APPLIED)
            if time - self._applied > self.input_timeout:
                return self.stop(time, NOT_APPLIED)
        if self._last is None or time - self._last > self.input_timeout:
            dt = self.control_period  # first sample, or restart after a gap
            self.controller.reset(d_hat=self.controller.d_hat)  # the load likely persists
        else:
            dt = time - self._last
            if abs(dt) <= SAME_INSTANT and self._last_answer is not None:
                return self._last_answer  # an instant sent again: the same answer
            if dt <= 0.0:
                return None  # reordered sample
        self._last = time
        command = self.controller.advance(v_c, odom[1], dt, self.control_period)
        self._last_answer = Answer(time, command, '', self.force())
        return self._last_answer
