"""
The parameters of every node, free of ROS, with their defaults, units and bounds.

The nodes declare exactly these; the pure simulator reads scenario files through them, so
a parameter file configures the ROS graph and the simulator identically.
"""

from typing import Any, Dict, List, Optional

from wmr_backstepping.config.parameters import field_default, ParamSpec
from wmr_backstepping.core.disturbance import (
    KINDS as DISTURBANCE_KINDS, RampDisturbance, SinusoidDisturbance, StepDisturbance, WindDrag)
from wmr_backstepping.core.dynamic import DynamicGains, MODES
from wmr_backstepping.core.excitation import ExcitationConfig, SIGNALS
from wmr_backstepping.core.kinematic import KinematicGains
from wmr_backstepping.core.model import PRESETS, RobotParameters
from wmr_backstepping.core.plan import PlanLimits
from wmr_backstepping.runtime.engine import ENGINES
from wmr_backstepping.runtime.plant import PlantConfig
from wmr_backstepping.runtime.simulator import Scenario

ROBOTS = tuple(sorted(PRESETS)) + ('custom',)
TRAJECTORIES = ('circle', 'figure8', 'line', 'waypoints')


def _even_length(value: Any) -> Optional[str]:
    if len(value) < 4 or len(value) % 2:
        return 'must hold at least two (x, y) pairs as a flat list [x0, y0, x1, y1, ...]'
    return None


def _kinematic(name: str) -> Any:
    """Return the default of a position-loop gain: the core's (``KinematicGains``)."""
    return field_default(KinematicGains, name)


def _plan(name: str) -> Any:
    """Return the default of a run-time plan's limit: the core's (``PlanLimits``)."""
    return field_default(PlanLimits, name)


def _wind(name: str) -> Any:
    """Return the default of a wind parameter: the core's (``WindDrag``)."""
    return field_default(WindDrag, name)


def _plant(name: str) -> Any:
    """Return the default of a simulated robot's parameter: the core's (``PlantConfig``)."""
    return field_default(PlantConfig, name)


def _excitation(name: str) -> Any:
    """Return the default of an excitation parameter: the core's (``ExcitationConfig``)."""
    return field_default(ExcitationConfig, name)


def _dynamic(name: str) -> Any:
    """Return the default of a velocity-loop gain: the core's (``DynamicGains``)."""
    return field_default(DynamicGains, name)


def _nonempty(value: Any) -> Optional[str]:
    return None if value else 'must not be empty'


CONTROL_PERIOD = ParamSpec(
    'control_period', field_default(Scenario, 'control_period'), 'control sample period [s] '
    '(reference, odom and control rate)',
    min_value=1e-4, max_value=1.0, read_only=True)

#: How a node process waits for work. ``single_threaded`` is rclpy's standard executor;
#: ``events`` is rclpy's experimental C++ EventsExecutor, about three times cheaper per
#: delivered message here (docs/performance.md), which lock-step scenarios need.
EXECUTORS = ('single_threaded', 'events')

#: One name for one concept in every node: lock-step (the plant advances only once the
#: cmd_vel answering its last odom has arrived; the controllers hold an input until its
#: partner of the same instant is there).
LOCK_STEP = ParamSpec(
    'lock_step', False, 'lock-step: the plant advances one period only once the cmd_vel '
    'stamped with its last odom has arrived, and the controllers answer each instant with '
    'the inputs of that instant (held until they are there); false = real time',
    read_only=True)

CMD_VEL_STAMPED = ParamSpec(
    'cmd_vel_stamped', True, 'cmd_vel is geometry_msgs/TwistStamped (what the Jazzy '
    'diff_drive_controller takes; lock-step needs the stamp); false = plain Twist',
    read_only=True)

ODOM_FRAME_ID = ParamSpec('odom_frame_id', 'odom', 'odometry frame (parent of odom)',
                          check=_nonempty, read_only=True)
BASE_FRAME_ID = ParamSpec('base_frame_id', 'base_link', 'robot base frame (child of odom)',
                          check=_nonempty, read_only=True)
ENABLE_ODOM_TF = ParamSpec('enable_odom_tf', True, 'broadcast odom_frame_id -> base_frame_id '
                           'on /tf with each odometry (needs tf2_msgs)', read_only=True)
WHEEL_RADIUS_DOC = 'wheel radius [m]'
WHEEL_SEPARATION_DOC = 'distance between the wheels [m]'
LEFT_WHEEL_JOINT = ParamSpec('left_wheel_joint', 'left_wheel_joint',
                             'left wheel joint in joint_states', check=_nonempty,
                             read_only=True)
RIGHT_WHEEL_JOINT = ParamSpec('right_wheel_joint', 'right_wheel_joint',
                              'right wheel joint in joint_states', check=_nonempty,
                              read_only=True)

#: Old parameter names and what replaced them: a file that still uses one is refused with
#: one line naming the new name.
RENAMED = {
    'track': 'wheel_separation',
    'odom_frame': 'odom_frame_id',
    'base_frame': 'base_frame_id',
    'cmd_timeout': 'cmd_vel_timeout',
    'pose_covariance': 'pose_covariance_diagonal',
    'twist_covariance': 'twist_covariance_diagonal',
    'velocity_window': 'velocity_rolling_window_size',
    'reference_wait': 'lock_step',
    'start_delay': 'wait_for_nodes',
    'max_linear': 'linear.x.max_velocity (sim_plant) or stability_velocity_range '
                  '(dynamic_controller)',
    'max_angular': 'angular.z.max_velocity (sim_plant) or stability_velocity_range '
                   '(dynamic_controller)',
    **{'{}_{}'.format(topic, policy): 'qos_overrides./{}.<publisher|subscription>.{} '
       '(ROS 2 QoS overrides, docs/topics.md)'.format(topic, policy)
       for topic in ('odom', 'cmd_vel') for policy in ('reliability', 'depth')},
}

EXECUTOR = ParamSpec(
    'executor', 'single_threaded', 'executor of the node process: rclpy standard or the '
    'experimental C++ events executor (cheaper per message)', choices=EXECUTORS,
    read_only=True)

ROBOT = [
    ParamSpec('robot', 'pioneer3dx_laser', 'identified parameter set of the robot model',
              choices=ROBOTS, read_only=True),
    ParamSpec('theta', list(PRESETS['pioneer3dx_laser'].as_tuple()),
              'model parameters th1..th6 used when robot is custom', length=6, read_only=True),
    ParamSpec('mass', field_default(RobotParameters, 'mass'), 'robot mass [kg] (force <-> '
              'acceleration)', min_value=1e-3, max_value=1e4, read_only=True),
    ParamSpec('inertia', field_default(RobotParameters, 'inertia'), 'yaw moment of inertia Iz '
              '[kg m^2] (torque <-> acceleration)', min_value=1e-6, max_value=1e4,
              read_only=True),
]

TRAJECTORY_GENERATOR: List[ParamSpec] = [
    CONTROL_PERIOD,
    EXECUTOR,
    ParamSpec('trajectory', 'circle', 'reference shape', choices=TRAJECTORIES, read_only=True),
    ParamSpec('center', [0.0, 0.0], 'circle / figure-8 centre [m]', length=2, read_only=True),
    ParamSpec('radius', 2.0, 'circle / figure-8 radius [m]', min_value=1e-3, read_only=True),
    ParamSpec('period', 40.0, 'circle period [s]', min_value=1e-2, read_only=True),
    ParamSpec('counter_clockwise', True, 'circle direction', read_only=True),
    ParamSpec('start_angle', 0.0, 'circle angle at t = 0 [rad]', read_only=True),
    ParamSpec('omega', 0.25, 'figure-8 angular frequency [rad/s]', min_value=1e-4,
              read_only=True),
    ParamSpec('start', [0.0, 0.0], 'line start point [m]', length=2, read_only=True),
    ParamSpec('heading', 0.0, 'line heading [rad]', read_only=True),
    ParamSpec('speed', 0.2, 'line / waypoint nominal speed [m/s]', min_value=1e-4,
              read_only=True),
    ParamSpec('acceleration_time', 0.0, 'line speed ramp duration [s]', min_value=0.0,
              read_only=True),
    ParamSpec('waypoints', [0.0, 0.0, 1.0, 0.0], 'waypoints as a flat list [x0, y0, x1, ...] [m]',
              check=_even_length, read_only=True),
    ParamSpec('start_time', 0.0, 'time at which the reference starts [s]', read_only=True),
    ParamSpec('preview_steps', field_default(Scenario, 'preview_steps'), 'extra reference '
              'points, one control period apart, so the reference of the next instant is there '
              'before its odom', min_value=0, max_value=1000),
    ParamSpec('path_samples', 400, 'points of the published reference_path', min_value=2,
              max_value=100000),
    ParamSpec('path_duration', 0.0, 'time span of reference_path [s]; 0 = one period or the '
              'whole trajectory', min_value=0.0),
    ParamSpec('frame_id', 'odom', 'frame of the reference', check=_nonempty),
    ParamSpec('plan_speed', _plan('speed'), 'cruise speed of plans given at run time without '
              'times (plan, goal_pose, clicked points) [m/s]', min_value=1e-4, read_only=True),
    ParamSpec('plan_max_speed', _plan('max_speed'), 'largest reference speed of a run-time '
              'plan [m/s]; stamped plans that need more are refused', min_value=1e-4,
              read_only=True),
    ParamSpec('plan_max_acceleration', _plan('max_acceleration'), 'largest reference '
              'acceleration of a run-time plan and of a stop [m/s^2]', min_value=1e-4,
              read_only=True),
    ParamSpec('plan_max_points', _plan('max_points'), 'most waypoints in one run-time plan '
              '(and pending)', min_value=2, max_value=100000, read_only=True),
    ParamSpec('workspace', _plan('workspace'), 'box [x_min, y_min, x_max, y_max] [m] every '
              'run-time waypoint must lie in', length=4, read_only=True),
]

KINEMATIC_CONTROLLER: List[ParamSpec] = [
    CONTROL_PERIOD,
    EXECUTOR,
    ParamSpec('a', _kinematic('a'), 'distance of the controlled point h ahead of the axle [m]',
              min_value=1e-3, max_value=10.0),
    ParamSpec('kx', _kinematic('kx'), 'position gain along x [1/s]', min_value=1e-6,
              max_value=1e3),
    ParamSpec('ky', _kinematic('ky'), 'position gain along y [1/s]', min_value=1e-6,
              max_value=1e3),
    ParamSpec('lx', _kinematic('lx'), 'saturation of the x correction [m/s]; 0 = linear law',
              min_value=0.0, max_value=100.0),
    ParamSpec('ly', _kinematic('ly'), 'saturation of the y correction [m/s]; 0 = linear law',
              min_value=0.0, max_value=100.0),
    ParamSpec('input_timeout', field_default(Scenario, 'kinematic_timeout'), 'odom or '
              'reference older than this (node clock) stops the robot [s]', min_value=1e-3,
              max_value=60.0),
    LOCK_STEP,
]

#: The command latency of the dynamic controller's start-up gain/rate check, and the limit
#: the bridge supervises the loop against (one figure: put it in the file's ``/**``).
STABILITY_COMMAND_LATENCY = ParamSpec(
    'stability_command_latency', 0.0, 'delay from cmd_vel to its action at the wheels that '
    'the start-up gain/rate check includes in the sampled loop [s] (sim_plant: its '
    'command_latency; hardware: link + firmware delay); arduino_bridge with supervise_loop '
    'holds the loop to it', min_value=0.0, max_value=1.0, read_only=True)

DYNAMIC_CONTROLLER: List[ParamSpec] = [
    CONTROL_PERIOD,
    EXECUTOR,
    ParamSpec('mode', field_default(Scenario, 'mode'), 'velocity-loop law: the proposed one or '
              'a baseline', choices=MODES),
    *ROBOT,
    ParamSpec('k1', _dynamic('k1'), 'backstepping gain K1 [linear, angular] [1/s]', length=2,
              min_value=1e-6),
    ParamSpec('k2', _dynamic('k2'), 'backstepping gain K2 [linear, angular] [1/s]', length=2,
              min_value=1e-6),
    ParamSpec('gamma', _dynamic('gamma'), 'force-estimator gain G [linear, angular]', length=2,
              min_value=0.0),
    ParamSpec('k_id', _dynamic('k_id'), 'inverse-dynamics baselines error gain [1/s]', length=2,
              min_value=1e-6),
    ParamSpec('gamma_id', _dynamic('gamma_id'), 'one-step estimator gain of the adaptive baseline',
              length=2, min_value=0.0),
    ParamSpec('filter_frequency', _dynamic('filter_frequency'),
              'command filter natural frequency [rad/s]', min_value=1e-3, max_value=1e4),
    ParamSpec('stability_velocity_range', field_default(Scenario, 'stability_velocity_range'),
              'speeds |u| [m/s] and |w| [rad/s] over which the start-up gain/rate check '
              'evaluates the sampled loop', length=2, min_value=1e-3),
    STABILITY_COMMAND_LATENCY,
    ParamSpec('stability_measurement', 'exact', 'velocity measurement the start-up gain/rate '
              'check assumes: exact (the true velocity at the instant) or encoder (the '
              'wheel-encoder difference over the last control period, i.e. its mean '
              'velocity: sim_plant with encoder_ticks > 0, or a real robot)',
              choices=('exact', 'encoder'), read_only=True),
    ParamSpec('input_timeout', field_default(Scenario, 'dynamic_timeout'), 'odom or '
              'velocity_reference older than this (node clock) sends zero [s]', min_value=1e-3,
              max_value=60.0),
    ParamSpec('command_feedback', False, "take the robot's cmd_vel_applied (arduino_bridge "
              'publishes it): the loop steps only while the robot applied a command stamped '
              'within input_timeout of the odometry it answers, and sends zero otherwise, so '
              'that nothing winds up while the commands do not reach the robot; sim_plant '
              'publishes none', read_only=True),
    CMD_VEL_STAMPED,
]

SIM_PLANT: List[ParamSpec] = [
    CONTROL_PERIOD,
    EXECUTOR,
    ENABLE_ODOM_TF,
    *ROBOT,
    ParamSpec('initial_x', 0.0, 'initial axle-centre x [m]', read_only=True),
    ParamSpec('initial_y', 0.0, 'initial axle-centre y [m]', read_only=True),
    ParamSpec('initial_yaw', 0.0, 'initial heading [rad]', read_only=True),
    ParamSpec('disturbance', 'none', 'external load model', choices=tuple(DISTURBANCE_KINDS),
              read_only=True),
    ParamSpec('disturbance_start', field_default(StepDisturbance, 'start_time'),
              'disturbance onset [s]', read_only=True),
    ParamSpec('disturbance_force', field_default(StepDisturbance, 'force'),
              'force along the heading (amplitude) [N]',
              read_only=True),
    ParamSpec('disturbance_torque', field_default(StepDisturbance, 'torque'),
              'yaw torque (amplitude) [N m]', read_only=True),
    ParamSpec('disturbance_rise_time', field_default(RampDisturbance, 'rise_time'),
              'ramp duration [s]', min_value=1e-6,
              read_only=True),
    ParamSpec('disturbance_frequency', field_default(SinusoidDisturbance, 'frequency'),
              'sinusoid frequency [Hz]', min_value=1e-6,
              read_only=True),
    ParamSpec('wind_speed', _wind('wind_speed'), 'wind speed [m/s]', min_value=0.0,
              read_only=True),
    ParamSpec('wind_direction', _wind('wind_direction'), 'direction the wind blows towards '
              '[rad]',
              read_only=True),
    ParamSpec('air_density', _wind('air_density'), 'air density rho [kg/m^3]', min_value=1e-6,
              read_only=True),
    ParamSpec('drag_coefficient', _wind('drag_coefficient'), 'drag coefficient Cd',
              min_value=1e-6, read_only=True),
    ParamSpec('frontal_area', _wind('area'), 'frontal area [m^2]', min_value=1e-6,
              read_only=True),
    ParamSpec('lever_arm', _wind('lever_arm'), 'centre of pressure ahead of the axle [m]',
              read_only=True),
    ParamSpec('integration_step', _plant('integration_step'), 'largest RK4 step of the plant '
              '[s] (1 kHz or more)', min_value=1e-6, max_value=0.001, read_only=True),
    ParamSpec('duration', 0.0, 'scenario length [s]; the plant stops the run after it; 0 = '
              'run forever', min_value=0.0, read_only=True),
    LOCK_STEP,
    ParamSpec('publish_clock', True, 'own time: publish /clock (others use_sim_time)',
              read_only=True),
    ParamSpec('wait_for_nodes', [], 'lock-step starts once the controllers are connected '
              'and each node named here (e.g. _recorder_tap, the recorder node that subscribes) '
              'subscribes to odom, so it sees the run from t = 0; at the end the plant '
              'waits for them to acknowledge its last instants', kind='string_array',
              read_only=True),
    ParamSpec('lock_step_timeout', 2.0, 'lock-step: advance anyway when the cmd_vel answering '
              'an odom has not come within this (each expiry is reported) [s, wall clock]',
              min_value=1e-3, max_value=600.0),
    ParamSpec('cmd_vel_timeout', _plant('cmd_vel_timeout'), 'the last cmd_vel acts at most this '
              'long, then the robot brakes [s]', min_value=1e-3, max_value=60.0),
    ParamSpec('encoder_ticks', _plant('encoder_ticks'), 'encoder pulses per wheel turn for '
              'quantized odometry; 0 = ideal', min_value=0, max_value=10 ** 7, read_only=True),
    ParamSpec('wheel_radius', _plant('wheel_radius'), WHEEL_RADIUS_DOC, min_value=1e-4,
              read_only=True),
    ParamSpec('wheel_separation', _plant('wheel_separation'), WHEEL_SEPARATION_DOC,
              min_value=1e-4, read_only=True),
    ParamSpec('velocity_noise', _plant('velocity_noise'), 'std. dev. of measured (u [m/s], w '
              '[rad/s]) noise', length=2, min_value=0.0, read_only=True),
    ParamSpec('command_latency', _plant('command_latency'), 'delay before a command acts [s]',
              min_value=0.0, max_value=1.0, read_only=True),
    ParamSpec('linear.x.max_velocity', _plant('max_linear'), 'actuator limit on u_ref [m/s]; 0 '
              '= none', min_value=0.0, read_only=True),
    ParamSpec('angular.z.max_velocity', _plant('max_angular'), 'actuator limit on w_ref '
              '[rad/s]; 0 = none', min_value=0.0, read_only=True),
    ParamSpec('seed', _plant('seed'), 'random seed of the sensor noise', min_value=0,
              read_only=True),
    ParamSpec('engine', 'model', 'what is simulated: model (the De La Cruz model the '
              'controllers assume, RK4) or mujoco (the robot in the MuJoCo physics engine: '
              "wheels on a floor under the firmware's wheel loop, runtime/engine.py; pip "
              'install mujoco)', choices=ENGINES, read_only=True),
    CMD_VEL_STAMPED,
    ParamSpec('clock_period', field_default(Scenario, 'clock_period'), 'publish /clock every '
              "this much simulated time [s], like a simulator's clock rate; node clocks "
              "advance in these steps, so keep it well below the controllers' input_timeout; "
              '0 = every control period', min_value=0.0, read_only=True),
    ParamSpec('disturbance_period', 0.0, 'publish the true load on disturbance at least every '
              'this much simulated time and whenever it changes [s]; 0 = every control period',
              min_value=0.0, read_only=True),
    ParamSpec('joint_states_period', 0.0, 'publish joint_states every this much simulated '
              'time [s]; 0 = every control period', min_value=0.0, read_only=True),
    ParamSpec('progress_period', 0.0, 'log a progress line every this much simulated time '
              '[s]; 0 = never', min_value=0.0),
    ParamSpec('stats_file', '', 'write lock-step timing statistics (JSON) here at the end',
              read_only=True),
    ODOM_FRAME_ID,
    BASE_FRAME_ID,
    LEFT_WHEEL_JOINT,
    RIGHT_WHEEL_JOINT,
    ParamSpec('robots', [], 'simulate these robots, each on <robot>/odom, <robot>/cmd_vel, ... '
              'with frames <robot>/odom_frame_id and <robot>/base_frame_id, in lock-step '
              'under one /clock; [] = one robot on odom, cmd_vel, ...', kind='string_array',
              read_only=True),
    ParamSpec('initial_poses', [], 'initial [x, y, yaw] of each robot, flattened [m, m, rad]; '
              '[] = every robot at initial_x, initial_y, initial_yaw', kind='double_array',
              read_only=True),
]

ARDUINO_BRIDGE: List[ParamSpec] = [
    CONTROL_PERIOD,
    EXECUTOR,
    ENABLE_ODOM_TF,
    ParamSpec('port', '/dev/ttyACM0', 'serial_for_url target: device path (/dev/ttyACM0), '
              'socket://host:port (Wi-Fi bridge), loop:// or a pty path', check=_nonempty,
              read_only=True),
    ParamSpec('baud', 0, 'baud rate of a serial device; 0 = the protocol default (115200 wmr, '
              '57600 rosarduino)', min_value=0, max_value=10 ** 7, read_only=True),
    ParamSpec('protocol', 'wmr', 'serial protocol: ours or ROSArduinoBridge compatibility',
              choices=('wmr', 'rosarduino'), read_only=True),
    ParamSpec('wheel_radius', 0.035, WHEEL_RADIUS_DOC, min_value=1e-4, max_value=10.0,
              read_only=True),
    ParamSpec('wheel_separation', 0.20, WHEEL_SEPARATION_DOC, min_value=1e-4,
              max_value=100.0, read_only=True),
    ParamSpec('ticks_per_turn', 600, 'encoder pulses per wheel turn (per channel)',
              min_value=1, max_value=10 ** 7, read_only=True),
    ParamSpec('quadrature_factor', 4, 'decoded counts per encoder pulse (1, 2 or 4)',
              min_value=1, max_value=4, read_only=True),
    ParamSpec('sample_rate', 50.0, 'encoder reports (wmr) or polls (rosarduino) per second '
              '[Hz]', min_value=1.0, max_value=200.0, read_only=True),
    ParamSpec('velocity_rolling_window_size', 1, 'encoder intervals averaged for the odom '
              'velocities '
              '(quantization noise against delay)', min_value=1, max_value=100, read_only=True),
    ParamSpec('cmd_vel_timeout', 0.5, 'wheel targets go to zero when no cmd_vel arrives for '
              'this long [s]', min_value=0.01, max_value=10.0, read_only=True),
    ParamSpec('wheel_pid', [], 'wheel PID gains sent on every connection, checked by the '
              "MCU's answer: wmr [kp, ki, kd, kf] (error in counts/s, output PWM), rosarduino "
              '[Kp, Ki, Kd, Ko] (integers, Ko >= 1); [] = keep the gains of the firmware',
              kind='double_array', min_value=0.0, read_only=True),
    ParamSpec('reply_timeout', 0.03, 'rosarduino: how long to wait for each reply [s] (a '
              'reply takes ~3 ms at 57600 baud; a lost one stalls the polls this long)',
              min_value=0.001, max_value=10.0, read_only=True),
    CMD_VEL_STAMPED,
    ParamSpec('pose_covariance_diagonal', [1e-4, 1e-4, 1e6, 1e6, 1e6, 1e-3], 'odom pose '
              'variances (x, y, z [m^2], roll, pitch, yaw [rad^2]), as diff_drive_controller',
              length=6, min_value=0.0),
    ParamSpec('twist_covariance_diagonal', [1e-3, 1e6, 1e6, 1e6, 1e6, 1e-2], 'odom twist '
              'variances (vx, vy, vz [m^2/s^2], wx, wy, wz [rad^2/s^2]), as '
              'diff_drive_controller', length=6, min_value=0.0),
    ODOM_FRAME_ID,
    BASE_FRAME_ID,
    LEFT_WHEEL_JOINT,
    RIGHT_WHEEL_JOINT,
    ParamSpec('initial_x', 0.0, 'axle-centre x at start-up [m]', read_only=True),
    ParamSpec('initial_y', 0.0, 'axle-centre y at start-up [m]', read_only=True),
    ParamSpec('initial_yaw', 0.0, 'heading at start-up [rad]', read_only=True),
    ParamSpec('diagnostics_period', 1.0, 'diagnostics publication period [s]',
              min_value=0.05, max_value=60.0, read_only=True),
    ParamSpec('odom_tf_rate', 0.0, 'odom_frame_id -> base_frame_id on /tf at most this often, '
              'on the odometry stamps (a thin link: the loop needs odom only) [Hz]; 0 = with '
              'every odometry', min_value=0.0, max_value=1000.0, read_only=True),
    ParamSpec('joint_states_rate', 0.0, 'joint_states at most this often, on the odometry '
              'stamps [Hz]; 0 = with every odometry', min_value=0.0, max_value=1000.0,
              read_only=True),
    ParamSpec('cmd_vel_applied_rate', 0.0, 'cmd_vel_applied (the echo of the commands sent to '
              'the wheels) at most this often, on the stamps of the commands [Hz]; 0 = every '
              "command. The dynamic controller's command_feedback needs one within its "
              'input_timeout', min_value=0.0, max_value=1000.0, read_only=True),
    ParamSpec('supervise_loop', False, 'hold the loop to stability_command_latency: a command '
              'answering an odometry older than it, or none newer for one period more, '
              'stops the robot (wheel targets zero, commands not applied nor echoed) until '
              'commands come in time for supervision_recover_time (needs cmd_vel_stamped)',
              read_only=True),
    STABILITY_COMMAND_LATENCY,
    ParamSpec('supervision_recover_time', 1.0, 'commands within stability_command_latency for '
              'this long, without a break, end a supervision stop [s]', min_value=0.0,
              max_value=60.0, read_only=True),
    ParamSpec('duration', 0.0, 'run length from start-up [s]; the bridge stops the robot and '
              'ends the run after it; 0 = run forever', min_value=0.0, read_only=True),
]


def _increasing(value: Any) -> Optional[str]:
    return None if 0.0 < value[0] < value[1] else 'must be [f_min, f_max] with 0 < f_min < f_max'


#: The open-loop excitation for identification (nodes/excitation.py, core/excitation.py).
EXCITATION: List[ParamSpec] = [
    CONTROL_PERIOD,
    EXECUTOR,
    LOCK_STEP,
    CMD_VEL_STAMPED,
    ParamSpec('signal', _excitation('signal'), 'excitation: sum of sines with random '
              'phases, or a pseudo-random binary sequence', choices=SIGNALS, read_only=True),
    # Not the core's (0.3, 0): a robot on a floor circles instead of driving 36 m straight.
    ParamSpec('offset', [0.3, 0.3], 'mean command (u_ref [m/s], w_ref [rad/s]): the robot '
              'circles (radius u / w) while the signal varies both, so it stays in a room and '
              'the u w and w^2 terms are excited', length=2, read_only=True),
    ParamSpec('amplitude', _excitation('amplitude'), 'peak deviation from the offset (u '
              '[m/s], w [rad/s])', length=2, min_value=0.0, read_only=True),
    ParamSpec('band', _excitation('band'), 'frequency band of the excitation [Hz]: cover the '
              "robot's bandwidths th4 / (2 pi th1) and th6 / (2 pi th2)", length=2,
              check=_increasing, read_only=True),
    ParamSpec('duration', _excitation('duration'), 'excitation length [s]; the robot is then '
              'brought to rest', min_value=1.0, max_value=3600.0, read_only=True),
    ParamSpec('ramp_time', _excitation('ramp_time'), 'fade in and out of the excitation [s]',
              min_value=0.0, max_value=60.0, read_only=True),
    ParamSpec('settle_time', 2.0, 'zero commands after the excitation, then the node ends '
              'its run [s]', min_value=0.0, max_value=60.0, read_only=True),
    ParamSpec('seed', _excitation('seed'), 'random seed of the phases (multisine) or the '
              'sequence (prbs)', min_value=0, read_only=True),
    ParamSpec('linear.x.max_velocity', 0.0, "the robot's limit on |u_ref| [m/s] (as "
              'sim_plant, diff_drive_controller): an excitation reaching beyond it is refused; '
              '0 = none', min_value=0.0, read_only=True),
    ParamSpec('angular.z.max_velocity', 0.0, "the robot's limit on |w_ref| [rad/s]: an "
              'excitation reaching beyond it is refused; 0 = none', min_value=0.0,
              read_only=True),
]


#: Node executable -> its parameters, for tools that check a whole graph's configuration.
NODE_SPECS: Dict[str, List[ParamSpec]] = {
    'trajectory_generator': TRAJECTORY_GENERATOR,
    'kinematic_controller': KINEMATIC_CONTROLLER,
    'dynamic_controller': DYNAMIC_CONTROLLER,
    'sim_plant': SIM_PLANT,
    'arduino_bridge': ARDUINO_BRIDGE,
    'excitation': EXCITATION,
}

#: The browser planner (``web_planner``): where it serves, how often it pushes state, what
#: the page may ask for.
WEB_PLANNER: List[ParamSpec] = [
    ParamSpec('host', '127.0.0.1', 'address the page is served on: loopback unless told '
              'otherwise (0.0.0.0 serves every interface, to anyone on the network)',
              check=_nonempty, read_only=True),
    ParamSpec('port', 8080, 'TCP port of the page and its WebSocket', min_value=1,
              max_value=65535, read_only=True),
    ParamSpec('update_rate', 20.0, 'state snapshots pushed to each page per second [Hz]',
              min_value=1.0, max_value=60.0),
    ParamSpec('a', _kinematic('a'), 'distance of the drawn point h ahead of the axle [m] (the '
              "kinematic controller's a)", min_value=1e-3, max_value=10.0),
    ParamSpec('max_waypoints', 100, 'most waypoints a plan from the page may hold',
              min_value=1, max_value=1000, read_only=True),
    ParamSpec('max_speed', 1.0, 'highest speed the page may choose for a plan [m/s]',
              min_value=0.01, max_value=10.0, read_only=True),
    ParamSpec('plan_lead', 0.5, 'a plan timed at a chosen speed starts this long after the '
              'Run [s, node clock]', min_value=0.0, max_value=10.0),
    ParamSpec('max_push_force', 5.0, 'largest |force| of a push from the page [N]',
              min_value=0.0, max_value=1000.0, read_only=True),
    ParamSpec('max_push_torque', 0.5, 'largest |torque| of a push from the page [N m]',
              min_value=0.0, max_value=1000.0, read_only=True),
    ParamSpec('controller_node', 'dynamic_controller', "node whose 'mode' parameter the page "
              "shows (relative names are in this node's namespace)", check=_nonempty,
              read_only=True),
    ParamSpec('mode_poll_period', 2.0, "how often the controller's mode is read [s]",
              min_value=0.1, max_value=60.0, read_only=True),
]

NODE_SPECS['web_planner'] = WEB_PLANNER
