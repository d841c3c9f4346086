"""ament_python build of anc_suite (also a plain pip-installable distribution)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'anc_suite'

EXECUTABLES = {
    'plant_simulator': 'anc_suite.nodes.plant:main',
    'system_identifier': 'anc_suite.nodes.identifier:main',
    'str_controller': 'anc_suite.nodes.str_controller:main',
    'pdc_controller': 'anc_suite.nodes.pdc_controller:main',
    'dither_generator': 'anc_suite.nodes.dither:main',
    'bag_recorder': 'anc_suite.nodes.recorder:main',
}

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(include=['anc_control*', 'anc_plants*', 'anc_msgs_py*', 'anc_suite*']),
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
        'console_scripts': [f'{name} = {target}' for name, target in EXECUTABLES.items()]
        + ['anc = anc_suite.cli:main'],
    },
)
