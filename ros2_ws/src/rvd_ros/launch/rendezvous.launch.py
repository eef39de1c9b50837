"""Plant, estimator and adaptive controller of rvd_ros (needs a full ROS 2 Jazzy install).

    ros2 launch rvd_ros rendezvous.launch.py gains:=30 controller:=full mode:=lockstep
    ros2 launch rvd_ros rendezvous.launch.py params_file:=/path/to/my_scenario.yaml
    ros2 launch rvd_ros rendezvous.launch.py controller:=pd          # the example PD (rvd_example_pd)
    ros2 launch rvd_ros rendezvous.launch.py controller:=external    # no controller: bring your own

``params_file`` defaults to the installed config/scenario.yaml (the paper's scenario);
``gains``, ``controller`` and ``mode`` override what it says. ``controller`` is a variant of
adaptive_controller (full, robust, nn, nominal), ``pd`` (rvd_example_pd's pd_controller with
``pd_params_file``) or ``external`` (no controller is started; the plant waits up to 600 s for
any node publishing /rvd/wrench_cmd). ``auto_activate:=false`` leaves adaptive_controller
unconfigured (lifecycle) until told. With an estimator delay (``estimator.delay_s`` in the
params file) pass the same value as ``command_lag_s`` (lockstep needs it). ``record`` (default
true) also runs bag_recorder into ``<output_dir>/<bag_name>/`` (default ``runs/rvd_<UTC time>/``
below the working directory) and makes the plant wait for it before step 0, so that the bag
holds the whole run; ``record:=false`` skips it. ``recorder:=composed`` (default) runs it in
the plant's process (``compose plant_sim bag_recorder``: Fast DDS hands it the plant's topics
without a transport, the cheaper placement for the loop), ``recorder:=standalone`` in a
process of its own (e.g. to record a hardware-in-the-loop run from another machine).
The plant exits at the end of the scenario, which ends the launch. Without launch
(this repository's venv): scripts/demo.sh does the same and prints the metrics.
"""
import os
import tempfile

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.conditions import IfCondition, UnlessCondition
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration, PythonExpression
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue


def _plant_and_recorder(context, params_file, scenario, startup):
    """``compose plant_sim bag_recorder``: both nodes in one process, the recorder's default placement.

    The Node gets no ``name`` and no parameter dicts (either would reach both nodes of the
    process). Their values go into a parameter file of their own, with a section per node,
    given after ``params_file``: rcl applies parameter files in order and a node's section
    beats ``/**``, so these win over what ``params_file`` says, as the dicts do for the other nodes.
    """
    arg = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    gains = scenario['scenario.controller.gains'].perform(context)          # a preset name: '29' or '30'
    variant = scenario['scenario.controller.variant'].perform(context)
    scenario_values = lambda: {'controller': {'gains': gains, 'variant': variant}}  # noqa: E731 (no YAML aliases)
    sections = {
        'plant_sim': {'ros__parameters': {
            'scenario': scenario_values(), 'mode': arg('mode'), 'command_lag_s': float(arg('command_lag_s')),
            'startup_timeout_s': float(startup.perform(context)), 'wait_for_subscribers': 1}},
        'bag_recorder': {'ros__parameters': {
            'scenario': scenario_values(), 'use_sim_time': True, 'output_dir': arg('output_dir'),
            'bag_name': arg('bag_name')}},
    }
    with tempfile.NamedTemporaryFile('w', prefix='rvd_compose_', suffix='.yaml', delete=False) as f:
        yaml.safe_dump(sections, f, sort_keys=False)
    node = Node(package='rvd_ros', executable='compose', namespace='/', output='screen',
                arguments=['plant_sim', 'bag_recorder'], parameters=[params_file.perform(context), f.name])
    return [node, RegisterEventHandler(OnProcessExit(target_action=node, on_exit=[EmitEvent(event=Shutdown())]))]


def generate_launch_description():
    default_params = os.path.join(get_package_share_directory('rvd_ros'), 'config', 'scenario.yaml')
    try:
        default_pd = os.path.join(get_package_share_directory('rvd_example_pd'), 'config', 'pd.yaml')
    except Exception:  # noqa: BLE001 - rvd_example_pd not installed: controller:=pd needs pd_params_file
        default_pd = ''
    params_file = LaunchConfiguration('params_file')
    choice = LaunchConfiguration('controller')
    ours = IfCondition(PythonExpression(["'", choice, "' in ('full', 'robust', 'nn', 'nominal')"]))
    scenario = {'scenario.controller.gains': LaunchConfiguration('gains'),
                'scenario.controller.variant': PythonExpression(
                    ["'", choice, "' if '", choice, "' in ('full', 'robust', 'nn', 'nominal') else 'full'"])}
    startup = PythonExpression(["600.0 if '", choice, "' == 'external' else ",
                                LaunchConfiguration('startup_timeout_s')])
    record = LaunchConfiguration('record')
    # recording: the plant waits for one more subscriber (the recorder) on /clock, target and truth
    recording = ParameterValue(PythonExpression(["1 if '", record, "' == 'true' else 0"]), value_type=int)
    recording_as = lambda placement: PythonExpression(  # noqa: E731 - record:=true and recorder:=placement
        ["'", record, "' == 'true' and '", LaunchConfiguration('recorder'), f"' == '{placement}'"])
    standalone, composed = recording_as('standalone'), recording_as('composed')
    # name and namespace given: launch_ros then writes the dicts under the node's own name, which
    # beats both '/**' and the node sections of params_file (rcl: node section > '/**', later > earlier)
    plant = Node(package='rvd_ros', executable='plant_sim', name='plant_sim', namespace='/', output='screen',
                 condition=UnlessCondition(composed),
                 parameters=[params_file, scenario, {'mode': LaunchConfiguration('mode'),
                                                     'command_lag_s': LaunchConfiguration('command_lag_s'),
                                                     'startup_timeout_s': startup,
                                                     'wait_for_subscribers': recording}])
    recorder = Node(package='rvd_ros', executable='bag_recorder', name='bag_recorder', namespace='/',
                    output='screen', condition=IfCondition(standalone),
                    parameters=[params_file, scenario, {'use_sim_time': True,
                                                        'output_dir': LaunchConfiguration('output_dir'),
                                                        'bag_name': LaunchConfiguration('bag_name')}])
    # plant_sim and bag_recorder in one process: see _plant_and_recorder
    plant_and_recorder = OpaqueFunction(function=_plant_and_recorder, condition=IfCondition(composed),
                                        args=[params_file, scenario, startup])
    estimator = Node(package='rvd_ros', executable='state_estimator', name='state_estimator', namespace='/',
                     output='screen', parameters=[params_file, scenario, {'use_sim_time': True}])
    controller = Node(package='rvd_ros', executable='adaptive_controller', name='adaptive_controller',
                      namespace='/', output='screen', condition=ours,
                      parameters=[params_file, scenario, {'use_sim_time': True,
                                                          'auto_activate': LaunchConfiguration('auto_activate')}])
    pd = Node(package='rvd_example_pd', executable='pd_controller', name='pd_controller', namespace='/',
              output='screen', condition=IfCondition(PythonExpression(["'", choice, "' == 'pd'"])),
              parameters=[LaunchConfiguration('pd_params_file'), {'use_sim_time': True}])
    return LaunchDescription([
        DeclareLaunchArgument('params_file', default_value=default_params,
                              description='ROS parameter file (scenario and node parameters)'),
        DeclareLaunchArgument('gains', default_value='29', choices=['29', '30'],
                              description='gain preset, eq. (29) or (30)'),
        DeclareLaunchArgument('controller', default_value='full',
                              choices=['full', 'robust', 'nn', 'nominal', 'pd', 'external'],
                              description='adaptive_controller variant, pd (rvd_example_pd) or external (none)'),
        DeclareLaunchArgument('auto_activate', default_value='true', choices=['true', 'false'],
                              description='adaptive_controller: configure and activate at start-up'),
        DeclareLaunchArgument('pd_params_file', default_value=default_pd,
                              description='controller:=pd: parameter file of pd_controller'),
        DeclareLaunchArgument('command_lag_s', default_value='0.0',
                              description='plant: wrench stamps accepted back to t_k - lag (= estimator.delay_s)'),
        DeclareLaunchArgument('startup_timeout_s', default_value='60.0',
                              description='plant: wall s to wait for the loop (600 with controller:=external)'),
        DeclareLaunchArgument('mode', default_value='lockstep', choices=['lockstep', 'realtime'],
                              description='plant time discipline'),
        DeclareLaunchArgument('record', default_value='true', choices=['true', 'false'],
                              description='record the run with bag_recorder (rosbag2 MCAP bag)'),
        DeclareLaunchArgument('recorder', default_value='composed', choices=['composed', 'standalone'],
                              description="bag_recorder in the plant's process (composed) or in its own"),
        DeclareLaunchArgument('output_dir', default_value='runs', description='bag_recorder: directory of the bags'),
        DeclareLaunchArgument('bag_name', default_value='', description='bag_recorder: bag name (empty: rvd_<time>)'),
        recorder, estimator, controller, pd, plant, plant_and_recorder,
        RegisterEventHandler(OnProcessExit(target_action=plant, on_exit=[EmitEvent(event=Shutdown())])),
    ])
