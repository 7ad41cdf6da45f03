"""
Identification through the ROS graph, as a user brings up a robot.

``wmr_launch excite --record BAG`` (the excitation node driving ``sim_plant`` in lock-step,
600-pulse encoders, velocity noise and a two-period command latency; the recorder), then
``identify BAG``: the identified theta, the validation fit, the parameter file the dynamic
controller loads, and the paper circle tracked with it as well as with the true theta.
Through the bridge and the emulated Arduino in real time: test_arduino_bridge.

One preset goes through the graph (another than the launch files' default, which
test_cli's ``ros2 launch`` excitation identifies): every preset is identified from the
same excitation, encoders, noise and latency through the pure simulator in
test_identification, and the lock-step graph is that simulator (test_lock_step).
"""

from dataclasses import replace

from graph_helpers import assert_gone, domain_id, python_module, run_to_end, started_pids
import numpy as np
import pytest

from wmr_backstepping.analysis.series import read_run
from wmr_backstepping.config.scenario import load_scenario, node_values, read_parameter_file
from wmr_backstepping.config.specs import DYNAMIC_CONTROLLER
from wmr_backstepping.core.identification import identify
from wmr_backstepping.core.model import DynamicParameters, PRESETS
from wmr_backstepping.runtime.simulator import simulate
from wmr_backstepping.tools import identify as identify_tool

#: Excitation length of the graph runs [s] (the last 30 % validates): identification takes
#: 20 s at least, and the dominant parameters come within 1 % of the truth from 22 s.
DURATION = 22.0
#: The preset of the graph run (``--set sim_plant:robot:=``).
PRESET = 'pioneer3dx'
#: th1, th2, th4, th6: the dominant parameters (th3 and th5 are a hundred times smaller).
DOMINANT = (0, 1, 3, 5)


def launch_excitation(argv, domain: int, folder, timeout: float) -> str:
    """Run the launcher to its end; return its output after checking it ended cleanly."""
    process, output = run_to_end(argv, domain, folder, timeout)
    assert process.returncode == 0, output[-4000:]
    assert 'excitation complete' in output, output[-4000:]
    assert_gone(started_pids(output))
    return output


def identified_model(bag):
    """Identify theta from a bag's cmd_vel and odom."""
    data = read_run(bag)
    commands, odom = data.series['cmd_vel'], data.series['odom']
    return identify(commands['t'], commands['u_ref'], commands['w_ref'], odom['t'], odom['u'],
                    odom['w'])


def _error_after_step(preset: str, theta) -> float:
    """Return the distance error RMS after the step of the paper circle, preset plant."""
    scenario = load_scenario('paper_circle.yaml')
    true = replace(scenario.plant.robot, dynamics=PRESETS[preset])
    scenario.plant = replace(scenario.plant, robot=true)
    scenario.controller_robot = replace(true, dynamics=DynamicParameters.from_sequence(theta))
    scenario.duration = 70.0
    result = simulate(scenario)
    after = result['t'] >= 50.0
    return float(np.sqrt(np.mean(result.distance_error[after] ** 2)))


def test_a_preset_is_identified_through_the_lock_step_graph(tmp_path):
    preset = PRESET
    bag = tmp_path / 'bag'
    launch_excitation(
        python_module('wmr_backstepping.tools.launcher', 'excite', '--record', str(bag),
                      '--duration', str(DURATION), '--set', 'sim_plant:robot:=' + preset),
        domain_id(72), tmp_path, 240.0)
    result = identified_model(bag)
    true = PRESETS[preset].as_tuple()
    errors = [abs(result.theta[i] - true[i]) / abs(true[i]) for i in DOMINANT]
    assert max(errors) <= 0.10, (preset, result.theta, true, errors)
    assert min(result.fit) >= 90.0, result.fit
    assert 0.005 <= result.dead_time <= 0.015, result.dead_time  # the plant's 10 ms
    # The tool writes the file the dynamic controller loads as it is.
    out = tmp_path / 'theta.yaml'
    assert identify_tool.main([str(bag), '--out', str(out),
                               '--figure', str(tmp_path / 'validation.png')]) == 0
    values = node_values(read_parameter_file(str(out)), 'dynamic_controller',
                         DYNAMIC_CONTROLLER)
    assert values['robot'] == 'custom'
    assert values['theta'] == pytest.approx(result.theta, rel=1e-6)
    assert (tmp_path / 'validation.png').stat().st_size > 10000
    # The controller believing the identified theta tracks as well as with the true one.
    exact = _error_after_step(preset, true)
    identified = _error_after_step(preset, result.theta)
    assert identified <= 1.2 * exact, (identified, exact)


def test_the_engine_robot_is_brought_up_through_the_graph(tmp_path):
    # wmr_launch excite --engine mujoco --record BAG, then identify BAG --base: the robot in
    # the physics engine (config/excite_mujoco.yaml, its excitation DURATION long: the fit
    # is 95 % and 89 % from it), identified as a real one would be.
    bag = tmp_path / 'bag'
    launch_excitation(
        python_module('wmr_backstepping.tools.launcher', 'excite', '--engine', 'mujoco',
                      '--record', str(bag), '--duration', str(DURATION)),
        domain_id(73), tmp_path, 240.0)
    result = identified_model(bag)
    assert min(result.fit) >= 85.0, result.fit
    assert 0.02 <= result.dead_time <= 0.06, result.dead_time
    # The circle's file holds th3..th6 as found here (test_engine_bringup: and tracks with
    # them), within three of their standard errors.
    circle = node_values(read_parameter_file('mujoco_circle.yaml'), 'dynamic_controller',
                         DYNAMIC_CONTROLLER)
    for index in range(2, 6):
        assert abs(circle['theta'][index] - result.theta[index]) <= \
            3.0 * result.robust_errors[index], (index, circle['theta'], result.theta)
    out = tmp_path / 'circle.yaml'
    assert identify_tool.main([str(bag), '--out', str(out), '--base', 'mujoco_circle.yaml',
                               '--figure', str(tmp_path / 'validation.png')]) == 0
    written = load_scenario(out)
    assert written.engine == 'mujoco'
    assert written.controller_robot.dynamics.as_tuple() == pytest.approx(result.theta,
                                                                         rel=1e-6)
