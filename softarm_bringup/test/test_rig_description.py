"""softarm_bringup's pure parts: the rig description, -p value rendering, ros2 run lines and the
launch-argument round trip. Plain pytest, no ROS needed (``python -m pytest softarm_bringup/test``)."""

from __future__ import annotations

import shlex
from pathlib import Path

import pytest

from softarm_bringup import description as d
from softarm_bringup.description import RigConfig, ShareFile, node_commands, node_parameters, ros_value

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (True, "true"),
        (False, "false"),
        (10.0, "10.0"),
        (0.0003, "0.0003"),
        (3, "3"),
        ("kinematic", "kinematic"),
        ("/tmp/a b", "/tmp/a b"),
    ],
)
def test_ros_value(value: object, text: str) -> None:
    assert ros_value(value) == text


def test_every_rig_starts_its_back_end_first_and_the_learner_last() -> None:
    assert d.RIGS["sim"][0] == "sim_node"
    assert d.RIGS["emulated"][:3] == ("pcc_rig_emulator", "tracker_node", "motor_node")
    assert d.RIGS["real"][:2] == ("tracker_node", "motor_node")
    for rig, names in d.RIGS.items():
        assert names[-3:] == ("cpg_node", "estimator_node", "learner_node"), rig
        assert [c.name for c in node_commands(RigConfig(rig=rig))] == list(names)
    assert set(d.NODES) == set(d.RIGS["sim"])


def test_sim_time_only_on_the_sim_rig_with_a_time_scale() -> None:
    sim = node_parameters(RigConfig())
    assert sim["sim_node"] == {
        "modules": 1,
        "publish_clock": True,
        "fidelity": "kinematic",
        "seed": 0,
        "time_scale": 10.0,
    }
    assert all(sim[n]["use_sim_time"] is True for n in d.UPPER_GRAPH)
    wall = node_parameters(RigConfig(time_scale=0.0))
    # (time_scale: the YAML's)
    assert wall["sim_node"] == {"modules": 1, "publish_clock": False, "fidelity": "kinematic", "seed": 0}
    for rig in ("emulated", "real"):
        params = node_parameters(RigConfig(rig=rig, time_scale=10.0))
        assert "sim_node" not in params and all(params[n]["use_sim_time"] is False for n in d.UPPER_GRAPH)


def test_driver_ports_follow_the_rig() -> None:
    emulated = node_parameters(RigConfig(rig="emulated", dynamixel_link="/tmp/d", trakstar_link="/tmp/t"))
    assert emulated["motor_node"] == {"port": "/tmp/d", "modules": 1}
    # The emulated transmitter is not at the arm's base, as on a real rig: tracker_node gets the
    # transform that undoes it.
    assert emulated["tracker_node"]["port"] == "/tmp/t"
    assert set(emulated["tracker_node"]) == {"port", "transform_translation", "transform_rpy_deg"}
    real = node_parameters(RigConfig(rig="real", motor_port="/dev/ttyUSB1", tracker_port="/dev/ttyUSB0"))
    assert real["motor_node"] == {"port": "/dev/ttyUSB1", "modules": 1}
    assert real["tracker_node"] == {"port": "/dev/ttyUSB0"}


def test_paths_are_absolute_and_optional(tmp_path: Path) -> None:
    learner = node_parameters(RigConfig(policy_file=Path("p.npz"), save_file=tmp_path / "s.npz"))["learner_node"]
    assert learner["policy_file"] == str(Path("p.npz").resolve()) and learner["save_file"] == str(tmp_path / "s.npz")
    assert "policy_file" not in node_parameters(RigConfig(policy_file=None))["learner_node"]


def test_emulator_command_line_uses_the_drivers_yaml() -> None:
    (emulator,) = [c for c in node_commands(RigConfig(rig="emulated", lag_s=0.05)) if c.name == "pcc_rig_emulator"]
    assert emulator.params_file is None and emulator.parameters == {}
    args = list(emulator.arguments)
    assert args[args.index("--motor-params") + 1] == ShareFile("softarm_drivers", "config/motor.yaml")
    assert args[args.index("--tracker-params") + 1] == ShareFile("softarm_drivers", "config/tracker.yaml")
    assert args[args.index("--lag") + 1] == "0.05"


def test_overrides_beat_the_description_and_unknown_ones_are_refused() -> None:
    params = node_parameters(RigConfig(overrides={"cpg_node": {"frequency_hz": 2.0, "amplitude_1": 0.01}}))
    assert params["cpg_node"]["frequency_hz"] == 2.0 and params["cpg_node"]["amplitude_1"] == 0.01
    with pytest.raises(ValueError, match="not a ROS node of the real rig"):
        node_parameters(RigConfig(rig="real", overrides={"sim_node": {"seed": 1}}))


def test_unknown_rig_and_nodes_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown rig"):
        node_commands(RigConfig(rig="moon"))
    with pytest.raises(ValueError, match="not on the real rig"):
        node_commands(RigConfig(rig="real", nodes=("sim_node",)))
    assert [c.name for c in node_commands(RigConfig(nodes=("learner_node", "cpg_node")))] == [
        "cpg_node",
        "learner_node",
    ]


def test_ros2_run_lines() -> None:
    (cpg,) = [c for c in node_commands(RigConfig()) if c.name == "cpg_node"]
    assert cpg.ros2_run() == (
        "ros2 run softarm_cpg cpg_node --ros-args --params-file "
        '"$(ros2 pkg prefix --share softarm_cpg)/config/cpg.yaml" '
        "-p use_sim_time:=true -p frequency_hz:=1.0 -p modules:=1"
    )
    (learner,) = [c for c in node_commands(RigConfig(policy_file=Path("/tmp/a b/p.npz"))) if c.name == "learner_node"]
    assert shlex.split(learner.ros2_run())[-1] == "policy_file:=/tmp/a b/p.npz"  # quoted for the shell
    emulator = node_commands(RigConfig(rig="emulated"))[0]
    assert emulator.ros2_run().startswith("ros2 run softarm_drivers pcc_rig_emulator --dynamixel-link /tmp/softarm-dxl")
    assert '--motor-params "$(ros2 pkg prefix --share softarm_drivers)/config/motor.yaml"' in emulator.ros2_run()


@pytest.mark.parametrize("rig", d.RIG_NAMES)
def test_launch_argument_defaults_give_the_default_config(rig: str) -> None:
    args = d.launch_arguments(rig)
    assert [n for n, _, _ in args] == list(d.RIG_ARGUMENTS[rig]) and all(text for _, _, text in args)
    assert d.config_from_launch(rig, {n: default for n, default, _ in args}) == RigConfig(rig=rig)


def test_launch_argument_strings_parse_to_typed_values() -> None:
    config = d.config_from_launch("sim", {"time_scale": "0", "seed": "4", "policy_file": "", "save_file": "/x.npz"})
    assert config.time_scale == 0.0 and isinstance(config.time_scale, float) and config.seed == 4
    assert config.policy_file is None and config.save_file == Path("/x.npz")
    assert node_parameters(config)["estimator_node"]["frequency_hz"] == 1.0
    with pytest.raises(ValueError, match="unknown launch arguments"):
        d.config_from_launch("real", {"time_scale": "1.0"})
