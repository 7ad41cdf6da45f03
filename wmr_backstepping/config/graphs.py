"""
The graphs the package starts, described once.

``wmr_launch`` (``tools/launcher.py``), every launch file (through ``launch_graph.py``) and
the demo read this table: which nodes a graph has, which of them ends the run, the file it
runs without one given, what it offers (several robots, the robot description) and how it
splits across the robot's computer and a PC. ROS-free.
"""

from dataclasses import dataclass
from typing import Dict, List, Sequence, Tuple

from wmr_backstepping.config.parameters import ConfigError

#: What runs on the robot's own computer when a graph is split across two hosts
#: (``--host robot``, ``host:=robot``): the node that talks to the hardware. Everything
#: else is the PC's.
ROBOT_HOST_NODES = ('arduino_bridge',)
#: Where a graph runs: all of it on one host, or its robot's or its PC's part.
HOSTS = ('all', 'robot', 'pc')


@dataclass(frozen=True)
class Graph:
    """
    One graph of the package's nodes.

    :param nodes: the package's executables, one node each, in start order; the last one's
        exit ends the run (the plant, the bridge, or the excitation once it has brought the
        robot to rest)
    :param default_file: the parameter file (``config/``) it runs when given none
    :param robots: it runs several robots under its one plant (``--robots``, ``robots:=``)
    :param robot_description: its launch file offers ``robot_state_publisher``
    :param engine_files: (engine, the file it runs given none) for each engine of
        ``sim_plant`` but the model (``--engine``, ``engine:=``)
    """

    nodes: Tuple[str, ...]
    default_file: str
    robots: bool = False
    robot_description: bool = False
    engine_files: Tuple[Tuple[str, str], ...] = ()

    def scenario_file(self, engine: str = '') -> str:
        """
        Return the parameter file (``config/``) it runs when given none.

        :param engine: sim_plant's engine; '' or ``model``: the graph's own file
        :returns: the file's name
        :raises ConfigError: the graph has no file for that engine
        """
        if engine in ('', 'model'):
            return self.default_file
        files = dict(self.engine_files)
        if engine not in files:
            raise ConfigError('engine {} runs the graphs {} (or give a parameter file of '
                              'your own)'.format(engine, ', '.join(sorted(
                                  name for name, graph in GRAPHS.items()
                                  if engine in dict(graph.engine_files)))))
        return files[engine]

    @property
    def ends_run(self) -> str:
        """Return the node whose exit ends the run."""
        return self.nodes[-1]

    @property
    def robot_nodes(self) -> Tuple[str, ...]:
        """Return the nodes each robot has in its namespace when several share the plant."""
        return self.nodes[:-1]

    def on_host(self, host: str) -> List[str]:
        """Return the nodes that ``host`` runs (:func:`host_nodes`)."""
        return host_nodes(self.nodes, host)


_TRACKING = ('trajectory_generator', 'kinematic_controller', 'dynamic_controller')

GRAPHS: Dict[str, Graph] = {
    'sim': Graph(_TRACKING + ('sim_plant',), 'paper_circle.yaml', robots=True,
                 robot_description=True, engine_files=(('mujoco', 'mujoco_circle.yaml'),)),
    'hardware': Graph(_TRACKING + ('arduino_bridge',), 'hardware.yaml'),
    'planner': Graph(_TRACKING + ('web_planner', 'sim_plant'), 'planner.yaml'),
    'excite': Graph(('sim_plant', 'excitation'), 'excite_sim.yaml',
                    engine_files=(('mujoco', 'excite_mujoco.yaml'),)),
    'excite-hardware': Graph(('arduino_bridge', 'excitation'), 'hardware.yaml'),
}


def host_nodes(names: Sequence[str], host: str) -> List[str]:
    """
    Return the nodes of a graph that one host runs.

    :param names: the graph's nodes
    :param host: 'all', 'robot' (the hardware's bridge) or 'pc' (the rest)
    :returns: those nodes, in the graph's order
    :raises ConfigError: the graph has nothing for that host (a simulated robot)
    """
    if host == 'all':
        return list(names)
    chosen = [name for name in names if (name in ROBOT_HOST_NODES) == (host == 'robot')]
    if not chosen or len(chosen) == len(names):
        raise ConfigError('--host {} splits only a graph with a robot bridge ({})'.format(
            host, ', '.join(name for name, graph in GRAPHS.items()
                            if any(node in ROBOT_HOST_NODES for node in graph.nodes))))
    return chosen
