"""The emulated devices' quirks (emulators/quirks.py): the servo's position loop, speed and
current limit, the tracker's lost records and the adapter's latency, as the driver sees them."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.emulators.pty_device import wait_until as wait_for
from softarm_drivers.emulators.quirks import DeviceQuirks
from softarm_drivers.emulators.trakstar_emulator import TrakstarEmulator
from softarm_drivers.trakstar import TrakstarConfig, TrakstarReader

pytestmark = pytest.mark.unit


class _Log:
    def info(self, msg: str) -> None: ...
    def warning(self, msg: str) -> None: ...
    def error(self, msg: str) -> None: ...


def _servo(emu: DynamixelEmulator, goal: int) -> None:
    s = emu.servos[1]
    s.table[dp.ADDR_TORQUE_ENABLE] = 1
    s.set_i32(dp.ADDR_GOAL_POSITION, goal)


def _run(emu: DynamixelEmulator, seconds: float, dt: float = 0.002) -> list[float]:
    """Tick the emulator by hand (its thread not started): a simulated clock, no waiting."""
    t, positions = emu._last_step, []
    for _ in range(round(seconds / dt)):
        t += dt
        emu.tick(t)
        positions.append(float(emu.present_positions()[0]))
    return positions


def test_the_position_loop_is_a_lag_with_a_speed_limit() -> None:
    emu = DynamixelEmulator([1], lag_tau=0.02, max_speed_rps=1.0)
    try:
        _servo(emu, 4096)  # one turn away
        p = _run(emu, 1.5)
        steps = np.diff([0.0, *p])
        assert steps.max() <= 4096 * 1.0 * 0.002 * 1.001 + 1e-9  # never faster than 1 rev/s
        assert p[round(0.5 / 0.002)] < 4096 * 0.55  # half a second: about half way, slew-limited
        assert p[-1] == pytest.approx(4096, abs=1)  # then the lag closes in
    finally:
        emu.stop()


def test_the_current_limit_caps_the_servo() -> None:
    # A tendon that pulls back harder the further the servo winds it: 1 A per 1000 ticks.
    position = {"p": 0.0}
    loop = {"lag_tau": 0.02, "max_speed_rps": 1.0}  # at most 8 ticks per 2 ms tick
    emu = DynamixelEmulator([1], current_limit_a=0.5, load_fn=lambda: [position["p"] / 1000.0], **loop)
    free = DynamixelEmulator([1], **loop)
    try:
        for e in (emu, free):
            _servo(e, 2000)
        for _ in range(600):
            position["p"] = float(emu.present_positions()[0])
            _run(emu, 0.002)
        _run(free, 1.2)
        assert free.present_positions()[0] == pytest.approx(2000, abs=1)  # no limit: at the goal
        stalled = emu.present_positions()[0]
        assert 500 <= stalled < 520, stalled  # stopped where the load reached 0.5 A
        assert emu.present_currents()[0] == pytest.approx(0.5, abs=0.01)  # reports the cap
        limit = int.from_bytes(emu.read_table(1, 38, 2), "little")
        assert limit * 0.00269 == pytest.approx(0.5, abs=0.003)  # in its Current Limit register
    finally:
        emu.stop()
        free.stop()


def _reader_against(emu: TrakstarEmulator) -> tuple[TrakstarReader, list[tuple[float, np.ndarray]], threading.Lock]:
    got: list[tuple[float, np.ndarray]] = []
    lock = threading.Lock()

    def on_sample(sample, t: float) -> None:
        with lock:
            got.append((t, np.asarray(sample.position)))

    reader = TrakstarReader(TrakstarConfig(emu.link_path, rate_hz=80.0, timeout=0.5), on_sample, _Log())
    reader.start()
    return reader, got, lock


def _moving(t: float) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    return (0.3, 0.0, 0.01 + 0.02 * t), (1.0, 0.0, 0.0, 0.0)  # each record its own z


def test_the_adapter_latency_shows_in_the_stamps() -> None:
    latency = 0.1
    emu = TrakstarEmulator(_moving, latency_s=latency).start()
    reader, got, lock = _reader_against(emu)
    try:
        wait_for(lambda: len(got) > 40, 10, "40 samples")
    finally:
        reader.stop()
        emu.stop()
    sent_t = np.array([t for t, _ in emu.sent])
    sent_z = np.array([p[2] for _, p in emu.sent])
    with lock:
        lags = [t - sent_t[np.argmin(np.abs(sent_z - p[2]))] for t, p in got[5:]]
    # Stamped when the bytes arrive: at least the adapter's latency after the measurement.
    assert np.median(lags) >= 0.95 * latency, lags


def test_lost_records_are_lost_whole_and_the_stream_goes_on() -> None:
    emu = TrakstarEmulator(_moving, drop_rate=0.3, seed=1).start()
    reader, got, lock = _reader_against(emu)
    try:
        wait_for(lambda: len(got) > 60 and emu.records_dropped > 10, 10, "samples and lost records")
    finally:
        reader.stop()
        emu.stop()
    s = reader.stats
    assert s.reconnects == 0 and s.truncated_records == 0 and s.skipped_bytes == 0  # nothing to resync
    with lock:
        times = [t for t, _ in got]
    assert np.all(np.diff(times) > 0)


def test_quirks_are_checked_and_ideal_is_all_off() -> None:
    assert all(v == 0 for v in DeviceQuirks.ideal().__dict__.values())
    with pytest.raises(ValueError, match="tracker_drop_rate"):
        DeviceQuirks(tracker_drop_rate=1.0)
    with pytest.raises(ValueError, match="servo_lag_s"):
        DeviceQuirks(servo_lag_s=-1.0)
