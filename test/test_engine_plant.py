"""
The physics-engine plant (MuJoCo), ROS-free: at rest, commanded, pushed, deterministic.

The engine's robot is not the model the controllers assume: wheels on a floor under the
firmware's speed loop. These tests hold it to what a robot on a floor does, measured on
its ground truth (the chassis' pose and velocity in the engine) and on what its encoders
report.
"""

import builtins
import math
from pathlib import Path
import re
from xml.etree import ElementTree

import numpy as np
import pytest

from wmr_backstepping.core.disturbance import make_disturbance
from wmr_backstepping.core.model import preset, RobotParameters, RobotState
from wmr_backstepping.core.wheel_pid import PID_PERIOD, WheelGains
from wmr_backstepping.runtime import engine
from wmr_backstepping.runtime.engine import EngineConfig, EnginePlant, EngineUnavailable
from wmr_backstepping.runtime.plant import PlantConfig

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 0.02  # [s] the hardware scenario's control period


def drive(plant: EnginePlant, command, seconds: float):
    """Command (u, w) every period for ``seconds``; return the truths and measurements."""
    truths, measurements = [], []
    for _ in range(int(round(seconds / PERIOD))):
        plant.command(command)
        plant.advance(PERIOD)
        truths.append(plant.truth())
        measurements.append(plant.measure())
    return truths, measurements


def test_the_firmware_loop_constants_are_the_c_firmwares():
    source = (ROOT / 'firmware' / 'wmr_firmware' / 'wmr_firmware.ino').read_text()
    period = re.search(r'PID_PERIOD_US = (\d+)UL', source)
    gains = re.search(r'wmr_set_pid_t gains = \{([^}]*)\}', source)
    assert int(period.group(1)) * 1e-6 == pytest.approx(PID_PERIOD)
    values = [float(text.strip().rstrip('f')) for text in gains.group(1).split(',')]
    defaults = WheelGains()
    assert values == pytest.approx([defaults.kp, defaults.ki, defaults.kd, defaults.kf])


def test_the_engines_robot_is_the_urdfs():
    robot = ElementTree.parse(ROOT / 'urdf' / 'wmr.urdf').getroot()
    links = {link.get('name'): link for link in robot.findall('link')}
    joints = {joint.get('name'): joint for joint in robot.findall('joint')}

    def numbers(element, attribute):
        return [float(value) for value in element.get(attribute).split()]

    config = EngineConfig()
    wheel = links['left_wheel']
    assert float(wheel.find('visual/geometry/cylinder').get('radius')) == config.wheel_radius
    assert float(wheel.find('visual/geometry/cylinder').get('length')) == config.wheel_width
    assert float(wheel.find('inertial/mass').get('value')) == config.wheel_mass
    left = numbers(joints['left_wheel_joint'].find('origin'), 'xyz')[1]
    right = numbers(joints['right_wheel_joint'].find('origin'), 'xyz')[1]
    assert left - right == pytest.approx(config.wheel_separation)
    base = links['base_link']
    assert float(base.find('inertial/mass').get('value')) == config.mass
    inertia = base.find('inertial/inertia')
    assert tuple(float(inertia.get(name)) for name in ('ixx', 'iyy', 'izz')) == config.inertia
    assert numbers(base.find('inertial/origin'), 'xyz') == [-config.mass_offset, 0.0, 0.0]
    caster = links['caster']
    assert float(caster.find('visual/geometry/sphere').get('radius')) == config.caster_radius
    assert float(caster.find('inertial/mass').get('value')) == config.caster_mass
    # The engine's bodies where the URDF has them: the caster's centre and the chassis box.
    plant = EnginePlant(config)
    x, y, z = numbers(joints['caster_joint'].find('origin'), 'xyz')
    assert list(plant.model.body('caster').pos) == pytest.approx([x, y, z])
    box = plant.model.geom('chassis')
    assert list(2.0 * box.size) == pytest.approx(numbers(base.find('visual/geometry/box'),
                                                         'size'))
    assert list(box.pos) == pytest.approx(numbers(base.find('visual/origin'), 'xyz'))
    for name, side in (('left_wheel', left), ('right_wheel', right)):
        assert list(plant.model.body(name).pos) == pytest.approx([0.0, side, 0.0])


def test_the_robot_at_rest_stays_at_rest():
    plant = EnginePlant(EngineConfig(initial_state=RobotState(2.0, 3.0, 0.5)))
    truths, measurements = drive(plant, (0.0, 0.0), 4.0)
    settled = truths[-1]
    # The contacts settle within a fraction of a millimetre; nothing moves after.
    assert math.hypot(settled.x - 2.0, settled.y - 3.0) < 5e-4
    assert abs(settled.yaw - 0.5) < 1e-6
    assert abs(settled.u) < 1e-6 and abs(settled.w) < 1e-6
    assert math.hypot(truths[-1].x - truths[50].x, truths[-1].y - truths[50].y) < 1e-6
    assert plant.pwm == (0.0, 0.0)  # a zero target switches the motors off
    # The wheels turn at most a count as the robot settles on its contacts.
    odometry, count = measurements[-1].state, 1.0 / plant.kinematics.counts_per_rad
    assert math.hypot(odometry.x - 2.0, odometry.y - 3.0) <= plant.config.wheel_radius * count
    assert abs(odometry.yaw - 0.5) <= 2.0 * plant.config.wheel_radius * count / 0.33
    assert measurements[-1].state == measurements[50].state


def test_a_constant_command_settles_and_drives_its_circle():
    plant = EnginePlant(EngineConfig())
    truths, _ = drive(plant, (0.3, 0.3), 14.0)
    targets = plant.kinematics.body_to_wheels(0.3, 0.3)
    wheel_speeds = [plant.data.qvel[index] for index in plant._wheel_qvel]
    # The firmware's loop holds each wheel at its target (counts/s within a count a period).
    for speed, target in zip(wheel_speeds, targets):
        assert speed == pytest.approx(target, rel=0.02)
    late = truths[int(3.0 / PERIOD):]
    u = np.array([state.u for state in late])
    w = np.array([state.w for state in late])
    assert np.mean(u) == pytest.approx(0.3, rel=0.01)
    # The tyres touch the floor at their mid-planes: the body turns as its wheels say.
    assert np.mean(w) == pytest.approx(0.3, rel=0.01)
    # The circle it drives: radius u / w, from the positions (a least-squares circle).
    x = np.array([state.x for state in late])
    y = np.array([state.y for state in late])
    a = np.column_stack([x, y, np.ones_like(x)])
    cx, cy, c = np.linalg.lstsq(a, x * x + y * y, rcond=None)[0]
    radius = math.sqrt(c + 0.25 * (cx * cx + cy * cy))
    assert radius == pytest.approx(np.mean(u) / np.mean(w), rel=0.01)
    assert radius == pytest.approx(1.0, rel=0.1)


def test_the_odometry_is_the_encoders_quantized_and_follows_the_wheels():
    plant = EnginePlant(EngineConfig())
    truths, measurements = drive(plant, (0.3, 0.0), 3.0)
    per_rad = plant.kinematics.counts_per_rad
    for angle in measurements[-1].wheel_angles:
        assert angle * per_rad == pytest.approx(round(angle * per_rad), abs=1e-9)
    odometry, truth = measurements[-1].state, truths[-1]
    assert math.hypot(odometry.x - truth.x, odometry.y - truth.y) < 0.005
    assert odometry.u == pytest.approx(0.3, abs=0.01)


def test_a_push_on_the_chassis_is_taken_by_the_wheel_loop():
    push = make_disturbance('step', start_time=3.1, force=-0.5, torque=0.02)
    plant = EnginePlant(EngineConfig(disturbance=push))
    truths, measurements = drive(plant, (0.3, 0.0), 3.0)
    before = sum(plant.pwm) / 2.0
    assert measurements[-1].load == (0.0, 0.0)
    truths, measurements = drive(plant, (0.3, 0.0), 4.0)
    assert measurements[-1].load == (-0.5, 0.02)
    # More duty against the push, the speed held; the torque turns the robot a little.
    assert sum(plant.pwm) / 2.0 > before + 1.0
    assert truths[-1].u == pytest.approx(0.3, rel=0.02)
    assert truths[-1].yaw > 1e-3


def test_two_runs_are_equal():
    def run():
        plant = EnginePlant(EngineConfig(initial_state=RobotState(2.0, 3.0, 0.0)))
        truths, _ = drive(plant, (0.4, -0.5), 3.0)
        return [(state.x, state.y, state.yaw) for state in truths]

    assert np.max(np.abs(np.array(run()) - np.array(run()))) <= 1e-9


def test_no_command_for_the_timeout_brings_the_wheels_to_rest():
    plant = EnginePlant(EngineConfig(cmd_vel_timeout=0.5))
    drive(plant, (0.3, 0.0), 2.0)
    for _ in range(int(round(2.0 / PERIOD))):
        plant.advance(PERIOD)  # no command
    assert plant.braking and plant.pwm == (0.0, 0.0)
    assert abs(plant.truth().u) < 0.01


def test_without_the_engine_the_refusal_names_the_install(monkeypatch):
    real_import = builtins.__import__

    def no_mujoco(name, *args, **kwargs):
        if name == 'mujoco':
            raise ImportError('No module named mujoco')
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, '__import__', no_mujoco)
    with pytest.raises(EngineUnavailable, match=r'pip install mujoco$'):
        EnginePlant(EngineConfig())
    assert engine.INSTALL == 'pip install mujoco'


def test_the_engine_step_fits_the_control_period():
    assert engine.engine_timestep(0.02) == pytest.approx(0.002)
    assert engine.engine_timestep(0.004) == pytest.approx(0.002)
    assert engine.engine_timestep(0.005) == pytest.approx(0.005 / 3)  # and 6 a wheel loop
    assert engine.engine_timestep(0.003) == pytest.approx(0.001)
    # The paper's 5 ms period: the engine keeps the caller's time to the step.
    plant = engine.make_plant(PlantConfig(robot=RobotParameters(preset('pioneer3dx'))),
                              'mujoco', 0.005)
    for _ in range(200):
        plant.command((0.3, 0.0))
        plant.advance(0.005)
    assert plant.time == pytest.approx(1.0, abs=1e-9)
    assert plant.truth().u == pytest.approx(0.3, rel=0.02)
    with pytest.raises(ValueError, match='whole steps of 0.002 s, not 0.005 s'):
        EnginePlant(EngineConfig()).advance(0.005)


@pytest.mark.parametrize('fields,message', [
    ({'timestep': 0.003}, 'pid_period 0.01 s must be a whole number of timestep'),
    ({'caster_radius': 0.2}, 'caster_radius must be below wheel_radius'),
    ({'resistance': 0.0}, 'resistance must be > 0'),
])
def test_a_configuration_the_engine_cannot_run_is_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        EngineConfig(**fields)
