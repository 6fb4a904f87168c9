"""The launch files and softarm-bringup start the same nodes with the same parameters.

``launch``/``launch_ros`` are not installable in the venv (not on PyPI), so this test puts
minimal stand-ins into ``sys.modules`` that only record what a launch file builds, loads each
``softarm_bringup/launch/*.launch.py`` from the source tree, evaluates its OpaqueFunction with a
fake launch context (declared defaults, then the given launch arguments, as ``ros2 launch``
does), and compares every recorded Node / ExecuteProcess (package, executable, namespace,
parameter file, overrides with their types, order) with what softarm-bringup's description
makes of the same settings given as command-line options (``node_commands``). A default
changed in only one of them, an argument without an option (or the reverse) or a translation
mistake in the launch side fails here.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

import pytest

import helpers
from softarm_bringup import bringup, demo
from softarm_bringup.description import (
    NAMESPACE,
    RIG_ARGUMENTS,
    RIGS,
    SIM_FIDELITIES,
    RigConfig,
    ShareFile,
    node_commands,
)

pytestmark = pytest.mark.unit

LAUNCH_DIR = helpers.REPO_ROOT / "softarm_bringup" / "launch"
LAUNCH_FILES = {
    "sim": "softarm_sim.launch.py",
    "emulated": "softarm_emulated.launch.py",
    "real": "softarm_rig.launch.py",
}

# launch argument -> (softarm-bringup option, a value other than the default)
OPTIONS: dict[str, tuple[str, str]] = {
    "time_scale": ("--time-scale", "0.0"),
    "fidelity": ("--fidelity", "realistic"),
    "seed": ("--seed", "3"),
    "modules": ("--modules", "2"),
    "frequency_hz": ("--frequency", "0.5"),
    "estimator_rate_hz": ("--estimator-rate", "0.0"),
    "policy_file": ("--policy", "/tmp/softarm-test/policy.npz"),
    "save_file": ("--save-file", "/tmp/softarm-test/learned.npz"),
    "dynamixel_link": ("--dynamixel-link", "/tmp/softarm-test/dxl"),
    "trakstar_link": ("--trakstar-link", "/tmp/softarm-test/trakstar"),
    "lag_s": ("--lag", "0.05"),
    "tracker_noise_m": ("--tracker-noise", "0.0"),
    "arm": ("--arm", "twin"),
    "tracker_port": ("--tracker-port", "/dev/ttyUSB0"),
    "motor_port": ("--motor-port", "/dev/ttyUSB1"),
    "markers": ("--markers", "true"),
}


# ------------------------------------------------------------------------ launch stand-ins


class Recorded:
    """Any launch class: keeps its arguments."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs


class LaunchDescription(Recorded):
    @property
    def entities(self) -> list[Any]:
        return list(self.args[0])


class DeclareLaunchArgument(Recorded):
    @property
    def name(self) -> str:
        return self.args[0]


class OpaqueFunction(Recorded):
    def evaluate(self, context: Any) -> list[Any]:
        kw = self.kwargs
        return kw["function"](context, *(kw.get("args") or []), **(kw.get("kwargs") or {}))


class LaunchConfiguration(Recorded):
    def perform(self, context: Any) -> str:
        return context.launch_configurations[self.args[0]]


class PathJoinSubstitution(Recorded):
    pass


class FindPackageShare(Recorded):
    pass


class FindPackagePrefix(Recorded):
    pass


class Node(Recorded):
    pass


class ExecuteProcess(Recorded):
    pass


class Shutdown(Recorded):
    pass


class Unused(Recorded):
    """Present so a launch file may import it; a launch file that builds one fails the test."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        raise AssertionError(f"{type(self).__name__} is not supported by this test's stand-ins")


class PythonExpression(Unused):
    pass


class RegisterEventHandler(Unused):
    pass


@pytest.fixture
def launch_stand_ins(monkeypatch: pytest.MonkeyPatch) -> None:
    modules = {
        "launch": {"LaunchDescription": LaunchDescription},
        "launch.actions": {
            "DeclareLaunchArgument": DeclareLaunchArgument,
            "OpaqueFunction": OpaqueFunction,
            "ExecuteProcess": ExecuteProcess,
            "RegisterEventHandler": RegisterEventHandler,
            "Shutdown": Shutdown,
        },
        "launch.substitutions": {
            "LaunchConfiguration": LaunchConfiguration,
            "PathJoinSubstitution": PathJoinSubstitution,
            "PythonExpression": PythonExpression,
        },
        "launch_ros": {},
        "launch_ros.actions": {"Node": Node},
        "launch_ros.substitutions": {"FindPackageShare": FindPackageShare, "FindPackagePrefix": FindPackagePrefix},
    }
    for name, attrs in modules.items():
        module = types.ModuleType(name)
        module.__dict__.update(attrs)
        monkeypatch.setitem(sys.modules, name, module)
    monkeypatch.setattr(sys.modules["launch"], "actions", sys.modules["launch.actions"], raising=False)
    monkeypatch.setattr(sys.modules["launch"], "substitutions", sys.modules["launch.substitutions"], raising=False)
    monkeypatch.setattr(sys.modules["launch_ros"], "actions", sys.modules["launch_ros.actions"], raising=False)
    monkeypatch.setattr(
        sys.modules["launch_ros"], "substitutions", sys.modules["launch_ros.substitutions"], raising=False
    )


class FakeContext:
    def __init__(self, configurations: dict[str, str]) -> None:
        self.launch_configurations = configurations


def load_launch_file(path: Path) -> Any:
    spec = importlib.util.spec_from_file_location(f"launch_file_{path.name.split('.')[0]}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_launch_file(rig: str, arguments: dict[str, str]) -> tuple[dict[str, str], list[tuple[Any, ...]]]:
    """What ``ros2 launch softarm_bringup <file> name:=value ...`` would start: (declared defaults,
    the actions rendered by ``rendered_action``)."""
    description = load_launch_file(LAUNCH_DIR / LAUNCH_FILES[rig]).generate_launch_description()
    assert isinstance(description, LaunchDescription)
    declared = {e.name: e.kwargs["default_value"] for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    unknown = set(arguments) - set(declared)
    assert not unknown, f"{LAUNCH_FILES[rig]} does not declare {sorted(unknown)}"
    context = FakeContext({**declared, **arguments})  # what DeclareLaunchArgument does with defaults
    actions: list[Any] = []
    for e in description.entities:
        if isinstance(e, OpaqueFunction):
            actions += e.evaluate(context)
        elif isinstance(e, Node | ExecuteProcess):
            actions.append(e)
        else:
            assert isinstance(e, DeclareLaunchArgument), f"unexpected launch entity {e!r}"
    return declared, [rendered_action(a) for a in actions]


def rendered_path(value: Any) -> Any:
    """A PathJoinSubstitution of FindPackageShare/Prefix as ('share'|'prefix', package, 'a/b')."""
    if isinstance(value, PathJoinSubstitution):
        head, *rest = value.args[0]
        kind = {FindPackageShare: "share", FindPackagePrefix: "prefix"}[type(head)]
        assert all(isinstance(r, str) for r in rest), value.args
        return (kind, head.args[0], "/".join(rest))
    assert isinstance(value, str), f"unexpected launch value {value!r}"
    return value


def typed(params: dict[str, Any]) -> dict[str, tuple[str, Any]]:
    return {k: (type(v).__name__, v) for k, v in params.items()}  # 10 and 10.0 differ for a node


def rendered_action(action: Any) -> tuple[Any, ...]:
    kw = action.kwargs
    if isinstance(action, Node):
        params_file, overrides = kw["parameters"]
        return (
            "node",
            kw["package"],
            kw["executable"],
            "/" + kw["namespace"].strip("/"),
            rendered_path(params_file),
            typed(overrides),
        )
    assert isinstance(action, ExecuteProcess), action
    exe, *args = (rendered_path(c) for c in kw["cmd"])
    kind, package, path = exe
    assert kind == "prefix" and path.startswith(f"lib/{package}/"), exe
    return ("process", package, path.rsplit("/", 1)[1], None, None, tuple(args))


def bringup_commands(rig: str, options: list[str]) -> list[tuple[Any, ...]]:
    """What ``softarm-bringup --rig RIG OPTIONS`` starts, in the same form."""
    config = bringup.config_from_args(bringup.build_parser().parse_args(["--rig", rig, *options]))

    def share(f: ShareFile) -> tuple[str, str, str]:
        return ("share", f.package, f.path)

    out: list[tuple[Any, ...]] = []
    for c in node_commands(config):
        if c.params_file is None:
            out.append(
                (
                    "process",
                    c.spec.package,
                    c.spec.executable,
                    None,
                    None,
                    tuple(share(a) if isinstance(a, ShareFile) else a for a in c.arguments),
                )
            )
        else:
            out.append(
                ("node", c.spec.package, c.spec.executable, NAMESPACE, share(c.params_file), typed(c.parameters))
            )
    return out


def options_for(arguments: dict[str, str]) -> list[str]:
    return [w for name, value in arguments.items() for w in (OPTIONS[name][0], value)]


# ------------------------------------------------------------------------------------ tests


@pytest.mark.parametrize("rig", sorted(LAUNCH_FILES))
def test_defaults_are_the_same(rig: str, launch_stand_ins: None) -> None:
    declared, launched = run_launch_file(rig, {})
    assert set(declared) == set(RIG_ARGUMENTS[rig]) and set(declared) <= set(OPTIONS)
    assert launched == bringup_commands(rig, [])
    # The order both use: the back end (clock owner / emulator / drivers) first, the learner last.
    assert [a[2] for a in launched] == [c for c in RIGS[rig]]
    assert launched[-1][2] == "learner_node" and launched[0][2] in ("sim_node", "pcc_rig_emulator", "tracker_node")


@pytest.mark.parametrize("rig", sorted(LAUNCH_FILES))
def test_each_argument_reaches_the_nodes_as_its_option_does(rig: str, launch_stand_ins: None) -> None:
    _, defaults = run_launch_file(rig, {})
    for name in RIG_ARGUMENTS[rig]:
        value = OPTIONS[name][1]
        _, launched = run_launch_file(rig, {name: value})
        assert launched == bringup_commands(rig, options_for({name: value})), name
        assert launched != defaults, f"launch argument {name}:={value} changes nothing"


@pytest.mark.parametrize("rig", sorted(LAUNCH_FILES))
def test_all_arguments_at_once(rig: str, launch_stand_ins: None) -> None:
    arguments = {name: OPTIONS[name][1] for name in RIG_ARGUMENTS[rig]}
    _, launched = run_launch_file(rig, arguments)
    assert launched == bringup_commands(rig, options_for(arguments))


def test_sim_defaults_are_the_documented_ones(launch_stand_ins: None) -> None:
    """The README's sim rig: sim time at 10x, seed 0, runs/policy/policy.npz (one anchor, so the
    two sides cannot drift together unnoticed either)."""
    _, launched = run_launch_file("sim", {})
    by_exe = {a[2]: a[5] for a in launched}
    assert by_exe["sim_node"]["time_scale"] == ("float", 10.0)
    assert by_exe["sim_node"]["publish_clock"] == ("bool", True) and by_exe["sim_node"]["seed"] == ("int", 0)
    assert by_exe["learner_node"]["seed"] == ("int", 0)
    assert by_exe["learner_node"]["policy_file"] == ("str", str(Path("runs/policy/policy.npz").resolve()))
    assert all(by_exe[n]["use_sim_time"] == ("bool", True) for n in ("cpg_node", "estimator_node", "learner_node"))


@pytest.mark.parametrize("rig", sorted(LAUNCH_FILES))
def test_every_process_is_required(rig: str, launch_stand_ins: None) -> None:
    """A node that exits (sim_node refusing modules:=0, a crash) ends the whole launch, as it ends
    softarm-bringup: each action's on_exit is a Shutdown naming the process."""
    description = load_launch_file(LAUNCH_DIR / LAUNCH_FILES[rig]).generate_launch_description()
    (opaque,) = [e for e in description.entities if isinstance(e, OpaqueFunction)]
    declared = {e.name: e.kwargs["default_value"] for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    actions = opaque.evaluate(FakeContext(declared))
    assert [a.kwargs.get("executable") or a.kwargs.get("name") for a in actions] == list(RIGS[rig])
    for action in actions:
        on_exit = action.kwargs.get("on_exit")
        name = action.kwargs.get("executable") or action.kwargs.get("name")
        assert isinstance(on_exit, Shutdown), f"{name}: on_exit={on_exit!r}"
        assert name in on_exit.kwargs.get("reason", ""), on_exit.kwargs


def test_emulator_reads_the_drivers_parameter_files(launch_stand_ins: None) -> None:
    _, launched = run_launch_file("emulated", {})
    emulator, tracker, motor = launched[:3]
    args = list(emulator[5])
    assert args[args.index("--motor-params") + 1] == motor[4] == ("share", "softarm_drivers", "config/motor.yaml")
    assert args[args.index("--tracker-params") + 1] == tracker[4]
    assert args[args.index("--dynamixel-link") + 1] == motor[5]["port"][1]
    assert args[args.index("--trakstar-link") + 1] == tracker[5]["port"][1]


# ------------------------------------------------------------------- simulator back ends


@pytest.mark.parametrize("fidelity", SIM_FIDELITIES)
def test_every_back_end_is_one_argument_away(fidelity: str, launch_stand_ins: None) -> None:
    """fidelity:=X in the launch file and --fidelity X of softarm-bringup start the same sim_node."""
    _, launched = run_launch_file("sim", {"fidelity": fidelity})
    assert launched == bringup_commands("sim", ["--fidelity", fidelity])
    assert launched[0][2] == "sim_node" and launched[0][5]["fidelity"] == ("str", fidelity)


def test_the_fidelity_help_names_every_back_end(launch_stand_ins: None) -> None:
    description = load_launch_file(LAUNCH_DIR / LAUNCH_FILES["sim"]).generate_launch_description()
    (argument,) = [e for e in description.entities if isinstance(e, DeclareLaunchArgument) and e.name == "fidelity"]
    assert all(name in argument.kwargs["description"] for name in SIM_FIDELITIES), argument.kwargs
    for parser in (bringup.build_parser(), demo.build_parser()):
        (option,) = [a for a in parser._actions if a.dest == "fidelity"]
        assert tuple(option.choices) == SIM_FIDELITIES, parser.prog
        assert option.default == RigConfig().fidelity and all(name in option.help for name in SIM_FIDELITIES)


def test_sim_node_takes_every_back_end_offered() -> None:
    from softarm_sim.sim_node import FIDELITY_FIELDS, SimNode

    for name in SIM_FIDELITIES:
        SimNode._fidelity({"fidelity": name, **dict.fromkeys(FIDELITY_FIELDS)})  # raises on an unknown one
    with pytest.raises(ValueError, match="unknown fidelity"):
        RigConfig(fidelity="pcc").node_names()  # refused before anything starts


@pytest.mark.parametrize("fidelity", SIM_FIDELITIES)
def test_the_demo_starts_sim_node_as_bringup_does(fidelity: str) -> None:
    """softarm-demo --fidelity X passes X through to its rig: the same sim_node command as
    softarm-bringup --fidelity X with the demo's seed and modules."""
    args = demo.build_parser().parse_args(["--fidelity", fidelity, "--seed", "4", "--modules", "2"])
    config = demo.rig_config(args, Path("/tmp/softarm-test/policy.npz"), 1.0)
    demo_sim = [c for c in node_commands(config) if c.name == "sim_node"]
    assert [(c.name, c.parameters) for c in demo_sim] == [
        (c.name, c.parameters)
        for c in node_commands(
            bringup.config_from_args(
                bringup.build_parser().parse_args(["--fidelity", fidelity, "--seed", "4", "--modules", "2"])
            )
        )
        if c.name == "sim_node"
    ]
    assert demo_sim[0].parameters["fidelity"] == fidelity
    assert demo.build_parser().parse_args([]).fidelity == "kinematic"
