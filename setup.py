"""ament_python build of the ftc_ros package (colcon or a ROS 2 workspace)."""
from glob import glob

from setuptools import find_packages, setup

PACKAGE = 'ftc_ros'

NODES = [
    'plant_sim = ftc_ros.nodes.plant_sim:main',
    'failure_injector = ftc_ros.nodes.failure_injector:main',
    'adaptive_controller = ftc_ros.nodes.adaptive_controller:main',
    'reference_model = ftc_ros.nodes.reference_model:main',
    'bag_recorder = ftc_ros.nodes.bag_recorder:main',
    'bag_player = ftc_ros.nodes.bag_player:main',
    'graph_container = ftc_ros.nodes.container:main',
    'ftc-ros = ftc_ros.cli:main',
]

#: the shipped systems, registered the way an outside package registers one
SYSTEMS = [
    'kamali = ftc_ros.systems.kamali:SYSTEM',
    'cooperating_arms = ftc_ros.systems.cooperating_arms:SYSTEM',
]

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['tests', 'tests.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + PACKAGE]),
        ('share/' + PACKAGE, ['package.xml']),
        ('share/' + PACKAGE + '/config', glob('config/*.yaml')),
        ('share/' + PACKAGE + '/config/foxglove', glob('config/foxglove/*.json')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ftc_ros maintainers',
    maintainer_email='maintainers@ftc-ros.org',
    description='Adaptive actuator-failure compensation on ROS 2.',
    license='Apache-2.0',
    entry_points={'console_scripts': NODES, 'ftc_ros.systems': SYSTEMS},
)
