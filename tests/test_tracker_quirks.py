"""tracker_node against a trakSTAR that loses records and sits behind a slow USB-serial adapter
(the emulator's quirks, softarm_drivers/emulators/quirks.py): it publishes on, in order, without
reconnecting or counting a lost record as a broken one.

The latency stays below the 50 ms of quiet that TrakstarDevice.configure waits for after POINT:
from 50 ms on, the POINT record arrives after that wait and its bytes are read as the EXAMINE
VALUE replies (false configuration warnings, 4 stray bytes)."""

from __future__ import annotations

import pytest

from drivers_support import NodeProcess, RosProbe, diag_status, diag_values, wait_for
from softarm_drivers.emulators.trakstar_emulator import TrakstarEmulator
from softarm_ros.stamps import stamp_to_seconds

pytestmark = pytest.mark.drivers

geometry_msgs = pytest.importorskip("geometry_msgs.msg")  # needs the ROS environment
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402

STARTUP = 20.0  # s, generous: rclpy start-up on a loaded 2-core machine
TRACKER = "softarm/tracker_node: trakSTAR"


def test_tracker_node_survives_lost_records_behind_a_slow_adapter() -> None:
    probe = RosProbe("tracker_quirks_probe")
    emu = TrakstarEmulator(drop_rate=0.3, latency_s=0.03, seed=2).start()
    poses = probe.subscribe(PoseStamped, "/softarm/tracker/pose")
    diags = probe.subscribe(DiagnosticArray, "/diagnostics")
    node = NodeProcess("tracker_node", {"port": emu.link_path, "timeout": 0.5, "diagnostic_period": 0.25})
    try:
        wait_for(lambda: poses.count() > 80 or not node.alive(), STARTUP, "80 poses")
        assert node.alive(), node.output()
        assert emu.records_dropped > 10  # the quirk was there
        wait_for(lambda: diag_status(diags, TRACKER) is not None, STARTUP, "tracker diagnostics")
        values = diag_values(diag_status(diags, TRACKER))
    finally:
        node.close()
        emu.stop()
        probe.close()
    assert values["state"] == "streaming" and values["reconnects"] == "0", values
    assert values["truncated_records"] == "0" and values["skipped_bytes"] == "0", values  # lost, not broken
    stamps = [stamp_to_seconds(m.header.stamp) for m in poses.messages()]
    assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamps must increase"
