"""ament_python package guidewire_sim; also installs with plain `pip install -e`."""
from setuptools import find_packages, setup

package_name = 'guidewire_sim'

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
        'console_scripts': ['guidewire_sim_node = guidewire_sim.ros.guidewire_sim_node:main',
                            'carm_sim_node = guidewire_sim.ros.carm_sim_node:main'],
        'gwnav.groups': [
            'anatomy = guidewire_sim.anatomy_cli:register_anatomy',
            'fluoro = guidewire_sim.fluoro_cli:register_fluoro',
            'sim = guidewire_sim.cli:register_sim',
        ],
    },
)
