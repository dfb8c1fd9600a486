"""Launch the wavebias_ros node suite (for ROS 2 installs that have ros2 launch).

    ros2 launch wavebias_ros wavebias.launch.py params_file:=/path/to/config/asv_down.yaml
    ros2 launch wavebias_ros wavebias.launch.py params_file:=my_vehicle.yaml adcp_driver:=true

``composed:=true`` (the default) runs the three nodes in one process (``wavebias_suite``: the
messages between them handed over in-process, the least CPU on a small computer);
``composed:=false`` runs each in its own process, their messages through DDS.
``adcp_driver:=true`` also starts ``adcp_driver_node`` (a real ADCP; its ``adcp_driver_node:``
section of the parameters file says where it is: README, "Connecting a real instrument").

Without ros2 launch (the pip install), use ``wavebias run --params-file config/asv_down.yaml``.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition, UnlessCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('wavebias_ros'), 'config', 'asv_down.yaml')
    params = LaunchConfiguration('params_file')
    sim_time = LaunchConfiguration('use_sim_time')
    composed = LaunchConfiguration('composed')
    # one process: no name remapping here (it would rename all three nodes)
    suite = Node(package='wavebias_ros', executable='wavebias_suite', output='screen',
                 parameters=[params, {'use_sim_time': sim_time}], condition=IfCondition(composed))
    nodes = [
        Node(package='wavebias_ros', executable=name, name=name, output='screen',
             parameters=[params, {'use_sim_time': sim_time}], condition=UnlessCondition(composed))
        for name in ('ahrs_node', 'spectrum_node', 'correction_node')
    ]
    driver = Node(package='wavebias_ros', executable='adcp_driver_node', name='adcp_driver_node', output='screen',
                  parameters=[params, {'use_sim_time': sim_time}],
                  condition=IfCondition(LaunchConfiguration('adcp_driver')))
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS 2 parameters file for the nodes'),
        DeclareLaunchArgument('use_sim_time', default_value='false',
                              description='use /clock (true when replaying a bag)'),
        DeclareLaunchArgument('adcp_driver', default_value='false',
                              description='also start adcp_driver_node for a real ADCP'),
        DeclareLaunchArgument('composed', default_value='true',
                              description='the three nodes in one process (false: one process each)'),
        suite,
        *nodes,
        driver,
    ])
