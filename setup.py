"""ament_python build of anc_suite (also a plain pip-installable distribution)."""
import os
import runpy
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'anc_suite'

#: the console scripts: the node registry (anc_suite/registry.py, read by path: no numpy, no
#: rclpy needed to build) and the command line
_REGISTRY = runpy.run_path(os.path.join(os.path.dirname(os.path.abspath(__file__)), 'anc_suite',
                                        'registry.py'))
EXECUTABLES = {**_REGISTRY['EXECUTABLES'], _REGISTRY['CLI'][0]: _REGISTRY['CLI'][1]}

setup(
    name=PACKAGE,
    version='0.10.2',
    packages=find_packages(include=['anc_core*', 'anc_control*', 'anc_compose*', 'anc_plants*', 'anc_msgs_py*', 'anc_suite*', 'anc_bench*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', sorted(glob('config/*.yaml')) + sorted(glob('config/*.xml'))),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='anc_suite developers',
    maintainer_email='anc-suite@example.org',
    description='Adaptive feedback control (STR, PDC) for sound and vibration attenuation on ROS 2.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()],
    },
)
