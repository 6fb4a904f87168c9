"""Every import of every softarm_* package is declared in its package.xml (issue 9, item 7).

Pure and fast: each Python file of a package is parsed with ``ast`` and every absolute import,
top-level or inside a function (optional and lazy imports need the dependency too), is mapped
to its rosdep key. The package's own modules and the standard library need nothing; a module the
table below does not know fails with the file and line, so a new dependency gets a key (and a
package.xml line) instead of slipping through. Code outside ``test/`` is checked against
``depend``/``exec_depend``; a package's ``test/`` also against ``test_depend``. ``setup.py`` is
build-time (colcon brings setuptools) and is not checked.
"""

from __future__ import annotations

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

REPO = Path(__file__).resolve().parent.parent
PACKAGES = sorted(p.parent for p in REPO.glob("softarm_*/package.xml"))

# Third-party Python modules -> rosdep keys (rosdistro's rosdep/base.yaml and python.yaml).
THIRD_PARTY = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "serial": "python3-serial",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "threadpoolctl": "python3-threadpoolctl",
    "dynamixel_sdk": "dynamixel_sdk",  # a ROS package (ROBOTIS-GIT/DynamixelSDK), also on PyPI
    "rosbags": "python3-rosbags-pip",  # PyPI only: rosdep installs it with pip
    "mujoco": "python3-mujoco-pip",  # PyPI only (the twin): rosdep installs it with pip
    "ray": "python3-ray-pip",  # PyPI only (softarm-sweep --ray-address): rosdep installs it with pip
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
}
# ROS packages imported from Python: the key is the package name.
ROS = {
    "rclpy",
    "rcl_interfaces",
    "builtin_interfaces",
    "std_msgs",
    "std_srvs",
    "sensor_msgs",
    "trajectory_msgs",
    "geometry_msgs",
    "diagnostic_msgs",
    "visualization_msgs",
    "rosgraph_msgs",
    "action_msgs",
    "unique_identifier_msgs",
    "tf2_ros",
    "tf2_msgs",
    "launch",
    "launch_ros",
    "ament_index_python",
    "rosidl_runtime_py",
    "rosbag2_py",
}

# (package, imported softarm package) pairs a package's test/ may import undeclared: the reverse
# dependency exists (softarm_learner exec_depends on softarm_sim), and colcon orders packages by
# all dependency categories, so a test_depend would be a dependency cycle. They run from the
# repo's pythonpath (pytest.ini). Keep this short: such a test belongs to the higher package.
CYCLE_EXEMPT: dict[tuple[str, str], str] = {}


def rosdep_key(module: str) -> str | None:
    """The rosdep key that provides top-level ``module``; None: nothing to declare (stdlib)."""
    if module in sys.stdlib_module_names:
        return None
    if module.startswith("softarm_"):
        return module  # one of this repo's packages (softarm_interfaces lives in ros_ws/src)
    if module in ROS:
        return module
    if module in THIRD_PARTY:
        return THIRD_PARTY[module]
    raise KeyError(module)


def imports(path: Path) -> list[tuple[int, str]]:
    """(line, top-level module) of every absolute import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[0]) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module.split(".")[0]))
    return found


def declared(package: Path) -> dict[str, set[str]]:
    root = ET.parse(package / "package.xml").getroot()
    deps = {
        tag: {e.text.strip() for e in root.iter(tag) if e.text}
        for tag in ("depend", "exec_depend", "test_depend", "build_depend", "buildtool_depend")
    }
    runtime = deps["depend"] | deps["exec_depend"]
    return {"runtime": runtime, "test": runtime | deps["test_depend"]}


def python_files(package: Path) -> list[Path]:
    return sorted(p for p in package.rglob("*.py") if p.name != "setup.py" and "__pycache__" not in p.parts)


def is_test(package: Path, path: Path) -> bool:
    return path.relative_to(package).parts[0] == "test"


def local_modules(package: Path, path: Path) -> set[str]:
    """Modules a file imports from beside it (a test's conftest helpers) or its own package."""
    return {p.stem for p in path.parent.glob("*.py")} | {package.name}


@pytest.mark.parametrize("package", PACKAGES, ids=[p.name for p in PACKAGES])
def test_every_import_is_a_declared_dependency(package: Path) -> None:
    deps = declared(package)
    unknown, missing = [], []
    for path in python_files(package):
        scope = "test" if is_test(package, path) else "runtime"
        local = local_modules(package, path)
        for line, module in imports(path):
            if module in local:
                continue
            where = f"{path.relative_to(REPO)}:{line}: import {module}"
            try:
                key = rosdep_key(module)
            except KeyError:
                unknown.append(
                    f"{where} (unknown module: add its rosdep key to THIRD_PARTY or ROS in {Path(__file__).name})"
                )
                continue
            if scope == "test" and (package.name, key) in CYCLE_EXEMPT:
                continue
            if key is not None and key != package.name and key not in deps[scope]:
                tag = "test_depend" if scope == "test" else "exec_depend"
                missing.append(f"{where} -> <{tag}>{key}</{tag}> missing in {package.name}/package.xml")
    assert not unknown, "\n".join(unknown)
    assert not missing, "\n".join(missing)


def test_the_checker_sees_function_local_imports(tmp_path: Path) -> None:
    src = tmp_path / "m.py"
    src.write_text(
        "import os\n\ndef f():\n    import yaml.parser\n    from scipy.linalg import blas\n    from . import sibling\n"
    )
    assert imports(src) == [(1, "os"), (4, "yaml"), (5, "scipy")]
    assert [rosdep_key(m) for _, m in imports(src)] == [None, "python3-yaml", "python3-scipy"]
    with pytest.raises(KeyError):
        rosdep_key("not_a_known_module")


# Declared dependencies a package must not have, whatever it imports: the arrows the design forbids
# (docs/DESIGN.md, "Package dependencies"); tests/test_architecture.py checks the imports themselves.
FORBIDDEN_DEPENDS = {
    "softarm_learner": {
        "softarm_sim",
        "softarm_experiment",
        "softarm_bringup",
        "softarm_drivers",
        "python3-mujoco-pip",
    },
    "softarm_core": {p.name for p in PACKAGES} - {"softarm_core"},
}


@pytest.mark.parametrize("package", sorted(FORBIDDEN_DEPENDS))
def test_no_forbidden_declared_dependency(package: str) -> None:
    deps = declared(REPO / package)["test"]
    assert not deps & FORBIDDEN_DEPENDS[package], f"{package}/package.xml declares {deps & FORBIDDEN_DEPENDS[package]}"
