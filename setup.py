"""ament_python package definition (works with colcon and with plain pip)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'wavebias_ros'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test', 'test.*', 'bench']),
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
        ('share/' + package_name + '/launch', glob('launch/*')),
    ],
    # What the package imports, but the ROS wheels: those are deliberately not listed here
    # (under colcon they come from the distribution's packages, package.xml; under pip,
    # requirements.txt brings them). test/test_dependencies.py checks the list against the imports.
    install_requires=['setuptools', 'numpy>=1.26', 'scipy>=1.11', 'pyyaml>=6', 'zstandard>=0.21', 'lz4>=4',
                      'matplotlib>=3.8', 'foxglove-sdk>=0.30.3,<0.31', 'rich>=15.0', 'pyarrow>=15'],
    # pip install .[cluster]: wavebias process --dask / --scheduler (a dask.distributed cluster;
    # fsspec, which dask brings, reads bags from URLs). Not part of the onboard install.
    # pip install .[xarray]: wavebias_ros.dataset.correct_dataset (dolfyn-style Datasets)
    extras_require={'cluster': ['dask[distributed]>=2024.8', 'fsspec>=2024.6'], 'xarray': ['xarray>=2024.1']},
    zip_safe=True,
    maintainer='wavebias_ros developers',
    maintainer_email='wavebias@example.org',
    description='Wave-induced ADCP bias correction for small moving platforms (ROS 2 Jazzy)',
    license='BSD-3-Clause',
    tests_require=['pytest'],
    entry_points={
        'console_scripts': [
            'wavebias = wavebias_ros.cli:main',
            'ahrs_node = wavebias_ros.ros.nodes.entry_points:ahrs_main',
            'spectrum_node = wavebias_ros.ros.nodes.entry_points:spectrum_main',
            'correction_node = wavebias_ros.ros.nodes.entry_points:correction_main',
            'wavebias_suite = wavebias_ros.ros.nodes.entry_points:suite_main',
            'adcp_driver_node = wavebias_ros.ros.nodes.entry_points:adcp_driver_main',
        ],
    },
)
