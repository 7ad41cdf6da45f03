"""
Pure-Python closed loop of the whole graph, with the graph's own pieces and timing.

It runs exactly what the nodes run in lock-step: at each control instant the plant
(:class:`~wmr_backstepping.runtime.plant.Plant`) is measured (what ``odom`` carries, noise,
quantization and latency included), the position stage answers it with the reference of its
instant from the reference buffer, fed at each clock value with the trajectory generator's
points (:func:`~wmr_backstepping.runtime.reference.reference_points`), the velocity stage
turns ``v_c`` and the measured velocity into the command, and the plant integrates the
model over one period. Times pass through message stamps as in the graph, so a scenario
file gives the same numbers here and through the ROS graph.
"""

import dataclasses
from dataclasses import dataclass, field
import math
from typing import Dict, List, Tuple

import numpy as np

from wmr_backstepping.core.dynamic import DynamicGains, make_controller
from wmr_backstepping.core.kinematic import KinematicGains
from wmr_backstepping.core.model import carried_yaw, require_positive, RobotParameters
from wmr_backstepping.core.stability import check_gain_rate
from wmr_backstepping.core.trajectory import Trajectory
from wmr_backstepping.messages.fields import stamp_seconds
from wmr_backstepping.runtime.engine import make_plant
from wmr_backstepping.runtime.lockstep import crossed
from wmr_backstepping.runtime.plant import PlantConfig
from wmr_backstepping.runtime.reference import reference_points
from wmr_backstepping.runtime.stages import PositionStage, VelocityStage


@dataclass
class Scenario:
    """
    A closed-loop experiment: what every node of the graph is configured with.

    :param plant: the simulated robot (sim_plant)
    :param trajectory: the reference h_d(t) (trajectory_generator)
    :param controller_robot: the model the velocity loop believes (dynamic_controller)
    :param kinematic: gains of the position loop (kinematic_controller)
    :param dynamic: gains of the velocity loop (dynamic_controller)
    :param mode: velocity-loop controller mode
    :param duration: end of the run [s]
    :param control_period: controller sample period [s]
    :param clock_period: simulated time between ``/clock`` values [s]; 0 = every period
    :param preview_steps: reference points after the first in each reference message
    :param trajectory_start: clock time at which the reference starts [s]
    :param kinematic_timeout: the kinematic controller's ``input_timeout`` [s]
    :param dynamic_timeout: the dynamic controller's ``input_timeout`` [s]
    :param stability_velocity_range: speeds |u| [m/s] and |w| [rad/s] over which the
        gain/rate check evaluates the sampled loop (the dynamic controller's
        ``stability_velocity_range``); the check takes the command latency and the
        measurement path from ``plant`` (:func:`stability_path`)
    :param engine: what simulates it, one of :data:`~.engine.ENGINES` (sim_plant's
        ``engine``): the model itself, or the robot in the physics engine
    :param stability_command_latency: the engine's robot's delay from command to wheels as
        the check assumes it (the dynamic controller's ``stability_command_latency``) [s]
    """

    plant: PlantConfig
    trajectory: Trajectory
    controller_robot: RobotParameters
    kinematic: KinematicGains = field(default_factory=KinematicGains)
    dynamic: DynamicGains = field(default_factory=DynamicGains)
    mode: str = 'backstepping'
    duration: float = 100.0
    control_period: float = 0.005
    clock_period: float = 0.0
    preview_steps: int = 1
    trajectory_start: float = 0.0
    kinematic_timeout: float = 0.5
    dynamic_timeout: float = 0.1
    stability_velocity_range: Tuple[float, float] = (0.75, 1.745)
    engine: str = 'model'
    stability_command_latency: float = 0.0

    def __post_init__(self) -> None:
        """Validate the timing."""
        require_positive('duration', self.duration, 's')
        require_positive('control_period', self.control_period, 's')
        clock = max(self.clock_period, self.control_period)
        covered = (self.preview_steps + 1) * self.control_period
        if clock > covered + 1e-9:
            raise ValueError(
                'preview_steps {} covers {:g} s of reference per message, less than the '
                'clock_period {:g} s: in lock-step the instants between clock values would '
                'have no reference; use preview_steps >= {}'.format(
                    self.preview_steps, covered, clock,
                    int(round(clock / self.control_period)) - 1))


#: Names of the recorded signals, one array each in :class:`SimulationResult`: the true
#: state (x .. w), the measured one (odom_*), the point h and its reference, the
#: controllers' outputs, the force estimate, the true load and the Lyapunov function.
SIGNALS = ('t', 'x', 'y', 'yaw', 'u', 'w', 'odom_x', 'odom_y', 'odom_yaw', 'odom_u',
           'odom_w', 'hx', 'hy', 'hdx', 'hdy', 'u_c', 'w_c', 'u_ref', 'w_ref', 'force_hat',
           'torque_hat', 'force', 'torque', 'lyapunov')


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
        """Return |h_d - h| at each sample [m] (h of the true state)."""
        return np.hypot(self.signals['hdx'] - self.signals['hx'],
                        self.signals['hdy'] - self.signals['hy'])


def stability_path(plant: PlantConfig, engine: str = 'model',
                   engine_latency: float = 0.0) -> Tuple[float, str]:
    """
    Return what the gain/rate check must know of a plant's actuation and measurement path.

    :param plant: the simulated robot
    :param engine: what simulates it; the engine's robot measures through its encoders, and
        its delay is its wheel loop's, a property of the robot no parameter sets
    :param engine_latency: that delay as the dynamic controller is told it
        (``stability_command_latency``: the identified dead time) [s]
    :returns: (command latency [s], ``'encoder'`` when its velocity is the encoder mean over
        the last period, else ``'exact'``)
    """
    if engine == 'mujoco':
        return engine_latency, 'encoder'
    return plant.command_latency, 'encoder' if plant.encoder_ticks > 0 else 'exact'


def check_scenario(scenario: Scenario) -> float:
    """
    Run the dynamic controller's start-up gain/rate check on a scenario.

    :param scenario: the experiment (the check sees its plant's latency and measurement)
    :returns: the worst spectral radius of the sampled loop
    :raises ValueError: the check refuses the gains at this period and path
    """
    latency, measurement = stability_path(scenario.plant, scenario.engine,
                                          scenario.stability_command_latency)
    linear, angular = scenario.stability_velocity_range
    return check_gain_rate(scenario.mode, scenario.controller_robot.dynamics,
                           scenario.dynamic, scenario.control_period, linear, angular,
                           latency=latency, measurement=measurement)


def _lyapunov(controller, d_true) -> float:
    """Return the controller's Lyapunov function (0 without one, inf once it overflows)."""
    if not hasattr(controller, 'lyapunov'):
        return 0.0
    try:
        return controller.lyapunov(d_true)
    except OverflowError:  # a diverging estimate: (d - d_hat) ** 2 beyond the floats
        return math.inf


def simulate(scenario: Scenario, check_stability: bool = True) -> SimulationResult:
    """
    Run a scenario.

    :param scenario: the experiment
    :param check_stability: refuse a gain/period pair whose sampled loop diverges (with the
        plant's command latency and measurement path, as the dynamic controller is told)
    :returns: the recorded signals
    :raises ValueError: the gain/period check refuses the scenario
    :raises PlantDiverged: the closed loop diverged (only unchecked, or beyond the
        linearization)
    """
    believed = scenario.controller_robot
    if check_stability:
        check_scenario(scenario)
    period = scenario.control_period
    plant = make_plant(scenario.plant, scenario.engine, scenario.control_period)
    position = PositionStage(scenario.kinematic, scenario.kinematic_timeout, lock_step=True)
    controller = make_controller(scenario.mode, believed.dynamics, scenario.dynamic)
    velocity = VelocityStage(controller, believed, period, scenario.dynamic_timeout)

    def publish_reference(step: int) -> None:
        """Send the trajectory generator's points at the clock value of a control instant."""
        position.add_reference(reference_points(
            scenario.trajectory, int(round(step * period * 1e9)), scenario.trajectory_start,
            period, scenario.preview_steps))

    steps = int(round(scenario.duration / period))
    a = scenario.kinematic.a
    measurement = plant.measure()
    publish_reference(0)
    rows: List[tuple] = []
    for k in range(steps + 1):
        t = stamp_seconds(measurement.time)
        state = dataclasses.replace(measurement.state, yaw=carried_yaw(measurement.state.yaw))
        (v_c,) = position.add_odom(t, state)
        velocity.add_odom(t, (state.u, state.w))
        (command,) = velocity.add_velocity_reference(t, v_c.command)
        _, desired = position.references.desired(t)
        true = plant.state
        d_true = scenario.plant.robot.force_to_acceleration(*measurement.load)
        lyapunov = _lyapunov(controller, d_true)
        hx, hy = true.point_ahead(a)
        rows.append((t, true.x, true.y, true.yaw, true.u, true.w, state.x, state.y,
                     state.yaw, state.u, state.w, hx, hy, desired.position[0],
                     desired.position[1], *v_c.command, *command.command, *command.force,
                     *measurement.load, lyapunov))
        if k == steps:
            break
        # The plant publishes /clock of the next instant before integrating; the trajectory
        # generator answers each clock value with its reference points.
        if crossed(k + 1, period, scenario.clock_period):
            publish_reference(k + 1)
        measurement = plant.step(command.command, period)
    table = np.array(rows)
    signals = {name: table[:, i] for i, name in enumerate(SIGNALS)}
    return SimulationResult(signals, scenario.plant.disturbance.onset)
