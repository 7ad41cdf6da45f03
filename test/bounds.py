"""
The bounds of the real-time tier, each checked through here with the value it judges.

A real-time test asserts ``within(name, value, bound)``: the value (a delay, an error, a
shortfall: what grows when the machine is slow) stays below the bound. With
``WMR_BOUNDS_RECORD=FILE`` in the environment every check, passed or not, appends one JSON
line ``{"name", "value", "bound", "kind"}`` to FILE: benchmarks/bench_realtime.py runs the
tier again and again, quiet and beside two CPU hogs, and prints each bound against the
distribution of its values (docs/performance.md).
A bound is never tighter than three times the p99 of its value beside the hogs; where a
requirement cannot meet that, the requirement and the measurement are stated there.
"""

import json
import math
import os
import threading

_LOCK = threading.Lock()


def _record(name: str, value: float, bound: float, kind: str) -> None:
    path = os.environ.get('WMR_BOUNDS_RECORD')
    if not path:
        return
    line = json.dumps({'name': name, 'value': float(value), 'bound': float(bound),
                       'kind': kind})
    with _LOCK, open(path, 'a', encoding='utf-8') as stream:
        stream.write(line + '\n')


def within(name: str, value: float, bound: float) -> bool:
    """
    Check a real-time quantity against its upper bound, and record both.

    :param name: the bound's name, as docs/performance.md lists it
    :param value: the measured value (a NaN fails)
    :param bound: the bound, in the same unit
    :returns: whether ``value < bound``
    """
    _record(name, value, bound, 'max')
    return math.isfinite(value) and value < bound
