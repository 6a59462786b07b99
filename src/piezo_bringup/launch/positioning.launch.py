"""Launch the positioning graph on a ROS 2 install (``ros2 launch piezo_bringup positioning.launch.py``).

The nodes and their parameters come from :func:`piezo_bringup.graph.positioning_graph`,
the same description the process launcher (``launcher``) uses where launch_ros is not
available. The managed nodes (amplifier, tube_sim) are configured as soon as they start
and activated once inactive, as nav2's lifecycle manager does. If any node exits, the
launch shuts down.

Arguments: ``namespace`` (default /piezo), ``params_file`` (default the shipped
config/params.yaml), ``drive_mode`` (voltage | charge | charge_dc_accurate),
``feedforward_mode`` (dc_gain | exact_inverse | optimal_inverse), ``record`` (true adds
the rosbag2 recorder node; ``ros2 bag record`` on the same topics works as well).

Example::

    ros2 launch piezo_bringup positioning.launch.py drive_mode:=charge_dc_accurate \\
        feedforward_mode:=optimal_inverse \\
        params_file:=$(ros2 pkg prefix piezo_bringup)/share/piezo_bringup/config/paper.yaml
"""

import os

import launch
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import LifecycleNode, Node
from launch_ros.event_handlers import OnStateTransition
from launch_ros.events.lifecycle import ChangeState
from lifecycle_msgs.msg import Transition
from piezo_bringup.graph import DEFAULT_NAMESPACE, positioning_graph


def _lifecycle_actions(node):
    """Configure at start, activate when inactive."""
    matcher = launch.events.matches_action(node)
    return [
        RegisterEventHandler(OnStateTransition(
            target_lifecycle_node=node, goal_state="inactive",
            entities=[EmitEvent(event=ChangeState(lifecycle_node_matcher=matcher,
                                                  transition_id=Transition.TRANSITION_ACTIVATE))])),
        node,
        EmitEvent(event=ChangeState(lifecycle_node_matcher=matcher, transition_id=Transition.TRANSITION_CONFIGURE)),
    ]


def _setup(context):
    namespace = LaunchConfiguration("namespace").perform(context)
    params_file = LaunchConfiguration("params_file").perform(context)
    drive_mode = LaunchConfiguration("drive_mode").perform(context)
    feedforward_mode = LaunchConfiguration("feedforward_mode").perform(context)
    record = LaunchConfiguration("record").perform(context).lower() in ("1", "true", "yes")
    specs = positioning_graph(drive_mode, feedforward_mode, with_recorder=record)
    actions = []
    for spec in specs:
        kwargs = dict(package=spec.package, executable=spec.executable, name=spec.name, namespace=namespace,
                      parameters=[params_file, spec.parameters], output="screen")
        if spec.lifecycle:
            actions += _lifecycle_actions(LifecycleNode(**kwargs))
        else:
            actions.append(Node(**kwargs))
    # One node down means the positioning chain is broken: stop everything.
    actions.append(RegisterEventHandler(OnProcessExit(on_exit=[Shutdown(reason="a positioning node exited")])))
    return actions


def generate_launch_description():
    share = get_package_share_directory("piezo_bringup")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value=DEFAULT_NAMESPACE, description="Namespace of the axis"),
        DeclareLaunchArgument("params_file", default_value=os.path.join(share, "config", "params.yaml"),
                              description="ROS 2 parameters file for every node"),
        DeclareLaunchArgument("drive_mode", default_value="voltage",
                              description="voltage | charge | charge_dc_accurate"),
        DeclareLaunchArgument("feedforward_mode", default_value="dc_gain",
                              description="dc_gain | exact_inverse | optimal_inverse"),
        DeclareLaunchArgument("record", default_value="false", description="Also start the rosbag2 recorder"),
        OpaqueFunction(function=_setup),
    ])
