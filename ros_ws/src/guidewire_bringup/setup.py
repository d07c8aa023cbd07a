"""ament_python package guidewire_bringup; also installs with plain `pip install -e`."""
from setuptools import find_packages, setup

package_name = 'guidewire_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    include_package_data=True,
    # config/ holds data files only (scenario parameter YAML, the Foxglove layout): shipped with the package
    package_data={package_name: ['config/*.yaml', 'config/*.json']},
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.10',
    entry_points={
        'console_scripts': ['gwnav = guidewire_bringup.cli:main'],
        'gwnav.groups': [
            'bag = guidewire_bringup.bag_cli:register_bag',
            'topic = guidewire_bringup.topic_cli:register_topic',
            'viz = guidewire_bringup.viz_cli:register_viz',
            'reliability = guidewire_bringup.reliability_cli:register_reliability',
        ],
    },
)
