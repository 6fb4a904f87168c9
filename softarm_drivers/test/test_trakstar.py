"""trakSTAR protocol (pure) and serial device class against the pty emulator."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from softarm_drivers import trakstar_protocol as tp
from softarm_drivers.emulators.pty_device import wait_until as wait_for
from softarm_drivers.emulators.trakstar_emulator import TrakstarEmulator
from softarm_drivers.trakstar import TrakstarConfig, TrakstarDevice, TrakstarReader, stream_times

pytestmark = pytest.mark.unit

# Position LSB after the two dropped bits: 4 / 32768 of full scale.
POS_LSB_36 = 36 * tp.INCH * 4 / 32768
QUAT_LSB = 4 / 32768

# ---------------------------------------------------------------- published worked example


def test_ascension_worked_example_bytes() -> None:
    # Ascension's "Position/Orientation Data Format" example: words 0x1122, 0x3344, 0x5566 are
    # transmitted as C8 08 51 19 59 2A (phasing bit on the first byte only; 2 LSBs dropped).
    words = [0x1122, 0x3344, 0x5566]
    sent = b"".join(tp.encode_word(w, first=(i == 0)) for i, w in enumerate(words))
    assert sent == bytes.fromhex("C8 08 51 19 59 2A")
    decoded = [tp.decode_word(sent[2 * i], sent[2 * i + 1]) for i in range(3)]
    assert decoded == [w & ~0x3 for w in words]


def test_spec_command_bytes() -> None:
    assert tp.measurement_rate_command(80.0) == bytes.fromhex("50 07 00 50")  # 80*256 = 0x5000 LE
    assert tp.scaling_command(36) == bytes.fromhex("50 03 00 00")
    assert tp.scaling_command(72) == bytes.fromhex("50 03 01 00")
    assert tp.hemisphere_command("upper") == bytes.fromhex("4C 0C 01")
    assert tp.addressed(bytes((tp.CMD_POINT,)), 2) == bytes.fromhex("F2 42")
    assert tp.addressed(bytes((tp.CMD_POINT,)), 0) == b"B"
    with pytest.raises(ValueError):
        tp.measurement_rate_command(300.0)


# ---------------------------------------------------------------- round trips

words16 = st.integers(-32768, 32767)


@given(words16, st.booleans())
def test_word_round_trip(word: int, first: bool) -> None:
    b = tp.encode_word(word, first)
    assert bool(b[0] & 0x80) == first and not b[1] & 0x80
    assert tp.decode_word(*b) == word & ~0x3


unit_quats = (
    st.tuples(*[st.floats(-1, 1)] * 4)
    .filter(lambda q: 0.2 < math.sqrt(sum(c * c for c in q)))
    .map(lambda q: tuple(np.array(q) / np.linalg.norm(q)))
)
positions = st.tuples(*[st.floats(-0.9, 0.9)] * 3)


@given(positions, unit_quats, st.sampled_from([36, 72]))
def test_record_round_trip_quaternion(pos: tuple, q: tuple, rng: int) -> None:
    data = tp.encode_record(pos, q, tp.POSITION_QUATERNION, rng)
    assert len(data) == 14
    s = tp.decode_record(data, tp.POSITION_QUATERNION, rng)
    assert s is not None
    lsb = rng * tp.INCH * 4 / 32768
    assert np.allclose(s.position, pos, atol=lsb)
    assert np.allclose(s.quaternion, q, atol=3 * QUAT_LSB)


@given(positions, unit_quats)
def test_record_round_trip_angles(pos: tuple, q: tuple) -> None:
    data = tp.encode_record(pos, q, tp.POSITION_ANGLES)
    assert len(data) == 12
    s = tp.decode_record(data, tp.POSITION_ANGLES)
    assert s is not None
    assert np.allclose(s.position, pos, atol=POS_LSB_36)
    # Same rotation (q and -q are equal), within angle quantisation, away from gimbal lock.
    if abs(tp.angles_from_quat(q)[1]) < 1.4:
        assert abs(abs(float(np.dot(s.quaternion, q))) - 1.0) < 1e-3


def test_group_mode_address_byte() -> None:
    data = tp.encode_record((0.1, 0.2, 0.3), (1, 0, 0, 0), address=5)
    dec = tp.StreamDecoder(group_mode=True, address=5)
    (s,) = dec.feed(data)
    assert s.address == 5
    assert tp.StreamDecoder(group_mode=True, address=6).feed(data) == []


# ---------------------------------------------------------------- resynchronisation

REC = tp.encode_record((0.25, -0.1, 0.05), (0.5, 0.5, 0.5, 0.5))


def test_decoder_resyncs_after_garbage_truncation_and_misalignment() -> None:
    dec = tp.StreamDecoder()
    stream = b"\x01\x02\x7f" + REC[:5] + REC + REC[1:] + REC + b"\xff\xff" + REC
    samples = dec.feed(stream)
    # The second REC is followed by a headless record, so it cannot be confirmed: dropped.
    assert len(samples) == 2 and dec.overlong == 1
    assert all(np.allclose(s.position, (0.25, -0.1, 0.05), atol=POS_LSB_36) for s in samples)
    assert dec.truncated >= 2 and dec.skipped_bytes > 0


def test_decoder_byte_at_a_time_equals_bulk() -> None:
    stream = REC * 3 + b"\x10" + REC
    bulk = tp.StreamDecoder().feed(stream)
    dec = tp.StreamDecoder()
    single = [s for b in stream for s in dec.feed(bytes((b,)), flush=False)] + dec.feed(b"")
    assert bulk == single and len(bulk) == 3  # the REC before the stray byte is unconfirmed


def _valid(s: tp.Sample, rng: int = 36) -> bool:
    full = rng * tp.INCH
    return (
        all(math.isfinite(c) and abs(c) <= full for c in s.position)
        and abs(math.sqrt(sum(c * c for c in s.quaternion)) - 1.0) < 1e-9
    )


@settings(max_examples=300)
@given(
    st.binary(max_size=400),
    st.sampled_from(list(tp.RECORD_FORMATS.values())),
    st.booleans(),
)
def test_fuzz_arbitrary_bytes_never_raise_never_invalid(data: bytes, fmt: tp.RecordFormat, group: bool) -> None:
    for s in tp.StreamDecoder(fmt, group_mode=group).feed(data):
        assert _valid(s)


@settings(max_examples=200)
@given(
    st.lists(st.tuples(positions, unit_quats), min_size=1, max_size=6),
    st.lists(st.binary(max_size=13), min_size=7, max_size=7),
)
def test_fuzz_short_garbage_between_records_never_yields_a_sample(records: list, garbage: list) -> None:
    # Line noise shorter than a record, between records, never produces a sample of its own:
    # the output is the records, in order, less those the noise right after them made
    # unconfirmable; a record followed by a phasing byte or the end is always recovered.
    # x = 0.1 * index keeps the records distinct, so samples map to records unambiguously.
    encoded = [tp.encode_record((0.1 * i, p[1], p[2]), q) for i, (p, q) in enumerate(records)]
    stream = garbage[0] + b"".join(r + g for r, g in zip(encoded, garbage[1:], strict=False))
    samples = tp.StreamDecoder().feed(stream)
    expected = [tp.decode_record(r) for r in encoded]
    sure = [not g or bool(g[0] & 0x80) for g in garbage[1 : len(expected) + 1]]
    k = 0
    for e, must in zip(expected, sure, strict=True):
        if k < len(samples) and samples[k] == e:
            k += 1
        else:
            assert not must
    assert k == len(samples)


def test_decoder_rejects_truncated_plus_headless_merge() -> None:
    # A 4-byte fragment with a phasing byte, then a record that lost its first byte: the merged
    # 14 bytes are well phased, but the bytes after them are not a record start.
    other = tp.encode_record((-0.4, 0.3, 0.2), (0.0, 1.0, 0.0, 0.0))
    dec = tp.StreamDecoder()
    assert dec.feed(REC + b"\x85\x11\x7f\x00" + other[1:] + REC) == [tp.decode_record(REC)] * 2
    assert dec.overlong + dec.rejected == 1


@settings(max_examples=200)
@given(st.lists(st.tuples(positions, unit_quats, st.integers(0, 14)), min_size=1, max_size=6))
def test_fuzz_truncated_records_are_dropped_not_merged(records: list) -> None:
    # Each record cut to k bytes (14 = intact): exactly the intact ones come out.
    stream, expected = b"", []
    for p, q, k in records:
        r = tp.encode_record(p, q)
        stream += r[:k]
        if k == 14:
            expected.append(tp.decode_record(r))
    stream += REC  # a final record flushes nothing but proves the decoder is in sync
    assert tp.StreamDecoder().feed(stream) == [*expected, tp.decode_record(REC)]


# ---------------------------------------------------------------- device class vs emulator

POSE = ((0.3, -0.05, 0.1), (math.cos(0.3), math.sin(0.3), 0.0, 0.0))


def _collect(device: TrakstarDevice, n: int, timeout: float = 3.0) -> list[tp.Sample]:
    got: list[tp.Sample] = []
    wait_for(
        lambda: got.extend(device.read_samples()) or len(got) >= n,
        timeout,
        f"{n} samples",
    )
    return got


@pytest.mark.parametrize(
    ("fmt", "rng", "hemisphere", "address"),
    [("position_quaternion", 36, "forward", 0), ("position_angles", 72, "upper", 3)],
)
def test_device_configures_and_streams(fmt: str, rng: int, hemisphere: str, address: int) -> None:
    with TrakstarEmulator(lambda t: POSE, address=address) as emu:
        cfg = TrakstarConfig(
            emu.link_path,
            rate_hz=100.0,
            range_inches=rng,
            hemisphere=hemisphere,
            record_format=fmt,
            address=address,
        )
        dev = TrakstarDevice(cfg)
        dev.open()
        try:
            assert dev.configure() == []  # EXAMINE VALUE confirms scaling and rate
            assert (emu.fmt.name, emu.range_inches, emu.rate_hz, emu.hemisphere) == (
                fmt,
                rng,
                100.0,
                hemisphere,
            )
            dev.start_stream()
            samples = _collect(dev, 20)
            lsb = rng * tp.INCH * 4 / 32768
            for s in samples:
                assert np.allclose(s.position, POSE[0], atol=lsb)
                assert abs(abs(float(np.dot(s.quaternion, POSE[1]))) - 1.0) < 1e-4
        finally:
            dev.close()


def test_device_poll_mode_point_gives_one_record() -> None:
    with TrakstarEmulator(lambda t: POSE) as emu:
        dev = TrakstarDevice(TrakstarConfig(emu.link_path, mode="poll"))
        dev.open()
        try:
            dev.configure()
            assert not emu.streaming
            for _ in range(3):
                dev.request_point()
                assert len(_collect(dev, 1)) == 1
        finally:
            dev.close()


def test_reader_survives_faults_and_reconnects() -> None:
    samples: list[tp.Sample] = []
    lock = threading.Lock()

    times: list[float] = []

    def on_sample(s: tp.Sample, t: float) -> None:
        with lock:
            samples.append(s)
            times.append(t)

    class Log:
        def __init__(self) -> None:
            self.lines: list[str] = []

        def info(self, m: str) -> None:
            self.lines.append(m)

        warning = error = info

    def count() -> int:
        with lock:
            return len(samples)

    with TrakstarEmulator(lambda t: POSE) as emu:
        cfg = TrakstarConfig(
            emu.link_path,
            rate_hz=100.0,
            timeout=0.3,
            reconnect_min=0.1,
            reconnect_max=0.4,
        )
        reader = TrakstarReader(cfg, on_sample, Log())
        reader.start()
        try:
            wait_for(lambda: count() > 10, 5, "first samples")
            for _ in range(5):
                emu.inject(b"\x81\x02\x03")
                emu.truncate_next(7)
                emu.misalign_next()
                n = count()
                wait_for(lambda n=n: count() > n + 3, 3, "samples after corruption")
            emu.silent = True
            wait_for(
                lambda: reader.stats.state in ("silent", "connecting"),
                3,
                "silence detected",
            )
            emu.silent = False
            n = count()
            wait_for(lambda: count() > n + 10, 5, "samples after silence")
            emu.unplug()
            wait_for(
                lambda: reader.stats.state in ("disconnected", "connecting"),
                3,
                "unplug detected",
            )
            emu.replug()
            n = count()
            wait_for(lambda: count() > n + 10, 5, "samples after replug")
            assert reader.stats.reconnects >= 2
            assert reader.stats.truncated_records > 0 and reader.stats.skipped_bytes > 0
        finally:
            reader.stop()
        with lock:
            assert all(np.allclose(s.position, POSE[0], atol=POS_LSB_36) for s in samples)
            assert np.all(np.diff(times) > 0), "measurement times must increase"


def test_rig_tracker_follows_motor_goals() -> None:
    # The emulated rig: goals written through the motor backend move the tracked tip.
    from softarm_drivers.emulators.rig import EmulatedRig
    from softarm_drivers.motor_backend import DynamixelBackend

    def tip(x: np.ndarray) -> tuple:
        return (float(x[0]), float(x[1]), 0.25 - float(x[2])), (1.0, 0.0, 0.0, 0.0)

    rig = EmulatedRig(tip).start()
    motors = DynamixelBackend(rig.dynamixel.link_path, 57600, [1, 2, 3])
    tracker = TrakstarDevice(TrakstarConfig(rig.trakstar.link_path, rate_hz=100.0))
    try:
        motors.open()
        motors.set_torque(True)
        target = np.array([0.01, 0.02, 0.03])
        motors.write_goals(rig.tendon_map.to_ticks(target))
        tracker.open()
        tracker.configure()
        tracker.start_stream()
        want = (0.01, 0.02, 0.22)
        wait_for(
            lambda: any(np.allclose(s.position, want, atol=5e-4) for s in tracker.read_samples()),
            3,
            "tip at the commanded tendons",
        )
    finally:
        tracker.close()
        motors.close()
        rig.stop()


def test_records_read_together_are_back_dated_a_period_apart() -> None:
    # Three records in one read at t = 10 s, 80 Hz: measured 1/80 s apart, the last at 10 s.
    assert stream_times(10.0, 3, 1 / 80, after=9.0) == pytest.approx([10 - 2 / 80, 10 - 1 / 80, 10.0])
    # One record: its arrival.
    assert stream_times(10.0, 1, 1 / 80, after=9.99) == [10.0]
    # Back-dating would reach the previous record's time: share (after, now] evenly instead.
    times = stream_times(10.0, 4, 1 / 80, after=9.98)
    assert times == pytest.approx([9.985, 9.99, 9.995, 10.0])
    assert stream_times(10.0, 0, 1 / 80, after=9.0) == []
