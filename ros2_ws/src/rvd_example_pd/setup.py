"""ament_python package rvd_example_pd: the executable ``pd_controller``."""

import os
from glob import glob

from setuptools import find_packages, setup

package_name = 'rvd_example_pd'
here = os.path.dirname(os.path.abspath(__file__))

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (
            os.path.join('share', package_name, 'config'),
            sorted(os.path.relpath(p, here) for p in glob(os.path.join(here, 'config', '*.yaml'))),
        ),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='rvd',
    maintainer_email='rvd@example.com',
    description='Example PD rendezvous controller speaking only the rvd wire interface',
    license='Apache-2.0',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'pd_controller = rvd_example_pd.pd_controller_node:main',
        ],
    },
)
