"""
Test tiers: every test module belongs to exactly one, marked here rather than in the files.

- core: plain pytest, no rclpy context and no ROS process (`make test-core`, fast);
- node: rclpy in-process, one node at a time in a private context;
- graph: several ROS processes talking over DDS (whole scenarios, the slowest);
- firmware: the C and AVR toolchains (gcc, gcc-avr, arduino-mk).

`make test` runs them all; `pytest -m <tier>` runs one. A test module missing from TIERS
fails collection, so that a new test file cannot escape the tiers.
"""

import signal

import pytest

TIERS = {
    'core': (
        'test_bag_reader', 'test_bag_writer', 'test_controllers', 'test_flake8', 'test_link',
        'test_model', 'test_odometry', 'test_paper_scenario', 'test_pep257', 'test_protocol',
        'test_plant', 'test_runtime', 'test_trajectory', 'test_parameters', 'test_reindex',
        'test_identification', 'test_realistic', 'test_sweep', 'test_plan', 'test_split',
        'test_clock',
        # package.xml with catkin_pkg and a colcon build into a scratch workspace: only what
        # the venv installs, no rclpy context, no DDS, about 10 s.
        'test_package'),
    'node': ('test_sim_plant', 'test_trajectory_generator', 'test_excitation'),
    'graph': ('test_analysis', 'test_arduino_bridge', 'test_bridge_faults', 'test_lock_step',
              'test_nodes', 'test_recorder', 'test_signals', 'test_multi_robot',
              'test_identification_graph', 'test_web_planner'),
    # the real ros2 CLI and ros2 launch (a ROS install's or the ros2-cli-kit's).
    'cli': ('test_cli',),
    'firmware': ('test_firmware', 'test_firmware_sim'),
    # two network namespaces (the robot and the PC) joined by a link: root, iproute2,
    # iptables.
    'network': ('test_netlab', 'test_two_hosts'),
    'realtime': ('test_link_transports',),
}

MODULE_TIER = {module: tier for tier, modules in TIERS.items() for module in modules}


def pytest_configure(config):
    """
    Give SIGINT a handler when the run inherited it ignored.

    A shell's ``&`` without job control starts the run with SIGINT ignored, and an ignored
    signal is passed on to every process the tests start: ``ros2 launch`` then never hears
    the Ctrl-C the tests send it (seen: six test_cli stops timing out). A handler, unlike
    an ignore, is reset to the default in each started program.

    :param config: the pytest configuration (unused)
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """
    Mark every collected test with its module's tier, before `-m` deselects by marker.

    :param config: the pytest configuration (unused)
    :param items: the collected tests, marked in place
    :raises pytest.UsageError: when a test module has no tier in TIERS
    """
    unmapped = set()
    for item in items:
        module = item.path.stem
        tier = MODULE_TIER.get(module)
        if tier is None:
            unmapped.add(module)
        else:
            item.add_marker(getattr(pytest.mark, tier))
    if unmapped:
        raise pytest.UsageError(
            'test module(s) without a tier: {}; add each to TIERS in test/conftest.py'.format(
                ', '.join(sorted(unmapped))))


def _node_builder(node_class, domain_offset: int):
    """
    Build nodes of one class on a private context (no spinning: methods are called).

    :param node_class: the node class (takes ``context`` and ``parameter_overrides``)
    :param domain_offset: graph_helpers.domain_id offset of the private domain
    :returns: a generator: yields a builder taking parameter overrides as keywords, then
        destroys every node built and shuts the context down
    """
    import rclpy  # here, not at the top: the core tier needs no rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter

    from graph_helpers import domain_id

    context = Context()
    rclpy.init(context=context, domain_id=domain_id(domain_offset))
    nodes = []

    def build(**parameters):
        overrides = [Parameter(name, value=value) for name, value in parameters.items()]
        node = node_class(context=context, parameter_overrides=overrides)
        nodes.append(node)
        return node

    yield build
    for node in nodes:
        node.destroy_node()
    rclpy.try_shutdown(context=context)


@pytest.fixture
def make_plant(request):
    """
    Build SimPlant nodes on a private context (no spinning: methods are called).

    The module's ``PLANT_DOMAIN_OFFSET`` picks the private domain (graph_helpers.domain_id).

    :param request: pytest's request (the module asking)
    :returns: a builder taking parameter overrides as keywords
    """
    from wmr_backstepping.nodes.sim_plant import SimPlant
    yield from _node_builder(SimPlant, request.module.PLANT_DOMAIN_OFFSET)


@pytest.fixture
def make_excitation():
    """
    Build excitation nodes on a private context; what each publishes is kept in ``sent``.

    :returns: a builder taking parameter overrides as keywords; each node's ``sent`` holds
        (stamp [s], u_ref [m/s], w_ref [rad/s]) per cmd_vel
    """
    from wmr_backstepping.messages.conversions import to_seconds
    from wmr_backstepping.nodes.excitation import ExcitationNode

    builder = _node_builder(ExcitationNode, 70)
    build_node = next(builder)

    def build(**parameters):
        node = build_node(**parameters)
        node.sent = []
        node.publisher.publish = lambda msg: node.sent.append(
            (to_seconds(msg.header.stamp), msg.twist.linear.x, msg.twist.angular.z))
        return node

    yield build
    next(builder, None)


@pytest.fixture
def keep_figure(monkeypatch):
    """
    Keep the figure a module saves, drawn, for the test to inspect.

    :param monkeypatch: pytest's monkeypatch
    :returns: a function taking the module whose ``save_figure`` to replace, returning a
        dict whose ``figure`` is set once the module saves one
    """
    def capture(module) -> dict:
        drawn = {}

        def keep(pyplot, figure, path):
            figure.tight_layout()
            figure.canvas.draw()
            drawn['figure'] = figure
            figure.savefig(str(path), dpi=120)

        monkeypatch.setattr(module, 'save_figure', keep)
        return drawn

    return capture
