"""The colcon install tree has the layout `ros2 run` needs, and softarm_interfaces works.

Executables come from each package's setup.py (console_scripts), so entries others add are
checked automatically. Also: SetTarget round trips (in one process and across two), and
self-tests of the helpers in conftest/helpers.py that the other tests rely on.
"""

from __future__ import annotations

import contextlib
import importlib
import inspect
import os
import runpy
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any
from unittest import mock

import pytest

import helpers

pytestmark = pytest.mark.graph

SRC_DIR = helpers.WS_DIR / "src"
EXPECTED_PACKAGES = {
    "softarm_core",
    "softarm_experiment",
    "softarm_cpg",
    "softarm_sim",
    "softarm_estimator",
    "softarm_learner",
    "softarm_drivers",
    "softarm_interfaces",
    "softarm_ros",
    "softarm_bringup",
}


def workspace_packages() -> dict[str, Path]:
    """Package name (from package.xml) -> source dir, for every package in ros_ws/src."""
    found = {}
    for pkg_dir in sorted(SRC_DIR.iterdir()):
        manifest = pkg_dir / "package.xml"
        if manifest.is_file():
            name = ET.parse(manifest).getroot().findtext("name")
            assert name, f"{manifest} has no <name>"
            found[name.strip()] = pkg_dir
    return found


PACKAGES = workspace_packages()
PYTHON_PACKAGES = sorted(n for n, d in PACKAGES.items() if (d / "setup.py").is_file())


def setup_kwargs(pkg_dir: Path) -> dict[str, Any]:
    """The keyword arguments setup.py passes to setup(): runs it with setup() stubbed out.

    Robust to variables, f-strings, globs and helper code in setup.py, unlike parsing it.
    """
    captured: dict[str, Any] = {}
    with (
        contextlib.chdir(pkg_dir),
        mock.patch("setuptools.setup", side_effect=lambda **kw: captured.update(kw)),
    ):
        runpy.run_path(str(pkg_dir / "setup.py"), run_name="__main__")
    assert captured, f"{pkg_dir}/setup.py did not call setuptools.setup()"
    return captured


def console_scripts(pkg_dir: Path) -> dict[str, str]:
    """Executable name -> "module:function" from setup.py's console_scripts entry points."""
    entry_points = setup_kwargs(pkg_dir).get("entry_points") or {}
    if isinstance(entry_points, str):  # the ini-style form is allowed by setuptools too
        pytest.fail(f"{pkg_dir.name}: write entry_points as a dict, not a string")
    scripts = {}
    for line in entry_points.get("console_scripts", []):
        name, sep, target = line.partition("=")
        assert sep, f"{pkg_dir.name}: malformed console_scripts entry {line!r}"
        scripts[name.strip()] = target.strip()
    return scripts


def test_expected_packages_in_workspace() -> None:
    missing = EXPECTED_PACKAGES - set(PACKAGES)
    assert not missing, f"ros_ws/src lacks packages {sorted(missing)}"


def test_colcon_test_runs_the_package_tests_with_pytest(install_dir: Path, ros_env: dict, tmp_path: Path) -> None:
    """`colcon test` (what a rig runs) finds a package's test/ folder and runs it with pytest."""
    pkg = "softarm_cpg"
    own = {p.name for p in (helpers.REPO_ROOT / pkg / "test").glob("test_*.py")}
    assert own, f"{pkg}/test has no tests"
    results = tmp_path / "results"
    proc = subprocess.run(
        [
            "colcon",
            "--log-base",
            str(tmp_path / "log"),
            "test",
            "--packages-select",
            pkg,
            "--test-result-base",
            str(results),
            "--event-handlers",
            "console_direct-",
        ],
        cwd=helpers.WS_DIR,
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    reports = list(results.rglob("pytest.xml"))
    assert reports, f"colcon test wrote no pytest report (unittest ran instead?):\n{proc.stdout}{proc.stderr}"
    suite = ET.parse(reports[0]).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    cases = suite.findall("testcase")
    assert int(suite.get("failures", 0)) == 0 and int(suite.get("errors", 0)) == 0
    # Every test file of the package ran (junit classnames are "<junit prefix>.<path>.<module>[.<class>]").
    ran = {part + ".py" for c in cases for part in c.get("classname", "").split(".") if part.startswith("test_")}
    assert own <= ran, f"colcon test ran {sorted(ran)}, the package has {sorted(own)}"


@pytest.mark.parametrize("pkg", sorted(PACKAGES))
def test_package_registered_in_ament_index(pkg: str, install_dir: Path, ros_env: dict) -> None:
    prefix = install_dir / pkg
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
    assert marker.exists(), f"{pkg} is not in the ament index: {marker} missing"
    assert (prefix / "share" / pkg / "package.xml").is_file(), f"share/{pkg}/package.xml missing"
    # what `ros2 run` does first: find the package's prefix through AMENT_PREFIX_PATH
    from ament_index_python.packages import get_package_prefix

    with mock.patch.dict(os.environ, {"AMENT_PREFIX_PATH": ros_env["AMENT_PREFIX_PATH"]}):
        assert Path(get_package_prefix(pkg)).resolve() == prefix.resolve()


@pytest.mark.parametrize("pkg", PYTHON_PACKAGES)
def test_console_scripts_installed_for_ros2_run(pkg: str, install_dir: Path) -> None:
    """Every console_scripts entry is an executable in lib/<pkg>/ (where `ros2 run` looks),
    with a working interpreter, and its entry point resolves to a callable."""
    problems = []
    for exe, target in console_scripts(PACKAGES[pkg]).items():
        path = install_dir / pkg / "lib" / pkg / exe
        if not path.is_file():
            problems.append(f"{exe}: {path} missing (setup.cfg script_dir = $base/lib/{pkg}?)")
            continue
        if not os.access(path, os.X_OK):
            problems.append(f"{exe}: {path} is not executable")
        first = path.read_bytes().split(b"\n", 1)[0].decode(errors="replace")
        interpreter = first[2:].split()[0] if first.startswith("#!") and first[2:].split() else ""
        if not os.access(interpreter, os.X_OK):
            problems.append(f"{exe}: bad interpreter line {first!r}")
        module, _, attr = target.partition(":")
        try:
            obj = importlib.import_module(module.strip())
            for part in attr.strip().split(".") if attr.strip() else []:
                obj = getattr(obj, part)
            if not callable(obj):
                problems.append(f"{exe}: {target} is not callable")
        except (ImportError, AttributeError) as exc:
            problems.append(f"{exe}: entry point {target} does not resolve: {exc!r}")
    assert not problems, f"{pkg}:\n" + "\n".join(problems)


# --- softarm_interfaces/srv/SetTarget (docs/DESIGN.md §10; fields may be added, not renamed) ---

SPEC_REQUEST = {
    "amplitude_x": "double",
    "amplitude_y": "double",
    "amplitude_z": "double",
    "phase_yx": "double",
    "phase_zx": "double",
    "mode": "string",
    "max_iterations": "uint32",
    "tolerance": "double",
    "wait": "boolean",
}
SPEC_RESPONSE = {
    "success": "boolean",
    "message": "string",
    "achieved": "double[5]",
    "error": "double",
    "iterations": "uint32",
    "cpg_params": "sequence<double>",
}


def echo_handle(req: Any, resp: Any) -> Any:
    """SetTarget handler that echoes the request into the response."""
    resp.success = req.mode in ("", "reproduce", "learn")
    resp.message = "echo " + req.mode
    resp.achieved = [
        req.amplitude_x,
        req.amplitude_y,
        req.amplitude_z,
        req.phase_yx,
        req.phase_zx,
    ]
    resp.error = req.tolerance
    resp.iterations = req.max_iterations
    resp.cpg_params = [1.0, 2.0, 3.0, 4.0, 5.0] if req.wait else [0.0] * 5
    return resp


# The echo server as a standalone script (for a subprocess); argv[1] = service name.
ECHO_SERVER = (
    "from typing import Any\n"
    + inspect.getsource(echo_handle)
    + """
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from softarm_interfaces.srv import SetTarget

rclpy.init()
node = rclpy.create_node("set_target_echo")
node.create_service(SetTarget, sys.argv[1], echo_handle)
print("ready", flush=True)
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
finally:
    rclpy.try_shutdown()
"""
)


def _request() -> Any:
    from softarm_interfaces.srv import SetTarget

    return SetTarget.Request(
        amplitude_x=0.02, amplitude_y=0.01, amplitude_z=0.005, phase_yx=0.5, phase_zx=-1.0,
        mode="learn", max_iterations=7, tolerance=1e-3, wait=True,
    )  # fmt: skip


def _check_echo(resp: Any) -> None:
    assert resp.success and resp.message == "echo learn"
    assert list(resp.achieved) == pytest.approx([0.02, 0.01, 0.005, 0.5, -1.0])
    assert resp.error == pytest.approx(1e-3) and resp.iterations == 7
    assert list(resp.cpg_params) == [1.0, 2.0, 3.0, 4.0, 5.0]


def test_set_target_fields_match_spec(install_dir: Path) -> None:
    from softarm_interfaces.srv import SetTarget

    req = SetTarget.Request.get_fields_and_field_types()
    resp = SetTarget.Response.get_fields_and_field_types()
    assert {k: req.get(k) for k in SPEC_REQUEST} == SPEC_REQUEST
    assert {k: resp.get(k) for k in SPEC_RESPONSE} == SPEC_RESPONSE


def test_activation_commands_make_set_target_importable(install_dir: Path) -> None:
    """The documented activation works from a bare environment."""
    if not (helpers.VENV_DIR / "bin" / "activate").is_file():
        pytest.skip("no .venv (e.g. the rig, with apt's ROS 2): the venv activation does not apply")
    env = {"HOME": os.environ.get("HOME", "/tmp"), "PATH": "/usr/bin:/bin"}
    env.update(helpers.dds_isolation_env())
    cmd = (
        "source .venv/bin/activate && source ros_ws/install/setup.bash && "
        'python -c "from softarm_interfaces.srv import SetTarget; print(SetTarget.__name__)"'
    )
    out = subprocess.run(
        ["bash", "-c", cmd],
        cwd=helpers.REPO_ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert out.returncode == 0 and out.stdout.strip() == "SetTarget", out.stderr


def test_set_target_round_trip_in_process(rclpy_node: Any) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from softarm_interfaces.srv import SetTarget

    name = "/softarm/test/set_target_local"
    server = rclpy.create_node("set_target_echo_local")
    server.create_service(SetTarget, name, echo_handle)
    executor = SingleThreadedExecutor()
    executor.add_node(server)
    executor.add_node(rclpy_node)
    try:
        resp = helpers.call_service(rclpy_node, SetTarget, name, _request(), timeout=30, spinner=executor)
        _check_echo(resp)
    finally:
        executor.shutdown()
        server.destroy_node()


def test_set_target_round_trip_across_processes(
    rclpy_node: Any, ros_env: dict, process_manager: helpers.ProcessManager
) -> None:
    from softarm_interfaces.srv import SetTarget

    name = "/softarm/test/set_target_echo"
    server = process_manager.start([sys.executable, "-c", ECHO_SERVER, name], ros_env)

    def server_ready() -> bool:
        assert server.poll() is None, f"server died:\n{process_manager.output(server)}"
        return "ready" in process_manager.output(server)

    helpers.wait_for(server_ready, timeout=60, message="echo server to start")
    resp = helpers.call_service(rclpy_node, SetTarget, name, _request(), timeout=30)
    _check_echo(resp)
    # a clean SIGINT shutdown, which is what ProcessManager tries first
    assert process_manager.stop(server) == 0, process_manager.output(server)


# --- self-tests of the shared helpers --------------------------------------------------------


def test_dds_isolation_applied(ros_env: dict) -> None:
    for env in (os.environ, ros_env):
        assert 1 <= int(env["ROS_DOMAIN_ID"]) <= 101
        assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
        assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp"
        assert "ROS_LOCALHOST_ONLY" not in env


def test_wait_for_returns_value_and_times_out_clearly() -> None:
    calls = iter([0, 0, 42])
    assert helpers.wait_for(lambda: next(calls), timeout=5, interval=0.001) == 42
    with pytest.raises(helpers.WaitTimeout, match=r"after 0.05 s waiting for: the moon"):
        helpers.wait_for(lambda: False, timeout=0.05, interval=0.01, message="the moon")


def test_process_manager_escalates_to_sigkill(
    process_manager: helpers.ProcessManager,
) -> None:
    stubborn = (
        "import signal, time\n"
        "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
        "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
        "print('ready', flush=True)\n"
        "time.sleep(120)\n"
    )
    proc = process_manager.start([sys.executable, "-c", stubborn], name="stubborn")
    helpers.wait_for(lambda: "ready" in process_manager.output(proc), timeout=30)
    assert process_manager.stop(proc, timeout=0.2) == -signal.SIGKILL
