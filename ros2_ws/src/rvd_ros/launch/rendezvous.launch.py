"""The rendezvous run of rvd_ros with ros2 launch (needs a full ROS 2 Jazzy install).

    ros2 launch rvd_ros rendezvous.launch.py gains:=30 controller:=full mode:=lockstep
    ros2 launch rvd_ros rendezvous.launch.py params_file:=/path/to/scenario.yaml
    ros2 launch rvd_ros rendezvous.launch.py controller:=pd       # the example PD (rvd_example_pd)
    ros2 launch rvd_ros rendezvous.launch.py controller:=external # no controller: bring your own
    ros2 launch rvd_ros rendezvous.launch.py view:=true           # + live view: ws://127.0.0.1:8765

The run is the one :func:`rvd.system.description.from_arguments` describes — the same
description the repository's launcher (``scripts/demo.sh``) runs: ``params_file`` (default the
installed config/scenario.yaml, the paper's scenario) gives the scenario and the node sections;
the launch arguments win over it. One parameter file is generated for the run (every node's
section, the graph guard's roles) and every process gets it; the processes are exactly
``RunDescription.processes()``: the estimator, the controller (a variant of adaptive_controller,
``pd``, or none for ``external``) and the plant (with scene_publisher composed into it unless
``scene:=false``; ``view:=true`` adds live_view), with bag_recorder composed into the plant's
process (``recorder:=composed``, the default) or as a process of its own
(``recorder:=standalone``), unless ``record:=false``. The plant ends the run, which ends the
launch. With an estimator delay (``estimator.delay_s`` in the params file) pass the same value
as ``command_lag_s``.
"""

import os
import tempfile

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

ARGUMENTS = (  # name, default, description (choices are checked by rvd.system.description)
    ('params_file', None, 'ROS parameter file (scenario and node parameters)'),
    ('gains', '29', 'gain preset, eq. (29) or (30)'),
    (
        'controller',
        'full',
        'adaptive_controller variant (full, robust, nn, nominal, anywhere), '
        'pd (rvd_example_pd) or external (none started)',
    ),
    ('auto_activate', 'true', 'adaptive_controller: configure and activate at start-up'),
    ('pd_params_file', None, 'controller:=pd: parameter file of pd_controller'),
    (
        'command_lag_s',
        '0.0',
        'plant: wrench stamps accepted back to t_k - lag (= estimator.delay_s)',
    ),
    (
        'startup_timeout_s',
        '60.0',
        'plant: wall s to wait for the loop (at least 600 with controller:=external)',
    ),
    ('mode', 'lockstep', 'plant time discipline: lockstep or realtime'),
    ('record', 'true', 'record the run with bag_recorder (rosbag2 MCAP bag)'),
    (
        'recorder',
        'composed',
        "bag_recorder in the plant's process (composed) or in its own (standalone)",
    ),
    ('output_dir', 'runs', 'bag_recorder: directory of the bags'),
    ('bag_name', '', 'bag_recorder: bag name (empty: rvd_<time>)'),
    ('intrusion_policy', 'stop', 'a publisher outside the run on a loop topic: stop, flag or off'),
    ('scene', 'true', "scene_publisher (the 3D scene /rvd/scene) in the plant's process"),
    ('view', 'false', 'live_view: serve the run to Foxglove over its WebSocket protocol'),
    ('view_port', '8765', 'live_view: TCP port'),
    (
        'view_address',
        '127.0.0.1',
        'live_view: address to listen on; another one EXPOSES the view '
        '(unauthenticated) to the network',
    ),
    ('view_placement', 'standalone', "live_view in its own process (standalone) or the plant's"),
)


def _share(package, *parts):
    try:
        return os.path.join(get_package_share_directory(package), *parts)
    except Exception:  # noqa: BLE001 - the package is not installed
        return ''


def _processes(context):
    """The run's Node actions, from the launch arguments through rvd.system.description."""
    from rvd.system.description import from_arguments

    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in ARGUMENTS}
    desc = from_arguments(values)
    with tempfile.NamedTemporaryFile('w', prefix='rvd_run_', suffix='.yaml', delete=False) as f:
        f.write(desc.params_text())
    actions = []
    for spec in desc.processes():
        params = [values['pd_params_file']] if spec.own_params_file else [f.name]
        if spec.sim_time:
            params.append({'use_sim_time': True})
        node = Node(
            package=spec.package,
            executable=spec.executable,
            arguments=list(spec.args),
            namespace='/',
            output='screen',
            parameters=params,
        )
        actions.append(node)
        if spec.name == 'plant_sim':  # the plant ends the run
            actions.append(
                RegisterEventHandler(
                    OnProcessExit(target_action=node, on_exit=[EmitEvent(event=Shutdown())])
                )
            )
    return actions


def generate_launch_description():
    defaults = {
        'params_file': _share('rvd_ros', 'config', 'scenario.yaml'),
        'pd_params_file': _share('rvd_example_pd', 'config', 'pd.yaml'),
    }
    declared = [
        DeclareLaunchArgument(
            name,
            default_value=default if default is not None else defaults[name],
            description=text,
        )
        for name, default, text in ARGUMENTS
    ]
    return LaunchDescription(declared + [OpaqueFunction(function=_processes)])
