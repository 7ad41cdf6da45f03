"""
The ``recorder`` node: record topics as raw CDR into a rosbag2 MCAP bag.

It stands in for ``ros2 bag record -s mcap`` (not installable from the registries) and
writes what rosbag2 would (see :mod:`wmr_backstepping.bag.writer`). Types are taken
from the ROS graph; each topic is subscribed once a publisher exists, with QoS adapted
to the publishers the way rosbag2 does (reliable / transient-local only when every
publisher offers it, so latched topics such as ``reference_path`` are recorded from
their history). A periodic graph check picks up topics that appear late; topics that
never appear are simply absent from the bag.

The recording subscriptions belong to a hidden helper node that no executor spins: the
middleware queues what arrives (``QUEUE_DEPTH`` per topic) and a timer takes everything
queued every ``TAKE_PERIOD``, so a message costs a take (a few microseconds) instead of
an executor wake-up and callback, and the recorder does not compete with the graph it
records. Each take returns the message info, whatever the executor.

Times: ``log_time`` is the receive time and ``publish_time`` the source time, from the
message info (``received_timestamp`` / ``source_timestamp`` [ns]). With ``use_sim_time``
the receive time is the simulated time then in effect, as ``ros2 bag record
--use-sim-time`` writes: the last ``/clock`` received before the message (when ``/clock``
is recorded; otherwise the node clock when the message is taken).
SIGINT, SIGTERM or an rclpy shutdown take what is still queued, close the bag and write
``metadata.yaml`` (in ``destroy_node``, which :func:`~wmr_backstepping.nodes.process.run_node`
calls with the context still valid and further signals ignored: a terminal's Ctrl-C under
``ros2 launch`` sends two). A start that fails once the bag is open closes it too. After
SIGKILL the bag lacks its summary and ``metadata.yaml``: ``bag_reindex BAG`` repairs it.
"""

import bisect
import importlib
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from wmr_backstepping.bag.schema import BagError, split_type_name
from wmr_backstepping.bag.writer import BagWriter, COMPRESSIONS, DEFAULT_FLUSH_PERIOD
from wmr_backstepping.config.parameters import ConfigError, ParamSpec
from wmr_backstepping.config.specs import EXECUTOR
from wmr_backstepping.nodes.parameters import declare_parameters
from wmr_backstepping.nodes.process import run_node

NODE_NAME = 'recorder'

#: The topic contract (docs/topics.md); relative names resolve in the node namespace.
DEFAULT_TOPICS = (
    'reference', 'reference_path', 'velocity_reference', 'cmd_vel', 'odom',
    'force_estimate', 'disturbance', 'joint_states', 'diagnostics', '/clock')

#: Period of the check for topics that have appeared [s] (steady clock).
GRAPH_CHECK_PERIOD = 0.25

#: Subscription queue depth [messages]: what arrives between two takes, with room for a
#: process stalled for a second or more (a 200 Hz topic at 3x real time).
QUEUE_DEPTH = 1000

#: Period of the take of everything queued [s] (steady clock).
TAKE_PERIOD = 0.02

#: The topic whose messages give the simulated time (``use_sim_time``).
CLOCK_TOPIC = '/clock'

#: Longest wait for the publishers of ``wait_for_topics`` before the recorder subscribes to
#: what it has found (a WARN names the missing) [s] (steady clock).
WAIT_FOR_TOPICS_LIMIT = 10.0


def _check_topics(value: Any) -> Optional[str]:
    names = list(value)
    if not names or any(not isinstance(name, str) or not name.strip() for name in names):
        return 'must be a non-empty list of topic names (got {!r})'.format(value)
    return None


SPECS = (
    EXECUTOR,
    ParamSpec('topics', DEFAULT_TOPICS,
              'topics to record; relative names resolve in the node namespace',
              read_only=True, check=_check_topics),
    ParamSpec('output', '',
              'bag folder to create (must not exist; its parent must); empty: '
              'rosbag2_YYYY_MM_DD-HH_MM_SS in the working folder', read_only=True),
    ParamSpec('wait_for_topics', [], 'of the recorded topics, those that must all have a '
              'publisher before the recorder subscribes to any: a lock-step plant that waits '
              'for this recorder (its wait_for_nodes) then starts once every one of them is '
              'recorded, and the bag holds each from t = 0; names it does not record are '
              'ignored; after {:g} s it subscribes to what it has found'.format(
                  WAIT_FOR_TOPICS_LIMIT), kind='string_array', read_only=True),
    ParamSpec('storage_compression', 'none', 'MCAP chunk compression',
              read_only=True, choices=COMPRESSIONS),
    ParamSpec('flush_period', DEFAULT_FLUSH_PERIOD,
              'age of the oldest unsaved message at which the open chunk is written '
              'and the file flushed [s]; bounds what a crash loses',
              min_value=0.05, max_value=10.0, read_only=True),
)

SUMMARY = ('Record topics (default: the whole topic contract) as raw CDR into a rosbag2 '
           'MCAP bag, <output>/<output>_0.mcap plus metadata.yaml, readable by ros2 bag, '
           'Foxglove and rosbags.')


def default_output_name(now: Optional[float] = None) -> str:
    """
    Name a bag folder after the local time, as ``ros2 bag record`` does.

    :param now: POSIX time [s]; the current time when None
    :returns: ``rosbag2_YYYY_MM_DD-HH_MM_SS``
    """
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S',
                         time.localtime(time.time() if now is None else now))


def _split_duration(nanoseconds: int) -> Dict[str, int]:
    sec, nsec = divmod(int(nanoseconds), 10 ** 9)
    return {'sec': sec, 'nsec': nsec}


def qos_profile_to_dict(qos: QoSProfile) -> Dict[str, Any]:
    """
    Express an rclpy QoS profile in rosbag2's offered-QoS form.

    :param qos: the profile (e.g. of a publisher, from the graph)
    :returns: dict with rmw enum values and ``{sec, nsec}`` durations
    """
    return {
        'history': int(qos.history),
        'depth': int(qos.depth),
        'reliability': int(qos.reliability),
        'durability': int(qos.durability),
        'deadline': _split_duration(qos.deadline.nanoseconds),
        'lifespan': _split_duration(qos.lifespan.nanoseconds),
        'liveliness': int(qos.liveliness),
        'liveliness_lease_duration': _split_duration(qos.liveliness_lease_duration.nanoseconds),
        'avoid_ros_namespace_conventions': bool(qos.avoid_ros_namespace_conventions),
    }


def request_qos(offered: Sequence[QoSProfile], depth: int = QUEUE_DEPTH) -> QoSProfile:
    """
    Choose the subscription QoS that connects to every publisher (rosbag2's rule).

    :param offered: the publishers' profiles
    :param depth: queue depth [messages]
    :returns: reliable only if all publishers are, transient-local only if all are
    """
    reliable = bool(offered) and all(
        q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    latched = bool(offered) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def import_message_class(type_name: str) -> Any:
    """
    Import the Python class of a message type.

    :param type_name: ``pkg/msg/Type``
    :returns: the class
    :raises ImportError: the package or type is not installed
    """
    package, kind, name = split_type_name(type_name)
    module = importlib.import_module('{}.{}'.format(package, kind))
    try:
        return getattr(module, name)
    except AttributeError:
        raise ImportError('{}.{} has no type {}'.format(package, kind, name)) from None


class SimTimeline:
    """
    The simulated time in effect at each receive time: that of the last ``/clock`` received.

    :param keep: clock messages remembered (a second or more of them)
    """

    def __init__(self, keep: int = 1000) -> None:
        self._keep = keep
        self._received: List[int] = []  # receive times [ns, wall], increasing
        self._simulated: List[int] = []  # the clock values [ns]

    def add(self, received_ns: int, simulated_ns: int) -> None:
        """
        Remember one received clock value.

        :param received_ns: when it was received [ns, wall]
        :param simulated_ns: the simulated time it carries [ns]
        """
        index = bisect.bisect_right(self._received, received_ns)
        self._received.insert(index, received_ns)
        self._simulated.insert(index, simulated_ns)
        if len(self._received) > 2 * self._keep:
            del self._received[:-self._keep], self._simulated[:-self._keep]

    def at(self, received_ns: int) -> Optional[int]:
        """
        Return the simulated time at a receive time.

        :param received_ns: receive time [ns, wall]
        :returns: the last clock value received at or before it, None before the first
        """
        index = bisect.bisect_right(self._received, received_ns) - 1
        return self._simulated[index] if index >= 0 else None


def _ignore(_message: Any) -> None:
    """Stand in for a callback: the recording subscriptions are taken from, never spun."""


class Recorder(Node):
    """
    Record the configured topics into one bag until shut down.

    :param kwargs: passed to ``Node`` (e.g. ``namespace``, ``parameter_overrides``)
    :raises ConfigError: a bad parameter, or an output folder that cannot be written
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        params = declare_parameters(self, SPECS)
        self._wanted: List[str] = []
        for resolved in self._resolved(params, 'topics'):
            if resolved not in self._wanted:
                self._wanted.append(resolved)
        waited = self._resolved(params, 'wait_for_topics')
        self._wait_for = [name for name in waited if name in self._wanted]
        if len(self._wait_for) < len(waited):
            self.get_logger().info('wait_for_topics: not recorded, not waited for: {}'.format(
                ', '.join(name for name in waited if name not in self._wanted)))
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._wait_started = self._steady.now()
        self._use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self._timeline = SimTimeline()
        self._subscribed: Dict[str, Any] = {}
        self._clock_class: Any = None  # set when /clock is recorded
        self._refused: Dict[str, str] = {}
        output = params['output'] or default_output_name()
        # The bag is opened last: a refusal above must not leave an empty bag behind.
        try:
            self._bag = BagWriter(output, compression=params['storage_compression'],
                                  flush_period=params['flush_period'])
        except (BagError, ValueError) as exc:
            raise ConfigError('cannot record: {}'.format(exc)) from None
        try:
            # Hidden (leading underscore) and free of the command line's parameters and
            # remaps: it only holds the subscriptions, on names this node has resolved.
            self._tap = Node('_{}_tap'.format(self.get_name()),
                             namespace=self.get_namespace(), context=self.context,
                             use_global_arguments=False, start_parameter_services=False,
                             enable_rosout=False)
            self._take_timer = self.create_timer(TAKE_PERIOD, self._take_all, clock=self._steady)
            self._graph_timer = self.create_timer(GRAPH_CHECK_PERIOD, self._check_graph,
                                                  clock=self._steady)
            self._flush_timer = self.create_timer(params['flush_period'] / 2.0,
                                                  self._bag.flush_if_due, clock=self._steady)
            self.get_logger().info('recording {} to {}'.format(
                ', '.join(self._wanted), self._bag.mcap_path))
            self._check_graph()
        except BaseException:
            self.close()  # nobody destroys a node that was never built: finish the bag
            raise

    def _resolved(self, params: Any, parameter: str) -> List[str]:
        """Return a parameter's topic names resolved in this node's namespace."""
        names = []
        for name in params[parameter]:
            try:
                names.append(self.resolve_topic_name(name.strip()))
            except Exception as exc:  # rclpy raises its own invalid-name errors
                raise ConfigError('parameter {!r}: invalid topic name {!r}: {}'.format(
                    parameter, name,
                    str(exc).splitlines()[0] if str(exc) else type(exc).__name__)) from None
        return names

    @property
    def bag(self) -> BagWriter:
        """Return the bag being written."""
        return self._bag

    @property
    def recorded_topics(self) -> List[str]:
        """Return the topics subscribed so far."""
        return list(self._subscribed)

    def _check_graph(self) -> None:
        """Subscribe to every wanted topic that now has a publisher."""
        if self._bag.closed:
            return
        pending = [t for t in self._wanted if t not in self._subscribed and t not in self._refused]
        if not pending:
            return
        types = dict(self.get_topic_names_and_types())
        found = {topic: self.get_publishers_info_by_topic(topic) for topic in pending
                 if topic in types}
        found = {topic: publishers for topic, publishers in found.items() if publishers}
        if self._wait_for and not self._waited(found):
            return
        for topic, publishers in found.items():
            self._subscribe(topic, publishers)

    def _waited(self, found: Dict[str, Any]) -> bool:
        """Tell whether every topic of ``wait_for_topics`` has a publisher (or the wait ended)."""
        missing = [topic for topic in self._wait_for if topic not in found]
        if missing:
            waited = (self._steady.now() - self._wait_started).nanoseconds * 1e-9
            if waited < WAIT_FOR_TOPICS_LIMIT:
                return False
            self.get_logger().warning('no publisher of {} after {:g} s: recording what there '
                                      'is'.format(', '.join(missing), WAIT_FOR_TOPICS_LIMIT))
        self._wait_for = []  # waited once: from now on each topic as it comes
        return True

    def _subscribe(self, topic: str, publishers: Sequence[Any]) -> None:
        type_name = publishers[0].topic_type
        others = sorted({p.topic_type for p in publishers} - {type_name})
        if others:
            self.get_logger().warning('{} is published with several types; recording {} '
                                      '(not {})'.format(topic, type_name, ', '.join(others)))
        offered = [p.qos_profile for p in publishers if p.topic_type == type_name]
        try:
            message_class = import_message_class(type_name)
            self._bag.add_topic(topic, type_name, [qos_profile_to_dict(q) for q in offered])
        except (ImportError, ValueError, BagError) as exc:
            self._refused[topic] = str(exc)
            self.get_logger().error('not recording {} ({}): {}'.format(topic, type_name, exc))
            return
        if topic == CLOCK_TOPIC:
            self._clock_class = message_class
        self._subscribed[topic] = self._tap.create_subscription(
            message_class, topic, _ignore, request_qos(offered), raw=True)
        self.get_logger().info('recording {} ({})'.format(topic, type_name))

    def _take_queued(self) -> List[Tuple[int, str, bytes, Dict[str, Any]]]:
        """Take every queued message: [(receive time [ns], topic, CDR bytes, info)]."""
        taken = []
        # /clock last: every clock value received before a message taken here is then known.
        topics = sorted(self._subscribed, key=lambda name: name == CLOCK_TOPIC)
        for topic in topics:
            subscription = self._subscribed[topic]
            while True:
                message = subscription.handle.take_message(subscription.msg_type, True)
                if message is None:
                    break
                data, info = message
                taken.append((info.get('received_timestamp') or time.time_ns(), topic, data,
                              info))
        taken.sort(key=lambda item: item[0])
        return taken

    def _take_all(self) -> None:
        """Write everything queued, in receive order, with its receive and source times."""
        if self._bag.closed:
            return
        taken = self._take_queued()
        if self._use_sim_time and self._clock_class is not None:
            for received, topic, data, _ in taken:
                if topic == CLOCK_TOPIC:
                    clock = deserialize_message(data, self._clock_class).clock
                    self._timeline.add(received, clock.sec * 10 ** 9 + clock.nanosec)
        for received, topic, data, info in taken:
            log_time = received
            if self._use_sim_time:
                simulated = self._timeline.at(received)
                log_time = self.get_clock().now().nanoseconds if simulated is None \
                    else simulated
            publish_time = info.get('source_timestamp') or log_time
            sequence = info.get('publication_sequence_number') or 0
            self._bag.write(topic, data, log_time, publish_time, sequence)

    def close(self) -> None:
        """Close the bag (idempotent): summary, indexes and ``metadata.yaml``."""
        bag = getattr(self, '_bag', None)
        if bag is None or bag.closed:
            return
        try:
            self._take_all()
        except Exception as exc:  # whatever the middleware says now, the bag must close
            print('[{}] could not take the last queued messages: {}'.format(NODE_NAME, exc),
                  file=sys.stderr)
        bag.close()
        missing = [t for t in self._wanted if t not in self._subscribed]
        message = 'closed {}: {} messages on {} topics'.format(
            bag.path, bag.message_count, len(self._subscribed))
        if missing:
            message += '; never seen: ' + ', '.join(missing)
        if self.context.ok():
            self.get_logger().info(message)
        else:  # after a signal the rosout publisher is gone; say it on the console only
            print('[{}] {}'.format(NODE_NAME, message), file=sys.stderr)

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node and its subscription holder."""
        self.close()
        tap = getattr(self, '_tap', None)
        if tap is not None:
            tap.destroy_node()
        super().destroy_node()


#: The node class, for running several nodes in one process.
NODE_CLASS = Recorder


def main(args: Optional[List[str]] = None) -> None:
    """
    Run the recorder until SIGINT/SIGTERM; exit non-zero on a refused start.

    :param args: command line, ``sys.argv`` when None
    """
    sys.exit(run_node(Recorder, args, name=NODE_NAME, summary=SUMMARY, specs=SPECS))


if __name__ == '__main__':
    main()
