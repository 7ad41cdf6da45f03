"""The package the ROS way: package.xml validated, colcon build, installed layout."""

import ast
import os
from pathlib import Path
import shutil
import subprocess
import sys

from catkin_pkg.package import parse_package
import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = 'wmr_backstepping'


def executables():
    """Read the console scripts declared in setup.py."""
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'EXECUTABLES':
            return [name for name, _ in ast.literal_eval(node.value)]
    raise AssertionError('setup.py has no EXECUTABLES list')


def test_package_xml_is_valid():
    package = parse_package(str(ROOT / 'package.xml'))
    package.validate()
    assert package.package_format == 3
    assert package.name == PACKAGE
    assert package.get_build_type() == 'ament_python'
    exec_depends = {dep.name for dep in package.exec_depends}
    for name in ('rclpy', 'std_msgs', 'geometry_msgs', 'nav_msgs', 'sensor_msgs',
                 'trajectory_msgs', 'diagnostic_msgs', 'rosgraph_msgs', 'python3-numpy',
                 'python3-serial', 'python3-mcap'):
        assert name in exec_depends, name
    test_depends = {dep.name for dep in package.test_depends}
    assert {'ament_flake8', 'ament_pep257', 'python3-pytest'} <= test_depends
    assert (ROOT / 'resource' / PACKAGE).is_file()


@pytest.fixture(scope='module')
def colcon_install(tmp_path_factory):
    """Build the package with colcon into a scratch workspace."""
    colcon = shutil.which('colcon', path=str(Path(sys.executable).parent)) or \
        shutil.which('colcon')
    assert colcon, 'colcon is not installed (make test installs it)'
    workspace = tmp_path_factory.mktemp('ws')
    source = workspace / 'src' / PACKAGE
    ignore = shutil.ignore_patterns('.venv', 'build', 'install', 'log', 'results', '.git',
                                    '__pycache__', '*.egg-info', '.pytest_cache')
    shutil.copytree(ROOT, source, ignore=ignore)
    env = dict(os.environ)
    env['PATH'] = str(Path(sys.executable).parent) + os.pathsep + env.get('PATH', '')
    listing = subprocess.run([colcon, 'list'], cwd=workspace, env=env, capture_output=True,
                             text=True, timeout=120)
    assert '(ros.ament_python)' in listing.stdout, listing.stdout + listing.stderr
    build = subprocess.run([colcon, 'build', '--event-handlers', 'console_direct-'],
                           cwd=workspace, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stdout[-4000:] + build.stderr[-4000:]
    return workspace / 'install' / PACKAGE


def test_colcon_installs_every_executable_where_ros2_run_looks(colcon_install):
    lib = colcon_install / 'lib' / PACKAGE
    names = executables()
    assert len(names) >= 1
    site = next(colcon_install.glob('lib/python3*/site-packages'))
    env = dict(os.environ)
    env['PYTHONPATH'] = str(site)
    env['AMENT_PREFIX_PATH'] = os.pathsep.join([str(colcon_install), sys.prefix])
    for name in names:
        path = lib / name
        assert path.is_file() and os.access(path, os.X_OK), name
        result = subprocess.run([str(path), '--help'], env=env, capture_output=True, text=True,
                                timeout=60)
        assert result.returncode == 0, (name, result.stderr[-2000:])
        assert 'usage' in result.stdout.lower(), name


def test_colcon_installs_share_files(colcon_install):
    share = colcon_install / 'share' / PACKAGE
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'paper_circle.yaml').is_file()
    assert (share / 'config' / 'figure8.yaml').is_file()
    assert list((share / 'launch').glob('*.launch.py'))
    marker = colcon_install / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
    assert marker.is_file()


def test_config_found_from_the_colcon_install(colcon_install):
    site = next(colcon_install.glob('lib/python3*/site-packages'))
    env = dict(os.environ)
    env['PYTHONPATH'] = str(site)
    env['AMENT_PREFIX_PATH'] = str(colcon_install)
    code = 'from wmr_backstepping.config.resources import find_config; ' \
        'print(find_config("paper_circle.yaml"))'
    result = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                            text=True, cwd=str(colcon_install), timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == str(colcon_install / 'share' / PACKAGE / 'config' /
                                        'paper_circle.yaml')
