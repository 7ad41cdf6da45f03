"""
From parameter values to core objects, and scenario files to :class:`Scenario`.

The nodes build their core objects with these functions from their declared parameters,
and :func:`load_scenario` builds the pure simulator's scenario from the same ROS 2
parameter file, so both run the same experiment.
"""

from pathlib import Path
from typing import Any, Dict, Mapping, Union

from wmr_backstepping.config.parameters import (
    build_from, check_names, ConfigError, node_parameters, resolve)
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.specs import (
    DYNAMIC_CONTROLLER, KINEMATIC_CONTROLLER, RENAMED, SIM_PLANT, TRAJECTORY_GENERATOR)
from wmr_backstepping.core.disturbance import Disturbance, make_disturbance
from wmr_backstepping.core.dynamic import DynamicGains
from wmr_backstepping.core.kinematic import KinematicGains
from wmr_backstepping.core.model import (
    DynamicParameters, preset, RobotParameters, RobotState)
from wmr_backstepping.core.trajectory import make_trajectory, Trajectory
from wmr_backstepping.runtime.engine import EngineConfig, EngineUnavailable, load_mujoco
from wmr_backstepping.runtime.plant import PlantConfig
from wmr_backstepping.runtime.simulator import Scenario, stability_path
import yaml

#: The engine's encoders: the firmware's pulses per wheel turn (x 4 counts).
ENGINE_TICKS = EngineConfig().ticks_per_turn

Values = Mapping[str, Any]


def robot_parameters(values: Values) -> RobotParameters:
    """
    Build the robot model from ``robot``, ``theta``, ``mass`` and ``inertia``.

    :param values: parameter values
    :returns: the robot parameters
    """
    if values['robot'] == 'custom':
        dynamics = DynamicParameters.from_sequence(values['theta'])
    else:
        dynamics = preset(values['robot'])
    return RobotParameters(dynamics, values['mass'], values['inertia'])


def trajectory(values: Values) -> Trajectory:
    """
    Build the reference trajectory of the trajectory generator's parameters.

    :param values: parameter values
    :returns: the trajectory (time measured from ``start_time``)
    """
    kind = values['trajectory']
    if kind == 'circle':
        return make_trajectory(
            'circle', center=tuple(values['center']), radius=values['radius'],
            period=values['period'], counter_clockwise=values['counter_clockwise'],
            start_angle=values['start_angle'])
    if kind == 'figure8':
        return make_trajectory('figure8', radius=values['radius'], omega=values['omega'],
                               center=tuple(values['center']))
    if kind == 'line':
        return make_trajectory('line', start=tuple(values['start']), heading=values['heading'],
                               speed=values['speed'],
                               acceleration_time=values['acceleration_time'])
    return make_trajectory('waypoints', points=list(values['waypoints']), speed=values['speed'])


def kinematic_gains(values: Values) -> KinematicGains:
    """
    Build the position-loop gains.

    :param values: parameter values
    :returns: the gains
    """
    return build_from(KinematicGains, values)


def dynamic_gains(values: Values) -> DynamicGains:
    """
    Build the velocity-loop gains.

    :param values: parameter values
    :returns: the gains
    """
    return build_from(DynamicGains, values)


def disturbance(values: Values) -> Disturbance:
    """
    Build the plant's disturbance schedule.

    :param values: parameter values
    :returns: the disturbance model
    """
    kind = values['disturbance']
    start = values['disturbance_start']
    force, torque = values['disturbance_force'], values['disturbance_torque']
    if kind == 'step':
        return make_disturbance(kind, start_time=start, force=force, torque=torque)
    if kind == 'ramp':
        return make_disturbance(kind, start_time=start, force=force, torque=torque,
                                rise_time=values['disturbance_rise_time'])
    if kind == 'sinusoid':
        return make_disturbance(kind, start_time=start, force=force, torque=torque,
                                frequency=values['disturbance_frequency'])
    if kind == 'wind':
        return make_disturbance(
            kind, start_time=start, wind_speed=values['wind_speed'],
            wind_direction=values['wind_direction'], air_density=values['air_density'],
            drag_coefficient=values['drag_coefficient'], area=values['frontal_area'],
            lever_arm=values['lever_arm'])
    return make_disturbance('none')


def plant_config(values: Values) -> PlantConfig:
    """
    Build the simulated robot of ``sim_plant``'s parameters.

    :param values: parameter values
    :returns: the plant configuration
    """
    # The limits keep diff_drive_controller's names as parameters.
    return build_from(PlantConfig, dict(
        values, robot=robot_parameters(values), initial_state=initial_state(values),
        disturbance=disturbance(values), max_linear=values['linear.x.max_velocity'],
        max_angular=values['angular.z.max_velocity']))


def check_engine(values: Values) -> None:
    """
    Refuse what the physics engine's robot cannot be given.

    :param values: ``sim_plant``'s parameter values
    :raises ValueError: the engine is missing, or a model-only parameter is set
    """
    if values['engine'] != 'mujoco':
        return
    try:
        load_mujoco()
    except EngineUnavailable as exc:
        raise ValueError('engine mujoco: {}'.format(exc)) from None
    if values['encoder_ticks'] not in (0, ENGINE_TICKS):
        raise ValueError("engine mujoco has the firmware's encoders ({} pulses per turn): "
                         'encoder_ticks must be 0 or {}'.format(ENGINE_TICKS, ENGINE_TICKS))
    for name in ('command_latency', 'velocity_noise'):
        if any(values[name]) if isinstance(values[name], list) else values[name]:
            raise ValueError('engine mujoco has no {} of its own (its sensors are the '
                             'encoders, its delay the wheel loop): leave it 0'.format(name))


def initial_state(values: Values) -> RobotState:
    """
    Build the plant's initial state (at rest).

    :param values: parameter values
    :returns: the state
    """
    return RobotState(values['initial_x'], values['initial_y'], values['initial_yaw'])


def yaml_problem(exc: yaml.YAMLError) -> str:
    """
    Say where and what a YAML error is, as ``' (line 3, column 5): ...'``.

    :param exc: the parser's error
    :returns: the text to append to the file name
    """
    mark = getattr(exc, 'problem_mark', None) or getattr(exc, 'context_mark', None)
    problem = getattr(exc, 'problem', None) or str(exc).splitlines()[0]
    where = ' (line {}, column {})'.format(mark.line + 1, mark.column + 1) if mark else ''
    return '{}: {}'.format(where, problem)


def read_parameter_file(path: Union[str, Path]) -> Dict[str, Any]:
    """
    Read a ROS 2 parameter file.

    :param path: file path, or the name of a file in the package's ``config/``
    :returns: the parsed document
    :raises ConfigError: missing or unreadable file, or bad YAML
    """
    path = Path(path)
    if not path.exists() and not path.is_absolute() and len(path.parts) == 1:
        try:
            path = find_config(path.name)
        except FileNotFoundError as exc:
            raise ConfigError(str(exc)) from None
    try:
        with open(path, encoding='utf-8') as stream:
            document = yaml.safe_load(stream)
    except OSError as exc:
        raise ConfigError('cannot read parameter file {}: {}'.format(path, exc.strerror))
    except yaml.YAMLError as exc:
        raise ConfigError('parameter file {} is not valid YAML{}'.format(
            path, yaml_problem(exc))) from None
    if not isinstance(document, dict):
        raise ConfigError('parameter file {} must map node names to ros__parameters'.format(
            path))
    return document


def node_values(document: Mapping[str, Any], node_name: str, specs) -> Dict[str, Any]:
    """
    Resolve one node's parameters from a parameter file document.

    :param document: parsed parameter file
    :param node_name: node name
    :param specs: that node's parameter specs
    :returns: validated values for every spec
    :raises ConfigError: a bad value or unknown parameter, naming the node
    """
    try:
        # A node refuses unknown names in its own section; wildcard sections configure
        # several nodes, each taking what it declares (as rcl does).
        check_names(specs, node_parameters(document, node_name, wildcards=False), RENAMED)
        return resolve(specs, node_parameters(document, node_name), strict=False,
                       renamed=RENAMED)
    except ConfigError as exc:
        raise ConfigError('{}: {}'.format(node_name, exc)) from None


def check_stability_path(document: Mapping[str, Any], plant: PlantConfig,
                         engine: str = 'model') -> None:
    """
    Refuse a file whose dynamic controller is told another path than its plant has.

    The pure simulator's gain/rate check takes the command latency and the measurement path
    from the plant itself (the engine's robot: its encoders, and the latency the file tells,
    its wheel loop's delay being no parameter); the dynamic controller node only knows what its
    ``stability_command_latency`` and ``stability_measurement`` say. When the file sets them
    they must agree with ``sim_plant``, or the graph and the simulator would check different
    loops. (Left unset, the node checks without them: the simulator is then the stricter.)

    :param document: parsed parameter file
    :param plant: the file's plant
    :param engine: what simulates it (``sim_plant``'s ``engine``)
    :raises ConfigError: a disagreement, saying what to set
    """
    given = node_parameters(document, 'dynamic_controller')
    told = given.get('stability_command_latency')
    latency, measurement = stability_path(plant, engine, float(told or 0.0))
    if told is not None and abs(float(told) - latency) > 1e-9:
        raise ConfigError(
            'dynamic_controller: stability_command_latency {:g} s but sim_plant has '
            'command_latency {:g} s: set stability_command_latency: {:g}'.format(
                float(told), latency, latency))
    told = given.get('stability_measurement')
    if told is not None and told != measurement:
        raise ConfigError(
            'dynamic_controller: stability_measurement {} but sim_plant measures {} '
            '({}): set stability_measurement: {}'.format(
                told, 'through its encoders' if measurement == 'encoder' else 'exactly',
                'engine mujoco' if engine == 'mujoco' else
                'encoder_ticks {}'.format(plant.encoder_ticks), measurement))


def load_scenario(source: Union[str, Path, Mapping[str, Any]]) -> Scenario:
    """
    Build the pure simulator's scenario from a ROS 2 parameter file.

    The gain/rate check of :func:`~wmr_backstepping.runtime.simulator.simulate` uses the
    plant's command latency and measurement path; a ``stability_command_latency`` or
    ``stability_measurement`` of the dynamic controller that disagrees with them is refused
    (:func:`check_stability_path`).

    :param source: file path (or name in ``config/``) or an already parsed document
    :returns: the scenario
    :raises ConfigError: a refused value
    """
    document = source if isinstance(source, Mapping) else read_parameter_file(source)
    generator = node_values(document, 'trajectory_generator', TRAJECTORY_GENERATOR)
    kinematic = node_values(document, 'kinematic_controller', KINEMATIC_CONTROLLER)
    dynamic = node_values(document, 'dynamic_controller', DYNAMIC_CONTROLLER)
    plant = node_values(document, 'sim_plant', SIM_PLANT)
    if plant['duration'] <= 0.0:
        raise ConfigError('sim_plant: duration must be > 0 s for a simulation')
    try:
        robot = plant_config(plant)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    try:
        check_engine(plant)
    except ValueError as exc:
        raise ConfigError('sim_plant: {}'.format(exc)) from None
    check_stability_path(document, robot, plant['engine'])
    try:
        return Scenario(
            plant=robot, engine=plant['engine'], trajectory=trajectory(generator),
            controller_robot=robot_parameters(dynamic),
            kinematic=kinematic_gains(kinematic), dynamic=dynamic_gains(dynamic),
            mode=dynamic['mode'], duration=plant['duration'],
            control_period=plant['control_period'], clock_period=plant['clock_period'],
            preview_steps=generator['preview_steps'],
            trajectory_start=generator['start_time'],
            kinematic_timeout=kinematic['input_timeout'],
            dynamic_timeout=dynamic['input_timeout'],
            stability_velocity_range=tuple(dynamic['stability_velocity_range']),
            stability_command_latency=dynamic['stability_command_latency'])
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
