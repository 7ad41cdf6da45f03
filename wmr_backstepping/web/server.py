"""
The web planner's server: the page's files and WebSocket, in a thread of its own.

ROS-free: the node (``nodes/web_planner.py``) copies what its subscriptions receive into a
:class:`LiveState` and hands the server the calls that publish and call services; the
server (aiohttp, its own asyncio loop) pushes a snapshot to every page at its update rate
and gives each checked command (``web/protocol.py``) to one worker.
"""

import asyncio
from importlib import resources
import json
import math
import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

from aiohttp import web, WSMsgType
from wmr_backstepping.config.parameters import ConfigError
from wmr_backstepping.core.clock import Clock, TokenBucket
from wmr_backstepping.web.protocol import (
    CommandError, MAX_FRAME_BYTES, MAX_MESSAGES_PER_S, MAX_PATH_POINTS, MAX_QUEUED_COMMANDS,
    parse_command, protocol_schema, SCHEMA_PATH, SERVICE_TIMEOUT)
from yarl import URL

#: The files the server serves: URL path -> (package file, content type).
FILES = {
    '/': ('index.html', 'text/html; charset=utf-8'),
    '/planner.js': ('planner.js', 'text/javascript; charset=utf-8'),
    '/planner.css': ('planner.css', 'text/css; charset=utf-8'),
    '/favicon.svg': ('favicon.svg', 'image/svg+xml'),
}

#: The services of the trajectory generator the page uses: command -> service name.
SERVICES = {'execute': 'trajectory_generator/execute', 'stop': 'trajectory_generator/stop',
            'clear': 'trajectory_generator/clear'}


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

    :param node: the planner node: what it saw (``live``, ``now()``, ``hello()``), its
        ``params`` and ``limits``, its logger and the ROS actions the commands take
        (``publish_plan``, ``publish_push``, ``call_trigger``)
    :param host: address to serve on
    :param port: TCP port
    :param files: URL path -> (content, content type)
    :param clock: the time of each page's message budget
    """

    def __init__(self, node: Any, host: str, port: int,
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
        app.router.add_get(SCHEMA_PATH, self._schema)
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

    async def _schema(self, request: web.Request) -> web.Response:
        # The node's limits now: they are its parameters.
        return web.json_response(protocol_schema(self.node.limits), headers={
            'Cache-Control': 'no-store', 'X-Content-Type-Options': 'nosniff'},
            content_type='application/schema+json')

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


def read_files() -> Dict[str, Tuple[bytes, str]]:
    """Return the page's files as the server serves them: URL path -> (content, type)."""
    folder = resources.files('wmr_backstepping') / 'web'
    return {path: ((folder / name).read_bytes(), content_type)
            for path, (name, content_type) in FILES.items()}
