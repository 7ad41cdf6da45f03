"""Parameter files and command lines read as rcl reads them, without ROS."""

import pytest

from wmr_backstepping.config.graphs import GRAPHS
from wmr_backstepping.config.parameters import (
    build_from, check_names, check_qos_overrides, ConfigError, field_default, node_parameters,
    own_parameter_names, ParamSpec, ros_argument_sources, section_matches, widen)
from wmr_backstepping.config.resources import find_config
from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.config.specs import NODE_SPECS
from wmr_backstepping.core.dynamic import DynamicGains
from wmr_backstepping.runtime.simulator import check_scenario
from wmr_backstepping.tools.launcher import check_graph, child_environment


@pytest.mark.parametrize('key,name,expected', [
    ('/**', '/sim_plant', True),
    ('/**', '/robot1/sim_plant', True),
    ('/**/sim_plant', '/sim_plant', True),
    ('/**/sim_plant', '/robot1/sim_plant', True),
    ('/**/sim_plant', '/a/b/sim_plant', True),
    ('sim_plant', '/sim_plant', True),
    ('sim_plant', '/robot1/sim_plant', False),  # a plain name is at the root, as in rcl
    ('/robot1/sim_plant', '/robot1/sim_plant', True),
    ('/robot2/sim_plant', '/robot1/sim_plant', False),
    ('/*/sim_plant', '/robot1/sim_plant', True),
    ('/*/sim_plant', '/sim_plant', False),
    ('/robot1/*', '/robot1/sim_plant', True),
    ('/**/kinematic_controller', '/robot1/sim_plant', False),
])
def test_section_keys_match_nodes_with_rcl_wildcards(key, name, expected):
    assert section_matches(key, name) is expected


def test_later_sections_override_earlier_ones_in_file_order():
    # rcl applies the matching sections in the order of the file.
    document = {'/**/sim_plant': {'ros__parameters': {'initial_x': 2.0, 'duration': 1.0}},
                '/**': {'ros__parameters': {'initial_x': 5.0}}}
    assert node_parameters(document, 'sim_plant') == {'initial_x': 5.0, 'duration': 1.0}
    document = {'/**': {'ros__parameters': {'initial_x': 5.0, 'nested': {'a': {'b': 1}}}},
                'sim_plant': {'ros__parameters': {'initial_x': 2.0}}}
    assert node_parameters(document, 'sim_plant') == {'initial_x': 2.0, 'nested.a.b': 1}
    assert node_parameters(document, 'sim_plant', wildcards=False) == {'initial_x': 2.0}


def test_ros_arguments_give_files_and_assignments_in_order():
    argv = ['prog', '--user', '-p', 'not_ros', '--ros-args', '-r', '__ns:=/r1', '-p',
            'a:=1', '--params-file', 'one.yaml', '--param', 'node:b:=2', '--', '-p', 'x',
            '--ros-args', '--params-file', 'two.yaml']
    assert ros_argument_sources(argv) == (['one.yaml', 'two.yaml'], ['a:=1', 'node:b:=2'])
    assert ros_argument_sources(['prog']) == ([], [])


def test_a_nodes_own_names_leave_out_shared_sections_and_other_nodes():
    documents = [
        {'/**': {'ros__parameters': {'radius': 2.0, 'use_sim_time': True}},
         '/**/sim_plant': {'ros__parameters': {'raduis': 1.0, 'linear': {'x': {'v': 1}}}},
         '/robot2/sim_plant': {'ros__parameters': {'other_robot': 1}},
         '/robot1/*': {'ros__parameters': {'everyone_in_robot1': 1}},
         'kinematic_controller': {'ros__parameters': {'gama': 1}}},
        {'/robot1/sim_plant': {'ros__parameters': {'qos_overrides./odom.depth': 5,
                                                   'second_file': 1}}},
        ['not a parameter file']]
    assignments = ['gamma:=1.0', 'sim_plant:mine:=1', 'kinematic_controller:not_mine:=2',
                   'use_sim_time:=true']
    assert own_parameter_names(documents, assignments, '/robot1/sim_plant') == [
        'gamma', 'linear.x.v', 'mine', 'raduis', 'second_file']
    # rclpy's own names, for the QoS overrides' check.
    assert own_parameter_names(documents, assignments, '/robot1/sim_plant', built_in=True) == [
        'qos_overrides./odom.depth', 'use_sim_time']


def test_qos_overrides_of_no_endpoint_are_refused_with_the_closest_one():
    declared = ['qos_overrides./robot1/odom.subscription.' + policy
                for policy in ('depth', 'history', 'reliability')]
    given = ['use_sim_time', 'qos_overrides./robot1/odom.subscription.depth']
    check_qos_overrides(given, declared, '/robot1/kinematic_controller')  # its own pass
    with pytest.raises(ConfigError) as refused:
        check_qos_overrides(given + ['qos_overrides./odom.subscription.depth'], declared,
                            '/robot1/kinematic_controller')
    message = str(refused.value)
    assert message.startswith('/robot1/kinematic_controller: QoS override(s) of no endpoint '
                              'of this node: qos_overrides./odom.subscription.depth (did you '
                              'mean qos_overrides./robot1/odom.subscription.depth?)'), message
    assert 'it overrides only qos_overrides./robot1/odom.subscription;' in message
    with pytest.raises(ConfigError, match='none of its endpoints takes overrides'):
        check_qos_overrides(['qos_overrides./odom.publisher.depth'], [], '/sim_plant')


def test_unknown_names_are_refused_with_the_closest_known_one():
    specs = [ParamSpec('radius', 1.0, 'radius [m]'), ParamSpec('gamma', 1.0, 'gain')]
    with pytest.raises(ConfigError, match=r'raduis \(did you mean radius\?\)'):
        check_names(specs, ['raduis', 'gamma'])
    # Known names pass, and those rclpy declares itself.
    check_names(specs, ['radius', 'use_sim_time', 'qos_overrides./odom.publisher.depth'])


def test_an_integer_for_a_double_is_a_double():
    spec = ParamSpec('radius', 1.0, 'radius [m]', min_value=0.0)
    assert widen(spec, 2) == 2.0 and isinstance(widen(spec, 2), float)
    assert widen(spec, True) is True  # a bool is no number here: refused by validate
    assert spec.validate(True) is not None
    array = ParamSpec('center', [0.0, 0.0], 'centre [m]')
    assert widen(array, [1, 2.5]) == [1.0, 2.5]
    assert spec.validate(2) is None


def test_node_logs_are_coloured_on_a_terminal_only():
    assert child_environment({'A': '1'}, terminal=False) == {
        'A': '1', 'RCUTILS_COLORIZED_OUTPUT': '0'}
    assert child_environment({}, terminal=True)['RCUTILS_COLORIZED_OUTPUT'] == '1'
    assert child_environment({'RCUTILS_COLORIZED_OUTPUT': '1'}, terminal=False)[
        'RCUTILS_COLORIZED_OUTPUT'] == '1'  # the user's choice stands


def test_launcher_overrides_are_checked_where_the_nodes_will_see_them():
    document = read_parameter_file('paper_circle.yaml')
    check_graph(document, {'sim_plant': {'duration': 3}}, GRAPHS['sim'].nodes)
    with pytest.raises(ConfigError, match=r"sim_plant: parameter 'duration' must be >= 0"):
        check_graph(document, {'sim_plant': {'duration': -3.0}}, GRAPHS['sim'].nodes)
    # a plain node key in the file: --set merges into it, as rcl merges a second file
    document['kinematic_controller'] = {'ros__parameters': {'a': 0.3}}
    with pytest.raises(ConfigError, match=r'kinematic_controller: unknown .*kx_typo'):
        check_graph(document, {'kinematic_controller': {'kx_typo': 1.0}}, GRAPHS['sim'].nodes)


def test_one_segment_wildcards_configure_root_nodes_as_rcl_does():
    # The file #22 saw: a last '/*' section (one segment: every node at the root) that the
    # nodes applied and the pure simulator did not.
    document = {'/**': {'ros__parameters': {'control_period': 0.005}},
                '/**/dynamic_controller': {'ros__parameters': {'k1': [20.0, 10.0]}},
                '/*/dynamic_controller': {'ros__parameters': {'k1': [1.0, 1.0]}},
                '/*': {'ros__parameters': {'control_period': 0.01}}}
    assert node_parameters(document, 'dynamic_controller') == {
        'control_period': 0.01, 'k1': [20.0, 10.0]}  # '/*/name' is one namespace deep
    assert node_parameters(document, 'dynamic_controller', wildcards=False) == {
        'k1': [20.0, 10.0]}


def test_the_simulator_runs_a_file_as_the_nodes_do_one_segment_wildcards_included(tmp_path):
    # config/paper_circle.yaml with a last '/*' section: the nodes run at 10 ms, where the
    # dynamic controller refuses the paper's gains; so does the simulator now (it ran them
    # at 5 ms).
    path = tmp_path / 'paper_circle_10ms.yaml'
    path.write_text(find_config('paper_circle.yaml').read_text()
                    + '\n/*:\n  ros__parameters:\n    control_period: 0.01\n')
    scenario = load_scenario(path)
    assert scenario.control_period == 0.01
    with pytest.raises(ValueError, match='diverge at control_period 0.01 s'):
        check_scenario(scenario)


def test_core_objects_are_built_from_the_values_of_their_fields_names():
    values = {'k1': [30.0, 4.0], 'k2': [20.0, 2.0], 'gamma': [1.0, 1.0], 'k_id': [5.0, 5.0],
              'gamma_id': [1.0, 1.0], 'filter_frequency': 10.0, 'kx': 'not a gain'}
    gains = build_from(DynamicGains, values)
    assert gains == DynamicGains(k1=(30.0, 4.0), k2=(20.0, 2.0), gamma=(1.0, 1.0),
                                 k_id=(5.0, 5.0), gamma_id=(1.0, 1.0), filter_frequency=10.0)
    with pytest.raises(ValueError, match='k1'):  # the core's own check
        build_from(DynamicGains, dict(values, k1=[-1.0, 4.0]))
    with pytest.raises(KeyError):
        build_from(DynamicGains, {'k1': [30.0, 4.0]})
    # A parameter's default is its field's, as a parameter value.
    assert field_default(DynamicGains, 'k1') == [120.0, 14.0]
    spec = next(spec for spec in NODE_SPECS['dynamic_controller'] if spec.name == 'k1')
    assert spec.default == list(DynamicGains().k1)
