"""
The web planner's WebSocket protocol: the page's commands, checked, and their limits.

ROS-free. A page's message is refused, with the reason, when it is not text, larger than
:data:`MAX_MESSAGE_BYTES`, not JSON, or not exactly one of the commands with fields of the
right type and range (:func:`parse_command`); the messages themselves are described in
``wmr_backstepping/web/README.md``.
"""

import json
import math
from typing import Any, Dict, List, Optional, Tuple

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


class CommandError(ValueError):
    """A message from the page that is refused (the text says why)."""


# -- the page's commands: explicit schema checks ---------------------------------------------

def _number(message: Dict[str, Any], name: str, low: float, high: float) -> float:
    value = message.get(name)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CommandError('{} must be a number'.format(name))
    if not math.isfinite(value) or not low <= value <= high:
        raise CommandError('{} must be within [{:g}, {:g}] (got {!r})'.format(
            name, low, high, value))
    return float(value)


def _point(value: Any, index: int) -> Tuple[float, float]:
    if not isinstance(value, list) or len(value) != 2:
        raise CommandError('waypoints[{}] must be [x, y]'.format(index))
    pair = {'x': value[0], 'y': value[1]}
    return (_number(pair, 'x', -MAX_COORDINATE, MAX_COORDINATE),
            _number(pair, 'y', -MAX_COORDINATE, MAX_COORDINATE))


def _refuse_constant(name: str) -> None:
    raise CommandError('{} is not a number JSON allows'.format(name))


def parse_command(text: str, limits: Dict[str, Any]) -> Dict[str, Any]:
    """
    Check one message from the page and return the command it is.

    Commands (every field required unless marked optional; unknown fields are refused;
    ``id`` is an optional integer in [0, 2^31) echoed in the answer):

    - ``{"type": "run", "waypoints": [[x, y], ...], "speed": s}``: 1 to ``max_waypoints``
      points [m] in the ``odom`` frame; ``speed`` 0 (the generator's cruise speed) or in
      [0.01, ``max_speed``] [m/s];
    - ``{"type": "stop"}``, ``{"type": "clear"}``;
    - ``{"type": "push", "force": f, "torque": t}``: [N], [N m] within the push limits;
      zeros remove the push.

    :param text: the message
    :param limits: ``max_waypoints``, ``max_speed``, ``max_push_force``, ``max_push_torque``
    :returns: the command, with its values as floats
    :raises CommandError: the message is refused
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
    kind = message.get('type')
    fields = {'run': {'waypoints', 'speed'}, 'stop': set(), 'clear': set(),
              'push': {'force', 'torque'}}
    if not isinstance(kind, str) or kind not in fields:
        raise CommandError('type must be one of: {}'.format(', '.join(fields)))
    allowed = fields[kind] | {'type', 'id'}
    unknown = sorted(set(message) - allowed)
    if unknown:
        raise CommandError('unknown field(s) for {}: {}'.format(kind, ', '.join(unknown)))
    missing = sorted(fields[kind] - set(message))
    if missing:
        raise CommandError('missing field(s) for {}: {}'.format(kind, ', '.join(missing)))
    command: Dict[str, Any] = {'type': kind, 'id': None}
    if 'id' in message:
        ident = message['id']
        if isinstance(ident, bool) or not isinstance(ident, int) or not 0 <= ident < 2 ** 31:
            raise CommandError('id must be an integer in [0, 2^31)')
        command['id'] = ident
    if kind == 'run':
        points = message['waypoints']
        if not isinstance(points, list) or not 1 <= len(points) <= limits['max_waypoints']:
            raise CommandError('waypoints must be a list of 1 to {} [x, y] points'.format(
                limits['max_waypoints']))
        command['waypoints'] = [_point(value, index) for index, value in enumerate(points)]
        speed = _number(message, 'speed', 0.0, limits['max_speed'])
        if 0.0 < speed < 0.01:
            raise CommandError("speed must be 0 (the generator's cruise speed) or at least "
                               '0.01 m/s')
        command['speed'] = speed
    elif kind == 'push':
        force, torque = limits['max_push_force'], limits['max_push_torque']
        command['force'] = _number(message, 'force', -force, force)
        command['torque'] = _number(message, 'torque', -torque, torque)
    return command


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
