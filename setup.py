from glob import glob
import os

from setuptools import find_packages
from setuptools import setup

package_name = 'collision_detector'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        (os.path.join('share', package_name, 'config'),
         glob('config/*.yaml') + glob('config/*.urdf')),
    ],
    install_requires=['setuptools', 'rosbags', 'scipy', 'threadpoolctl'],
    zip_safe=True,
    maintainer='collision_detector maintainers',
    maintainer_email='maintainers@users.noreply.example.com',
    description='Model-based collision detection with a force/torque sensor under the robot '
                "base: the robot's own load subtracted, contacts detected and located.",
    license='Apache-2.0',
    extras_require={
        'test': [
            'pytest',
            'hypothesis',
        ],
    },
    entry_points={
        'console_scripts': [
            'collision_detector_node = collision_detector.ros.node:main',
            'simulated_cell = collision_detector.sim.cell_node:main',
            'demo = collision_detector.sim.demo:main',
            'identify = collision_detector.tools.identify:main',
            'excitation = collision_detector.tools.excitation:main',
            'tune_thresholds = collision_detector.tools.tune_thresholds:main',
            'replay = collision_detector.tools.replay:main',
        ],
    },
)
