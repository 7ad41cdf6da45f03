"""
``web_planner``: a page in the browser that shows the robot live and plans its path.

It serves ``http://<host>:<port>/`` (loopback by default) from files of the package
(``wmr_backstepping/web/``: hand-written HTML, JavaScript and CSS, nothing from the
internet). The page draws the reference path, the robot (pose, heading, the point h at
``a`` ahead and its trail), the distance error, the velocities and commands, the force
estimate against the true disturbance, the controller's mode and the execution state; on
it one clicks waypoints, chooses a speed and runs the plan (``plan``: the generator runs
it as it gets it and says so on ``execution_state``), stops it
(``trajectory_generator/stop``) and, in simulation, pushes the robot (``push``).

Threads: the ROS executor runs the subscriptions, which only copy the newest data into a
lock-protected :class:`LiveState`; an aiohttp server runs in its own thread with its own
asyncio loop, pushes a snapshot to every page ``update_rate`` times a second and hands the
page's commands, once checked (:func:`parse_command`), to one worker that publishes and
calls services from a thread pool, never from or blocking the executor.

WebSocket messages are JSON objects with a ``type`` (docs in ``wmr_backstepping/web/``
``README.md``). A page's message is refused, with an ``error`` answer and no effect, when
it is not text, larger than :data:`MAX_MESSAGE_BYTES`, beyond :data:`MAX_MESSAGES_PER_S`,
not JSON, or not exactly one of the commands with fields of the right type and range. A
WebSocket whose ``Origin`` is not the served page is refused with 403.
"""

import asyncio
from importlib import resources
import json
import math
import sys
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from aiohttp import web, WSMsgType
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from nav_msgs.msg import Odometry, Path
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import GetParameters
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String
from std_srvs.srv import Trigger
from trajectory_msgs.msg import MultiDOFJointTrajectory
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.config.specs import WEB_PLANNER
from wmr_backstepping.core.clock import Clock, TokenBucket
from wmr_backstepping.messages.conversions import from_seconds, quaternion_to_yaw, to_seconds
from wmr_backstepping.nodes.common import (
    declare_parameters, link_qos, node_seconds, run_node, SteadyClock)
from yarl import URL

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

#: The files the server serves: URL path -> (package file, content type).
FILES = {
    '/': ('index.html', 'text/html; charset=utf-8'),
    '/planner.js': ('planner.js', 'text/javascript; charset=utf-8'),
    '/planner.css': ('planner.css', 'text/css; charset=utf-8'),
    '/favicon.svg': ('favicon.svg', 'image/svg+xml'),
}

#: Reliable and transient local: the last value is there for a late reader.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: The services of the trajectory generator the page uses: command -> service name.
SERVICES = {'execute': 'trajectory_generator/execute', 'stop': 'trajectory_generator/stop',
            'clear': 'trajectory_generator/clear'}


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


# -- what the ROS side saw ------------------------------------------------------------------

class LiveState:
    """The newest data of every input, copied by the ROS callbacks, read by the server."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.odom: Optional[Dict[str, float]] = None
        self.h_d: Optional[Tuple[float, float]] = None
        self.path: List[Tuple[float, float]] = []
        self.path_frame = ''
        self.path_version = 0
        self.wrenches: Dict[str, Optional[Tuple[float, float]]] = {
            'force_estimate': None, 'disturbance': None}
        self.twists: Dict[str, Optional[Tuple[float, float]]] = {
            'cmd_vel': None, 'velocity_reference': None}
        self.execution = 'unknown'
        self.mode = 'unknown'
        self.odom_count = 0

    def snapshot(self, a: float) -> Dict[str, Any]:
        """
        Return the state message sent to the pages (without sequence and send time).

        :param a: distance of h ahead of the axle [m]
        :returns: the ``state`` message's fields
        """
        with self.lock:
            odom = None if self.odom is None else dict(self.odom)
            h_d = self.h_d
            wrenches = dict(self.wrenches)
            twists = dict(self.twists)
            execution, mode, version = self.execution, self.mode, self.path_version
            count = self.odom_count
        h = error = None
        if odom is not None:
            h = (odom['x'] + a * math.cos(odom['yaw']), odom['y'] + a * math.sin(odom['yaw']))
            if h_d is not None:
                error = math.hypot(h_d[0] - h[0], h_d[1] - h[1])

        def pair(value, names):
            return None if value is None else dict(zip(names, value))

        return {'type': 'state', 'odom': odom, 'odom_count': count, 'h': h, 'h_d': h_d,
                'error': error, 'a': a,
                'cmd_vel': pair(twists['cmd_vel'], ('u', 'w')),
                'velocity_reference': pair(twists['velocity_reference'], ('u', 'w')),
                'force_estimate': pair(wrenches['force_estimate'], ('force', 'torque')),
                'disturbance': pair(wrenches['disturbance'], ('force', 'torque')),
                'mode': mode, 'execution': execution, 'path_version': version}

    def path_message(self) -> Dict[str, Any]:
        """Return the ``path`` message (the reference path, decimated)."""
        with self.lock:
            points, frame, version = list(self.path), self.path_frame, self.path_version
        if len(points) > MAX_PATH_POINTS:
            step = math.ceil(len(points) / MAX_PATH_POINTS)
            points = points[::step] + [points[-1]]
        return {'type': 'path', 'version': version, 'frame': frame,
                'points': [[round(x, 4), round(y, 4)] for x, y in points]}


# -- the server thread ----------------------------------------------------------------------

class _Client:
    """One connected page: its socket, its send lock and its message budget."""

    def __init__(self, ws: web.WebSocketResponse, clock: Clock) -> None:
        self.ws = ws
        self.lock = asyncio.Lock()
        self.budget = TokenBucket(MAX_MESSAGES_PER_S, MAX_MESSAGES_PER_S, clock)
        self.path_version = -1

    async def send(self, text: str) -> None:
        if self.ws.closed:
            return
        async with self.lock:
            try:
                await asyncio.wait_for(self.ws.send_str(text), SERVICE_TIMEOUT)
            except (ConnectionError, RuntimeError, asyncio.TimeoutError):
                pass  # the page went away: its handler ends


def allowed_hostnames(host: str) -> Optional[set]:
    """
    Return the host names a page may be reached under (None: any, when serving everywhere).

    :param host: the served address
    :returns: the names, or None for a wildcard address
    """
    if host in ('0.0.0.0', '::', ''):
        return None
    names = {host.strip('[]').lower()}
    if host in ('127.0.0.1', 'localhost', '::1'):
        names |= {'127.0.0.1', 'localhost', '::1'}
    return names


def origin_allowed(origin: Optional[str], host_header: Optional[str], host: str,
                   port: int) -> bool:
    """
    Tell whether a WebSocket's ``Origin`` is the served page.

    The origin must be ``http://<name>:<port>`` with the served port and a name the page is
    served under (:func:`allowed_hostnames`); serving on a wildcard address, it must be the
    ``Host`` the browser asked for. A missing origin is refused.

    :param origin: the ``Origin`` header
    :param host_header: the ``Host`` header
    :param host: the served address
    :param port: the served port
    :returns: whether the connection is accepted
    """
    if not origin:
        return False
    try:
        url = URL(origin)
    except ValueError:
        return False
    if url.scheme != 'http' or url.path not in ('', '/') or url.port != port or \
            not url.host:
        return False
    names = allowed_hostnames(host)
    if names is None:
        return host_header is not None and origin.lower() == 'http://' + host_header.lower()
    return url.host.strip('[]').lower() in names


class WebServer:
    """
    The aiohttp server in its own thread and asyncio loop.

    :param node: the planner node (state, parameters, the ROS actions)
    :param host: address to serve on
    :param port: TCP port
    :param files: URL path -> (content, content type)
    :param clock: the time of each page's message budget
    """

    def __init__(self, node: 'WebPlanner', host: str, port: int,
                 files: Dict[str, Tuple[bytes, str]], clock: Clock) -> None:
        self.node = node
        self._clock = clock
        self.host = host
        self.port = port
        self.files = files
        self.clients: set = set()
        self.loop: Optional[asyncio.AbstractEventLoop] = None
        self._stop: Optional[asyncio.Event] = None
        self._started = threading.Event()
        self._error: Optional[BaseException] = None
        self._queue: Optional[asyncio.Queue] = None
        self._thread = threading.Thread(target=self._run, name='web_planner_http', daemon=True)
        self.sent = 0  # state messages sent, all pages together

    def start(self) -> None:
        """
        Start serving; return once the socket listens.

        :raises ConfigError: the address cannot be served (in use, not an address here)
        """
        self._thread.start()
        self._started.wait(timeout=10.0)
        if self._error is not None:
            self._thread.join(timeout=2.0)
            raise ConfigError('cannot serve on {}:{}: {}'.format(
                self.host, self.port, self._error))
        if not self._started.is_set():
            raise ConfigError('cannot serve on {}:{}: no answer'.format(self.host, self.port))

    def stop(self) -> None:
        """Close every page and stop the server thread (idempotent)."""
        loop, event = self.loop, self._stop
        if loop is not None and event is not None and not loop.is_closed():
            try:
                loop.call_soon_threadsafe(event.set)
            except RuntimeError:  # the loop closed meanwhile
                pass
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout=5.0)

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception as exc:  # the bind failed: start() reports it
            self._error = exc
            self._started.set()

    async def _main(self) -> None:
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._queue = asyncio.Queue(maxsize=MAX_QUEUED_COMMANDS)
        app = web.Application(middlewares=[self._host_check])
        app.router.add_get('/ws', self._websocket)
        for path in self.files:
            app.router.add_get(path, self._file)
        runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port, reuse_address=True)
            await site.start()
            self._started.set()
            tasks = [asyncio.create_task(self._broadcast()),
                     asyncio.create_task(self._worker())]
            await self._stop.wait()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            for client in list(self.clients):
                await client.ws.close(code=1001, message=b'server stopping')
        finally:
            await runner.cleanup()

    # -- HTTP ---------------------------------------------------------------------------

    @web.middleware
    async def _host_check(self, request: web.Request, handler: Callable) -> web.StreamResponse:
        names = allowed_hostnames(self.host)
        host = (request.host or '').rsplit(':', 1)[0].strip('[]').lower()
        if names is not None and host not in names:
            return web.Response(status=403, text='host refused')  # DNS rebinding
        return await handler(request)

    async def _file(self, request: web.Request) -> web.Response:
        content, content_type = self.files[request.path]
        return web.Response(body=content, headers={
            'Content-Type': content_type, 'Cache-Control': 'no-store',
            'X-Content-Type-Options': 'nosniff',
            'Content-Security-Policy': "default-src 'self'; connect-src 'self'; "
                                       "frame-ancestors 'none'"})

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if not origin_allowed(request.headers.get('Origin'), request.headers.get('Host'),
                              self.host, self.port):
            self.node.get_logger().warning('refusing a WebSocket from origin {!r}'.format(
                request.headers.get('Origin')), throttle_duration_sec=5.0)
            return web.Response(status=403, text='origin refused')
        ws = web.WebSocketResponse(max_msg_size=MAX_FRAME_BYTES)
        await ws.prepare(request)
        client = _Client(ws, self._clock)
        self.clients.add(client)
        try:
            await client.send(json.dumps(self.node.hello()))
            async for message in ws:
                if message.type == WSMsgType.TEXT:
                    await self._receive(client, message.data)
                elif message.type == WSMsgType.BINARY:
                    await self._refuse(client, None, 'binary messages are not accepted')
                else:
                    break
        finally:
            self.clients.discard(client)
        return ws

    # -- commands -----------------------------------------------------------------------

    async def _refuse(self, client: _Client, ident: Optional[int], reason: str) -> None:
        await client.send(json.dumps({'type': 'error', 'id': ident, 'message': reason}))

    async def _receive(self, client: _Client, text: str) -> None:
        if not client.budget.take():
            await self._refuse(client, None, 'too many messages: at most {:g} per second'.format(
                MAX_MESSAGES_PER_S))
            return
        try:
            command = parse_command(text, self.node.limits)
        except CommandError as exc:
            await self._refuse(client, None, str(exc))
            return
        try:
            self._queue.put_nowait((client, command))
        except asyncio.QueueFull:
            await self._refuse(client, command['id'], 'busy: too many commands waiting')

    async def _worker(self) -> None:
        # One at a time, in order, whoever sent them: a Run then a Stop stay in that order,
        # and a page that closes meanwhile changes nothing (its answer is dropped).
        loop = asyncio.get_running_loop()
        while True:
            client, command = await self._queue.get()
            try:
                ok, text = await self._perform(loop, command)
            except Exception as exc:  # a ROS call failed: say so, keep serving
                ok, text = False, '{}: {}'.format(type(exc).__name__, exc)
            await client.send(json.dumps({'type': 'result', 'id': command['id'],
                                          'request': command['type'], 'ok': ok,
                                          'message': text}))

    async def _perform(self, loop: asyncio.AbstractEventLoop,
                       command: Dict[str, Any]) -> Tuple[bool, str]:
        kind = command['type']
        if kind == 'push':
            await loop.run_in_executor(None, self.node.publish_push, command['force'],
                                       command['torque'])
            return True, 'push: force {:g} N, torque {:g} N m'.format(
                command['force'], command['torque'])
        if kind == 'run':
            # The generator runs a plan as it gets it; its answer is execution_state.
            count = await loop.run_in_executor(None, self.node.publish_plan,
                                               command['waypoints'], command['speed'])
            return True, 'plan of {} waypoint(s) published'.format(count)
        return await self._call(kind)

    async def _call(self, name: str) -> Tuple[bool, str]:
        service = SERVICES[name]
        future = self.node.call_trigger(name)
        if future is None:
            return False, '{} is not available'.format(service)
        done = asyncio.get_running_loop().create_future()

        def finished(result) -> None:
            def settle() -> None:
                if not done.done():
                    done.set_result(result)
            self.loop.call_soon_threadsafe(settle)

        future.add_done_callback(finished)
        try:
            await asyncio.wait_for(done, SERVICE_TIMEOUT)
        except asyncio.TimeoutError:
            return False, 'no answer from {} within {:g} s'.format(service, SERVICE_TIMEOUT)
        if future.exception() is not None:
            return False, '{} failed: {}'.format(service, future.exception())
        response = future.result()
        if response is None:
            return False, '{} gave no answer'.format(service)
        fallback = 'done' if response.success else 'refused'
        return bool(response.success), response.message or fallback

    # -- state to the pages -------------------------------------------------------------

    async def _broadcast(self) -> None:
        sequence = 0
        next_time = time.monotonic()
        while True:
            period = 1.0 / self.node.params['update_rate']
            next_time = max(next_time + period, time.monotonic())
            await asyncio.sleep(max(0.0, next_time - time.monotonic()))
            if not self.clients:
                continue
            sequence += 1
            snapshot = self.node.live.snapshot(self.node.params['a'])
            snapshot['seq'] = sequence
            snapshot['time'] = self.node.now()
            snapshot['sent_wall'] = time.time()
            text = json.dumps(snapshot)
            path = None
            for client in list(self.clients):
                if client.lock.locked():
                    continue  # still sending the last one: this page skips a frame
                if client.path_version != snapshot['path_version']:
                    path = path or json.dumps(self.node.live.path_message())
                    client.path_version = snapshot['path_version']
                    asyncio.create_task(client.send(path))
                self.sent += 1
                asyncio.create_task(client.send(text))


# -- the node -------------------------------------------------------------------------------

def _read_files() -> Dict[str, Tuple[bytes, str]]:
    folder = resources.files('wmr_backstepping') / 'web'
    return {path: ((folder / name).read_bytes(), content_type)
            for path, (name, content_type) in FILES.items()}


class WebPlanner(Node):
    """The browser planner as a node: ROS inputs to pages, page commands to ROS."""

    def __init__(self, **node_options) -> None:
        super().__init__('web_planner', **node_options)
        self.params = declare_parameters(self, WEB_PLANNER)
        values = self.params.as_dict()
        self.limits = {name: values[name] for name in
                       ('max_waypoints', 'max_speed', 'max_push_force', 'max_push_torque')}
        self.live = LiveState()
        self.create_subscription(Odometry, 'odom', self._on_odom, link_qos(values, 'odom'))
        self.create_subscription(MultiDOFJointTrajectory, 'reference', self._on_reference, 10)
        self.create_subscription(Path, 'reference_path', self._on_path, LATCHED)
        for topic in ('force_estimate', 'disturbance'):
            self.create_subscription(WrenchStamped, topic,
                                     lambda msg, topic=topic: self._on_wrench(topic, msg), 10)
        for topic, qos in (('cmd_vel', link_qos(values, 'cmd_vel')), ('velocity_reference', 10)):
            self.create_subscription(TwistStamped, topic,
                                     lambda msg, topic=topic: self._on_twist(topic, msg), qos)
        self.create_subscription(String, 'execution_state', self._on_execution, LATCHED)
        self.plan_pub = self.create_publisher(Path, 'plan', 10)
        self.push_pub = self.create_publisher(WrenchStamped, 'push', 10)
        self.triggers = {name: self.create_client(Trigger, service)
                         for name, service in SERVICES.items()}
        self.mode_client = self.create_client(
            GetParameters, values['controller_node'] + '/get_parameters')
        self._mode_future = None
        self.steady = SteadyClock()
        self.create_timer(values['mode_poll_period'], self._poll_mode,
                          clock=self.steady.ros_clock)
        try:
            files = _read_files()
        except OSError as exc:
            raise ConfigError('the page files are missing from the package: {}'.format(exc))
        self.server = WebServer(self, values['host'], values['port'], files, self.steady)
        self.server.start()
        self.get_logger().info('serving the planner on http://{}:{}/'.format(
            values['host'] if ':' not in values['host'] else '[{}]'.format(values['host']),
            values['port']))

    # -- ROS inputs: copy and return ----------------------------------------------------

    def _on_odom(self, msg: Odometry) -> None:
        odom = {'x': msg.pose.pose.position.x, 'y': msg.pose.pose.position.y,
                'yaw': quaternion_to_yaw(msg.pose.pose.orientation),
                'u': msg.twist.twist.linear.x, 'w': msg.twist.twist.angular.z,
                'stamp': to_seconds(msg.header.stamp), 'received_wall': time.time()}
        with self.live.lock:
            self.live.odom = odom
            self.live.odom_count += 1

    def _on_reference(self, msg: MultiDOFJointTrajectory) -> None:
        if not msg.points or not msg.points[0].transforms:
            return
        translation = msg.points[0].transforms[0].translation
        with self.live.lock:
            self.live.h_d = (translation.x, translation.y)

    def _on_path(self, msg: Path) -> None:
        points = [(pose.pose.position.x, pose.pose.position.y) for pose in msg.poses]
        with self.live.lock:
            self.live.path = points
            self.live.path_frame = msg.header.frame_id
            self.live.path_version += 1

    def _on_wrench(self, topic: str, msg: WrenchStamped) -> None:
        with self.live.lock:
            self.live.wrenches[topic] = (msg.wrench.force.x, msg.wrench.torque.z)

    def _on_twist(self, topic: str, msg: TwistStamped) -> None:
        with self.live.lock:
            self.live.twists[topic] = (msg.twist.linear.x, msg.twist.angular.z)

    def _on_execution(self, msg: String) -> None:
        with self.live.lock:
            self.live.execution = msg.data

    def _poll_mode(self) -> None:
        pending = self._mode_future
        if pending is not None and not pending.done():
            pending.cancel()  # no answer within a poll period
            self.mode_client.remove_pending_request(pending)
            self._set_mode('unknown')
        if not self.mode_client.service_is_ready():
            self._set_mode('unknown')
            return
        self._mode_future = self.mode_client.call_async(GetParameters.Request(names=['mode']))
        self._mode_future.add_done_callback(self._on_mode)

    def _on_mode(self, future) -> None:
        response = None if future.cancelled() else future.result()
        values = [] if response is None else list(response.values)
        if values and values[0].type == ParameterType.PARAMETER_STRING:
            self._set_mode(values[0].string_value)
        else:
            self._set_mode('unknown')

    def _set_mode(self, mode: str) -> None:
        with self.live.lock:
            self.live.mode = mode

    # -- page commands (called from the server's thread pool) ---------------------------

    def now(self) -> float:
        """Return the node clock [s] (sim time under use_sim_time)."""
        return node_seconds(self)

    def hello(self) -> Dict[str, Any]:
        """Return the first message a page gets: the protocol and the limits."""
        return {'type': 'hello', 'version': PROTOCOL_VERSION, 'frame': 'odom',
                'update_rate': self.params['update_rate'], 'a': self.params['a'],
                'limits': dict(self.limits, max_message_bytes=MAX_MESSAGE_BYTES,
                               max_messages_per_s=MAX_MESSAGES_PER_S)}

    def publish_plan(self, waypoints: List[Tuple[float, float]], speed: float) -> int:
        """
        Publish a plan of waypoints on ``plan`` and wait (briefly) for its readers.

        With ``speed`` 0 every pose has a zero stamp: the generator times the plan at its
        cruise speed. Otherwise each waypoint is stamped with its arrival at that speed
        along straight lines from the current reference point, starting ``plan_lead``
        after now (the node clock, sim time under ``use_sim_time``, as the generator's).

        :param waypoints: the points [m] in ``odom``
        :param speed: [m/s], 0 = the generator's cruise speed
        :returns: the number of waypoints
        """
        now = self.now()
        with self.live.lock:
            start = self.live.h_d
        stamps = plan_stamps(start, waypoints, speed, now + self.params['plan_lead'])
        msg = Path()
        msg.header.stamp = from_seconds(now)
        msg.header.frame_id = 'odom'
        for (x, y), stamp in zip(waypoints, stamps):
            pose = PoseStamped()
            pose.header.frame_id = 'odom'
            pose.header.stamp = from_seconds(stamp)
            pose.pose.position.x, pose.pose.position.y = x, y
            pose.pose.orientation.w = 1.0
            msg.poses.append(pose)
        self.plan_pub.publish(msg)
        # The answer to the page means the generator has it (reliable: acknowledged).
        self.plan_pub.wait_for_all_acked(Duration(seconds=PLAN_ACK_WAIT))
        self.get_logger().info('plan of {} waypoint(s) at {}'.format(
            len(waypoints), '{:g} m/s'.format(speed) if speed > 0 else 'cruise speed'))
        return len(waypoints)

    def publish_push(self, force: float, torque: float) -> None:
        """
        Publish a push on the simulated robot (zero removes it).

        :param force: along the heading [N]
        :param torque: yaw torque [N m]
        """
        msg = WrenchStamped()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = 'base_link'
        msg.wrench.force.x, msg.wrench.torque.z = float(force), float(torque)
        self.push_pub.publish(msg)

    def call_trigger(self, name: str):
        """
        Call a Trigger service of the trajectory generator, without waiting.

        :param name: ``execute``, ``stop`` or ``clear``
        :returns: the rclpy future of the answer, or None when the service is not there
        """
        client = self.triggers[name]
        if not client.service_is_ready():
            return None
        return client.call_async(Trigger.Request())

    def destroy_node(self) -> None:
        """Stop the server (closing every page), then the node."""
        server = getattr(self, 'server', None)
        if server is not None:
            server.stop()
        super().destroy_node()


#: The node class, for running several nodes in one process.
NODE_CLASS = WebPlanner


def main(args: Optional[List[str]] = None) -> None:
    """Run the node."""
    sys.exit(run_node(WebPlanner, args, 'web_planner', __doc__, WEB_PLANNER))


if __name__ == '__main__':
    main()
