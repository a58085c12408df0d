"""ament_python package tractor_hosm_ros (also pip-installable; see README)."""

from glob import glob

from setuptools import find_packages, setup

from tractor_hosm_ros.nodes.registry import NODES, PACKAGE  # the one list of nodes (stdlib only)

setup(
    name=PACKAGE,
    version='0.1.0',
    description='HOSM-estimator-based AFS/RTV control of a tractor with towed implement, '
    'as ROS 2 Jazzy nodes',
    license='Apache-2.0',
    python_requires='>=3.11',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (
            f'share/{PACKAGE}/config',
            sorted(glob('config/*.yaml'))
            + sorted(glob('config/*.csv'))
            + ['config/schema.json', 'config/scenario.schema.json'],
        ),
        (f'share/{PACKAGE}/config/scenarios', sorted(glob('config/scenarios/*.yaml'))),
        (f'share/{PACKAGE}/config/foxglove', sorted(glob('config/foxglove/*.json'))),
        (f'share/{PACKAGE}/launch', sorted(glob('launch/*.launch.xml'))),
    ],
    # ROS itself comes from apt (colcon build) or from the 'ros' extra (pip workflow); it is
    # never a hard requirement, so a colcon build next to apt's rclpy does not pull wheels.
    install_requires=[
        'setuptools',
        'numpy',
        'scipy',
        'pyyaml',
        'attrs>=22.2',
        'dask[distributed]',
        'tqdm',
        'numba',
    ],
    extras_require={
        'ros': ['ros-jazzy-rclpy[fastrtps]', 'ros-jazzy-common-interfaces'],
        # zstandard and lz4 decompress chunks in bag_check (mcap's own requirements too)
        'bag': ['rosbags>=0.10.9', 'mcap>=1.6', 'mcap-ros2-support', 'zstandard', 'lz4'],
        'plot': ['matplotlib'],
        # the live view: Foxglove's WebSocket server (--foxglove, foxglove_node) and the
        # headless client (bag/foxglove_client.py)
        'live': ['foxglove-sdk>=0.30', 'websockets>=13'],
        'test': [
            'pytest',
            'pytest-timeout',
            'mypy',
            'types-PyYAML',
            'colcon-common-extensions',
            'hypothesis',
            'jsonschema',
            'ruff',
            'websockets>=13',
            'coverage>=7.10',
            'pytest-xdist',
        ],
        # benchmarks/params_libraries.py compares the records with these libraries
        'bench': ['pydantic>=2', 'cattrs'],
    },
    zip_safe=True,
    entry_points={
        'console_scripts': [
            'tractor-hosm = tractor_hosm_ros.cli.main:main',
            *(f'{node} = {info.module}:main' for node, info in NODES.items()),
        ],
    },
)
