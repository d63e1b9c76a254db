"""Packaging for t1d_exercise_ap: pip-installable and buildable with colcon (ament_python)."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = 't1d_exercise_ap'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench', 'tools']),
    package_data={
        'virtual_patient': ['data/*.csv', 'data/*.md', 'data/LICENSE*'],
        'ap_controller': ['data/*.csv'],
        't1d_ros': ['fastdds/*.xml'],
    },
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/scenarios', glob('scenarios/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='t1d_exercise_ap maintainers',
    maintainer_email='t1d-exercise-ap@example.org',
    description='ROS 2 in-silico test bench for artificial pancreas algorithms with exercise.',
    license='MIT',
    extras_require={'test': ['pytest'], 'gym': ['gymnasium>=1.0']},
    entry_points={
        'console_scripts': [
            'virtual_patient = virtual_patient.node:main',
            'hr_publisher = hr_publisher.node:main',
            'ap_controller = ap_controller.node:main',
            'recorder = t1d_ap.recorder:main',
            't1d-ap = t1d_ap.cli:main',
        ],
        # The patient_graph fixture (docs/testing.md); importing the plugin starts nothing.
        'pytest11': ['t1d_ap.testing = t1d_ap.testing'],
    },
)
