"""
Where the CPU of one lock-step step goes, per process: the graph's nodes against the floor.

``python benchmarks/cpu_per_step.py [--duration S] [--runs N]`` runs the four node
processes (``config/paper_circle.yaml`` of this source tree) and the bare chain
(``bare_chain.py``) alternately, each process wrapped so that it accounts its own thread
CPU time: in its subscription and timer callbacks, in ``Publisher.publish()`` and
``Clock.now()`` called from them, in the executor's ``spin_once()`` outside the callbacks
(waking, taking and converting messages, timers) and in its other threads (Fast DDS). It
prints microseconds per step for each process, from the first ``spin_once()`` to the exit
(start-up excluded), averaged over the runs. The accounting costs about 1 us per call;
it measures, it changes nothing in the nodes.
"""

import argparse
import atexit
import json
import os
from pathlib import Path
import resource
import runpy
import subprocess
import sys
import tempfile
import time
from typing import Dict, List

#: The source tree whose nodes and configuration are measured.
ROOT = Path(__file__).resolve().parent.parent

NODES = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller', 'sim_plant')

#: Columns of the report: key, heading.
COLUMNS = (('total', 'total'), ('other_threads', 'DDS thr'), ('executor', 'executor'),
           ('time_source', '/clock cb'), ('publish', 'publish'), ('clock_now', 'Clock.now'),
           ('ours', 'our cbs'))


def _wrap_and_run(output: str, argv: List[str]) -> None:
    """
    Run a node (``-m module ...`` or ``script ...``) with its CPU accounted.

    :param output: JSON file written at exit
    :param argv: what to run and its arguments
    """
    import rclpy.clock
    import rclpy.experimental
    import rclpy.node
    import rclpy.publisher

    clock = time.thread_time
    stats: Dict[str, List[float]] = {}
    stack: List[List[float]] = []  # [rclpy CPU inside] of the callbacks running
    start: Dict[str, float] = {}

    def add(name: str, seconds: float) -> None:
        entry = stats.setdefault(name, [0, 0.0])
        entry[0] += 1
        entry[1] += seconds

    def callback_of(name: str, callback):
        def accounted(*args):
            stack.append([0.0])
            begin = clock()
            try:
                return callback(*args)
            finally:
                spent = clock() - begin
                inner = stack.pop()[0]
                add('callback ' + name, spent)
                add('rclpy in callback ' + name, inner)
        return accounted

    def rclpy_call(function, name):
        def accounted(self, *args, **kwargs):
            begin = clock()
            try:
                return function(self, *args, **kwargs)
            finally:
                spent = clock() - begin
                add(name(self), spent)
                if stack:
                    stack[-1][0] += spent
        return accounted

    create_subscription = rclpy.node.Node.create_subscription
    create_timer = rclpy.node.Node.create_timer

    def subscription(self, msg_type, topic, callback, *args, **kwargs):
        return create_subscription(self, msg_type, topic, callback_of('sub ' + topic, callback),
                                   *args, **kwargs)

    def timer(self, period, callback, *args, **kwargs):
        name = 'timer {} {:g} s'.format(getattr(callback, '__name__', '?'), period)
        return create_timer(self, period, callback_of(name, callback), *args, **kwargs)

    rclpy.node.Node.create_subscription = subscription
    rclpy.node.Node.create_timer = timer
    rclpy.publisher.Publisher.publish = rclpy_call(rclpy.publisher.Publisher.publish,
                                                   lambda p: 'publish ' + p.topic_name)
    rclpy.clock.Clock.now = rclpy_call(rclpy.clock.Clock.now, lambda c: 'Clock.now')
    events_executor = rclpy.experimental.EventsExecutor

    class Accounted:
        """An EventsExecutor whose spin_once() is accounted."""

        def __init__(self, inner) -> None:
            self._inner = inner

        def spin_once(self, timeout_sec=None):
            """Spin once, accounted; the first call starts the run."""
            if not start:
                usage = resource.getrusage(resource.RUSAGE_SELF)
                start.update(main=clock(), process=usage.ru_utime + usage.ru_stime)
            begin = clock()
            try:
                return self._inner.spin_once(timeout_sec=timeout_sec)
            finally:
                add('spin_once', clock() - begin)

        def __getattr__(self, name):
            return getattr(self._inner, name)

    rclpy.experimental.EventsExecutor = lambda *, context=None: Accounted(
        events_executor(context=context))

    def dump() -> None:
        usage = resource.getrusage(resource.RUSAGE_SELF)
        with open(output, 'w', encoding='utf-8') as stream:
            json.dump({'stats': stats, 'main': clock() - start.get('main', 0.0),
                       'process': usage.ru_utime + usage.ru_stime - start.get('process', 0.0)},
                      stream)

    atexit.register(dump)
    if argv[0] == '-m':
        sys.argv = [argv[1]] + argv[2:]
        runpy.run_module(argv[1], run_name='__main__', alter_sys=True)
    else:
        sys.argv = list(argv)
        runpy.run_path(argv[0], run_name='__main__')


def summarize(result: dict, steps: int) -> Dict[str, float]:
    """
    Reduce one process's accounting to the report's columns.

    :param result: what the wrapped process wrote
    :param steps: lock-step steps of the run
    :returns: column -> microseconds per step
    """
    stats = result['stats']

    def total(prefix: str, exact: bool = False) -> float:
        return sum(seconds for name, (_, seconds) in stats.items()
                   if (name == prefix if exact else name.startswith(prefix)))

    callbacks = total('callback ')
    time_source = total('callback sub /clock', exact=True)
    values = {'total': result['process'], 'other_threads': result['process'] - result['main'],
              'executor': total('spin_once', exact=True) - callbacks,
              'time_source': time_source, 'publish': total('publish '),
              'clock_now': total('Clock.now', exact=True),
              'ours': callbacks - total('rclpy in callback ') - time_source}
    return {key: value / steps * 1e6 for key, value in values.items()}


def run(kind: str, duration: float, domain: int) -> dict:
    """
    Run the graph or the bare chain once, every process accounted.

    :param kind: ``graph`` or ``floor``
    :param duration: simulated time [s]
    :param domain: ROS_DOMAIN_ID of the run
    :returns: the plant's statistics, with ``processes``: node -> column -> us per step
    :raises RuntimeError: the run produced no statistics
    """
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    from wmr_backstepping.tools.launcher import node_command, stop_all, write_overrides

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), PYTHONPATH=os.pathsep.join(
        [str(ROOT)] + [p for p in os.environ.get('PYTHONPATH', '').split(os.pathsep) if p]))
    processes: Dict[str, subprocess.Popen] = {}
    with tempfile.TemporaryDirectory(prefix='cpu_per_step_') as folder:
        stats_file = os.path.join(folder, 'stats.json')
        if kind == 'graph':
            overrides = write_overrides({'sim_plant': {
                'duration': float(duration), 'stats_file': stats_file,
                'wait_for_nodes': ['kinematic_controller', 'dynamic_controller']}}, folder)
            files = [str(ROOT / 'config' / 'paper_circle.yaml')] + overrides
            # The node's module and arguments (not the launcher's prefix, the interpreter and
            # its options): the wrapper runs them in its own interpreter.
            commands = {}
            for node in NODES:
                argv = node_command(node, files)
                commands[node] = argv[argv.index('-m'):]
        else:
            script = str(Path(__file__).resolve().parent / 'bare_chain.py')
            commands = {node: [script, '--role', node, '--duration', str(duration),
                               '--stats', stats_file] for node in NODES}
        try:
            for node in NODES:
                processes[node] = subprocess.Popen(
                    [sys.executable, os.path.abspath(__file__), '--wrap',
                     os.path.join(folder, node + '.json')] + commands[node],
                    env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                    start_new_session=True)
            processes['sim_plant'].wait(timeout=duration * 20 + 60)
        finally:
            stop_all(processes)
        if not os.path.exists(stats_file):
            raise RuntimeError('{} run produced no statistics'.format(kind))
        with open(stats_file, encoding='utf-8') as stream:
            stats = json.load(stream)
        stats['processes'] = {}
        for node in NODES:
            with open(os.path.join(folder, node + '.json'), encoding='utf-8') as stream:
                stats['processes'][node] = summarize(json.load(stream), stats['steps'])
        return stats


def main() -> None:
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__.strip().split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=30.0, help='simulated seconds')
    parser.add_argument('--runs', type=int, default=2, help='runs of each, alternating')
    parser.add_argument('--domain', type=int, default=202 + os.getpid() % 20,
                        help='ROS_DOMAIN_ID of the first run (the next ones count up)')
    if sys.argv[1:2] == ['--wrap']:  # one wrapped process: --wrap OUTPUT COMMAND...
        _wrap_and_run(sys.argv[2], sys.argv[3:])
        return
    options = parser.parse_args()
    results = {'graph': [], 'floor': []}
    domain = options.domain
    for index in range(options.runs):
        for kind in ('graph', 'floor') if index % 2 == 0 else ('floor', 'graph'):
            stats = run(kind, options.duration, domain)
            domain += 1
            results[kind].append(stats)
            print('{} run {}: {:.3f} ms wall per step (real-time factor {:.2f}), {} '
                  'timeouts'.format(kind, index + 1, stats['wall_s'] / stats['steps'] * 1e3,
                                    stats['real_time_factor'], stats['lock_step_timeouts']),
                  flush=True)
    print('CPU per step [us], mean of {} runs (total = all threads from the first spin_once; '
          'executor = spin_once outside the callbacks; our cbs = callbacks without the '
          'publish/Clock.now inside and without /clock):'.format(options.runs))
    for kind, runs in results.items():
        print('  {:<22}'.format(kind) + ''.join('{:>10}'.format(h) for _, h in COLUMNS))
        sums = dict.fromkeys([key for key, _ in COLUMNS], 0.0)
        for node in NODES:
            row = {key: sum(r['processes'][node][key] for r in runs) / len(runs)
                   for key, _ in COLUMNS}
            for key in sums:
                sums[key] += row[key]
            print('    {:<20}'.format(node)
                  + ''.join('{:10.1f}'.format(row[k]) for k, _ in COLUMNS))
        print('    {:<20}'.format('all four')
              + ''.join('{:10.1f}'.format(sums[k]) for k, _ in COLUMNS))


if __name__ == '__main__':
    main()
