"""ament_python package guidewire_common; also installs with plain `pip install -e`."""
from setuptools import find_packages, setup

package_name = 'guidewire_common'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.10',
)
