"""The web planner's protocol, ROS-free: the page's commands checked, the node's messages typed."""

import json
import math

import jsonschema
import pytest

from wmr_backstepping.web.protocol import (
    CommandError, hello_message, MAX_MESSAGE_BYTES, node_message_validator, parse_command,
    protocol_schema)
from wmr_backstepping.web.server import LiveState

LIMITS = {'max_waypoints': 5, 'max_speed': 1.0, 'max_push_force': 5.0, 'max_push_torque': 0.5}


@pytest.mark.parametrize('text,reason', [
    ('not json', 'not JSON: Expecting value'),
    ('[1, 2]', 'a message must be a JSON object'),
    ('{"speed": 1}', "'type' is a required property"),
    ('{"type": "fly"}', "type: 'fly' is not one of ['clear', 'push', 'run', 'stop']"),
    ('{"type": "stop", "x": 1}', "Additional properties are not allowed ('x' was unexpected)"),
    ('{"type": "push", "force": NaN, "torque": 0}', 'NaN is not a number JSON allows'),
    ('{"type": "push", "force": 1e9, "torque": 0}',
     'force: 1000000000.0 is greater than the maximum of 5.0'),
    ('{"type": "push", "force": true, "torque": 0}', "force: True is not of type 'number'"),
    ('{"type": "push", "force": 1}', "'torque' is a required property"),
    ('{"type": "run", "waypoints": [[0, 0]], "speed": 5}', 'speed: 5 is not valid under any'),
    ('{"type": "run", "waypoints": [[0, 0]], "speed": 0.005}', 'speed: 0.005 is not valid'),
    ('{"type": "run", "waypoints": [[0, 0], [1]], "speed": 0.2}',
     'waypoints/1: [1] is too short'),
    ('{"type": "run", "waypoints": [[0, 0, 1]], "speed": 0.2}', 'waypoints/0: Expected at most'),
    ('{"type": "run", "waypoints": [[0, 2e4]], "speed": 0.2}',
     'waypoints/0/1: 20000.0 is greater than the maximum of 10000.0'),
    ('{"type": "run", "waypoints": [], "speed": 0.2}', 'waypoints: [] should be non-empty'),
    (json.dumps({'type': 'run', 'waypoints': [[0, k] for k in range(6)], 'speed': 0.2}),
     'waypoints: [[0, 0], [0, 1], [0, 2], [0, 3], [0, 4], [0, 5]] is too long'),
    ('{"type": "stop", "id": -1}', 'id: -1 is less than the minimum of 0'),
    ('{"type": "stop", "id": "7"}', "id: '7' is not of type 'integer'"),
    (json.dumps({'type': 'stop', 'pad': 'x' * 20000}),
     'message larger than {} bytes'.format(MAX_MESSAGE_BYTES)),
])
def test_a_refused_command_says_why(text, reason):
    with pytest.raises(CommandError) as refused:
        parse_command(text, LIMITS)
    assert str(refused.value).startswith(reason), str(refused.value)


def test_the_commands_the_page_sends_are_taken_with_floats():
    assert parse_command('{"type": "run", "id": 7, "speed": 0, "waypoints": [[1, 2], '
                         '[3.0, -1.5]]}', LIMITS) == {
        'type': 'run', 'id': 7, 'speed': 0.0, 'waypoints': [(1.0, 2.0), (3.0, -1.5)]}
    assert parse_command('{"type": "run", "speed": 1, "waypoints": [[0, 0]]}',
                         LIMITS)['speed'] == 1.0
    assert parse_command('{"type": "stop"}', LIMITS) == {'type': 'stop', 'id': None}
    assert parse_command('{"type": "clear", "id": 0}', LIMITS) == {'type': 'clear', 'id': 0}
    push = parse_command('{"type": "push", "force": -5, "torque": 0.5}', LIMITS)
    assert push == {'type': 'push', 'id': None, 'force': -5.0, 'torque': 0.5}
    assert isinstance(push['force'], float)


def test_the_limits_are_the_nodes():
    wider = dict(LIMITS, max_waypoints=10, max_speed=2.0)
    text = json.dumps({'type': 'run', 'waypoints': [[0, k] for k in range(8)], 'speed': 1.5})
    with pytest.raises(CommandError):
        parse_command(text, LIMITS)
    assert len(parse_command(text, wider)['waypoints']) == 8
    schema = protocol_schema(wider)['$defs']['command_run']['properties']
    assert schema['waypoints']['maxItems'] == 10
    assert schema['speed']['anyOf'][1]['maximum'] == 2.0


def test_the_published_schema_is_a_valid_2020_12_schema_of_both_directions():
    schema = protocol_schema(LIMITS)
    jsonschema.Draft202012Validator.check_schema(schema)
    assert json.loads(json.dumps(schema)) == schema  # served as JSON
    validator = node_message_validator(LIMITS)
    # What the node sends, built by the code that sends it: empty, then with data.
    live = LiveState()
    messages = [hello_message(20.0, 0.2, LIMITS), live.path_message(),
                dict(live.snapshot(0.2), seq=1, time=0.0, sent_wall=1.7e9)]
    live.odom = {'x': 1.0, 'y': 2.0, 'yaw': 0.5, 'u': 0.1, 'w': 0.0, 'stamp': 3.0,
                 'received_wall': 1.7e9}
    live.h_d = (1.2, 2.1)
    live.path = [(math.cos(k / 10.0), math.sin(k / 10.0)) for k in range(5000)]
    live.twists['cmd_vel'] = (0.1, 0.2)
    live.wrenches['disturbance'] = (-0.5, 0.02)
    messages += [live.path_message(), dict(live.snapshot(0.2), seq=2, time=0.1,
                                           sent_wall=1.7e9 + 0.1),
                 {'type': 'result', 'id': 7, 'request': 'run', 'ok': True, 'message': 'ok'},
                 {'type': 'error', 'id': None, 'message': 'why'}]
    for message in messages:
        validator.validate(json.loads(json.dumps(message)))
    # And it is no schema that takes anything: a state without its fields is refused.
    with pytest.raises(jsonschema.ValidationError):
        validator.validate({'type': 'state', 'seq': 1})
    with pytest.raises(jsonschema.ValidationError):
        validator.validate(dict(hello_message(20.0, 0.2, LIMITS), version=2))
