"""The package's reading of parameter files against rcl's own, file by file."""

from graph_helpers import domain_id
import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node

from wmr_backstepping.config.parameters import (
    BUILT_IN, merge_documents, node_parameters, overrides_document, section_matches)
from wmr_backstepping.config.resources import find_config
import yaml

#: Files that mix the section keys rcl knows, each in an order that matters.
DOCUMENTS = {
    'wildcards_then_own': {
        '/**': {'ros__parameters': {'a': 1.0, 'b': 'all', 'nested': {'x': {'y': 2}}}},
        '/**/probe': {'ros__parameters': {'a': 2.0}},
        '/*': {'ros__parameters': {'b': 'root', 'c': [1, 2]}}},
    'own_then_wildcards': {
        'probe': {'ros__parameters': {'a': 3.0, 'd': True}},
        '/*': {'ros__parameters': {'a': 4.0}},
        '**': {'ros__parameters': {'d': False}}},
    'other_namespaces_and_nodes': {
        '/robot1/probe': {'ros__parameters': {'a': 5.0}},
        '/*/probe': {'ros__parameters': {'b': 'deep'}},
        '/probe': {'ros__parameters': {'c': 'mine'}},
        '/**/other': {'ros__parameters': {'d': 1}}},
}


@pytest.fixture(scope='module')
def context():
    context = Context()
    rclpy.init(context=context, domain_id=domain_id(110))
    yield context
    rclpy.try_shutdown(context=context)


def rcl_parameters(context, path, name: str, namespace: str = '/',
                   given: dict = None) -> dict:
    """
    Return what rcl gives node ``namespace/name`` from the file at ``path`` (or files, a list).

    Every node declares ``use_sim_time`` and ``start_type_description_service``: they are
    left out unless the file gives them (``given``, the package's reading of it).
    """
    node = Node(name, namespace=namespace, context=context,
                cli_args=['--ros-args'] + [argument for one in
                                           (path if isinstance(path, list) else [path])
                                           for argument in ('--params-file', str(one))],
                automatically_declare_parameters_from_overrides=True)
    try:
        return as_lists({parameter.name: parameter.value
                         for parameter in node.get_parameters_by_prefix('').values()
                         if parameter.name not in BUILT_IN or parameter.name in (given or {})})
    finally:
        node.destroy_node()


def as_lists(values: dict) -> dict:
    """Return the values with rcl's arrays as lists."""
    return {name: list(value) if not isinstance(value, (str, bool, int, float)) else value
            for name, value in values.items()}


@pytest.mark.parametrize('case', sorted(DOCUMENTS))
def test_a_root_node_gets_from_a_file_what_rcl_gives_it(context, tmp_path, case):
    path = tmp_path / 'params.yaml'
    path.write_text(yaml.safe_dump(DOCUMENTS[case], sort_keys=False))
    ours = node_parameters(DOCUMENTS[case], 'probe')
    assert ours == rcl_parameters(context, path, 'probe', given=ours)


def test_the_shipped_files_mean_to_each_root_node_what_they_mean_to_rcl(context):
    # The scenario files the pure simulator reads as the nodes do (config/scenario.py).
    for name in ('paper_circle.yaml', 'hardware.yaml', 'excite_sim.yaml'):
        path = find_config(name)
        document = yaml.safe_load(path.read_text())
        for node in ('sim_plant', 'kinematic_controller', 'dynamic_controller',
                     'trajectory_generator', 'arduino_bridge'):
            ours = node_parameters(document, node)
            assert ours == rcl_parameters(context, path, node, given=ours), (name, node)
    # The Wi-Fi profile after the hardware scenario: its QoS overrides merge into the file's.
    paths = [find_config(name) for name in ('hardware.yaml', 'wifi_qos.yaml')]
    document = merge_documents([yaml.safe_load(path.read_text()) for path in paths])
    for node in ('arduino_bridge', 'dynamic_controller', 'web_planner'):
        ours = node_parameters(document, node)
        assert ours == rcl_parameters(context, paths, node, given=ours), node


def test_a_namespaced_node_takes_the_sections_its_name_matches(context, tmp_path):
    path = tmp_path / 'params.yaml'
    document = DOCUMENTS['other_namespaces_and_nodes']
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    expected = {}
    for key, section in document.items():
        if section_matches(key, '/robot1/probe'):
            expected.update(section['ros__parameters'])
    assert expected == {'a': 5.0, 'b': 'deep'}
    assert rcl_parameters(context, path, 'probe', '/robot1') == expected


def test_files_in_order_and_the_given_values_merge_as_rcl_merges_them(context, tmp_path):
    # wmr_launch's files (--params, --extra-params, then --set as one more file) and a
    # launch file's (params_file, extra_params_file, the arguments given): the package
    # checks what the nodes will be given with the same merge. A key seen before merges
    # into its first place (the first file's bare 'probe' before its '/*' and '**'), a new
    # one comes last and wins.
    documents = [DOCUMENTS['own_then_wildcards'], DOCUMENTS['wildcards_then_own'],
                 overrides_document({'/probe': {'b': 'given', 'e': 7}}),
                 overrides_document({'probe': {'a': 9.0, 'd': 'lost'}}),
                 {'/**': {'ros__parameters': {'nested': {'x': {'z': 3}}}}}]
    paths = []
    for k, document in enumerate(documents):
        paths.append(tmp_path / 'params{}.yaml'.format(k))
        paths[-1].write_text(yaml.safe_dump(document, sort_keys=False))
    ours = node_parameters(merge_documents(documents), 'probe')
    assert (ours['a'], ours['b'], ours['d'], ours['e']) == (2.0, 'given', False, 7)
    # A nested value merges name by name: the later file's nested.x.z beside nested.x.y.
    assert (ours['nested.x.y'], ours['nested.x.z']) == (2, 3)
    assert ours == rcl_parameters(context, paths, 'probe', given=ours)
