"""
The web planner: its page in a real browser (headless Chromium) and its WebSocket checks.

The browser test runs the planner graph of ``config/planner.yaml`` (sim_plant in real
time, the trajectory generator, both controllers) with ``web_planner`` in separate
processes; the WebSocket test runs ``web_planner`` against a fake trajectory generator and
a fake controller in this process. Each test has its own ROS domain and TCP port.
"""

import asyncio
import json
import math
import os
from pathlib import Path
import signal
import socket
import subprocess
import threading
import time

import aiohttp
from bounds import within
from geometry_msgs.msg import WrenchStamped
from graph_helpers import domain_id, environment, kill_tree, Observer, python_module
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMessage
import pytest
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.action_chains import ActionChains
from selenium.webdriver.common.by import By
from std_msgs.msg import String
from std_srvs.srv import Trigger

from wmr_backstepping.config.resources import find_config
from wmr_backstepping.messages.conversions import odometry_state

#: Set to a path to keep the screenshot taken during the run (the manual's
#: docs/figures/web_planner.png was made so); else it goes to the test's folder.
SCREENSHOT_ENV = 'WMR_PLANNER_SCREENSHOT'
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
DEEP = QoSProfile(depth=1000)
#: The offset of the controlled point h in config/planner.yaml [m].
A = 0.2
UP_TIMEOUT = 60.0


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def _params(tmp_path: Path, **values) -> str:
    """Write the web_planner's own section (after planner.yaml, so it wins)."""
    path = tmp_path / 'web_planner.yaml'
    lines = ['/**/web_planner:', '  ros__parameters:']
    lines += ['    {}: {}'.format(name, json.dumps(value)) for name, value in values.items()]
    path.write_text('\n'.join(lines) + '\n')
    return str(path)


def _start(argv, domain: int, log: Path, cwd: Path) -> subprocess.Popen:
    with open(log, 'wb') as stream:
        return subprocess.Popen(argv, env=environment(domain), stdout=stream,
                                stderr=subprocess.STDOUT, cwd=str(cwd), start_new_session=True)


def _web_planner(files, domain: int, log: Path, cwd: Path) -> subprocess.Popen:
    argv = python_module('wmr_backstepping.nodes.web_planner', '--ros-args')
    for path in files:
        argv += ['--params-file', path]
    return _start(argv, domain, log, cwd)


def _wait_until(condition, timeout: float, what: str, log: Path = None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    details = '' if log is None else '\n' + log.read_text(errors='replace')[-3000:]
    raise AssertionError('timed out waiting for ' + what + details)


def _serving(port: int) -> bool:
    try:
        with socket.create_connection(('127.0.0.1', port), timeout=0.2):
            return True
    except OSError:
        return False


def _browser(tmp_path: Path) -> webdriver.Chrome:
    options = webdriver.ChromeOptions()
    options.binary_location = '/usr/bin/chromium'
    for argument in ('--headless=new', '--no-sandbox', '--disable-gpu',
                     '--disable-background-networking', '--disable-component-update',
                     '--disable-sync', '--no-first-run', '--window-size=1750,1000',
                     '--user-data-dir={}'.format(tmp_path / 'chromium')):
        options.add_argument(argument)
    options.set_capability('goog:loggingPrefs', {'browser': 'ALL'})
    return webdriver.Chrome(service=Service('/usr/bin/chromedriver'), options=options)


class Topics:
    """What an observer receives on the planner's outputs."""

    def __init__(self, observer: Observer) -> None:
        self.lock = threading.Lock()
        self.plans, self.disturbance, self.estimate, self.push = [], [], [], []
        self.odom = []
        node = observer.node
        node.create_subscription(Odometry, 'odom', self._on_odom, DEEP)
        node.create_subscription(PathMessage, 'plan', self._keep(self.plans), DEEP)
        node.create_subscription(WrenchStamped, 'disturbance', self._keep(self.disturbance),
                                 DEEP)
        node.create_subscription(WrenchStamped, 'force_estimate', self._keep(self.estimate),
                                 DEEP)
        node.create_subscription(WrenchStamped, 'push', self._keep(self.push), DEEP)

    def _on_odom(self, msg) -> None:
        with self.lock:
            self.odom.append(odometry_state(msg))

    def points_h(self, since: int = 0):
        """Return the point h (A ahead of the axle centre) of every odom from ``since``."""
        with self.lock:
            states = self.odom[since:]
        return [state.point_ahead(A) for state in states]

    def _keep(self, into: list):
        def callback(msg) -> None:
            with self.lock:
                into.append(msg)
        return callback

    def last(self, name: str):
        with self.lock:
            items = getattr(self, name)
            return items[-1] if items else None


def _text(driver, element_id: str) -> str:
    return driver.find_element(By.ID, element_id).text


def _click_map(driver, canvas, dx: int, dy: int, context: bool = False) -> None:
    actions = ActionChains(driver).move_to_element_with_offset(canvas, dx, dy)
    (actions.context_click() if context else actions.click()).perform()


def _set_input(driver, element_id: str, value: float) -> None:
    field = driver.find_element(By.ID, element_id)
    field.clear()
    field.send_keys(str(value))


def test_the_page_shows_the_robot_and_plans_stops_and_pushes_it(tmp_path):
    domain = domain_id(56)
    port = _free_port()
    observer = Observer(domain)
    topics = Topics(observer)
    planner_file = str(find_config('planner.yaml'))
    graph_log, web_log = tmp_path / 'graph.log', tmp_path / 'web.log'
    graph = _start(python_module('wmr_backstepping.tools.launcher', 'sim', '--params',
                                 planner_file), domain, graph_log, tmp_path)
    web = _web_planner([planner_file, _params(tmp_path, port=port)], domain, web_log, tmp_path)
    driver = None
    try:
        _wait_until(lambda: _serving(port), UP_TIMEOUT, 'the page', web_log)
        driver = _browser(tmp_path)
        driver.get('http://127.0.0.1:{}/'.format(port))
        state = 'return window.planner && window.planner.state'
        _wait_until(lambda: (driver.execute_script(state) or {}).get('odom'), UP_TIMEOUT,
                    'odom on the page', graph_log)
        # The robot drawn moves with odom (the circle from (2, 3)), at >= 10 updates/s. It
        # starts from rest, turning: how far it gets in a given time depends on when the
        # page first showed it, so the test waits for the move.
        first = driver.execute_script('return planner.state.odom')
        first_text = _text(driver, 'robot-pose')

        def moved() -> bool:
            now = driver.execute_script('return planner.state.odom')
            return math.hypot(now['x'] - first['x'], now['y'] - first['y']) > 0.1

        _wait_until(moved, UP_TIMEOUT, 'the robot moving on the page', graph_log)
        assert _text(driver, 'robot-pose') != first_text
        assert _text(driver, 'robot-pose').startswith('robot: x ')
        assert within('web.update_rate_shortfall_hz', 20.0 - float(_text(driver, 'update-rate')),
                      10.0)
        _wait_until(lambda: _text(driver, 'mode') == 'backstepping', 10.0, 'the mode')
        assert driver.execute_script('return planner.path.length') > 100  # the circle

        # Tracking first (the robot starts 2.3 m off the circle), then plan from there.
        _wait_until(lambda: driver.execute_script('return planner.state.error') < 0.02,
                    UP_TIMEOUT, 'the robot on the circle', graph_log)
        # Waypoints: four clicks, a fifth removed by a right-click, the third dragged.
        canvas = driver.find_element(By.ID, 'map')
        for dx, dy in ((-60, -60), (40, -90), (110, 40), (-30, 90), (-120, 110)):
            _click_map(driver, canvas, dx, dy)
        assert driver.execute_script('return planner.waypoints.length') == 5
        _click_map(driver, canvas, -120, 110, context=True)
        assert driver.execute_script('return planner.waypoints.length') == 4
        before = driver.execute_script('return planner.waypoints[2].slice()')
        ActionChains(driver).move_to_element_with_offset(canvas, 110, 40).click_and_hold() \
            .move_by_offset(-20, 20).release().perform()
        waypoints = driver.execute_script('return planner.waypoints')
        assert len(waypoints) == 4 and waypoints[2] != before
        _set_input(driver, 'speed', 0.15)
        seen = len(topics.odom)
        driver.find_element(By.ID, 'run').click()
        plan = _wait_until(lambda: topics.last('plans'), 10.0, 'the plan', web_log)
        assert plan.header.frame_id == 'odom'
        points = [[pose.pose.position.x, pose.pose.position.y] for pose in plan.poses]
        assert points == waypoints
        stamps = [pose.header.stamp.sec + pose.header.stamp.nanosec * 1e-9
                  for pose in plan.poses]
        assert all(b - a > 0.0 for a, b in zip(stamps, stamps[1:])) and stamps[0] > 0.0
        # Each leg at 0.15 m/s along straight lines (the generator's curve is longer).
        legs = [math.dist(a, b) / 0.15 for a, b in zip(points, points[1:])]
        assert [b - a for a, b in zip(stamps, stamps[1:])] == \
            [pytest.approx(leg, abs=1e-3) for leg in legs]
        _wait_until(lambda: _text(driver, 'execution') == 'executing', 10.0, 'executing',
                    graph_log)
        time.sleep(3.0)
        screenshot = Path(os.environ.get(SCREENSHOT_ENV, str(tmp_path / 'web_planner.png')))
        assert driver.save_screenshot(str(screenshot))
        assert screenshot.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'

        # The robot passes within 5 cm of every waypoint (its point h, from odom).
        _wait_until(lambda: _text(driver, 'execution') == 'done', 120.0, 'the plan done',
                    graph_log)
        passed = topics.points_h(seen)
        for waypoint in waypoints:
            closest = min(math.dist(waypoint, h) for h in passed)
            assert within('web.waypoint_miss_m', closest, 0.05), (waypoint, closest)

        # Stop while it runs the plan again: the generator's service, its answer on the
        # page, its state, and the robot at rest.
        driver.find_element(By.ID, 'run').click()
        _wait_until(lambda: _text(driver, 'execution') == 'executing', 10.0, 'executing')
        time.sleep(2.0)
        assert abs(topics.odom[-1].u) > 0.05  # moving
        driver.find_element(By.ID, 'stop').click()
        _wait_until(lambda: _text(driver, 'execution') == 'stopped', 10.0, 'stopped',
                    graph_log)
        _wait_until(lambda: 'stop: ok' in _text(driver, 'messages'), 5.0, 'the answer')
        _wait_until(lambda: all(abs(state.u) < 0.01 and abs(state.w) < 0.02
                                for state in topics.odom[-25:]), 10.0, 'the robot at rest')

        # Push: the true load shows it at once; the estimator follows it.
        _set_input(driver, 'push-force', -1.0)
        _set_input(driver, 'push-torque', 0.05)
        driver.find_element(By.ID, 'push-apply').click()
        _wait_until(lambda: (topics.last('disturbance') is not None and
                             topics.last('disturbance').wrench.force.x == -1.0 and
                             topics.last('disturbance').wrench.torque.z == 0.05),
                    10.0, 'the push on disturbance', graph_log)
        _wait_until(lambda: topics.last('estimate').wrench.force.x < -0.5, 15.0,
                    'the estimate to follow the push', graph_log)
        _wait_until(lambda: driver.execute_script(
            'return planner.state.disturbance && planner.state.disturbance.force') == -1.0,
            5.0, 'the push on the page')
        driver.find_element(By.ID, 'push-remove').click()
        _wait_until(lambda: topics.last('disturbance').wrench.force.x == 0.0, 10.0,
                    'the push removed')
        logs = driver.get_log('browser')
        assert [entry for entry in logs if entry['level'] in ('SEVERE', 'WARNING')] == [], logs
        assert 'Traceback' not in web_log.read_text()
    finally:
        if driver is not None:
            driver.quit()
        kill_tree(web)
        kill_tree(graph)
        observer.close()


class FakeGraph:
    """A fake trajectory generator (services, execution_state) and controller (mode)."""

    def __init__(self, observer: Observer) -> None:
        self.calls = {'execute': 0, 'stop': 0, 'clear': 0}
        self.nodes = [Node('trajectory_generator', context=observer.context),
                      Node('dynamic_controller', context=observer.context)]
        generator, controller = self.nodes
        for name in self.calls:
            generator.create_service(Trigger, '~/' + name,
                                     lambda request, response, name=name: self._on(name,
                                                                                   response))
        self.state_pub = generator.create_publisher(String, 'execution_state', LATCHED)
        self.state_pub.publish(String(data='idle'))
        controller.declare_parameter('mode', 'kinematic')
        for node in self.nodes:
            observer.executor.add_node(node)

    def _on(self, name: str, response):
        self.calls[name] += 1
        response.success = True
        response.message = 'fake {} #{}'.format(name, self.calls[name])
        self.state_pub.publish(String(data={'stop': 'stopped'}.get(name, 'idle')))
        return response


async def _receive_until(ws, condition, timeout: float = 10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        message = await ws.receive(timeout=max(0.01, deadline - time.monotonic()))
        data = json.loads(message.data)
        if condition(data):
            return data
    raise AssertionError('no such message')


async def _answer(ws, text: str) -> dict:
    await ws.send_str(text)
    return await _receive_until(ws, lambda data: data['type'] in ('error', 'result'))


async def _websocket_checks(port: int, topics: Topics, fake: FakeGraph) -> None:
    url = 'http://127.0.0.1:{}/ws'.format(port)
    origin = 'http://127.0.0.1:{}'.format(port)
    async with aiohttp.ClientSession() as session:
        # Another origin, another port, no origin at all: 403, before any WebSocket.
        for other in ('http://evil.example', 'http://127.0.0.1:{}'.format(port + 1), None):
            headers = {} if other is None else {'Origin': other}
            async with session.get(url, headers=dict(headers, Upgrade='websocket',
                                                     Connection='Upgrade')) as response:
                assert response.status == 403, other
        async with session.get('http://127.0.0.1:{}/'.format(port),
                               headers={'Host': 'attacker.example:{}'.format(port)}) as reply:
            assert reply.status == 403  # DNS rebinding
        # The protocol's schema, with this node's limits.
        async with session.get('http://127.0.0.1:{}/protocol.schema.json'.format(port)) as reply:
            assert reply.status == 200
            assert reply.content_type == 'application/schema+json'
            schema = await reply.json(content_type=None)
        assert schema['$defs']['command_run']['properties']['waypoints']['maxItems'] == 5
        async with session.ws_connect(url, origin=origin) as ws, \
                session.ws_connect(url, origin='http://localhost:{}'.format(port)) as other:
            hello = await _receive_until(ws, lambda data: data['type'] == 'hello')
            assert hello['limits']['max_waypoints'] == 5
            # The mode (a parameter poll) and the latched execution_state come in either
            # order: each is 'unknown' until it is known, so wait for both.
            await _receive_until(ws, lambda data: data['type'] == 'state' and
                                 (data['mode'], data['execution']) == ('kinematic', 'idle'))
            await _receive_until(other, lambda data: data['type'] == 'state')
            # Malformed messages: each answered with an error, none does anything.
            bad = ['not json', '[1, 2]', '{"type": "fly"}', '{"type": "stop", "x": 1}',
                   '{"type": "push", "force": NaN, "torque": 0}',
                   '{"type": "push", "force": 1e9, "torque": 0}',
                   '{"type": "push", "force": true, "torque": 0}',
                   '{"type": "push", "force": 1}',
                   '{"type": "run", "waypoints": [[0, 0]], "speed": 5}',
                   '{"type": "run", "waypoints": [[0, 0], [1]], "speed": 0.2}',
                   '{"type": "run", "waypoints": [], "speed": 0.2}',
                   json.dumps({'type': 'run', 'waypoints': [[0, k] for k in range(6)],
                               'speed': 0.2}),
                   '{"type": "stop", "id": -1}',
                   json.dumps({'type': 'stop', 'pad': 'x' * 20000})]
            for text in bad:
                answer = await _answer(ws, text)
                assert answer['type'] == 'error', (text, answer)
                await asyncio.sleep(0.06)  # within the rate limit
            await ws.send_bytes(b'\x00')
            assert (await _receive_until(ws, lambda data: data['type'] == 'error'))['message'] \
                == 'binary messages are not accepted'
            await asyncio.sleep(0.5)
            assert topics.plans == [] and topics.push == [] and sum(fake.calls.values()) == 0
            # Good commands: a plan timed at the generator's cruise speed, a stop, a push.
            answer = await _answer(ws, json.dumps({'type': 'run', 'id': 7, 'speed': 0,
                                                   'waypoints': [[1.0, 2.0], [3.0, -1.5]]}))
            assert answer['type'] == 'result' and answer['ok'] and answer['id'] == 7
            plan = topics.last('plans')
            assert [(p.pose.position.x, p.pose.position.y) for p in plan.poses] == \
                [(1.0, 2.0), (3.0, -1.5)]
            assert all(p.header.stamp.sec == 0 and p.header.stamp.nanosec == 0
                       for p in plan.poses)
            answer = await _answer(ws, '{"type": "stop"}')
            assert answer['ok'] and answer['message'] == 'fake stop #1'
            assert fake.calls['stop'] == 1
            await _receive_until(other, lambda data: data.get('execution') == 'stopped')
            answer = await _answer(ws, '{"type": "push", "force": -1.5, "torque": 0.1}')
            assert answer['ok']
            push = _wait_until(lambda: topics.last('push'), 5.0, 'the push')
            assert (push.wrench.force.x, push.wrench.torque.z) == (-1.5, 0.1)
            # Too many messages: refused beyond 20 per second, the others done.
            await asyncio.sleep(1.2)
            for _ in range(40):
                await ws.send_str('{"type": "clear"}')
            answers = [await _receive_until(ws, lambda data: data['type'] in (
                'error', 'result')) for _ in range(40)]
            refused = [a for a in answers if a['type'] == 'error']
            assert refused and all('too many messages' in a['message'] for a in refused)
            assert 20 <= fake.calls['clear'] <= 24 and len(refused) == 40 - fake.calls['clear']
        # A page that sends a plan and closes at once: the plan is published all the same.
        count = len(topics.plans)
        async with session.ws_connect(url, origin=origin) as ws:
            await ws.send_str(json.dumps({'type': 'run', 'speed': 0.5,
                                          'waypoints': [[0.0, 0.0], [1.0, 0.0]]}))
        _wait_until(lambda: len(topics.plans) == count + 1, 5.0, 'the plan of a closed page')
        stamps = [p.header.stamp.sec + p.header.stamp.nanosec * 1e-9
                  for p in topics.last('plans').poses]
        assert stamps[1] - stamps[0] == pytest.approx(2.0, abs=1e-3)


def test_websocket_messages_are_checked_and_origins_refused(tmp_path):
    domain = domain_id(57)
    port = _free_port()
    observer = Observer(domain)
    topics = Topics(observer)
    fake = FakeGraph(observer)
    log = tmp_path / 'web.log'
    web = _web_planner([_params(tmp_path, port=port, max_waypoints=5, mode_poll_period=0.3)],
                       domain, log, tmp_path)
    try:
        _wait_until(lambda: _serving(port), UP_TIMEOUT, 'the page', log)
        asyncio.run(asyncio.wait_for(_websocket_checks(port, topics, fake), 120.0))
        assert web.poll() is None, log.read_text()
    finally:
        kill_tree(web)
        for node in fake.nodes:
            node.destroy_node()
        observer.close()
    assert 'Traceback' not in log.read_text()


def test_sigint_twice_stops_cleanly_and_a_taken_port_is_refused(tmp_path):
    domain = domain_id(58)
    port = _free_port()
    log = tmp_path / 'web.log'
    web = _web_planner([_params(tmp_path, port=port)], domain, log, tmp_path)
    try:
        _wait_until(lambda: _serving(port), UP_TIMEOUT, 'the page', log)

        async def connect_and_hold():
            async with aiohttp.ClientSession() as session:
                async with session.ws_connect('http://127.0.0.1:{}/ws'.format(port),
                                              origin='http://127.0.0.1:{}'.format(port)) as ws:
                    await ws.receive(timeout=5.0)
                    web.send_signal(signal.SIGINT)
                    await asyncio.sleep(0.05)
                    web.send_signal(signal.SIGINT)
                    while True:  # states already on their way, then the server's close
                        message = await ws.receive(timeout=10.0)
                        if message.type != aiohttp.WSMsgType.TEXT:
                            return message.type

        closing = asyncio.run(connect_and_hold())
        assert closing in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED,
                           aiohttp.WSMsgType.CLOSING)
        assert web.wait(timeout=20.0) == 0, log.read_text()
        output = log.read_text()
        assert 'Traceback' not in output and 'KeyboardInterrupt' not in output
        assert not _serving(port)
    finally:
        kill_tree(web)
    # A port already taken: one error line, exit status 2.
    with socket.socket() as taken:
        taken.bind(('127.0.0.1', 0))
        taken.listen()
        busy = taken.getsockname()[1]
        result = subprocess.run(
            python_module('wmr_backstepping.nodes.web_planner', '--ros-args', '-p',
                          'port:={}'.format(busy)),
            env=environment(domain), capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and 'Traceback' not in result.stderr
    assert lines[0].startswith('[web_planner] error: cannot serve on 127.0.0.1:{}'.format(busy))
