"""ament_python package: the ROS-free core, the tracker driver, the simulators and the nodes."""

from glob import glob

from setuptools import find_packages, setup

package_name = 'motion_model'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    package_data={package_name: ['py.typed']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/launch', glob('launch/*.launch.py')),
        ('share/' + package_name + '/config', glob('config/*.yaml')),
        ('share/' + package_name + '/config/robots', glob('config/robots/*.yaml')),
        ('share/' + package_name + '/urdf', glob('urdf/*.urdf')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='motion_model developers',
    maintainer_email='motion-model@example.org',
    description='Learn human movements from demonstrations and reproduce them on a robot arm.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'motion-model = motion_model.cli:main',
            'polhemus_driver = motion_model.nodes.polhemus_driver:main',
            'polhemus_sim = motion_model.tracker.simulator:main',
            'phase_segmenter = motion_model.nodes.phase_segmenter:main',
            'trajectory_server = motion_model.nodes.trajectory_server:main',
            'arm_sim = motion_model.nodes.arm_sim:main',
            'juggling_world = motion_model.nodes.juggling_world:main',
            'reaching_world = motion_model.nodes.reaching_world:main',
            'juggling_sim = motion_model.demo.lockstep:main',
        ],
    },
)
