"""Plant, estimator and adaptive controller of rvd_ros (needs a full ROS 2 Jazzy install).

    ros2 launch rvd_ros rendezvous.launch.py gains:=30 controller:=full mode:=lockstep
    ros2 launch rvd_ros rendezvous.launch.py params_file:=/path/to/my_scenario.yaml

``params_file`` defaults to the installed config/scenario.yaml (the paper's scenario);
``gains``, ``controller`` and ``mode`` override what it says.
The plant exits at the end of the scenario, which ends the launch. Without launch
(this repository's venv): scripts/demo.sh does the same and prints the metrics.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('rvd_ros'), 'config', 'scenario.yaml')
    params_file = LaunchConfiguration('params_file')
    scenario = {'scenario.controller.gains': LaunchConfiguration('gains'),
                'scenario.controller.variant': LaunchConfiguration('controller')}
    # name and namespace given: launch_ros then writes the dicts under the node's own name, which
    # beats both '/**' and the node sections of params_file (rcl: node section > '/**', later > earlier)
    plant = Node(package='rvd_ros', executable='plant_sim', name='plant_sim', namespace='/', output='screen',
                 parameters=[params_file, scenario, {'mode': LaunchConfiguration('mode')}])
    estimator = Node(package='rvd_ros', executable='state_estimator', name='state_estimator', namespace='/',
                     output='screen', parameters=[params_file, scenario, {'use_sim_time': True}])
    controller = Node(package='rvd_ros', executable='adaptive_controller', name='adaptive_controller',
                      namespace='/', output='screen', parameters=[params_file, scenario, {'use_sim_time': True}])
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS parameter file (scenario and node parameters)'),
        DeclareLaunchArgument('gains', default_value='29', choices=['29', '30'],
                              description='gain preset, eq. (29) or (30)'),
        DeclareLaunchArgument('controller', default_value='full', choices=['full', 'robust', 'nn', 'nominal'],
                              description='controller variant'),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=['lockstep', 'realtime'],
                              description='plant time discipline'),
        estimator, controller, plant,
        RegisterEventHandler(OnProcessExit(target_action=plant, on_exit=[EmitEvent(event=Shutdown())])),
    ])
