"""ament_python package rvd_ros: plant_sim, state_estimator, adaptive_controller, bag_recorder,
bag_player, compose, scene_publisher, live_view, bench."""

import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'rvd_ros'
here = os.path.dirname(os.path.abspath(__file__))


def _files(pattern):
    return sorted(os.path.relpath(p, here) for p in glob(os.path.join(here, pattern)))


setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (
            os.path.join('share', package_name, 'config'),
            _files('config/*.yaml') + _files('config/*.xml'),
        ),
        (os.path.join('share', package_name, 'launch'), _files('launch/*.py')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rvd',
    maintainer_email='rvd@example.com',
    description='ROS 2 nodes of the rvd rendezvous and docking prototype',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'plant_sim = rvd_ros.plant_sim:main',
            'state_estimator = rvd_ros.state_estimator:main',
            'adaptive_controller = rvd_ros.adaptive_controller:main',
            'bag_recorder = rvd_ros.bag_recorder:main',
            'bag_player = rvd_ros.bag_player:main',
            'compose = rvd_ros.compose:main',
            'scene_publisher = rvd_ros.scene_publisher:main',
            'live_view = rvd_ros.live_view:main',
            'bench = rvd_ros.bench:main',
            'run_reset = rvd_ros.run_reset:main',
        ],
    },
)
