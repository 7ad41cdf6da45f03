"""
The web planner's WebSocket protocol: its messages, as a JSON Schema, and the page's checked.

ROS-free. :func:`protocol_schema` is the protocol (JSON Schema 2020-12): ``$defs/command``
the page's commands with the node's limits, ``$defs/node_message`` what the node sends; the
server publishes it at ``/protocol.schema.json`` and ``wmr_backstepping/web/README.md``
describes it. A page's message is refused, with the reason, when it is not text, larger than
:data:`MAX_MESSAGE_BYTES`, not JSON, or not one of the commands the schema allows
(:func:`parse_command`).
"""

import functools
import json
import math
from typing import Any, Dict, List, Mapping, Optional, Tuple

import jsonschema

#: Largest message a page may send [bytes]; a larger one is answered with an error.
MAX_MESSAGE_BYTES = 16384
#: Frames beyond this close the connection (aiohttp's own limit) [bytes].
MAX_FRAME_BYTES = 4 * MAX_MESSAGE_BYTES
#: Messages a page may send per second (a token bucket of as many tokens).
MAX_MESSAGES_PER_S = 20.0
#: Commands waiting for the worker; beyond, a command is refused as busy.
MAX_QUEUED_COMMANDS = 32
#: Largest |x|, |y| of a waypoint [m].
MAX_COORDINATE = 1.0e4
#: Points of reference_path sent to the page at most (decimated beyond).
MAX_PATH_POINTS = 2000
#: How long a service may take to answer [s].
SERVICE_TIMEOUT = 5.0
#: Wait this long for the trajectory generator to acknowledge a plan before executing [s].
PLAN_ACK_WAIT = 1.0
#: Version of the WebSocket protocol, sent in ``hello``.
PROTOCOL_VERSION = 1
#: The node's limits a schema is made for (its parameters).
LIMITS = ('max_waypoints', 'max_speed', 'max_push_force', 'max_push_torque')
#: Where the server publishes the schema.
SCHEMA_PATH = '/protocol.schema.json'


class CommandError(ValueError):
    """A message from the page that is refused (the text says why)."""


# -- the schema ------------------------------------------------------------------------------

def _number(low: Optional[float] = None, high: Optional[float] = None,
            description: str = '') -> Dict[str, Any]:
    schema: Dict[str, Any] = {'type': 'number', 'description': description}
    if low is not None:
        schema['minimum'] = low
    if high is not None:
        schema['maximum'] = high
    return schema


def _pair(*names: str, nullable: bool = True) -> Dict[str, Any]:
    schema = {'type': 'object', 'required': list(names), 'additionalProperties': False,
              'properties': {name: {'type': 'number'} for name in names}}
    return {'oneOf': [schema, {'type': 'null'}]} if nullable else schema


def _point(nullable: bool = False) -> Dict[str, Any]:
    point = {'type': 'array', 'prefixItems': [{'type': 'number'}] * 2, 'items': False,
             'minItems': 2}
    return {'oneOf': [point, {'type': 'null'}]} if nullable else point


def _message(kind: str, description: str, fields: Mapping[str, Any],
             optional: Tuple[str, ...] = ()) -> Dict[str, Any]:
    properties = {'type': {'const': kind}, **fields}
    return {'type': 'object', 'description': description, 'properties': properties,
            'required': sorted(set(properties) - set(optional)),
            'additionalProperties': False}


def protocol_schema(limits: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return the protocol as a JSON Schema (2020-12), with the node's limits.

    :param limits: ``max_waypoints``, ``max_speed`` [m/s], ``max_push_force`` [N],
        ``max_push_torque`` [N m]
    :returns: the schema: a page's command; ``$defs/node_message`` the node's messages
    """
    force, torque = float(limits['max_push_force']), float(limits['max_push_torque'])
    ident = {'type': 'integer', 'minimum': 0, 'maximum': 2 ** 31 - 1,
             'description': 'optional, echoed in the result'}
    coordinate = _number(-MAX_COORDINATE, MAX_COORDINATE, '[m], in odom')
    commands = {
        'run': _message('run', 'publish a plan through the waypoints', {
            'id': ident,
            'waypoints': {'type': 'array', 'minItems': 1,
                          'maxItems': int(limits['max_waypoints']),
                          'items': {'type': 'array', 'prefixItems': [coordinate] * 2,
                                    'items': False, 'minItems': 2}},
            'speed': {'description': "[m/s]: 0 (the generator's cruise speed) or at least "
                                     '0.01', 'type': 'number',
                      'anyOf': [{'const': 0}, {'minimum': 0.01,
                                               'maximum': float(limits['max_speed'])}]}},
            optional=('id',)),
        'stop': _message('stop', 'call trajectory_generator/stop', {'id': ident},
                         optional=('id',)),
        'clear': _message('clear', 'call trajectory_generator/clear', {'id': ident},
                          optional=('id',)),
        'push': _message('push', 'publish push (force along the heading, torque); zeros '
                         'remove it', {'id': ident,
                                       'force': _number(-force, force, '[N]'),
                                       'torque': _number(-torque, torque, '[N m]')},
                         optional=('id',)),
    }
    twist, wrench = _pair('u', 'w'), _pair('force', 'torque')
    odom = {'oneOf': [{'type': 'object', 'additionalProperties': False,
                       'required': ['x', 'y', 'yaw', 'u', 'w', 'stamp', 'received_wall'],
                       'properties': {name: {'type': 'number'} for name in (
                           'x', 'y', 'yaw', 'u', 'w', 'stamp', 'received_wall')}},
                      {'type': 'null'}]}
    nullable_number = {'type': ['number', 'null']}
    node_messages = {
        'hello': _message('hello', 'the first message', {
            'version': {'const': PROTOCOL_VERSION}, 'frame': {'type': 'string'},
            'update_rate': _number(0.0, None, '[Hz]'), 'a': _number(None, None, '[m]'),
            'limits': {'type': 'object', 'additionalProperties': False,
                       'required': list(LIMITS) + ['max_message_bytes', 'max_messages_per_s'],
                       'properties': {name: {'type': 'number'} for name in
                                      LIMITS + ('max_message_bytes', 'max_messages_per_s')}}}),
        'path': _message('path', 'the reference path (decimated)', {
            'version': {'type': 'integer'}, 'frame': {'type': 'string'},
            'points': {'type': 'array', 'maxItems': MAX_PATH_POINTS + 1, 'items': _point()}}),
        'state': _message('state', 'the newest data, update_rate times a second', {
            'seq': {'type': 'integer'}, 'time': _number(None, None, '[s] node clock'),
            'sent_wall': _number(None, None, '[s] Unix time'), 'odom': odom,
            'odom_count': {'type': 'integer'}, 'h': _point(True), 'h_d': _point(True),
            'error': nullable_number, 'a': {'type': 'number'}, 'cmd_vel': twist,
            'velocity_reference': twist, 'force_estimate': wrench, 'disturbance': wrench,
            'mode': {'type': 'string'}, 'execution': {'type': 'string'},
            'path_version': {'type': 'integer'}}),
        'result': _message('result', 'a command was carried out', {
            'id': {'type': ['integer', 'null']}, 'request': {'enum': sorted(commands)},
            'ok': {'type': 'boolean'}, 'message': {'type': 'string'}}),
        'error': _message('error', 'a message was refused; nothing was done', {
            'id': {'type': ['integer', 'null']}, 'message': {'type': 'string'}}),
    }
    return {
        '$schema': 'https://json-schema.org/draft/2020-12/schema',
        'title': 'wmr_backstepping web planner protocol, version {}'.format(PROTOCOL_VERSION),
        'description': 'a page command; $defs/node_message: what the node sends',
        '$ref': '#/$defs/command',
        '$defs': {
            **{'command_' + kind: schema for kind, schema in commands.items()},
            **{'node_' + kind: schema for kind, schema in node_messages.items()},
            'command': _dispatch('command_', commands),
            'node_message': _dispatch('node_', node_messages),
        },
    }


def _dispatch(prefix: str, kinds: Mapping[str, Any]) -> Dict[str, Any]:
    # By the message's type first, so that a refusal names the field of that one message.
    return {'type': 'object', 'required': ['type'],
            'properties': {'type': {'enum': sorted(kinds)}},
            'allOf': [{'if': {'properties': {'type': {'const': kind}}},
                       'then': {'$ref': '#/$defs/' + prefix + kind}} for kind in kinds]}


@functools.lru_cache(maxsize=8)
def _validator(limits: Tuple[Tuple[str, Any], ...]) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(protocol_schema(dict(limits)))


def node_message_validator(limits: Mapping[str, Any]) -> jsonschema.Draft202012Validator:
    """Return a validator of the node's messages (``$defs/node_message``), for tests."""
    schema = protocol_schema(limits)
    return jsonschema.Draft202012Validator(dict(schema, **{'$ref': '#/$defs/node_message'}))


# -- the page's commands ------------------------------------------------------------------------

def _refuse_constant(name: str) -> None:
    raise CommandError('{} is not a number JSON allows'.format(name))


def _reason(error: jsonschema.ValidationError) -> str:
    where = '/'.join(str(part) for part in error.absolute_path)
    return '{}: {}'.format(where, error.message) if where else error.message


def parse_command(text: str, limits: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Check one message from the page against the schema and return the command it is.

    The commands (``$defs/command`` of :func:`protocol_schema`; every field required but
    ``id``, an optional integer in [0, 2^31) echoed in the answer; others refused):

    - ``{"type": "run", "waypoints": [[x, y], ...], "speed": s}``: 1 to ``max_waypoints``
      points [m] in the ``odom`` frame; ``speed`` 0 (the generator's cruise speed) or in
      [0.01, ``max_speed``] [m/s];
    - ``{"type": "stop"}``, ``{"type": "clear"}``;
    - ``{"type": "push", "force": f, "torque": t}``: [N], [N m] within the push limits;
      zeros remove the push.

    :param text: the message
    :param limits: ``max_waypoints``, ``max_speed``, ``max_push_force``, ``max_push_torque``
    :returns: the command (``type``, ``id`` or None, its fields, numbers as floats)
    :raises CommandError: the message is refused, the reason naming the field
    """
    if len(text.encode('utf-8')) > MAX_MESSAGE_BYTES:
        raise CommandError('message larger than {} bytes'.format(MAX_MESSAGE_BYTES))
    try:
        message = json.loads(text, parse_constant=_refuse_constant)
    except CommandError:
        raise
    except (ValueError, RecursionError) as exc:
        raise CommandError('not JSON: {}'.format(exc)) from None
    if not isinstance(message, dict):
        raise CommandError('a message must be a JSON object')
    validator = _validator(tuple((name, limits[name]) for name in LIMITS))
    error = jsonschema.exceptions.best_match(validator.iter_errors(message))
    if error is not None:
        raise CommandError(_reason(error))
    command: Dict[str, Any] = {'type': message['type'], 'id': message.get('id')}
    if command['id'] is not None:
        command['id'] = int(command['id'])
    if message['type'] == 'run':
        command['waypoints'] = [(float(x), float(y)) for x, y in message['waypoints']]
        command['speed'] = float(message['speed'])
    elif message['type'] == 'push':
        command['force'] = float(message['force'])
        command['torque'] = float(message['torque'])
    return command


def hello_message(update_rate: float, a: float, limits: Mapping[str, Any]) -> Dict[str, Any]:
    """
    Return the first message a page gets: the protocol and the limits.

    :param update_rate: state messages per second [Hz]
    :param a: distance of h ahead of the axle [m]
    :param limits: the node's limits (:data:`LIMITS`)
    """
    return {'type': 'hello', 'version': PROTOCOL_VERSION, 'frame': 'odom',
            'update_rate': update_rate, 'a': a,
            'limits': dict({name: limits[name] for name in LIMITS},
                           max_message_bytes=MAX_MESSAGE_BYTES,
                           max_messages_per_s=MAX_MESSAGES_PER_S)}


def plan_stamps(start: Optional[Tuple[float, float]], waypoints: List[Tuple[float, float]],
                speed: float, begin: float) -> List[float]:
    """
    Time the waypoints of a plan at a speed: straight-line distances over the speed.

    :param start: where the reference is now (h_d), or None (the first waypoint at ``begin``)
    :param waypoints: the points [m]
    :param speed: [m/s]; 0 = untimed (every stamp 0: the generator's cruise speed applies)
    :param begin: the time the plan starts [s, node clock]
    :returns: the stamp of each waypoint [s]
    """
    if speed <= 0.0:
        return [0.0] * len(waypoints)
    stamps, t, previous = [], begin, start
    for point in waypoints:
        if previous is not None:
            t += math.hypot(point[0] - previous[0], point[1] - previous[1]) / speed
        stamps.append(t)
        previous = point
    return stamps
