"""ament_python package fbg_shape; also installs with plain `pip install -e`."""
from setuptools import find_packages, setup

package_name = 'fbg_shape'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    include_package_data=True,
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.10',
    entry_points={
        'gwnav.groups': ['fbg = fbg_shape.cli:register_fbg'],
        'console_scripts': ['fbg_shape_node = fbg_shape.ros.fbg_shape_node:main'],
    },
)
