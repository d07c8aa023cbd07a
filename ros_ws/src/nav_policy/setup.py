"""ament_python package nav_policy; also installs with plain `pip install -e`."""
from setuptools import find_packages, setup

package_name = 'nav_policy'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    include_package_data=True,
    package_data={package_name: ['models/*.zip', 'models/*.json', 'models/*.png', 'models/*.csv']},
    install_requires=['setuptools'],
    zip_safe=False,
    python_requires='>=3.10',
    entry_points={
        'gwnav.groups': ['policy = nav_policy.cli:register_policy'],
        'console_scripts': ['nav_policy_node = nav_policy.ros.nav_policy_node:main'],
    },
)
