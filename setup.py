"""Build script for the wmr_backstepping ament_python package."""

from glob import glob
import os

from setuptools import find_packages, setup

PACKAGE_NAME = 'wmr_backstepping'

# (console script name, module:function); each lands in lib/<package>/ for `ros2 run`. The
# nodes start in nodes/entry.py, which stops them quietly while they still import.
EXECUTABLES = [
    ('simulate', 'wmr_backstepping.tools.simulate:main'),
    ('wmr_launch', 'wmr_backstepping.tools.launcher:main'),
    ('trajectory_generator', 'wmr_backstepping.nodes.entry:trajectory_generator'),
    ('kinematic_controller', 'wmr_backstepping.nodes.entry:kinematic_controller'),
    ('dynamic_controller', 'wmr_backstepping.nodes.entry:dynamic_controller'),
    ('sim_plant', 'wmr_backstepping.nodes.entry:sim_plant'),
    ('recorder', 'wmr_backstepping.nodes.entry:recorder'),
    ('emulated_arduino', 'wmr_backstepping.tools.emulated_arduino:main'),
    ('analyze', 'wmr_backstepping.tools.analyze:main'),
    ('compare', 'wmr_backstepping.tools.compare:main'),
    ('demo', 'wmr_backstepping.tools.demo:main'),
    ('arduino_bridge', 'wmr_backstepping.nodes.entry:arduino_bridge'),
    ('bag_reindex', 'wmr_backstepping.tools.reindex:main'),
    ('excitation', 'wmr_backstepping.nodes.entry:excitation'),
    ('identify', 'wmr_backstepping.tools.identify:main'),
    ('tune', 'wmr_backstepping.tools.tune:main'),
    ('web_planner', 'wmr_backstepping.nodes.entry:web_planner'),
    ('node_group', 'wmr_backstepping.nodes.entry:node_group'),
]

setup(
    name=PACKAGE_NAME,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    # The web planner's page: served from the installed package, no CDN.
    package_data={PACKAGE_NAME: ['web/*']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE_NAME]),
        ('share/' + PACKAGE_NAME, ['package.xml']),
        (os.path.join('share', PACKAGE_NAME, 'launch'), glob('launch/*.launch.py')),
        (os.path.join('share', PACKAGE_NAME, 'config'), glob('config/*.yaml')),
        (os.path.join('share', PACKAGE_NAME, 'urdf'), glob('urdf/*.urdf')),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'pyserial', 'pyyaml', 'matplotlib',
                      'mcap', 'rosbags', 'aiohttp', 'jsonschema'],
    extras_require={
        # Standalone (no ROS install): real Jazzy rclpy and messages from PyPI.
        'standalone': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
        # The physics-engine plant (runtime/engine.py).
        'engine': ['mujoco'],
        # The batch simulator of sweeps and tuning (runtime/batch.py).
        'batch': ['numba'],
        # Sweeps and tuning on a Dask cluster (--scheduler).
        'distributed': ['dask[distributed]'],
    },
    zip_safe=True,
    maintainer='wmr_backstepping maintainers',
    maintainer_email='maintainers@wmr-backstepping.org',
    description='Backstepping controller with force estimator for differential-drive robots.',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': ['{} = {}'.format(name, target) for name, target in EXECUTABLES],
    },
)
