"""
A robot the model does not describe: the differential drive in the MuJoCo physics engine.

The body is the package's URDF geometry (``urdf/wmr.urdf``: the chassis, two driven wheels
on the axle, a ball caster at the rear) on a floor with friction, free in the plane. Each
wheel is driven by a DC motor (back EMF, winding resistance, supply voltage, a torque
limit) whose PWM duty comes from the wmr firmware's wheel speed loop
(:mod:`wmr_backstepping.core.wheel_pid`, at its rate and with its gains), so a command goes
as on the robot: ``(u, w)`` -> wheel targets in encoder counts per second -> PWM -> voltage
-> torque at the wheels -> contact forces on the floor. The encoders are the wheel joints'
angles quantized at ``ticks_per_turn`` x ``quadrature_factor``, and odometry comes from
them as the bridge computes it (:class:`~wmr_backstepping.core.odometry.DiffDriveOdometry`).
The disturbance is a force along the heading and a yaw torque applied to the chassis in the
engine. Nothing here knows the De La Cruz model: the controllers meet wheels, slip, a
caster and a speed loop between their command and the motion.

:class:`EnginePlant` has the interface of :class:`~wmr_backstepping.runtime.plant.Plant`
(``command``, ``advance``, ``measure``, ``time``, ``braking``), so the simulator and
``sim_plant`` step either. Time is the engine's own: whole engine steps of
``timestep``, the wheel loop every ``pid_period`` of them; a run is deterministic.

``mujoco`` is an optional dependency (``pip install mujoco``); without it building an
:class:`EnginePlant` raises :class:`EngineUnavailable` with that command.
"""

from dataclasses import dataclass, field
import math
from typing import Any, Optional, Tuple, Union

import numpy as np

from wmr_backstepping.core.disturbance import Disturbance
from wmr_backstepping.core.model import quaternion_yaw, RobotState, yaw_quaternion
from wmr_backstepping.core.odometry import DiffDriveKinematics, DiffDriveOdometry
from wmr_backstepping.core.wheel_pid import MAX_PWM, PID_PERIOD, WheelGains, WheelLoop
from wmr_backstepping.runtime.plant import clamp, Measurement, Plant, PlantConfig, PlantDiverged

Command = Tuple[float, float]

#: What to run when the engine is missing.
INSTALL = 'pip install mujoco'
#: What a simulated robot can be: the model the controllers assume, or the engine's robot.
ENGINES = ('model', 'mujoco')
#: The engine's longest step [s]: the contacts' time constant (10 ms) is five of them.
MAX_TIMESTEP = 0.002


class EngineUnavailable(RuntimeError):
    """The physics engine is not installed (the message names the install command)."""


def load_mujoco() -> Any:
    """
    Import the engine.

    :returns: the ``mujoco`` module
    :raises EngineUnavailable: it is not installed
    """
    try:
        import mujoco
    except ImportError:
        raise EngineUnavailable('the mujoco plant needs the MuJoCo physics engine: '
                                '{}'.format(INSTALL)) from None
    return mujoco


@dataclass(frozen=True)
class EngineConfig:
    """
    The robot in the engine: geometry and masses, motors, wheel loop, encoders, floor.

    Geometry and masses default to ``urdf/wmr.urdf``'s; the motors to a 12 V gear motor
    whose no-load wheel speed (25 rad/s) the firmware's feed-forward gain is tuned for.

    :param wheel_radius: [m]
    :param wheel_separation: distance between the wheel centres [m]
    :param wheel_width: [m]
    :param wheel_mass: each [kg]
    :param mass: the chassis [kg]
    :param inertia: the chassis' principal moments (roll, pitch, yaw) [kg m^2]
    :param mass_offset: the chassis' centre of mass behind the axle [m], towards the caster
        (with none it would balance on the axle and tip forward when braking)
    :param caster_offset: the caster's distance behind the axle [m]
    :param caster_radius: [m]
    :param caster_mass: the caster's ball [kg]
    :param friction: wheel-floor sliding friction coefficient
    :param caster_friction: caster-floor sliding friction coefficient
    :param supply_voltage: the motor driver's voltage at full PWM [V]
    :param back_emf: motor constant at the wheel, back EMF per wheel speed [V s/rad]
        (equal to the torque constant [N m/A])
    :param resistance: winding resistance [ohm]
    :param max_torque: the driver's torque limit at the wheel [N m]
    :param wheel_damping: viscous friction in each wheel's bearing and gear [N m s/rad]
    :param ticks_per_turn: encoder pulses per wheel turn
    :param quadrature_factor: counts per pulse
    :param gains: the wheel loop's gains
    :param pid_period: the wheel loop's period [s], a whole number of engine steps
    :param timestep: the engine's step [s], at most :data:`MAX_TIMESTEP` (the contacts'
        time constant is five of them); :func:`engine_timestep` fits it to a control period
    :param initial_state: the pose at t = 0 (at rest)
    :param disturbance: the external load on the chassis
    :param max_linear: limit on u_ref [m/s]; 0 = none
    :param max_angular: limit on w_ref [rad/s]; 0 = none
    :param cmd_vel_timeout: the last command acts at most this long, then the wheels are
        commanded to rest [s]
    """

    wheel_radius: float = 0.0975
    wheel_separation: float = 0.33
    wheel_width: float = 0.047
    wheel_mass: float = 0.1
    mass: float = 1.5
    inertia: Tuple[float, float, float] = (0.0125, 0.0261, 0.03)
    mass_offset: float = 0.05
    caster_offset: float = 0.2
    caster_radius: float = 0.0375
    caster_mass: float = 0.05
    friction: float = 1.0
    caster_friction: float = 0.02
    supply_voltage: float = 12.0
    back_emf: float = 0.48
    resistance: float = 2.0
    max_torque: float = 2.0
    wheel_damping: float = 0.001
    ticks_per_turn: int = 600
    quadrature_factor: int = 4
    gains: WheelGains = field(default_factory=WheelGains)
    pid_period: float = PID_PERIOD
    timestep: float = MAX_TIMESTEP
    initial_state: RobotState = field(default_factory=RobotState)
    disturbance: Disturbance = field(default_factory=Disturbance)
    max_linear: float = 0.0
    max_angular: float = 0.0
    cmd_vel_timeout: float = 0.5

    def __post_init__(self) -> None:
        """Refuse a configuration the engine cannot run, naming the field."""
        for name in ('wheel_radius', 'wheel_separation', 'wheel_width', 'wheel_mass', 'mass',
                     'mass_offset', 'caster_offset', 'caster_radius', 'caster_mass',
                     'supply_voltage',
                     'back_emf', 'resistance', 'max_torque', 'pid_period', 'timestep',
                     'cmd_vel_timeout'):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError('{} must be > 0 (got {!r})'.format(name, value))
        if self.caster_radius >= self.wheel_radius:
            raise ValueError('caster_radius must be below wheel_radius {:g} m (got {:g})'
                             .format(self.wheel_radius, self.caster_radius))
        steps = self.pid_period / self.timestep
        if abs(steps - round(steps)) > 1e-9:
            raise ValueError('pid_period {:g} s must be a whole number of timestep {:g} s'
                             .format(self.pid_period, self.timestep))

    @property
    def steps_per_pid(self) -> int:
        """Return the engine steps per wheel-loop period."""
        return int(round(self.pid_period / self.timestep))


def mjcf(config: EngineConfig) -> str:
    """
    Return the robot and its floor as an MJCF model.

    The chassis frame is the axle centre at wheel-centre height (``base_link``); the wheels
    turn about +y (a positive angle rolls forward), driven by torque motors; the caster is
    a ball on a ball joint. Only the wheels and the caster touch the floor. A tyre touches
    it at its mid-plane, as a rounded tyre's contact patch does: its contact shape is a
    sphere of the wheel's radius (the cylinder, the wheel's shape, would touch at both rims
    and scrub, turning the body 2 % less than its wheels say, a robot with no tyre).
    MuJoCo's contacts are soft: under a sustained force a tyre creeps where rubber on a
    floor holds (the push's 0.5 N against some 8 N of friction). Contacts with a time
    constant of 10 ms (five steps) and friction fifty times as stiff as the normal force
    (``impratio``) keep the odometry within 5 mm of the truth over the paper's run.

    :param config: the robot
    :returns: the model's XML
    """
    r, half = config.wheel_radius, 0.5 * config.wheel_separation
    caster_z = config.caster_radius - r  # its ball touches the floor with the wheels
    ixx, iyy, izz = config.inertia
    wheel_axial = 0.5 * config.wheel_mass * r * r
    wheel_radial = config.wheel_mass * (3.0 * r * r + config.wheel_width ** 2) / 12.0

    def wheel(name: str, side: float) -> str:
        return (
            '<body name="{n}" pos="0 {y!r} 0">'
            '<joint name="{n}_joint" type="hinge" axis="0 1 0" damping="{d!r}"/>'
            '<inertial pos="0 0 0" mass="{m!r}" diaginertia="{a!r} {b!r} {a!r}"/>'
            '<geom name="{n}_rim" type="cylinder" size="{r!r} {w!r}" euler="90 0 0" '
            'contype="0" conaffinity="0" mass="0"/>'
            '<geom name="{n}_tyre" type="sphere" size="{r!r}" '
            'friction="{f!r} 0.005 0.0001" contype="1" conaffinity="1" mass="0"/>'
            '</body>').format(n=name, y=side * half, d=config.wheel_damping,
                              m=config.wheel_mass, a=wheel_radial, b=wheel_axial, r=r,
                              w=0.5 * config.wheel_width, f=config.friction)

    # The DC motor at the wheel: torque = k (V pwm / MAX_PWM - k speed) / R, an affine
    # actuator of the PWM duty (gain k V / (R MAX_PWM), bias -k^2 / R times the joint's
    # speed), clipped at the driver's limit.
    gain = config.back_emf * config.supply_voltage / (config.resistance * MAX_PWM)
    damping = -config.back_emf ** 2 / config.resistance

    def motor(side: str) -> str:
        return (
            '<general name="{s}_motor" joint="{s}_wheel_joint" ctrllimited="true" '
            'ctrlrange="{lo!r} {hi!r}" forcelimited="true" forcerange="{tlo!r} {thi!r}" '
            'gainprm="{g!r}" biastype="affine" biasprm="0 0 {b!r}"/>').format(
                s=side, lo=-float(MAX_PWM), hi=float(MAX_PWM), tlo=-config.max_torque,
                thi=config.max_torque, g=gain, b=damping)

    return (
        '<mujoco model="wmr">'
        '<option timestep="{dt!r}" integrator="implicitfast" impratio="50"/>'
        '<default><geom solref="0.01 1"/></default>'
        '<worldbody>'
        '<geom name="floor" type="plane" size="100 100 0.1" friction="1 0.005 0.0001" '
        'contype="1" conaffinity="1"/>'
        '<body name="base_link" pos="0 0 {r!r}">'
        '<freejoint name="base"/>'
        '<site name="load" pos="0 0 0"/>'
        '<inertial pos="{gx!r} 0 0" mass="{m!r}" diaginertia="{ixx!r} {iyy!r} {izz!r}"/>'
        '<geom name="chassis" type="box" pos="-0.05 0 0.06" size="0.21 0.13 0.09" '
        'contype="0" conaffinity="0" mass="0"/>'
        '{left}{right}'
        '<body name="caster" pos="{cx!r} 0 {cz!r}">'
        '<joint name="caster_joint" type="ball" damping="1e-5"/>'
        '<geom name="caster_ball" type="sphere" size="{cr!r}" mass="{cm!r}" '
        'friction="{cf!r} 0.005 0.0001" contype="1" conaffinity="1"/>'
        '</body>'
        '</body>'
        '</worldbody>'
        '<actuator>{left_motor}{right_motor}'
        '<general name="push" site="load" gear="1 0 0 0 0 0"/>'
        '<general name="twist" site="load" gear="0 0 0 0 0 1"/>'
        '</actuator>'
        '</mujoco>').format(
            dt=config.timestep, r=r, m=config.mass, gx=-config.mass_offset, ixx=ixx, iyy=iyy,
            izz=izz,
            left=wheel('left_wheel', 1.0), right=wheel('right_wheel', -1.0),
            left_motor=motor('left'), right_motor=motor('right'),
            cx=-config.caster_offset, cz=caster_z, cr=config.caster_radius,
            cm=config.caster_mass, cf=config.caster_friction)


class EnginePlant:
    """
    The robot in the physics engine, stepped by its caller.

    :param config: what it is
    :raises EngineUnavailable: the engine is not installed
    """

    def __init__(self, config: EngineConfig) -> None:
        mujoco = load_mujoco()
        self.config = config
        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(mjcf(config))
        self.data = mujoco.MjData(self.model)
        self._wheel_qpos = [self.model.joint(name).qposadr[0]
                            for name in ('left_wheel_joint', 'right_wheel_joint')]
        self._wheel_qvel = [self.model.joint(name).dofadr[0]
                            for name in ('left_wheel_joint', 'right_wheel_joint')]
        start = config.initial_state
        self.data.qpos[0:3] = (start.x, start.y, config.wheel_radius)
        self.data.qpos[3:7] = yaw_quaternion(start.yaw)
        mujoco.mj_forward(self.model, self.data)
        self.kinematics = DiffDriveKinematics(config.wheel_radius, config.wheel_separation,
                                              config.ticks_per_turn, config.quadrature_factor)
        self.odometry = DiffDriveOdometry(self.kinematics)
        self.odometry.reset_pose(start.x, start.y, start.yaw)
        self.loops = (WheelLoop(), WheelLoop())
        self.pwm = (0.0, 0.0)
        self.saturated = False
        self._steps = 0  # engine steps taken: the plant's time, exact
        self._targets = (0, 0)  # [counts/s], as the bridge sends them
        self._last_counts = self.counts()
        self._command: Command = (0.0, 0.0)
        self._command_at: Optional[float] = None
        self.braking = False

    @property
    def time(self) -> float:
        """Return the plant's time [s]."""
        return self._steps * self.config.timestep

    # -- commands -------------------------------------------------------------------------

    def limit(self, command: Command) -> Command:
        """
        Clamp a command to the limits.

        :param command: (u_ref [m/s], w_ref [rad/s])
        :returns: the command the wheels are given
        """
        return clamp(command, self.config.max_linear, self.config.max_angular)

    def command(self, command: Command) -> Optional[Command]:
        """
        Take a command now: the wheel targets from the next wheel-loop period on.

        :param command: (u_ref [m/s], w_ref [rad/s])
        :returns: the command as the wheels get it (clamped), or None when it is refused
            because it is not finite (the last one goes on acting)
        """
        if not all(math.isfinite(value) for value in command):
            return None
        self._command = self.limit((float(command[0]), float(command[1])))
        self._command_at = self.time
        self.braking = False
        self._targets = tuple(int(round(target)) for target in
                              self.kinematics.body_to_counts_per_s(*self._command))
        return self._command

    # -- stepping -------------------------------------------------------------------------

    def counts(self) -> Tuple[int, int]:
        """Return the encoders' counts now (floor of the wheel angle in counts)."""
        per_rad = self.kinematics.counts_per_rad
        return tuple(int(math.floor(self.data.qpos[index] * per_rad))
                     for index in self._wheel_qpos)

    def _wheel_loop(self) -> None:
        if self._command_at is not None and not self.braking and \
                self.time - self._command_at > self.config.cmd_vel_timeout:
            self.braking = True  # as the firmware's watchdog: targets to zero
            self._targets = (0, 0)
        counts = self.counts()
        period = self.config.pid_period
        outputs, saturated = [], False
        for index, loop in enumerate(self.loops):
            measured = (counts[index] - self._last_counts[index]) / period
            output, wheel_saturated = loop.step(float(self._targets[index]), measured, period,
                                                self.config.gains)
            outputs.append(output)
            saturated = saturated or wheel_saturated
        self._last_counts = counts
        self.pwm = (outputs[0], outputs[1])
        self.saturated = saturated

    def _apply_load(self) -> None:
        force, torque = self.config.disturbance(self.time, self.truth())
        self.data.ctrl[2:4] = (force, torque)  # along the heading, about the vertical

    def advance(self, dt: float) -> None:
        """
        Advance the engine by ``dt`` (whole engine steps; the wheel loop at its period).

        The wheel loop's duty and the load are held between the loop's instants (the
        engine steps the motors' back EMF and the contacts in between), so the engine
        takes each period's steps in one call.

        :param dt: [s], a whole number of engine steps
        :raises PlantDiverged: the engine's state is no longer finite
        """
        remaining = int(round(dt / self.config.timestep))
        if abs(remaining * self.config.timestep - dt) > 1e-9:
            raise ValueError('the engine advances whole steps of {:g} s, not {:g} s (build '
                             'it with engine_timestep of its period)'.format(
                                 self.config.timestep, dt))
        per_pid = self.config.steps_per_pid
        while remaining > 0:
            phase = self._steps % per_pid
            if phase == 0:
                self._wheel_loop()
                self.data.ctrl[0:2] = self.pwm
                self._apply_load()
            steps = min(remaining, per_pid - phase)
            self._mujoco.mj_step(self.model, self.data, nstep=steps)
            self._steps += steps
            remaining -= steps
        # MuJoCo resets an unstable simulation to its start by itself (and counts it):
        # that is a divergence, not a fresh start.
        if self.data.warning[self._mujoco.mjtWarning.mjWARN_BADQACC].number or \
                not np.all(np.isfinite(self.data.qpos)):
            raise PlantDiverged('the engine diverged at t = {:.3f} s'.format(self.time))

    #: Take a command, advance by ``dt`` and measure: the model plant's sequence, shared.
    step = Plant.step

    # -- sensors --------------------------------------------------------------------------

    @property
    def state(self) -> RobotState:
        """Return the true state, as :attr:`Plant.state <.plant.Plant>` is."""
        return self.truth()

    def truth(self) -> RobotState:
        """Return the chassis' true pose and body velocities (ground truth)."""
        yaw = quaternion_yaw(*self.data.qpos[3:7])
        vx, vy = self.data.qvel[0], self.data.qvel[1]
        u = float(vx * math.cos(yaw) + vy * math.sin(yaw))
        return RobotState(float(self.data.qpos[0]), float(self.data.qpos[1]), yaw, u,
                          float(self.data.qvel[5]))

    def measure(self) -> Measurement:
        """
        Read the encoders now and update the odometry from them.

        :returns: the odometry (pose and velocities from the counts), the quantized wheel
            angles, their speeds and the true load
        """
        per_rad = self.kinematics.counts_per_rad
        left, right = (count / per_rad for count in self.counts())
        self.odometry.update(self.time, left, right)
        odometry = self.odometry
        state = RobotState(odometry.x, odometry.y, odometry.yaw, odometry.linear,
                           odometry.angular)
        return Measurement(self.time, state, (left, right),
                           self.kinematics.body_to_wheels(state.u, state.w),
                           self.config.disturbance(self.time, self.truth()))


def engine_timestep(period: float, pid_period: float = PID_PERIOD) -> float:
    """
    Return the engine step for a control period.

    It is the longest step of at most :data:`MAX_TIMESTEP` that both the period and the
    wheel loop's are whole numbers of.

    :param period: the control period (the plant advances by it) [s]
    :param pid_period: the wheel loop's period [s]
    :returns: the step [s]
    """
    common = math.gcd(int(round(period * 1e6)), int(round(pid_period * 1e6))) * 1e-6
    return common / math.ceil(common / MAX_TIMESTEP - 1e-9)


def engine_config(plant: PlantConfig, period: float) -> EngineConfig:
    """
    Return the engine's robot of a simulated robot's configuration.

    It takes the geometry, mass, yaw inertia, start pose, load, limits and command timeout
    (the chassis' roll and pitch inertia and the rest of the URDF are the engine's); the engine
    has its own encoders (the firmware's 600 pulses x 4 per turn), wheel loop and motors
    instead of the model's dynamics, noise and latency.

    :param plant: the simulated robot
    :param period: the control period it is advanced by [s]
    :returns: its configuration in the engine
    """
    roll, pitch, _ = EngineConfig().inertia
    return EngineConfig(
        wheel_radius=plant.wheel_radius, wheel_separation=plant.wheel_separation,
        mass=plant.robot.mass, inertia=(roll, pitch, plant.robot.inertia),
        initial_state=plant.initial_state,
        disturbance=plant.disturbance, max_linear=plant.max_linear,
        max_angular=plant.max_angular, cmd_vel_timeout=plant.cmd_vel_timeout,
        timestep=engine_timestep(period))


def make_plant(plant: PlantConfig, engine: str, period: float) -> Union[Plant, EnginePlant]:
    """
    Build a simulated robot: the model, or the robot in the physics engine.

    :param plant: the simulated robot
    :param engine: one of :data:`ENGINES`
    :param period: the control period it is advanced by [s] (the engine's step fits it)
    :returns: the plant, stepped by its caller
    :raises EngineUnavailable: ``engine`` is mujoco and MuJoCo is not installed
    """
    if engine not in ENGINES:
        raise ValueError('engine must be one of {} (got {!r})'.format(
            ', '.join(ENGINES), engine))
    return Plant(plant) if engine == 'model' else EnginePlant(engine_config(plant, period))
