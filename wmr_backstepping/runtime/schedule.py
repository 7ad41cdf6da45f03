"""
What the reference does over time: the running trajectory and the plans taken at run time.

ROS-free: the trajectory generator (``nodes/trajectory_generator.py``) turns its messages
and services into calls of :class:`PlanSchedule` and publishes what they return. Times are
reference times [s] (the node clock minus ``start_time``), passed in. A new trajectory
starts at the switch instant the caller gives (the farthest instant already sent), from the
running reference's position, velocity and acceleration there (``core/plan.py``), so that
no point already sent changes; a supervision stop of the robot holds the reference where it
is and resumes it from there, later by the time held (``core/plan.ReferenceHold``).
"""

import math
from typing import List, Optional, Sequence, Tuple

from wmr_backstepping.core.plan import (
    check_points, goal_trajectory, plan_trajectory, PlanLimits, PlanRefused, ReferenceHold,
    stop_trajectory, Switched)
from wmr_backstepping.core.trajectory import Trajectory

#: Execution states (``refused: <reason>`` is said besides, and leaves the state as it is).
IDLE, EXECUTING, DONE, STOPPED = 'idle', 'executing', 'done', 'stopped'

#: Path samples: (x, y, yaw) along the path.
Samples = List[tuple]


class PlanSchedule:
    """
    The running reference, the pending waypoints and the execution state.

    :param trajectory: the reference at the start (the scenario's)
    :param limits: what a plan may ask of the robot
    :param path_samples: points of a published path
    :param path_duration: the span of the first published path [s]; 0: the trajectory's
        period, else its duration, else 60 s
    """

    def __init__(self, trajectory: Trajectory, limits: PlanLimits, path_samples: int,
                 path_duration: float = 0.0) -> None:
        self.trajectory = trajectory
        self.limits = limits
        self.path_samples = path_samples
        self.path_duration = path_duration
        self.pending: List[Tuple[float, float]] = []  # clicked waypoints (x, y) [m]
        self.state = IDLE
        self.hold = ReferenceHold()
        self._plan_end: Optional[float] = None  # reference time at which the plan ends [s]
        self._held_plan_end: Optional[float] = None  # the plan's end when the hold began

    def path_span(self) -> float:
        """Return the span of the first published path [s]."""
        if self.path_duration > 0.0:
            return self.path_duration
        period = getattr(self.trajectory, 'period', None)
        if period is not None and math.isfinite(period):
            return period
        total = self.trajectory.duration
        return total if math.isfinite(total) else 60.0

    def first_path(self) -> Samples:
        """Return the path the reference follows from the start."""
        return self.trajectory.path(0.0, self.path_span(), self.path_samples)

    def advance(self, now: float) -> Optional[str]:
        """
        Move the schedule on to reference time ``now``.

        :returns: the new state when it changes (a plan that ended is ``done``), else None
        """
        if isinstance(self.trajectory, Switched) and now >= self.trajectory.at:
            self.trajectory = self.trajectory.after  # no instant before the switch is left
        if self.state == EXECUTING and self._plan_end is not None and now >= self._plan_end:
            self._plan_end = None
            self.state = DONE
            return DONE
        return None

    def _start(self, trajectory: Trajectory, at: float, state: str) -> Samples:
        """Switch to ``trajectory`` at ``at``; return its path from there."""
        self.trajectory = Switched(self.trajectory, trajectory, at)
        end = trajectory.duration
        self._plan_end = end if state == EXECUTING else None
        self.state = state
        span = max(end - at, 0.0) if math.isfinite(end) else self.path_span()
        return trajectory.path(at, at + span, self.path_samples if span > 0 else 1)

    def plan(self, points: Sequence[tuple], at: float,
             times: Optional[Sequence[float]] = None) -> Samples:
        """
        Start a plan through ``points`` from the running reference at ``at``.

        :param points: waypoints (x, y) [m]
        :param at: the switch instant [s]
        :param times: reference time of each waypoint [s], or None
        :returns: the new path
        :raises PlanRefused: the plan asks what the limits refuse; nothing changes
        """
        plan = plan_trajectory(self.trajectory.sample(at), points, self.limits, times)
        return self._start(plan, at, EXECUTING)

    def goal(self, goal: Sequence[float], heading: Optional[float], at: float) -> Samples:
        """
        Start a drive to ``goal`` (heading [rad] there, or None for any) at ``at``.

        :raises PlanRefused: as :meth:`plan`
        """
        plan = goal_trajectory(self.trajectory.sample(at), goal, heading, self.limits)
        return self._start(plan, at, EXECUTING)

    def add_point(self, point: Tuple[float, float]) -> Optional[str]:
        """Append a waypoint to the pending ones; return the reason it is refused, if so."""
        reason = check_points(self.pending + [point], self.limits, minimum=1)
        if reason is None:
            self.pending.append(point)
        return reason

    def execute(self, at: float) -> Samples:
        """
        Start a plan through the pending waypoints, which it takes.

        :raises PlanRefused: there are none, or the plan is refused (they stay pending)
        """
        if not self.pending:
            raise PlanRefused('no pending waypoints')
        samples = self.plan(list(self.pending), at)
        self.pending = []
        return samples

    def clear(self) -> int:
        """Forget the pending waypoints; return how many there were."""
        count = len(self.pending)
        self.pending = []
        return count

    def stop(self, at: float) -> Tuple[Samples, float]:
        """
        Bring the reference to rest from ``at`` within the acceleration limit.

        :returns: (the new path, the reference time at which it is at rest [s])
        """
        stop = stop_trajectory(self.trajectory.sample(at), self.limits.max_acceleration)
        return self._start(stop, at, STOPPED), stop.duration

    def supervised(self, stopped: bool, at: float) -> Optional[str]:
        """
        Hold the reference while the robot is stopped by its supervision; resume it after.

        :param stopped: the robot's supervision stopped it (False: it drives again)
        :param at: the switch instant [s]
        :returns: what happened, for the log, or None when nothing changed
        """
        if stopped:
            if self.hold.holding:
                return None
            self.trajectory = self.hold.hold(self.trajectory, at)
            self._held_plan_end = self._plan_end
            self._plan_end = None
            return 'robot stopped by its supervision: reference held at t = {:.2f} s'.format(at)
        if not self.hold.holding:
            return None
        self.trajectory, shift = self.hold.resume(self.trajectory, at)
        end = self._held_plan_end
        self._plan_end = None if end is None else end + shift
        return 'robot driving again: reference resumed, {:.2f} s later'.format(shift)
