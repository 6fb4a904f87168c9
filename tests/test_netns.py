"""The graph across two machines (issue 9, item 9), as two Linux network namespaces.

``rig`` namespace: pcc_rig_emulator + tracker_node + motor_node (the rig PC: devices and drivers).
``ws`` namespace: cpg_node + estimator_node + learner_node and this test's SetTarget client (the
learning workstation). The two are joined only by a veth pair on a /24 of their own, each with
its own loopback; DDS discovers over that subnet (ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET, a
domain of its own) and, with Fast DDS limited to UDPv4, every message between the halves
crosses the veth (shared memory would otherwise carry it: both halves share /dev/shm). Nothing
connects the namespaces to the host's network, so no DDS traffic leaves them.

A reproduce request for a held-out target, sent from the ws namespace, is answered end to end
(the policy's action reaches the emulated motors through motor_node, the tracker's poses come
back through tracker_node), and the veth counters show the traffic.

Needs root (CAP_NET_ADMIN, CAP_SYS_ADMIN for ``ip netns``) and iproute2; skipped with the reason
otherwise. The namespaces and the veth pair are removed at teardown, whatever happened.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np
import pytest
from graph_support import RIG_LAG_S, held_out, predicted_errors, start_backend, start_upper_graph

import helpers
from softarm_learner.policy import Policy
from softarm_learner.reward import error

SUFFIX = os.getpid() % 100000
RIG_NS, WS_NS = f"softarm_rig_{SUFFIX}", f"softarm_ws_{SUFFIX}"
RIG_IF, WS_IF = f"sarig{SUFFIX}", f"saws{SUFFIX}"  # interface names: at most 15 characters
SUBNET = f"10.{200 + SUFFIX % 50}.{SUFFIX % 250}"  # 10.x.y.0/24, unlikely to be in use
DOMAIN_ID = 150 + SUFFIX % 80  # 150..229: not the 1..101 of the other tests' loopback domains
CLIENT_TIMEOUT = 240.0

CLIENT = r'''
"""SetTarget (reproduce) from the ws namespace; prints the response as JSON."""
import json, sys
import rclpy
from softarm_interfaces.srv import SetTarget

target = [float(v) for v in sys.argv[1:6]]
rclpy.init()
node = rclpy.create_node("softarm_netns_client")
client = node.create_client(SetTarget, "/softarm/learner/set_target")
if not client.wait_for_service(timeout_sec=90.0):
    print(json.dumps({"error_text": "learner/set_target never appeared"}))
    sys.exit(3)
ax, ay, az, pyx, pzx = target
future = client.call_async(SetTarget.Request(amplitude_x=ax, amplitude_y=ay, amplitude_z=az, phase_yx=pyx,
                                             phase_zx=pzx, mode="reproduce", wait=True))
rclpy.spin_until_future_complete(node, future, timeout_sec=120.0)
if not future.done():
    print(json.dumps({"error_text": "no response within 120 s"}))
    sys.exit(4)
r = future.result()
print(json.dumps({"success": r.success, "message": r.message, "achieved": list(r.achieved), "error": r.error,
                  "iterations": r.iterations, "cpg_params": list(r.cpg_params)}))
node.destroy_node()
rclpy.try_shutdown()
'''


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


def _cannot_use_netns() -> str:
    """Why ``ip netns`` is unusable here ('' if it is)."""
    if sys.platform != "linux":
        return "network namespaces are Linux-only"
    if shutil.which("ip") is None:
        return "no `ip` (iproute2) on PATH"
    if os.geteuid() != 0:
        return "not root: `ip netns add` needs CAP_NET_ADMIN and CAP_SYS_ADMIN"
    probe = f"softarm_probe_{SUFFIX}"
    run = _ip("netns", "add", probe, check=False)
    if run.returncode != 0:
        return f"`ip netns add` is not permitted here: {run.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return ""


def _teardown() -> None:
    # Deleting a namespace destroys the veth end inside it, and with it its peer.
    for ns in (RIG_NS, WS_NS):
        _ip("netns", "del", ns, check=False)
    _ip("link", "del", RIG_IF, check=False)  # left in the root namespace if setup stopped half way


@pytest.fixture(scope="module")
def namespaces() -> Iterator[dict[str, str]]:
    """Two namespaces joined by a veth pair: {namespace: its address}."""
    reason = _cannot_use_netns()
    if reason:
        pytest.skip(reason)
    _teardown()  # a previous run killed before its teardown
    try:
        _ip("netns", "add", RIG_NS)
        _ip("netns", "add", WS_NS)
        _ip("link", "add", RIG_IF, "type", "veth", "peer", "name", WS_IF)
        addresses = {RIG_NS: f"{SUBNET}.1", WS_NS: f"{SUBNET}.2"}
        for ns, dev in ((RIG_NS, RIG_IF), (WS_NS, WS_IF)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addresses[ns]}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
            # DDS discovery is multicast (239.255.0.1): route it over the veth, the only way out.
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)
        ping = (
            subprocess.run(
                ["ip", "netns", "exec", WS_NS, "ping", "-c", "1", "-W", "5", addresses[RIG_NS]],
                capture_output=True,
                text=True,
                timeout=30,
            )
            if shutil.which("ping")
            else None
        )
        assert ping is None or ping.returncode == 0, ping.stdout + ping.stderr
        yield addresses
    finally:
        _teardown()
    assert RIG_NS not in _ip("netns", "list").stdout


class InNamespace:
    """A ProcessManager whose processes start in one network namespace (``ip netns exec NS ...``
    execs the command, so the process, its pid and its signals are the node's own)."""

    def __init__(self, procs: helpers.ProcessManager, ns: str) -> None:
        self.procs, self.ns = procs, ns

    def start(
        self,
        cmd: Sequence[str],
        env: Mapping[str, str] | None = None,
        *,
        cwd: str | Path | None = None,
        name: str | None = None,
    ) -> subprocess.Popen[bytes]:
        return self.procs.start(
            ["ip", "netns", "exec", self.ns, *cmd],
            env,
            cwd=cwd,
            name=f"{self.ns.split('_')[1]}-{name or Path(cmd[0]).name}",
        )

    def output(self, proc: subprocess.Popen[bytes]) -> str:
        return self.procs.output(proc)


def subnet_env(env: Mapping[str, str]) -> dict[str, str]:
    """The graph's environment on both "machines": discovery over the subnet, one domain, UDP only."""
    out = {k: v for k, v in env.items() if k not in helpers.DDS_UNSET}
    out.update(
        {
            "ROS_DOMAIN_ID": str(DOMAIN_ID),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
            # Both namespaces share /dev/shm: without this, Fast DDS would carry the data
            # over shared memory and only discovery over the veth.
            "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4",
        }
    )
    return out


def rx_bytes(ns: str, dev: str) -> int:
    run = subprocess.run(
        ["ip", "netns", "exec", ns, "cat", f"/sys/class/net/{dev}/statistics/rx_bytes"],
        capture_output=True,
        text=True,
        timeout=30,
        check=True,
    )
    return int(run.stdout)


def test_set_target_across_two_network_namespaces(
    namespaces: dict[str, str],
    process_manager: helpers.ProcessManager,
    install_dir: Path,
    env: dict[str, str],
    trained: Path,
    workspace: dict[str, np.ndarray],
    tmp_path: Path,
) -> None:
    graph_env = subnet_env(env)
    rig, ws = InNamespace(process_manager, RIG_NS), InNamespace(process_manager, WS_NS)
    start_backend("rig", rig, install_dir, graph_env, tmp_path)
    policy_file = trained / "policy.npz"
    # Returns once learner_node is ready, which needs cpg_node (same side) and the rig's topics.
    start_upper_graph(ws, install_dir, graph_env, policy_file, tmp_path / "scratch_policy.npz")
    before = rx_bytes(WS_NS, WS_IF), rx_bytes(RIG_NS, RIG_IF)

    target = held_out(workspace, 1)[0]
    script = tmp_path / "client.py"
    script.write_text(CLIENT)
    run = subprocess.run(
        ["ip", "netns", "exec", WS_NS, sys.executable, str(script), *map(repr, map(float, target))],
        env=graph_env,
        capture_output=True,
        text=True,
        timeout=CLIENT_TIMEOUT,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    resp = json.loads(run.stdout.strip().splitlines()[-1])

    policy = Policy.load(policy_file)
    assert resp["success"], resp["message"]
    assert resp["iterations"] == 1 and resp["message"].startswith("reproduced"), resp["message"]
    np.testing.assert_allclose(resp["cpg_params"], policy.predict(target), rtol=1e-9)
    achieved = np.array(resp["achieved"])
    assert np.all(np.isfinite(achieved))
    assert resp["error"] == pytest.approx(float(error(target, achieved, policy.amplitude_ranges)))
    # Measured through the emulated rig: the error the closed form predicts for its servo lag. The
    # rig runs on wall time, so a starved machine adds lag (0.058 against 0.029 seen at load 16);
    # a still arm or a wrong action is off by far more (~4, ~0.5).
    predicted = float(predicted_errors(policy, target[None], RIG_LAG_S)[0])
    assert resp["error"] == pytest.approx(predicted, abs=0.05)

    # The data went over the veth both ways: poses and joint_states to the workstation
    # (80 Hz poses + 50 Hz joint_states for seconds: far more than discovery's few kB), commands back.
    got_ws, got_rig = rx_bytes(WS_NS, WS_IF) - before[0], rx_bytes(RIG_NS, RIG_IF) - before[1]
    print(
        f"veth: {got_ws} bytes to the workstation, {got_rig} to the rig during the request; "
        f"error {resp['error']:.4f} (closed form {predicted:.4f})"
    )
    assert got_ws > 100_000 and got_rig > 50_000, (got_ws, got_rig)
