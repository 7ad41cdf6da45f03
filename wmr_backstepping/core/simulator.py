"""
Pure-Python closed-loop simulation of the whole chain, with the timing of the ROS graph.

At each control instant ``t_k`` the plant's state is measured (what ``odom`` carries), the
kinematic controller turns the reference at ``t_k`` into ``v_c``, the velocity controller
turns ``v_c`` and the measured velocity into the command, and the plant integrates the
model with RK4 at ``plant_step`` or finer, holding that command until ``t_{k+1}``. This is
exactly what the nodes do in lock-step, so the two agree.
"""

from dataclasses import dataclass, field
import math
from typing import Dict, List, Optional

import numpy as np

from wmr_backstepping.core.disturbance import Disturbance
from wmr_backstepping.core.dynamic import DynamicGains, make_controller
from wmr_backstepping.core.kinematic import KinematicController, KinematicGains
from wmr_backstepping.core.model import require_positive, rk4_step, RobotParameters, RobotState
from wmr_backstepping.core.stability import check_gain_rate
from wmr_backstepping.core.trajectory import Trajectory


@dataclass
class Scenario:
    """
    A closed-loop experiment.

    :param robot: the plant (true parameters, mass, inertia)
    :param trajectory: the reference h_d(t)
    :param kinematic: gains of the position loop
    :param dynamic: gains of the velocity loop
    :param mode: velocity-loop controller mode
    :param initial_state: plant state at t = 0 (axle centre pose, velocities)
    :param disturbance: external load as a function of time and state
    :param duration: end of the run [s]
    :param control_period: controller sample period [s]
    :param plant_step: largest RK4 step of the plant [s]
    :param controller_robot: model the controller believes (the plant's when None)
    :param trajectory_start: time at which the reference starts [s]
    """

    robot: RobotParameters
    trajectory: Trajectory
    kinematic: KinematicGains = field(default_factory=KinematicGains)
    dynamic: DynamicGains = field(default_factory=DynamicGains)
    mode: str = 'backstepping'
    initial_state: RobotState = field(default_factory=RobotState)
    disturbance: Disturbance = field(default_factory=Disturbance)
    duration: float = 100.0
    control_period: float = 0.005
    plant_step: float = 0.001
    controller_robot: Optional[RobotParameters] = None
    trajectory_start: float = 0.0

    def __post_init__(self) -> None:
        """Validate the timing."""
        require_positive('duration', self.duration, 's')
        require_positive('control_period', self.control_period, 's')
        require_positive('plant_step', self.plant_step, 's')


#: Names of the recorded signals, one array each in :class:`SimulationResult`.
SIGNALS = ('t', 'x', 'y', 'yaw', 'u', 'w', 'hx', 'hy', 'hdx', 'hdy', 'u_c', 'w_c',
           'u_ref', 'w_ref', 'force_hat', 'torque_hat', 'force', 'torque', 'lyapunov')


@dataclass
class SimulationResult:
    """
    Signals sampled at each control instant, as numpy arrays named by :data:`SIGNALS`.

    :param signals: name -> array
    :param disturbance_onset: time the disturbance starts [s] (inf when none)
    """

    signals: Dict[str, np.ndarray]
    disturbance_onset: float

    def __getitem__(self, name: str) -> np.ndarray:
        """Return one signal."""
        return self.signals[name]

    @property
    def distance_error(self) -> np.ndarray:
        """Return |h_d - h| at each sample [m]."""
        return np.hypot(self.signals['hdx'] - self.signals['hx'],
                        self.signals['hdy'] - self.signals['hy'])


def simulate(scenario: Scenario, check_stability: bool = True) -> SimulationResult:
    """
    Run a scenario.

    :param scenario: the experiment
    :param check_stability: refuse a gain/period pair whose sampled loop diverges
    :returns: the recorded signals
    :raises ValueError: the gain/period check refuses the scenario
    """
    believed = scenario.controller_robot or scenario.robot
    if check_stability:
        check_gain_rate(scenario.mode, believed.dynamics, scenario.dynamic,
                        scenario.control_period)
    kinematic = KinematicController(scenario.kinematic)
    controller = make_controller(scenario.mode, believed.dynamics, scenario.dynamic)
    dt = scenario.control_period
    substeps = max(1, int(math.ceil(dt / scenario.plant_step - 1e-9)))
    h = dt / substeps
    steps = int(round(scenario.duration / dt))
    state = scenario.initial_state
    a = scenario.kinematic.a
    rows: List[tuple] = []
    for k in range(steps + 1):
        t = k * dt
        ref = scenario.trajectory.sample(t - scenario.trajectory_start)
        u_c, w_c = kinematic.compute(state.x, state.y, state.yaw, ref.position, ref.velocity)
        command = controller.step((u_c, w_c), (state.u, state.w), dt)
        force, torque = scenario.disturbance(t, state)
        d_true = scenario.robot.force_to_acceleration(force, torque)
        lyapunov = controller.lyapunov(d_true) if hasattr(controller, 'lyapunov') else 0.0
        f_hat, t_hat = controller.force_estimate(believed)
        hx, hy = state.point_ahead(a)
        rows.append((t, state.x, state.y, state.yaw, state.u, state.w, hx, hy,
                     ref.position[0], ref.position[1], u_c, w_c, command[0], command[1],
                     f_hat, t_hat, force, torque, lyapunov))
        if k == steps:
            break
        for i in range(substeps):
            state = rk4_step(scenario.robot, state, command, h, t + i * h,
                             scenario.disturbance)
    table = np.array(rows)
    signals = {name: table[:, i] for i, name in enumerate(SIGNALS)}
    return SimulationResult(signals, scenario.disturbance.onset)
