"""
Shared plumbing of the package's nodes: declared parameters and the Jazzy ``main()``.

Every node lists its parameters as :class:`ParamSpec` values; :func:`declare_parameters`
declares them with a full ``ParameterDescriptor`` (description, range, read-only), checks
the start-up values and installs the on-set callback that refuses a bad change with a
reason. :func:`run_node` is the one ``main()`` of every executable: it turns a bad value
or a bad parameter file into one clear error line and a non-zero exit, never a traceback.
"""

import ctypes
import faulthandler
import math
import signal
import socket
import sys
import threading
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Union

from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult)
import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from wmr_backstepping.config.parameters import (
    check_names, ConfigError, own_parameter_names, ParamSpec, refuse_renamed,
    ros_argument_sources, widen)
from wmr_backstepping.config.specs import RENAMED
from wmr_backstepping.messages.fields import nanoseconds_to_seconds
import yaml

#: Exit status of a node refused at start-up (bad parameter or parameter file).
EXIT_CONFIG_ERROR = 2

__all__ = ['ConfigError', 'ParamSpec', 'Params', 'declare_parameters', 'run_node']

_ROS_TYPES = {
    'bool': ParameterType.PARAMETER_BOOL,
    'integer': ParameterType.PARAMETER_INTEGER,
    'double': ParameterType.PARAMETER_DOUBLE,
    'string': ParameterType.PARAMETER_STRING,
    'string_array': ParameterType.PARAMETER_STRING_ARRAY,
    'integer_array': ParameterType.PARAMETER_INTEGER_ARRAY,
    'double_array': ParameterType.PARAMETER_DOUBLE_ARRAY,
}


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """
    Build the ``ParameterDescriptor`` advertised for a parameter.

    :param spec: the parameter
    :returns: its descriptor, with range and read-only flag
    """
    ros_type = _ROS_TYPES[spec.ros_type]
    constraints = 'one of: ' + ', '.join(spec.choices) if spec.choices else ''
    result = ParameterDescriptor(
        name=spec.name, type=ros_type, description=spec.description,
        additional_constraints=constraints, read_only=spec.read_only)
    # Ranges are advertised for tools (ros2 param describe). rclpy checks them before the
    # on-set callback, so an out-of-range `param set` is refused with rclpy's reason
    # (parameter, Min, Max, value); start-up values and every other check are ours.
    low = -sys.float_info.max if spec.min_value is None else spec.min_value
    high = sys.float_info.max if spec.max_value is None else spec.max_value
    if spec.min_value is None and spec.max_value is None:
        return result
    if ros_type == ParameterType.PARAMETER_DOUBLE:
        result.floating_point_range = [
            FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    elif ros_type == ParameterType.PARAMETER_INTEGER:
        result.integer_range = [IntegerRange(
            from_value=int(max(low, -2 ** 62)), to_value=int(min(high, 2 ** 62)), step=0)]
    return result


def _to_python(value: Any) -> Any:
    """Turn array parameter values (array.array, numpy) into plain lists."""
    if isinstance(value, (str, bytes, bool, int, float)) or value is None:
        return value
    return list(value)


class Params:
    """
    The current values of a node's declared parameters, kept up to date.

    :param values: parameter name -> value
    """

    def __init__(self, values: Dict[str, Any]) -> None:
        self._values = dict(values)

    def __getitem__(self, name: str) -> Any:
        """Return the current value of a parameter."""
        return self._values[name]

    def as_dict(self) -> Dict[str, Any]:
        """Return a copy of all current values."""
        return dict(self._values)

    def update(self, values: Dict[str, Any]) -> None:
        """
        Record accepted changes.

        :param values: parameter name -> new value
        """
        self._values.update(values)


def declare_parameters(
        node: Node, specs: Iterable[ParamSpec],
        cross_check: Optional[Callable[[Dict[str, Any]], Optional[str]]] = None,
        on_change: Optional[Callable[[Dict[str, Any]], None]] = None) -> Params:
    """
    Declare, validate and watch a node's parameters.

    :param node: the node
    :param specs: the parameters
    :param cross_check: check of a whole set of values (e.g. a gain/rate pair), returning a
        reason when the combination is refused
    :param on_change: called with the changed values once a change is accepted
    :returns: the live parameter values
    :raises ConfigError: a start-up value is refused (message names the parameter)
    """
    specs = {spec.name: spec for spec in specs}
    # A file or command line still using an old name would silently configure nothing.
    refuse_renamed(set(_overrides(node)) - set(specs), RENAMED)
    # So would a typo in the node's own section or a -p for it (a /** section is shared).
    check_names(specs.values(), own_names(node), RENAMED)
    _widen_overrides(node, specs)
    values = {}
    for spec in specs.values():
        try:
            value = _declare(node, spec)
        except Exception as exc:  # wrong type or value in a parameter file
            raise ConfigError('parameter {!r}: {}'.format(spec.name, _one_line(exc))) from None
        reason = spec.validate(value)
        if reason is not None:
            raise ConfigError('parameter {!r} {}'.format(spec.name, reason))
        values[spec.name] = value
    if cross_check is not None:
        reason = cross_check(dict(values))
        if reason is not None:
            raise ConfigError(reason)
    params = Params(values)

    def pre_set(parameters: List[Parameter]) -> List[Parameter]:
        # `ros2 param set /node radius 2` means 2.0, as in a parameter file.
        return [_widened(parameter, specs.get(parameter.name)) for parameter in parameters]

    def on_set(parameters: List[Parameter]) -> SetParametersResult:
        proposed = params.as_dict()
        for parameter in parameters:
            spec = specs.get(parameter.name)
            if spec is None:
                continue
            value = _to_python(parameter.value)
            reason = spec.validate(value)
            if reason is not None:
                return SetParametersResult(
                    successful=False, reason='{} {}'.format(parameter.name, reason))
            proposed[parameter.name] = value
        if cross_check is not None:
            reason = cross_check(proposed)
            if reason is not None:
                return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def post_set(parameters: List[Parameter]) -> None:
        changed = {p.name: _to_python(p.value) for p in parameters if p.name in specs}
        params.update(changed)
        if on_change is not None and changed:
            on_change(changed)

    node.add_pre_set_parameters_callback(pre_set)
    node.add_on_set_parameters_callback(on_set)
    node.add_post_set_parameters_callback(post_set)
    return params


def _overrides(node: Node) -> List[str]:
    """Return the parameter names given to a node (parameter files, command line)."""
    # rclpy keeps them here until declared; it has no public accessor in Jazzy.
    return list(getattr(node, '_parameter_overrides', {}))


def own_names(node: Node, argv: Optional[Sequence[str]] = None) -> List[str]:
    """
    Return the parameter names the node's command line gives it as its own.

    Its own: those in parameter-file sections that name the node (not ``/**``) and in
    ``-p`` assignments. A file that cannot be read is rcl's to report, not counted here.

    :param node: the node (its fully qualified name picks the sections)
    :param argv: the process's command line, ``sys.argv`` when None
    :returns: the names
    """
    files, assignments = ros_argument_sources(sys.argv if argv is None else argv)
    documents = []
    for path in files:
        try:
            with open(path, encoding='utf-8') as stream:
                documents.append(yaml.safe_load(stream))
        except (OSError, yaml.YAMLError):
            continue
    return own_parameter_names(documents, assignments, node.get_fully_qualified_name())


def _widened(parameter: Parameter, spec: Optional[ParamSpec]) -> Parameter:
    """Return the parameter as a double (array) where the spec declares one."""
    if spec is None or spec.ros_type not in ('double', 'double_array') or \
            parameter.type_ not in (Parameter.Type.INTEGER, Parameter.Type.INTEGER_ARRAY):
        return parameter
    return Parameter(parameter.name, Parameter.Type[spec.ros_type.upper()],
                     widen(spec, _to_python(parameter.value)))


def _widen_overrides(node: Node, specs: Dict[str, ParamSpec]) -> None:
    """Turn integer start-up values of double parameters into doubles, as simulate does."""
    overrides = getattr(node, '_parameter_overrides', {})  # rclpy's, as in _overrides()
    for name, parameter in list(overrides.items()):
        overrides[name] = _widened(parameter, specs.get(name))


def _declare(node: Node, spec: ParamSpec) -> Any:
    """Declare one parameter and return its value as plain Python."""
    if spec.default == [] and spec.kind is not None:
        # An empty array says no type: declare it typed, then give it its empty default.
        ros_type = Parameter.Type[spec.kind.upper()]
        declared = node.declare_parameter(spec.name, ros_type, descriptor(spec))
        if declared.type_ == Parameter.Type.NOT_SET:
            node.set_parameters([Parameter(spec.name, ros_type, [])])
            return []
        return _to_python(declared.value)
    return _to_python(node.declare_parameter(spec.name, spec.default, descriptor(spec)).value)


def _one_line(exc: BaseException) -> str:
    """Return the first non-empty line of an exception's message."""
    for line in str(exc).splitlines():
        if line.strip():
            return line.strip()
    return type(exc).__name__


def print_help(name: str, summary: str, specs: Iterable[ParamSpec]) -> None:
    """
    Print an executable's usage and its parameters.

    :param name: executable name
    :param summary: one paragraph on what it does
    :param specs: its parameters
    """
    print('usage: {} [--ros-args -p name:=value ... --params-file FILE]'.format(name))
    print()
    print(summary)
    print()
    print('parameters:')
    for spec in specs:
        flags = ' (read-only)' if spec.read_only else ''
        print('  {} [default {!r}]{}: {}'.format(spec.name, spec.default, flags, spec.description))


#: The signals that stop a node: ``ros2 launch`` and a terminal send SIGINT, a supervisor
#: (``docker stop``, systemd) SIGTERM.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: Longest wait of the events executor between two checks of the stop request [s].
STOP_POLL = 0.1

#: A node still stopping this long after its stop signal prints every thread's stack on
#: stderr (faulthandler, which needs no GIL), so that a hang says where it is; under
#: ``ros2 launch`` that is before the SIGTERM of its 5 s escalation [s].
STOP_STACK_DUMP = 4.0


class StopRequest:
    """
    A request to stop spinning, completed once: a future that wakes the executor.

    Any thread may call :meth:`request`; the executor then finishes the callback it is
    running and returns, the context still valid. The single-threaded executor waits on
    the future; the events executor checks it at least every :data:`STOP_POLL`.
    """

    def __init__(self) -> None:
        self.future = Future()
        self.reason: Optional[str] = None
        self._lock = threading.Lock()

    @property
    def requested(self) -> bool:
        """Return True once a stop was requested."""
        return self.future.done()

    def request(self, reason: str) -> None:
        """
        Ask the spin loop to stop (idempotent).

        :param reason: why, e.g. ``'SIGINT'``
        """
        with self._lock:
            if self.future.done():
                return
            self.reason = reason
            self.future.set_result(reason)  # its done callbacks wake the executor


class _SignalWatch:
    """
    SIGINT and SIGTERM turned into a :class:`StopRequest`, never into an exception.

    rclpy's own handlers shut the context down from their own thread in the middle of
    whatever the node does (a callback then fails to publish, which the events executor
    reports as a FATAL callback exception) and let SIGINT raise KeyboardInterrupt
    wherever the main thread is, ``destroy_node`` included. Here the signals only wake a
    watcher thread (``signal.set_wakeup_fd``), which requests the stop; the Python-level
    handler does nothing. :meth:`ignore` then makes every further signal harmless while
    the node shuts down: a terminal's Ctrl-C under ``ros2 launch`` delivers SIGINT twice.
    """

    def __init__(self) -> None:
        self.stop = StopRequest()
        self._reader, self._writer = socket.socketpair()
        self._writer.setblocking(False)
        self._previous_fd = -1
        self._previous: Dict[int, Any] = {}
        self._thread = threading.Thread(target=self._watch, name='stop_signals', daemon=True)

    @classmethod
    def install(cls) -> Optional['_SignalWatch']:
        """
        Install the handlers (main thread, before ``rclpy.init``).

        :returns: the watch, or None outside the main thread (rclpy's handlers then apply)
        """
        if threading.current_thread() is not threading.main_thread():
            return None
        watch = cls()
        watch._previous_fd = signal.set_wakeup_fd(watch._writer.fileno(),
                                                  warn_on_full_buffer=False)
        for signum in STOP_SIGNALS:
            watch._previous[signum] = signal.signal(signum, _note_signal)
        watch._thread.start()
        return watch

    def _watch(self) -> None:
        while True:
            try:
                data = self._reader.recv(64)
            except OSError:
                return
            if not data:
                return
            for signum in data:
                if signum in STOP_SIGNALS:
                    if not self.stop.requested:
                        faulthandler.dump_traceback_later(STOP_STACK_DUMP, exit=False)
                    self.stop.request(signal.Signals(signum).name)

    def ignore(self) -> None:
        """Ignore SIGINT and SIGTERM from now on: a stop is under way."""
        for signum in STOP_SIGNALS:
            signal.signal(signum, signal.SIG_IGN)

    def close(self, restore: bool = False) -> None:
        """
        Stop watching.

        :param restore: also put the previous handlers back (a start that failed); else
            the signals stay ignored until the process, which is ending, exits (Python's
            exit would otherwise reset them to their default, and a late signal would kill
            a process that stopped cleanly)
        """
        if restore:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)
        signal.set_wakeup_fd(self._previous_fd)
        self._writer.close()
        self._thread.join(timeout=1.0)
        self._reader.close()


def _note_signal(signum: int, frame: Any) -> None:
    """Stand in for Python's handler, which would raise KeyboardInterrupt (see _SignalWatch)."""


def spin(node: Union[Node, Sequence[Node]], stop: Optional[StopRequest] = None) -> None:
    """
    Execute the node's callbacks until a stop is requested or the context shuts down.

    The node's read-only ``executor`` parameter, when declared, picks the executor; the
    nodes of one process (one context) share one executor and must name the same.

    :param node: the node, or the nodes of one context
    :param stop: the stop request to wait for; without one, rclpy's signal handling
        applies (its signal handlers shut the context down)
    :raises ExternalShutdownException: the context was shut down (SIGINT/SIGTERM)
    :raises ConfigError: ``executor`` is ``events`` and this rclpy has no EventsExecutor,
        or a node uses guard conditions, which it does not support; nodes of one process
        that name different executors
    """
    nodes = [node] if isinstance(node, Node) else list(node)
    try:
        _spin(nodes, stop)
    except RuntimeError:
        # rclpy's shutdown race (ros2/rclpy#398): a signal shuts the context down between
        # the executor's ok() check and its wait set, which then raises RCLError. A stop.
        if nodes[0].context.ok():
            raise


def _executor_kind(nodes: Sequence[Node]) -> str:
    """Return the executor the nodes' ``executor`` parameters name ('' when none does)."""
    kinds = {node.get_parameter('executor').value for node in nodes
             if node.has_parameter('executor')}
    if len(kinds) > 1:
        raise ConfigError("the nodes of one process share its executor, but their 'executor' "
                          'parameters name {}: set one for all'.format(
                              ' and '.join(sorted(kinds))))
    return kinds.pop() if kinds else ''


def _events_executor(nodes: Sequence[Node]) -> Any:
    """Return an EventsExecutor spinning the nodes (see :func:`spin`)."""
    try:  # experimental: not in every Jazzy rclpy, so imported only when asked for
        from rclpy.experimental import EventsExecutor
    except ImportError:
        raise ConfigError("parameter 'executor' is events, but this rclpy has no "
                          'rclpy.experimental.EventsExecutor: use single_threaded') from None
    for node in nodes:
        if list(node.guards):
            raise ConfigError("parameter 'executor' is events, but {} wakes its executor with "
                              "a guard condition, which rclpy's EventsExecutor does not "
                              'support: use single_threaded'.format(node.get_name()))
    executor = EventsExecutor(context=nodes[0].context)
    for node in nodes:
        executor.add_node(node)
    return executor


def _spin(nodes: Sequence[Node], stop: Optional[StopRequest]) -> None:
    """Run the executor the ``executor`` parameters name (see :func:`spin`)."""
    kind = _executor_kind(nodes)
    context = nodes[0].context
    if kind == 'events':
        executor = _events_executor(nodes)
    elif stop is None and len(nodes) == 1:
        rclpy.spin(nodes[0])
        return
    else:
        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
    if stop is None:
        stop = StopRequest()
    # A node that ends its run shuts its context down: that ends the wait too.
    context.on_shutdown(lambda: stop.request('context shut down'))
    try:
        while context.ok() and not stop.requested:
            if kind == 'events':
                # Its spin() runs no timers in this Jazzy build and its wake() does not end
                # a spin_once(); completing a future from the signal thread can deadlock
                # it (its done callback waits for a lock the spinning thread holds while
                # it waits for the GIL). So it returns at the latest every STOP_POLL.
                executor.spin_once(timeout_sec=STOP_POLL)
            else:
                # Blocks until work arrives; the stop's future wakes it (guard condition).
                executor.spin_until_future_complete(stop.future)
    finally:
        # Taken out first: the node's destroy_node waits until no executor uses it, and
        # under the events executor that wait once never ended (a CI run's stack dump).
        for node in nodes:
            executor.remove_node(node)
        executor.shutdown()


#: A node whose destruction has not returned this long after it began prints every thread's
#: stack on stderr (faulthandler) [s].
DESTROY_STACK_DUMP = 2.5
#: ... and this long after it began, the process ends at once with status 0 [s]. A
#: destruction begins within about a second of the stop's signal (LAST_SAMPLES_WAIT
#: included), so the process is gone before STOP_STACK_DUMP, and well before the 5 s after
#: which ``ros2 launch`` and ``wmr_launch`` escalate to SIGTERM and SIGKILL.
DESTROY_LIMIT = 3.0


class _SigEvent(ctypes.Structure):
    """glibc's ``struct sigevent``, for a SIGEV_THREAD timer."""

    _fields_ = [('value', ctypes.c_void_p), ('signo', ctypes.c_int), ('notify', ctypes.c_int),
                ('function', ctypes.c_void_p), ('attribute', ctypes.c_void_p),
                ('pad', ctypes.c_int * 8)]


class _TimeSpec(ctypes.Structure):
    _fields_ = [('sec', ctypes.c_long), ('nsec', ctypes.c_long)]


class _ITimerSpec(ctypes.Structure):
    _fields_ = [('interval', _TimeSpec), ('value', _TimeSpec)]


#: SIGEV_THREAD and CLOCK_MONOTONIC (Linux).
_SIGEV_THREAD = 2
_CLOCK_MONOTONIC = 1


class DestructionDeadline:
    """
    End the process if a node's destruction does not return in time.

    Destroying a process's last node deletes its DDS participant. Fast DDS 2.14 (the wheels')
    first waits for the participant's discovery callbacks in progress, on a deadline that
    overflows the clock it is converted to (eProsima/Fast-DDS#6513): its condition wait then
    returns at once with an invalid time, without releasing the mutex it holds, in a loop, so
    a discovery callback that was running (the other nodes of a graph announce their own
    end just then) can never take that mutex to finish, and the deletion never returns.
    Nothing in this process can end that wait: it holds the GIL, so no Python thread runs.
    A timer of the C library (a thread of its own, no GIL) calls ``_exit(0)`` after
    :data:`DESTROY_LIMIT`, faulthandler printing the stacks just before: the node's own work
    (a bag closed, the motors stopped) is done by then, only the participant's deletion is
    abandoned, and the other participants drop it at its lease's end as after a crash.
    Where the C library has no such timer the destruction runs without a deadline.
    """

    def __init__(self) -> None:
        self._timer: Optional[ctypes.c_void_p] = None
        faulthandler.dump_traceback_later(DESTROY_STACK_DUMP, exit=False)
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            event = _SigEvent(value=None, signo=0, notify=_SIGEV_THREAD,
                              function=ctypes.cast(libc._exit, ctypes.c_void_p).value)
            timer = ctypes.c_void_p()
            if libc.timer_create(_CLOCK_MONOTONIC, ctypes.byref(event), ctypes.byref(timer)):
                return
            whole = int(DESTROY_LIMIT)
            spec = _ITimerSpec(value=_TimeSpec(whole, int((DESTROY_LIMIT - whole) * 1e9)))
            if libc.timer_settime(timer, 0, ctypes.byref(spec), None):
                libc.timer_delete(timer)
                return
            self._libc, self._timer = libc, timer
        except (AttributeError, OSError, ValueError):
            pass  # no C library timer here

    def cancel(self) -> None:
        """Disarm the deadline: the destruction returned."""
        if self._timer is not None:
            self._libc.timer_delete(self._timer)
            self._timer = None


#: How long a stopping node waits for its readers to acknowledge what it sent [s]: a reliable
#: writer that goes away drops the samples its slower readers (a recorder) have not taken
#: in yet; a reader gone without a word costs the whole wait once. With DESTROY_LIMIT it
#: stays under the 4 s after which a stop is reported as stuck (and the launchers' SIGTERM
#: at 5 s).
LAST_SAMPLES_WAIT = 0.4


def deliver_last_samples(nodes: Sequence[Node], timeout: float) -> bool:
    """
    Wait until every reader of the nodes' publishers acknowledged what they sent.

    :param nodes: the nodes about to be destroyed, of one context (still valid: after a
        shutdown of the context the middleware cannot be asked, and nothing is waited for)
    :param timeout: for all publishers together [s]
    :returns: whether every reader acknowledged in time
    """
    if not nodes or not nodes[0].context.ok():
        return False
    clock = Clock(clock_type=ClockType.STEADY_TIME)
    end = clock.now() + Duration(seconds=timeout)
    for publisher in [publisher for node in nodes for publisher in node.publishers]:
        left = end - clock.now()
        try:
            if left.nanoseconds <= 0 or not publisher.wait_for_all_acked(left):
                return False
        except Exception:  # a publisher the middleware no longer knows: nothing to deliver
            continue
    return True


def run_node(node_factory: Callable[[], Node], args: Optional[List[str]] = None,
             name: str = 'node', summary: str = '',
             specs: Sequence[ParamSpec] = ()) -> int:
    """
    Run one node the Jazzy way and return the exit status (see :func:`run_nodes`).

    :param node_factory: builds the node (after ``rclpy.init``)
    :param args: command line, ``sys.argv`` when None
    :param name: executable name for messages
    :param summary: what the executable does, for ``--help``
    :param specs: its parameters, for ``--help``
    :returns: process exit status
    """
    return run_nodes([node_factory], args, name, summary, specs)


def run_nodes(node_factories: Sequence[Callable[[], Node]], args: Optional[List[str]] = None,
              name: str = 'node', summary: str = '',
              specs: Sequence[ParamSpec] = ()) -> int:
    """
    Run nodes in one process, one context (one DDS participant), the Jazzy way.

    ``--help`` prints the parameters; a refused parameter or parameter file prints one
    error line and returns :data:`EXIT_CONFIG_ERROR`. SIGINT and SIGTERM stop the node
    cleanly (status 0, no traceback), under either executor: the running callback
    finishes, the executor returns, further signals are ignored, then the node is
    destroyed (the recorder closes its bag there) and the context shut down. It is a
    process's ``main()``: SIGINT and SIGTERM stay ignored once it returns. Several nodes
    share one executor; they are destroyed in their order, after every one has delivered
    its last samples (a recorder listed last takes in what the others sent last).

    :param node_factories: build the nodes, in this order (after ``rclpy.init``)
    :param args: command line, ``sys.argv`` when None
    :param name: executable name for messages
    :param summary: what the executable does, for ``--help``
    :param specs: its parameters, for ``--help``
    :returns: process exit status
    """
    argv = list(sys.argv if args is None else args)
    watch = None
    try:
        user_args = rclpy.utilities.remove_ros_args(argv)[1:]
        if '-h' in user_args or '--help' in user_args:
            print_help(name, summary, specs)
            return 0
        # Before rclpy.init, so that a signal during the start-up is a stop as well.
        watch = _SignalWatch.install()
        rclpy.init(args=argv, signal_handler_options=None if watch is None
                   else SignalHandlerOptions.NO)
    except Exception as exc:  # bad --ros-args or an unreadable parameter file
        if watch is not None:
            watch.close(restore=True)
        print('[{}] error: cannot start: {}'.format(name, _one_line(exc)), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    nodes: List[Node] = []
    status = 0
    try:
        for factory in node_factories:
            nodes.append(factory())
        spin(nodes, None if watch is None else watch.stop)
    except ConfigError as exc:
        print('[{}] error: {}'.format(name, exc), file=sys.stderr)
        status = EXIT_CONFIG_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if watch is not None:
            watch.ignore()
        if nodes:
            # A node that ended its own run in failure (sim_plant's diverged model) says so.
            for node in nodes:
                status = status or getattr(node, 'exit_status', 0)
            deliver_last_samples(nodes, LAST_SAMPLES_WAIT)
            deadline = DestructionDeadline()
            for node in nodes:
                node.destroy_node()
            deadline.cancel()
        rclpy.try_shutdown()
        if watch is not None:
            watch.close()
            faulthandler.cancel_dump_traceback_later()  # stopped in time
    return status


def link_qos(values: Dict[str, Any], topic: str) -> QoSProfile:
    """
    Return the QoS of a topic that may cross the robot's link, from its parameters.

    :param values: the node's parameter values (``<topic>_reliability``, ``<topic>_depth``)
    :param topic: 'odom' or 'cmd_vel'
    :returns: keep-last of that depth, reliable or best-effort, volatile
    """
    reliability = ReliabilityPolicy.RELIABLE if values[topic + '_reliability'] == 'reliable' \
        else ReliabilityPolicy.BEST_EFFORT
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=values[topic + '_depth'],
                      reliability=reliability)


#: ``loop_supervision`` (the bridge's stops and returns, runtime/supervision.py): the last
#: line kept for a PC that comes later, every line delivered.
SUPERVISION_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)


class SteadyClock:
    """
    rclpy's steady clock read as the core's :class:`~wmr_backstepping.core.clock.Clock`.

    What a node hands the ROS-free pieces that time out or measure a rate on the host's
    clock (the serial link): the node's own clock would follow ``/clock`` under sim time.
    """

    def __init__(self) -> None:
        self.ros_clock = Clock(clock_type=ClockType.STEADY_TIME)

    def now(self) -> float:
        """Return the steady time [s]."""
        return nanoseconds_to_seconds(self.ros_clock.now().nanoseconds)


def node_seconds(node: Node) -> float:
    """
    Return the node clock's time as stamps read it.

    :param node: the node
    :returns: time [s] (sim time under ``use_sim_time``)
    """
    return nanoseconds_to_seconds(node.get_clock().now().nanoseconds)


def builds(*builders: Callable[[Dict[str, Any]], Any]
           ) -> Callable[[Dict[str, Any]], Optional[str]]:
    """
    Make a ``cross_check`` that tries to build the core objects from a parameter set.

    :param builders: functions of the values that raise ValueError on a bad combination
    :returns: a check returning the first builder's message, or None when all succeed
    """
    def check(values: Dict[str, Any]) -> Optional[str]:
        try:
            for build in builders:
                build(values)
        except ValueError as exc:
            return str(exc)
        return None

    return check


class InputWatchdog:
    """
    Safety-stop bookkeeping of a controller: input ages and the stop/resume log.

    An input's age is the node clock (wall time on a robot, sim time in lock-step, where a
    paused plant is not a fault) minus the stamp of its newest message: the hot path reads
    no clock. :meth:`check`, run by the controller's watchdog timer, sets
    :attr:`stale_reason`, which a fresh input clears. The running <-> stopped transitions
    are logged once each; repeated stops while stopped are throttled.

    :param node: the controller node
    :param inputs: names of the watched inputs
    :param stop_text: log prefix of a stop, e.g. 'sending zero'
    :param resume_text: log line of a resume
    :param stopped: initial state
    :param timeout: largest age of an input [s]
    """

    def __init__(self, node: Node, inputs: Sequence[str], stop_text: str, resume_text: str,
                 stopped: bool, timeout: float) -> None:
        self._node = node
        self._last: Dict[str, Optional[float]] = dict.fromkeys(inputs)
        self._stop_text = stop_text
        self._resume_text = resume_text
        self.stopped = stopped
        self.timeout = timeout
        self.stale_reason: Optional[str] = None
        self._checked = -math.inf  # the node clock at the last check [s]

    def seen(self, name: str, stamp: float) -> None:
        """
        Record a message of an input.

        :param name: the input
        :param stamp: its stamp [s]
        """
        last = self._last[name]
        self._last[name] = stamp if last is None else max(last, stamp)  # a late one is older
        if self.stale_reason is not None:
            # Judged at the last check's clock or later: a message stamped before the stop,
            # delivered late, must not make another input look fresh again.
            self.stale_reason = self._stale(max(self._checked, stamp))

    def check(self, now: float) -> Optional[str]:
        """
        Name the first input that arrived once and is now older than the timeout.

        :param now: the node clock [s]
        :returns: the reason to stop (also kept in :attr:`stale_reason`), or None
        """
        self._checked = now
        self.stale_reason = self._stale(now)
        return self.stale_reason

    def _stale(self, now: float) -> Optional[str]:
        for name, last in self._last.items():
            if last is not None and now - last > self.timeout:
                return '{} stale for more than {:.2f} s'.format(name, self.timeout)
        return None

    def stop(self, reason: str) -> None:
        """
        Log a stop.

        :param reason: why
        """
        logger = self._node.get_logger()
        if not self.stopped:
            logger.warning('{}: {}'.format(self._stop_text, reason))
            self.stopped = True
        else:
            logger.warning('stopped: {}'.format(reason), throttle_duration_sec=5.0)

    def account(self, stopped_for: str) -> None:
        """
        Log what one published answer means: a stop with its reason, or running.

        :param stopped_for: the reason the answer is a stop, empty when it controls
        """
        if stopped_for:
            self.stop(stopped_for)
        else:
            self.resume()

    def resume(self) -> None:
        """Log the return of the inputs, once."""
        if self.stopped:
            self._node.get_logger().info(self._resume_text)
            self.stopped = False
