"""ament_python package fluoro_motion; also installs with plain `pip install -e`."""
from setuptools import find_packages, setup

package_name = 'fluoro_motion'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    include_package_data=True,
    package_data={package_name: ['models/*.pt', 'models/*.json', 'models/*.png', 'models/*.csv', 'models/*.md']},
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.10',
    entry_points={
        'gwnav.groups': ['motion = fluoro_motion.cli:register_motion'],
        'console_scripts': ['fluoro_motion_node = fluoro_motion.ros.fluoro_motion_node:main'],
    },
)
