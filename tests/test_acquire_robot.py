"""The Create 2 Open Interface emulator on a pty, and the pycreate2-based robot client."""

from __future__ import annotations

import struct
import time

import pytest
import serial

from tagorder.acquire.calibration import drive_for, store_calibration
from tagorder.acquire.clock import Clock
from tagorder.acquire.robot import EncoderOdometry, Robot, RobotError, unwrap_counts
from tagorder.acquire.robot_emulator import (
    FLOOR_SLIP,
    GROUPS,
    MM_PER_COUNT,
    PACKET_SIZES,
    Create2Emulator,
)


def test_unwrap_counts_and_odometry_across_the_wrap():
    assert unwrap_counts(65530, 4) == 10
    assert unwrap_counts(4, 65530) == -10
    assert unwrap_counts(100, 200) == 100
    odo = EncoderOdometry()
    odo.update(65000, 65000)
    x = 0.0
    for k in range(1, 11):  # 10 steps of 100 counts, through 65535 -> 0
        c = (65000 + 100 * k) & 0xFFFF
        x, y, h = odo.update(c, c)
    assert x == pytest.approx(1000 * MM_PER_COUNT / 1000)
    assert y == 0.0 and h == 0.0
    odo.update((c + 50) & 0xFFFF, (c - 50) & 0xFFFF)  # spin in place: no translation
    assert odo.x_m == pytest.approx(x) and odo.heading_rad < 0


def test_packet_group_100_is_80_bytes_as_pycreate2_expects():
    assert sum(PACKET_SIZES[p] for p in GROUPS[100]) == 80


def _raw(emu):
    s = serial.Serial(emu.path, 115200, timeout=0.5)
    return s


def test_oi_sensors_query_list_and_stream_over_the_pty():
    emu = Create2Emulator(Clock(1.0), encoder_start=65535).start()
    s = _raw(emu)
    try:
        s.write(bytes([128, 131]))  # start, safe
        s.write(bytes([142, 35]))
        assert s.read(1) == bytes([2])  # safe mode
        s.write(bytes([145]) + struct.pack(">hh", 100, 100))  # 100 mm/s both wheels
        time.sleep(0.3)
        s.write(bytes([149, 2, 43, 44]))
        left, right = struct.unpack(">HH", s.read(4))
        assert 0 < left < 200 and 0 < right < 200  # wrapped past 65535
        s.write(bytes([149, 2, 41, 42]))
        assert struct.unpack(">hh", s.read(4)) == (100, 100)
        s.write(bytes([148, 2, 43, 35]))  # stream encoders left and mode
        frame = s.read(2 + 3 + 2 + 1)
        assert frame[0] == 19 and frame[1] == 5 and frame[2] == 43 and frame[5] == 35
        assert sum(frame) % 256 == 0  # checksum
        s.write(bytes([150, 0]))  # pause the stream
        time.sleep(0.05)
        s.reset_input_buffer()
        time.sleep(0.05)
        assert s.in_waiting == 0
        s.write(bytes([173]))  # stop: off mode, wheels stop
        time.sleep(0.05)
        assert emu.v_left_mm_s == emu.v_right_mm_s == 0 and emu.mode == 0
    finally:
        s.close()
        emu.close()


def test_drive_needs_safe_or_full_mode():
    emu = Create2Emulator(Clock(1.0)).start()
    s = _raw(emu)
    try:
        s.write(bytes([128]) + bytes([145]) + struct.pack(">hh", 200, 200))  # passive
        time.sleep(0.05)
        assert emu.v_left_mm_s == 0
        s.write(bytes([132, 137]) + struct.pack(">hh", 200, 32767))  # full, drive straight
        time.sleep(0.05)
        assert emu.v_left_mm_s == emu.v_right_mm_s == 200
    finally:
        s.close()
        emu.close()


def test_pycreate2_robot_odometry_and_slip():
    clock = Clock(10.0)
    emu = Create2Emulator(clock, floor="carpet", encoder_start=65300).start()
    bot = Robot(emu.path, settle_s=0.02)
    bot.start()
    bot.drive(0.1)
    t0 = clock.now_s()
    while clock.now_s() - t0 < 4.0:
        bot.read_odometry()
        clock.sleep(0.05)
    bot.stop()
    time.sleep(0.05)
    x, _, _ = bot.read_odometry()
    bot.close()
    emu.close()
    wheel_m = ((emu.encoders[0] - 65300) % 65536) * MM_PER_COUNT / 1000
    assert x == pytest.approx(wheel_m, abs=2 * MM_PER_COUNT / 1000)
    assert 0.35 < x < 0.5
    assert emu.true_s_m == pytest.approx(wheel_m * (1 + FLOOR_SLIP["carpet"]), rel=2e-3)


def test_lost_serial_link_is_a_robot_error():
    emu = Create2Emulator(Clock(1.0)).start()
    bot = Robot(emu.path, settle_s=0.01)
    bot.start()
    emu.hangup()
    with pytest.raises(RobotError, match="lost"):
        for _ in range(5):
            bot.read_odometry()
    assert not bot.try_stop() or bot.lost
    bot.close()


def test_speed_calibration_finds_the_floor_slip(tmp_path):
    """MobiTagbot §5.2 against the emulator: the tape measure is the emulator's truth."""
    clock = Clock(5.0)
    results = {}
    for floor in ("carpet", "wood"):
        emu = Create2Emulator(clock, floor=floor).start()
        start = emu.true_s_m
        odo, spent = drive_for(Robot(emu.path, settle_s=0.01), 0.05, 10.0, clock)
        measured = emu.true_s_m - start
        emu.close()
        assert spent == pytest.approx(10.0, abs=1.0)
        entry = store_calibration(tmp_path / "cal.json", floor, 0.05, spent, measured)
        results[floor] = entry["delta_v_m_s"]
        # Δv/v is the floor's slip, up to the commands' latency on the time-scaled clock
        # (the two floors' slips differ by 5 %)
        assert entry["delta_v_m_s"] / 0.05 == pytest.approx(FLOOR_SLIP[floor], abs=0.02)
        assert measured / odo - 1 == pytest.approx(FLOOR_SLIP[floor], abs=0.002)
    assert results["carpet"] < results["wood"]
    import json

    data = json.loads((tmp_path / "cal.json").read_text())
    assert set(data["floors"]) == {"carpet", "wood"}


def test_calibration_from_references_fits_the_scale():
    from tagorder.acquire.calibration import calibration_from_references
    from tagorder.model import Result, TagEstimate

    true_x = {"A": 0.20, "B": 0.55, "C": 0.93}
    located = [TagEstimate(epc=e, x_m=x / 1.04 + 0.01, y_m=1.0, z_m=0.4, order_key=x) for e, x in
               true_x.items()]
    cal = calibration_from_references(Result(method="m", tags=located), true_x,
                                      commanded_m_s=0.05, duration_s=20.0)
    assert cal.scale == pytest.approx(1.04)
    with pytest.raises(ValueError, match="at least two"):
        calibration_from_references(Result(method="m", tags=located[:1]), true_x,
                                    commanded_m_s=0.05)
