"""Dynamixel Protocol 2.0 (pure), tendon map, and the SDK backend against the pty emulator."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softarm_drivers import dynamixel_protocol as dp
from softarm_drivers.emulators.dynamixel_emulator import DynamixelEmulator
from softarm_drivers.emulators.pty_device import wait_until as wait_for
from softarm_drivers.motor_backend import DynamixelBackend, MotorError
from softarm_drivers.tendon_map import TendonMap

pytestmark = pytest.mark.unit

# ---------------------------------------------------------------- e-Manual example packets


def u32(v: int) -> bytes:
    return int(v).to_bytes(4, "little", signed=True)


# ROBOTIS e-Manual, DYNAMIXEL Protocol 2.0, instruction examples (with their CRC bytes).
EMANUAL = [
    (dp.ping(1), "FF FF FD 00 01 03 00 01 19 4E"),
    (
        dp.build_status(1, 0, bytes((0x06, 0x04, 0x26))),
        "FF FF FD 00 01 07 00 55 00 06 04 26 65 5D",
    ),
    (dp.read(1, 132, 4), "FF FF FD 00 01 07 00 02 84 00 04 00 1D 15"),
    (dp.build_status(1, 0, u32(166)), "FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0"),
    (dp.write(1, 116, u32(512)), "FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89"),
    (dp.build_status(1, 0), "FF FF FD 00 01 04 00 55 00 A1 0C"),
    (dp.sync_read([1, 2], 132, 4), "FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA"),
    (dp.build_status(2, 0, u32(2079)), "FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE"),
    (
        dp.sync_write(116, 4, {1: u32(150), 2: u32(170)}),
        "FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87",
    ),
]


@pytest.mark.parametrize(("packet", "expected"), EMANUAL)
def test_emanual_packets(packet: bytes, expected: str) -> None:
    assert packet == bytes.fromhex(expected)
    (parsed,) = dp.PacketParser().feed(packet)
    assert parsed.dxl_id == packet[4] and parsed.instruction == packet[7]


def test_crc_matches_sdk_table() -> None:
    from dynamixel_sdk import Protocol2PacketHandler

    data = bytes(range(256))
    assert dp.crc16(data) == Protocol2PacketHandler().updateCRC(0, list(data), len(data))


def test_byte_stuffing() -> None:
    # FF FF FD inside the parameters gets an extra FD, counted in LENGTH, covered by the CRC.
    pkt = dp.write(1, 0x0010, b"\xff\xff\xfd\x01")
    assert b"\xff\xff\xfd\xfd\x01" in pkt
    assert int.from_bytes(pkt[5:7], "little") == len(pkt) - 7
    (parsed,) = dp.PacketParser().feed(pkt)
    assert parsed.params == b"\x10\x00\xff\xff\xfd\x01"


@given(st.binary(max_size=64))
def test_stuff_round_trip(body: bytes) -> None:
    stuffed = dp.stuff(body)
    assert dp.unstuff(stuffed) == body
    assert b"\xff\xff\xfd\x00" not in stuffed or b"\xff\xff\xfd\x00" in body[:0]


@given(st.integers(0, 252), st.integers(0, 255), st.binary(max_size=80))
def test_build_parse_round_trip(dxl_id: int, inst: int, params: bytes) -> None:
    (p,) = dp.PacketParser().feed(dp.build_packet(dxl_id, inst, params))
    assert (p.dxl_id, p.instruction, p.params) == (dxl_id, inst, params)


@settings(max_examples=300)
@given(st.binary(max_size=300))
def test_fuzz_parser_never_raises_yields_only_crc_valid(data: bytes) -> None:
    for p in dp.PacketParser().feed(data):
        rebuilt = dp.build_packet(p.dxl_id, p.instruction, p.params)
        assert rebuilt in data  # only packets really present (CRC-checked) come out


@settings(max_examples=200)
@given(
    st.lists(st.tuples(st.integers(0, 252), st.binary(max_size=20)), min_size=1, max_size=5),
    st.lists(
        st.binary(max_size=30).filter(lambda g: b"\xff" not in g),
        min_size=6,
        max_size=6,
    ),
)
def test_fuzz_packets_between_garbage_all_found(packets: list, garbage: list) -> None:
    built = [dp.build_status(i, 0, d) for i, d in packets]
    stream = garbage[0] + b"".join(p + g for p, g in zip(built, garbage[1:], strict=False))
    parser = dp.PacketParser()
    out = [p for k in range(0, len(stream), 7) for p in parser.feed(stream[k : k + 7])]
    assert [(p.dxl_id, p.data) for p in out] == [(i, d) for i, d in packets]


# ---------------------------------------------------------------- tendon map

maps = st.builds(
    TendonMap,
    st.sampled_from([4096, 1024, 4000]),
    st.floats(0.002, 0.05),
    st.lists(st.integers(-100000, 100000), min_size=3, max_size=3),
    st.lists(st.sampled_from([1, -1]), min_size=3, max_size=3),
)


@given(maps, st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3))
def test_tendon_map_round_trip(m: TendonMap, x: list) -> None:
    assert np.allclose(m.to_metres(m.to_ticks(x)), x, atol=m.metres_per_tick / 2 + 1e-12)


def test_tendon_map_scale_and_clamp() -> None:
    m = TendonMap(4096, 0.01, (100, 0, 0), (1, -1, 1), (0, 0, 0), (0.04, 0.04, 0.04))
    assert np.allclose(m.to_metres([100 + 4096, -4096, 0]), [2 * np.pi * 0.01, 2 * np.pi * 0.01, 0])
    assert np.allclose(m.clamp([-1, 0.02, 9]), [0, 0.02, 0.04])
    with pytest.raises(ValueError):
        TendonMap(spool_radius=-1.0)
    with pytest.raises(ValueError):
        TendonMap(directions=(1, 2, 1))


# ---------------------------------------------------------------- backend vs emulator


@pytest.fixture
def bus():
    emu = DynamixelEmulator(initial_positions=[100, -200, 300]).start()
    backend = DynamixelBackend(emu.link_path, 57600, [1, 2, 3], operating_mode=4)
    backend.open()
    yield emu, backend
    backend.close()
    emu.stop()


def test_backend_open_configures(bus) -> None:
    emu, b = bus
    assert b.models == {1: 1060, 2: 1060, 3: 1060}
    assert all(emu.read_table(i, dp.ADDR_OPERATING_MODE, 1) == b"\x04" for i in (1, 2, 3))
    assert emu.torque_enabled() == [False] * 3
    assert b.read_positions().tolist() == [100, -200, 300]


def test_backend_goals_torque_and_present(bus) -> None:
    emu, b = bus
    b.write_goals([1000, -2000, 3000])  # sync write: no status packet, so wait for it to land
    wait_for(lambda: emu.goal_positions().tolist() == [1000, -2000, 3000], 2, "goals written")
    b.set_torque(True)
    assert emu.torque_enabled() == [True] * 3
    wait_for(lambda: b.read_positions().tolist() == [1000, -2000, 3000], 2, "present = goal")
    with pytest.raises(MotorError, match="outside"):
        b.write_goals([2_000_000, 0, 0])
    b.set_torque(False)
    assert emu.torque_enabled() == [False] * 3


def test_backend_lag_follows_first_order() -> None:
    with DynamixelEmulator(lag_tau=0.2) as emu:
        b = DynamixelBackend(emu.link_path, 57600, [1, 2, 3])
        b.open()
        b.set_torque(True)
        b.write_goals([1000, 1000, 1000])
        t0 = time.monotonic()
        wait_for(lambda: b.read_positions()[0] > 600, 2, "lagged rise")
        assert time.monotonic() - t0 > 0.1  # ~0.2 s to reach 63 %
        b.close()


def test_backend_error_byte_raises_and_recovers(bus) -> None:
    emu, b = bus
    emu.inject_error(2, dp.ERR_DATA_RANGE)
    with pytest.raises(MotorError, match="ID 2.*range"):
        b.read_positions()
    assert b.read_positions().tolist() == [100, -200, 300]


def test_backend_hardware_alert_is_reported(bus) -> None:
    emu, b = bus
    emu.set_hardware_error(3, 0x04)  # overheating
    assert b.read_positions().tolist() == [100, -200, 300]  # data still valid
    assert b.read_hardware_errors() == {3: 0x04}
    with pytest.raises(MotorError, match="ID 3"):
        b.set_torque(True)  # cannot enable with an active hardware error
    emu.set_hardware_error(3, 0)
    b.read_positions()
    assert b.read_hardware_errors() == {}


def test_backend_garbage_corrupt_crc_and_silence(bus) -> None:
    emu, b = bus
    emu.inject(b"\x00\xff\xff\xfd\x00\x07junk")
    assert b.read_positions().tolist() == [100, -200, 300]
    emu.corrupt_next_crc()  # a corrupt reply is retried once (retries=1)...
    assert b.read_positions().tolist() == [100, -200, 300]
    assert b.retried == 1
    b.retries = 0  # ...and reported when retries run out
    emu.corrupt_next_crc()
    with pytest.raises(MotorError, match="Incorrect status packet"):
        b.read_positions()
    emu.silent = True
    with pytest.raises(MotorError, match="no status packet"):
        b.read_positions()
    emu.silent = False
    assert b.read_positions().tolist() == [100, -200, 300]


def test_backend_unplug_and_reopen(bus) -> None:
    emu, b = bus
    emu.unplug()
    with pytest.raises(MotorError) as e:
        b.read_positions()
    assert e.value.port_lost
    with pytest.raises(MotorError):
        b.open()
    emu.replug()
    b.open()
    assert b.read_positions().tolist() == [100, -200, 300]


def test_backend_missing_servo_fails_open() -> None:
    with DynamixelEmulator(ids=(1, 2)) as emu:
        b = DynamixelBackend(emu.link_path, 57600, [1, 2, 3])
        with pytest.raises(MotorError, match="ping"):
            b.open()
        assert not b.is_open
