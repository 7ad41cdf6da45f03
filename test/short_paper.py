"""
The paper circle, pushed earlier and run shorter: what the graph tests and the sweep share.

ROS-free (the core tier imports it): the parameter document and its pure-simulator run.
"""

import copy

from wmr_backstepping.config.scenario import load_scenario, read_parameter_file
from wmr_backstepping.runtime.simulator import simulate

#: The graph runs of the paper circle push at PUSH_AT instead of the paper's 50 s (the
#: robot, started at (2, 3), is within 1 mm of the circle by 15 s; the analysis's 'before'
#: window starts after a 20 s start-up) and end SHORT_RUN [s] after the start, 7 s past the
#: push: the force estimate is within 1e-6 of the push 5 s after it. The runs are as long
#: as their assertions need; the pure simulator runs the paper's 100 s
#: (test_paper_scenario).
PUSH_AT = 25.0
SHORT_RUN = 32.0
PUSH_SETTING = 'sim_plant:disturbance_start:={}'.format(PUSH_AT)


def paper_document(dx: float = 0.0, dy: float = 0.0) -> dict:
    """
    Return paper_circle.yaml's parameters with the push at PUSH_AT, the robot moved by (dx, dy).

    :param dx: shift of the start and of the circle's centre along x [m]
    :param dy: the same along y [m]
    :returns: the parameter document (rcl's layout)
    """
    document = copy.deepcopy(read_parameter_file('paper_circle.yaml'))
    generator = document['/**/trajectory_generator']['ros__parameters']
    generator['center'] = [generator['center'][0] + dx, generator['center'][1] + dy]
    plant = document['/**/sim_plant']['ros__parameters']
    plant['initial_x'] += dx
    plant['initial_y'] += dy
    plant['disturbance_start'] = PUSH_AT
    return document


def short_paper_simulation(duration: float = SHORT_RUN, dx: float = 0.0, dy: float = 0.0):
    """Return the pure simulator's run of :func:`paper_document` for ``duration`` [s]."""
    scenario = load_scenario(paper_document(dx, dy))
    scenario.duration = duration
    return simulate(scenario)
