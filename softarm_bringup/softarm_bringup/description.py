"""One description of each rig, for ``softarm-bringup`` and for the launch files alike.

For a :class:`RigConfig` it says which processes to start, in which order (the clock owner or the
device back end first, the learner last), and with what: package, executable, the parameter
file in that package's ``share/<package>/config/`` and the ``-p name:=value`` overrides on top
of it (or, for the emulator, which is not a ROS node, its command line). ``softarm-bringup``
(:mod:`.bringup`) turns each :class:`NodeCommand` into the process ``ros2 run`` would start; the
launch files (:mod:`.launching`) turn the very same list into ``launch_ros`` Nodes. Defaults live
in :class:`RigConfig` only; launch arguments (:func:`launch_arguments`) and command-line options
take theirs from it.

Rigs:

- ``sim``: sim_node (owns ``/clock`` when ``time_scale > 0``), cpg_node, estimator_node,
  learner_node;
- ``emulated``: pcc_rig_emulator (the Dynamixels and the trakSTAR on two pseudo-terminals with
  the PCC arm, or with ``arm: twin`` the MuJoCo twin, between them, reading the drivers' own YAML
  files; :mod:`.emulated`), tracker_node and motor_node on its ptys, cpg_node, estimator_node,
  learner_node; wall clock;
- ``real``: tracker_node and motor_node on the serial ports, cpg_node, estimator_node,
  learner_node; wall clock.

Every rig may add marker_node (``markers``: the arm as RViz markers on ``/softarm/markers``), last;
off by default, so that a rig starts only what it needs (one more process on a small rig PC).

Pure Python: no ``launch`` import (not installable in the venv), and the ament index only when
a command is turned into a path.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from softarm_sim.fidelity import PRESETS

from .emulated import TRANSMITTER_RPY_DEG, TRANSMITTER_TRANSLATION, check_arm, emulator_arguments, tracker_frame

NAMESPACE = "/softarm"
RIG_NAMES = ("sim", "emulated", "real")
DEFAULT_POLICY = Path("runs/policy/policy.npz")
# How softarm-demo trains the default policy when it is missing: the quick budget (seconds of CPU),
# with the actors first fitted by least squares to the workspace trials, which on that budget
# generalises better than CACLA with hindsight alone. softarm-experiment's own default stays the
# paper's protocol.
DEFAULT_TRAIN_ARGS = "--quick --init workspace"
# sim_node's back ends (its ``fidelity`` parameter): the PCC simulator's presets, or the MuJoCo twin.
SIM_FIDELITIES = (*PRESETS, "twin")


class RigError(RuntimeError):
    """A node could not be started, or one of the rig's processes died."""


@dataclass(frozen=True)
class ShareFile:
    """A file a package installs under ``share/<package>/`` (ament index here, FindPackageShare in launch)."""

    package: str
    path: str  # relative to share/<package>, "/"-separated


@dataclass(frozen=True)
class NodeSpec:
    package: str
    executable: str
    params_file: str | None  # in share/<package>/config/; None: not a ROS node (command line only)
    started: str  # what its output says once its publishers, subscriptions and services exist
    # Start only once every process before it has logged ``started``: the drivers need the
    # emulator's ptys; the learner needs the others discovered (see bringup.Rig.start_nodes).
    after_started: bool = False

    @property
    def is_ros(self) -> bool:
        return self.params_file is not None


SPECS: dict[str, NodeSpec] = {
    "sim_node": NodeSpec("softarm_sim", "sim_node", "sim.yaml", "sim_node: "),
    "pcc_rig_emulator": NodeSpec("softarm_drivers", "pcc_rig_emulator", None, "pcc rig ready"),
    "tracker_node": NodeSpec(
        "softarm_drivers", "tracker_node", "tracker.yaml", "tracker_node started", after_started=True
    ),
    "motor_node": NodeSpec("softarm_drivers", "motor_node", "motor.yaml", "motor_node started"),
    "cpg_node": NodeSpec("softarm_cpg", "cpg_node", "cpg.yaml", "cpg_node: "),
    "estimator_node": NodeSpec("softarm_estimator", "estimator_node", "estimator.yaml", "estimator_node: "),
    "learner_node": NodeSpec(
        "softarm_learner", "learner_node", "learner.yaml", "learner_node ready", after_started=True
    ),
    "marker_node": NodeSpec("softarm_bringup", "marker_node", "marker.yaml", "marker_node: "),
}

UPPER_GRAPH = ("cpg_node", "estimator_node", "learner_node")  # the same on every rig
RIGS: dict[str, tuple[str, ...]] = {  # start order
    "sim": ("sim_node", *UPPER_GRAPH),
    "emulated": ("pcc_rig_emulator", "tracker_node", "motor_node", *UPPER_GRAPH),
    "real": ("tracker_node", "motor_node", *UPPER_GRAPH),
}
NODES: dict[str, NodeSpec] = {n: SPECS[n] for n in RIGS["sim"]}  # the simulated rig (softarm-demo's)


@dataclass
class RigConfig:
    """What a rig runs with; the YAML files hold everything else (``overrides`` beat both)."""

    rig: str = "sim"
    time_scale: float = 10.0  # sim rig: > 0 sim time at up to this many times real time; 0 wall clock
    policy_file: Path | None = DEFAULT_POLICY
    save_file: Path | None = None  # where the learner saves a policy it changed (None: policy_file)
    frequency_hz: float = 1.0  # CPG and estimator must agree
    fidelity: str = "kinematic"  # sim rig: one of SIM_FIDELITIES
    seed: int = 0  # simulator noise and learner exploration
    modules: int = 1  # arm modules in series, three tendons each (every node sized by it agrees)
    # The learner reads features at most this often (stamp time): per pose (0) would be 1000
    # messages per wall second at 10x, for nothing.
    estimator_rate_hz: float = 20.0
    # emulated rig: the emulator's pty links are the drivers' ports
    dynamixel_link: str = "/tmp/softarm-dxl"
    trakstar_link: str = "/tmp/softarm-trakstar"
    lag_s: float = 0.02  # servo first-order lag
    tracker_noise_m: float = 0.0003  # tracker white position noise (std)
    arm: str = "pcc"  # behind the emulated devices: the PCC model, or the MuJoCo twin ("twin")
    twin_params: Path | None = None  # arm twin: its parameter file (None: the installed twin.yaml)
    transmitter_translation: tuple[float, float, float] = TRANSMITTER_TRANSLATION  # emulated, base frame, m
    transmitter_rpy_deg: tuple[float, float, float] = TRANSMITTER_RPY_DEG
    # real rig (udev names, README "Serial ports")
    tracker_port: str = "/dev/softarm_trakstar"
    motor_port: str = "/dev/softarm_dxl"
    markers: bool = False  # also marker_node (RViz markers of the arm)
    nodes: tuple[str, ...] | None = None  # a subset of the rig's (None: all of them)
    overrides: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def sim_time(self) -> bool:
        return self.rig == "sim" and self.time_scale > 0

    def node_names(self) -> tuple[str, ...]:
        """The rig's nodes to start, in start order."""
        if self.rig not in RIGS:
            raise ValueError(f"unknown rig {self.rig!r} (rigs: {', '.join(RIG_NAMES)})")
        check_arm(self)
        if self.rig == "sim" and self.fidelity not in SIM_FIDELITIES:
            # sim_node would refuse it only once started; say so before anything starts.
            raise ValueError(f"unknown fidelity {self.fidelity!r} (fidelities: {', '.join(SIM_FIDELITIES)})")
        names = RIGS[self.rig] + (("marker_node",) if self.markers else ())
        if self.nodes is None:
            return names
        unknown = set(self.nodes) - set(names)
        if unknown:
            raise ValueError(f"nodes {sorted(unknown)} are not on the {self.rig} rig (nodes: {', '.join(names)})")
        return tuple(n for n in names if n in self.nodes)


def _path(p: Path | str) -> str:
    return str(Path(p).expanduser().resolve())


def node_parameters(config: RigConfig) -> dict[str, dict[str, Any]]:
    """The ``-p name:=value`` overrides of every ROS node of the rig (on top of its package's YAML).

    One more parameter of a node is one more entry in its dict here.
    """
    config.node_names()  # a known rig
    sim = config.sim_time
    emulated = config.rig == "emulated"
    modules = int(config.modules)
    learner: dict[str, Any] = {"use_sim_time": sim, "seed": int(config.seed), "modules": modules}
    if config.policy_file is not None:
        learner["policy_file"] = _path(config.policy_file)
    if config.save_file is not None:
        learner["save_file"] = _path(config.save_file)
    params: dict[str, dict[str, Any]] = {
        "sim_node": {
            "modules": modules,
            "publish_clock": sim,
            "fidelity": config.fidelity,
            "seed": int(config.seed),
            **({"time_scale": float(config.time_scale)} if sim else {}),
        },
        "tracker_node": {"port": config.trakstar_link, **tracker_frame(config)}
        if emulated
        else {"port": config.tracker_port},
        "motor_node": {"port": config.dynamixel_link if emulated else config.motor_port, "modules": modules},
        "cpg_node": {"use_sim_time": sim, "frequency_hz": float(config.frequency_hz), "modules": modules},
        "estimator_node": {
            "use_sim_time": sim,
            "frequency_hz": float(config.frequency_hz),
            "publish_rate_hz": float(config.estimator_rate_hz),
        },
        "learner_node": learner,
        "marker_node": {"use_sim_time": sim, "modules": modules, "frequency_hz": float(config.frequency_hz)},
    }
    params = {n: p for n, p in params.items() if n in RIGS[config.rig] or (n == "marker_node" and config.markers)}
    for name, extra in config.overrides.items():
        if name not in params:
            raise ValueError(
                f"overrides for {name!r}, not a ROS node of the {config.rig} rig (nodes: {', '.join(params)})"
            )
        params[name].update(extra)
    return params


def config_file(node: str) -> ShareFile:
    spec = SPECS[node]
    assert spec.params_file is not None, f"{node} is not a ROS node"
    return ShareFile(spec.package, f"config/{spec.params_file}")


def process_arguments(config: RigConfig) -> dict[str, tuple[str | ShareFile, ...]]:
    """Command lines of the rig's processes that are not ROS nodes."""
    return {"pcc_rig_emulator": emulator_arguments(config, config_file("motor_node"), config_file("tracker_node"))}


def ros_value(value: Any) -> str:
    """A value as ``-p name:=value`` needs it: YAML booleans, doubles always with a decimal point
    (the nodes refuse ``10`` for a double)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def executable_path(package: str, executable: str) -> Path:
    """Where ``ros2 run package executable`` finds it: <prefix>/lib/<package>/<executable>."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix

    try:
        prefix = Path(get_package_prefix(package))
    except PackageNotFoundError as exc:
        raise RigError(
            f"package {package} not found: source ros_ws/install/setup.bash (or run bash scripts/setup_env.sh)"
        ) from exc
    path = prefix / "lib" / package / executable
    if not os.access(path, os.X_OK):
        raise RigError(f"{path} missing or not executable: rebuild with bash scripts/setup_env.sh")
    return path


def share_path(f: ShareFile) -> Path:
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory(f.package)) / f.path


def params_file_path(package: str, name: str) -> Path:
    return share_path(ShareFile(package, f"config/{name}"))


def _shell_share(f: ShareFile) -> str:
    return f'"$(ros2 pkg prefix --share {f.package})/{f.path}"'


@dataclass(frozen=True)
class NodeCommand:
    """One process of a rig: a ROS node (params file + ``parameters``) or a plain program (``arguments``)."""

    name: str
    spec: NodeSpec
    parameters: dict[str, Any]
    arguments: tuple[str | ShareFile, ...] = ()

    @property
    def params_file(self) -> ShareFile | None:
        return config_file(self.name) if self.spec.is_ros else None

    def ros_args(self, params_file: str) -> list[str]:
        args = ["--ros-args", "--params-file", params_file]
        for k, v in self.parameters.items():
            args += ["-p", f"{k}:={ros_value(v)}"]
        return args

    def argv(self) -> list[str]:
        """The process to start (what ``ros2 run`` executes)."""
        exe = str(executable_path(self.spec.package, self.spec.executable))
        if self.params_file is None:
            return [exe, *(str(share_path(a)) if isinstance(a, ShareFile) else a for a in self.arguments)]
        return [exe, *self.ros_args(str(share_path(self.params_file)))]

    def ros2_run(self) -> str:
        """The same as a ``ros2 run`` line for a shell on a full Jazzy install."""
        head = ["ros2", "run", self.spec.package, self.spec.executable]
        if self.params_file is None:
            words = [_shell_share(a) if isinstance(a, ShareFile) else shlex.quote(a) for a in self.arguments]
        else:
            args = self.ros_args("YAML")
            words = [
                _shell_share(self.params_file) if a == "YAML" and i == 2 else shlex.quote(a) for i, a in enumerate(args)
            ]
        return " ".join([*head, *words])


def node_commands(config: RigConfig) -> list[NodeCommand]:
    """The rig's processes in start order."""
    names = config.node_names()
    params = node_parameters(config)
    arguments = process_arguments(config)
    return [NodeCommand(n, SPECS[n], params.get(n, {}), arguments.get(n, ())) for n in names]


# ------------------------------------------------------------------------ launch arguments

# Launch argument name = RigConfig field; which rig declares which.
_COMMON = ("modules", "seed", "frequency_hz", "estimator_rate_hz", "policy_file", "save_file", "markers")
RIG_ARGUMENTS: dict[str, tuple[str, ...]] = {
    "sim": ("time_scale", "fidelity", *_COMMON),
    "emulated": ("dynamixel_link", "trakstar_link", "lag_s", "tracker_noise_m", "arm", *_COMMON),
    "real": ("tracker_port", "motor_port", *_COMMON),
}
ARGUMENT_HELP: dict[str, str] = {
    "time_scale": "sim seconds per wall second (sim_node publishes /clock, the others use_sim_time); "
    "0 = real time on the wall clock",
    "fidelity": "simulator back end: kinematic (the paper's PCC simulator) | realistic (PCC with actuator lag, "
    "tracker latency and noise) | twin (the MuJoCo physics twin in place of the PCC arm)",
    "modules": "arm modules in series, three tendons each (sim_node, the emulator, motor_node, cpg_node and "
    "learner_node are sized by it)",
    "seed": "simulator noise and learner exploration seed",
    "frequency_hz": "CPG and estimator frequency, Hz",
    "estimator_rate_hz": "estimator/features messages per second of stamp time (0 = one per pose)",
    "policy_file": "policy file for learner_node (softarm-experiment writes one); '' = none",
    "save_file": "where learner_node saves a policy it changed ('' = the policy file)",
    "markers": "also start marker_node: the arm as RViz markers on /softarm/markers (rviz2 -d "
    "share/softarm_bringup/rviz/softarm.rviz)",
    "dynamixel_link": "emulated motor bus (motor_node's port)",
    "trakstar_link": "emulated tracker port (tracker_node's port)",
    "lag_s": "emulated servo first-order lag, s",
    "tracker_noise_m": "emulated tracker white position noise (std), m",
    "arm": "the arm behind the emulated devices: pcc (the PCC model) | twin (the MuJoCo physics twin)",
    "tracker_port": "trakSTAR serial port (tracker_node's port)",
    "motor_port": "Dynamixel bus serial port (motor_node's port)",
}
_FIELDS = {f.name: f for f in dataclasses.fields(RigConfig)}


def _default(name: str) -> Any:
    f = _FIELDS[name]
    return f.default_factory() if f.default is dataclasses.MISSING else f.default  # type: ignore[misc]


def argument_text(value: Any) -> str:
    """A RigConfig value as a launch argument string (None: '')."""
    if value is None:
        return ""
    return repr(value) if isinstance(value, float) else str(value)


def launch_arguments(rig: str) -> list[tuple[str, str, str]]:
    """(name, default, description) of every launch argument of the rig's launch file."""
    return [(n, argument_text(_default(n)), ARGUMENT_HELP[n]) for n in RIG_ARGUMENTS[rig]]


def _parse(name: str, text: str) -> Any:
    default = _default(name)
    if name in ("policy_file", "save_file"):
        return Path(text) if text.strip() else None
    if isinstance(default, bool):
        return text.strip().lower() in ("1", "true", "yes")
    if isinstance(default, int):
        return int(text)
    if isinstance(default, float):
        return float(text)
    return text


def config_from_launch(rig: str, values: Mapping[str, str]) -> RigConfig:
    """The RigConfig a launch file runs with: its launch arguments (strings), defaults for the rest."""
    unknown = set(values) - set(RIG_ARGUMENTS[rig])
    if unknown:
        raise ValueError(f"unknown launch arguments {sorted(unknown)} for the {rig} rig")
    return RigConfig(rig=rig, **{n: _parse(n, v) for n, v in values.items()})
