"""
The Jazzy ``main()`` of every node: signals, the executors, a bounded destruction.

:func:`run_node` (and :func:`run_nodes` for several nodes in one process) is the one
``main()`` of every executable: it turns a bad value or a bad parameter file into one clear
error line and a non-zero exit, never a traceback, spins until SIGINT or SIGTERM (a second
one is ignored), delivers the last samples and bounds the destruction.
"""

import ctypes
import faulthandler
import signal
import socket
import sys
import threading
from typing import Any, Callable, Dict, List, Optional, Sequence, Union

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from wmr_backstepping.config.parameters import ConfigError, ParamSpec
from wmr_backstepping.nodes.parameters import EXIT_CONFIG_ERROR, one_line, print_help
from wmr_backstepping.nodes.qos import refuse_unknown_qos_overrides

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
        print('[{}] error: cannot start: {}'.format(name, one_line(exc)), file=sys.stderr)
        return EXIT_CONFIG_ERROR
    nodes: List[Node] = []
    status = 0
    try:
        for factory in node_factories:
            nodes.append(factory())
            refuse_unknown_qos_overrides(nodes[-1])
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
