"""The launch files' half of the rig description: :mod:`.description`'s node list as launch actions.

Each ``launch/softarm_<rig>.launch.py`` is ``launch_description("<rig>")``: it declares the rig's
launch arguments (names and defaults from :func:`.description.launch_arguments`, i.e. from
RigConfig), and an OpaqueFunction that, at launch time, reads them from the context, builds the
same RigConfig ``softarm-bringup`` builds (:func:`.description.config_from_launch`) and turns each
:class:`.description.NodeCommand` into a ``launch_ros`` Node (a ROS node: its package's YAML plus
the overrides) or an ExecuteProcess (the emulator), in the description's order.

``ros2 launch`` starts them all at once rather than waiting for each start-up line as
softarm-bringup does; the graph copes: the drivers reopen a port that is not there yet, and the
learner re-publishes an action until cpg_node confirms it.

Every process is required, as under softarm-bringup: when one exits (a refused parameter, a
crash), ``on_exit=Shutdown()`` ends the whole launch rather than leave the others running
without it (a learner without a simulator). The nodes themselves die with ``ros2 launch``
however it ends (softarm_ros.node.run_node follows its parent).

``launch``/``launch_ros`` are imported inside the functions: this module imports without them
(tests/test_bringup_description.py runs the launch files against stand-ins).
"""

from __future__ import annotations

from typing import Any

from .description import NAMESPACE, NodeCommand, ShareFile, config_from_launch, launch_arguments, node_commands


def launch_description(rig: str) -> Any:
    from launch import LaunchDescription
    from launch.actions import DeclareLaunchArgument, OpaqueFunction

    return LaunchDescription(
        [
            *(
                DeclareLaunchArgument(name, default_value=default, description=text)
                for name, default, text in launch_arguments(rig)
            ),
            OpaqueFunction(function=rig_actions, args=[rig]),
        ]
    )


def _share(f: ShareFile) -> Any:
    from launch.substitutions import PathJoinSubstitution
    from launch_ros.substitutions import FindPackageShare

    return PathJoinSubstitution([FindPackageShare(f.package), *f.path.split("/")])


def launch_action(command: NodeCommand) -> Any:
    """One described process as the launch action that starts it; its exit ends the launch."""
    from launch.actions import Shutdown

    spec = command.spec
    screen = {"output": "screen", "emulate_tty": True, "on_exit": Shutdown(reason=f"{command.name} exited")}
    if command.params_file is None:  # not a ROS node: its executable with its command line
        from launch.actions import ExecuteProcess
        from launch.substitutions import PathJoinSubstitution
        from launch_ros.substitutions import FindPackagePrefix

        exe = PathJoinSubstitution([FindPackagePrefix(spec.package), "lib", spec.package, spec.executable])
        args = [_share(a) if isinstance(a, ShareFile) else a for a in command.arguments]
        return ExecuteProcess(cmd=[exe, *args], name=command.name, **screen)
    from launch_ros.actions import Node

    return Node(
        package=spec.package,
        executable=spec.executable,
        namespace=NAMESPACE.strip("/"),
        parameters=[_share(command.params_file), dict(command.parameters)],
        **screen,
    )


def rig_actions(context: Any, rig: str) -> list[Any]:
    """OpaqueFunction body: the launch arguments → RigConfig → the rig's launch actions."""
    from launch.substitutions import LaunchConfiguration

    values = {name: LaunchConfiguration(name).perform(context) for name, _, _ in launch_arguments(rig)}
    return [launch_action(c) for c in node_commands(config_from_launch(rig, values))]
