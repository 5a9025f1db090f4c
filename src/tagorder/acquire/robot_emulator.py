"""An iRobot Create 2 on a pseudo-terminal, speaking the Open Interface (OI spec, 2015).

The emulator opens a pty pair (raw mode) and serves the slave's path (``/dev/pts/N``) to
a client such as pycreate2 at 115200 baud. Supported: START (128), RESET (7), SAFE (131),
FULL (132), POWER (133), STOP (173), BAUD (129), DRIVE (137), DRIVE_DIRECT (145),
DRIVE_PWM (146, as speed), SENSORS (142), QUERY_LIST (149), STREAM (148, a frame every
15 ms: ``19, n, [id, data]..., checksum``), PAUSE/RESUME_STREAM (150); LEDs, songs,
motors and the digit LEDs are accepted and ignored. Sensor packets 7-58 and the groups
0-6, 100, 101, 106, 107 have their OI sizes; the modelled ones are OI mode (35), distance
(19) and angle (20) since last asked, requested velocities (39-42), battery (21-26) and the
wheel encoder counts (43, 44: unsigned 16-bit, wrapping), the rest read 0.

Motion: the wheels turn at the commanded speeds (±500 mm/s, only in safe or full mode);
the encoders count that rotation (508.8 counts per revolution of a 72 mm wheel); the base
truly moves ``(1 + slip)`` times as far, ``slip`` set by the floor (:data:`FLOOR_SLIP`)
-- what MobiTagbot §5.2's speed calibration measures. The true displacement goes to a
:class:`~tagorder.acquire.livescene.MotionTrack` that the reader emulator follows.
"""

from __future__ import annotations

import math
import os
import select
import struct
import threading
import time
import tty

from tagorder.acquire.clock import Clock
from tagorder.acquire.livescene import MotionTrack

MM_PER_COUNT = math.pi * 72.0 / 508.8
WHEEL_BASE_MM = 235.0
FLOOR_SLIP = {"tile": -0.012, "wood": 0.008, "carpet": -0.045, "concrete": -0.02}
"""True / encoder distance − 1 per floor type."""

# OI packet sizes (bytes), OI spec p. 24-31
PACKET_SIZES = {7: 1, 8: 1, 9: 1, 10: 1, 11: 1, 12: 1, 13: 1, 14: 1, 15: 1, 16: 1, 17: 1,
                18: 1, 19: 2, 20: 2, 21: 1, 22: 2, 23: 2, 24: 1, 25: 2, 26: 2, 27: 2, 28: 2,
                29: 2, 30: 2, 31: 2, 32: 1, 33: 2, 34: 1, 35: 1, 36: 1, 37: 1, 38: 1, 39: 2,
                40: 2, 41: 2, 42: 2, 43: 2, 44: 2, 45: 1, 46: 2, 47: 2, 48: 2, 49: 2, 50: 2,
                51: 2, 52: 1, 53: 1, 54: 2, 55: 2, 56: 2, 57: 2, 58: 1}
GROUPS = {0: range(7, 27), 1: range(7, 17), 2: range(17, 21), 3: range(21, 27),
          4: range(27, 35), 5: range(35, 43), 6: range(7, 43), 100: range(7, 59),
          101: range(43, 59), 106: range(46, 52), 107: range(54, 59)}
# opcode -> number of data bytes (None: variable, handled in the parser)
ARGS = {128: 0, 7: 0, 131: 0, 132: 0, 133: 0, 173: 0, 129: 1, 130: 0, 134: 0, 135: 0,
        136: 0, 143: 0, 137: 4, 145: 4, 146: 4, 138: 1, 144: 3, 139: 3, 163: 4, 164: 4,
        165: 1, 162: 2, 141: 1, 142: 1, 150: 1, 140: None, 148: None, 149: None,
        167: 15, 168: 3}
MODE_OFF, MODE_PASSIVE, MODE_SAFE, MODE_FULL = 0, 1, 2, 3


class Create2Emulator:
    """A Create 2 on a pseudo-terminal.

    Parameters
    ----------
    clock : Clock
        Emulated time (shared with the reader emulator and, through ``--time-scale``,
        the survey).
    track : MotionTrack, optional
        Where the true displacement along +x goes.
    floor : str
        A key of :data:`FLOOR_SLIP`, or ``slip`` directly.
    encoder_start : int
        Initial encoder counts (near 65535 to exercise the wrap-around).
    """

    def __init__(self, clock: Clock, track: MotionTrack | None = None, *,
                 floor: str = "tile", slip: float | None = None,
                 encoder_start: int = 65_000) -> None:
        if slip is None:
            if floor not in FLOOR_SLIP:
                raise ValueError(f"floor must be one of {sorted(FLOOR_SLIP)}, got {floor!r}")
            slip = FLOOR_SLIP[floor]
        self.clock, self.track, self.slip = clock, track or MotionTrack(), float(slip)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.path = os.ttyname(self._slave)
        self.mode = MODE_OFF
        self.v_left_mm_s = self.v_right_mm_s = 0
        self.enc_left_f = self.enc_right_f = float(encoder_start)
        self.true_s_m = 0.0
        self.heading_rad = 0.0
        self._dist_mm = 0.0
        self._angle_deg = 0.0
        self._last_t = clock.now_s()
        self._stream: list[int] = []
        self._stream_on = False
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.commands: list[int] = []
        """Every opcode received, for tests."""

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Create2Emulator:
        self._thread = threading.Thread(target=self._run, daemon=True, name="create2-emu")
        self._thread.start()
        return self

    def hangup(self) -> None:
        """Fault: the serial link is lost (cable pulled): the pty closes; the robot keeps
        doing what it was last told, as a real Create 2 does."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(1.0)
        for fd in (self.master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass

    close = hangup

    # ------------------------------------------------------------------ physics
    def _integrate(self) -> None:
        now = self.clock.now_s()
        dt = now - self._last_t
        self._last_t = now
        if dt <= 0:
            return
        vl, vr = self.v_left_mm_s, self.v_right_mm_s
        self.enc_left_f += vl * dt / MM_PER_COUNT
        self.enc_right_f += vr * dt / MM_PER_COUNT
        d_mm = 0.5 * (vl + vr) * dt
        self._dist_mm += d_mm
        dth = (vr - vl) * dt / WHEEL_BASE_MM
        self._angle_deg += math.degrees(dth)
        self.heading_rad += dth * (1 + self.slip)
        v_true = 0.5 * (vl + vr) * (1 + self.slip) / 1000.0
        self.true_s_m += d_mm * (1 + self.slip) / 1000.0
        self.track.append(now, self.true_s_m, v_true)

    @property
    def encoders(self) -> tuple[int, int]:
        """(left, right) encoder counts as reported (16-bit, wrapping)."""
        return int(self.enc_left_f) & 0xFFFF, int(self.enc_right_f) & 0xFFFF

    # ------------------------------------------------------------------ packets
    def _packet(self, pid: int) -> bytes:
        if pid in GROUPS:
            return b"".join(self._packet(p) for p in GROUPS[pid])
        size = PACKET_SIZES.get(pid)
        if size is None:
            return b""
        if pid == 19:
            v, self._dist_mm = int(round(self._dist_mm)), self._dist_mm - round(self._dist_mm)
            return struct.pack(">h", max(-32768, min(32767, v)))
        if pid == 20:
            v = int(round(self._angle_deg))
            self._angle_deg -= v
            return struct.pack(">h", v)
        if pid == 21:
            return bytes([0])
        if pid == 22:
            return struct.pack(">H", 15_800)
        if pid == 25:
            return struct.pack(">H", 2_500)
        if pid == 26:
            return struct.pack(">H", 2_696)
        if pid == 35:
            return bytes([self.mode])
        if pid == 39:
            return struct.pack(">h", (self.v_left_mm_s + self.v_right_mm_s) // 2)
        if pid == 40:
            return struct.pack(">h", 32767)
        if pid == 41:
            return struct.pack(">h", self.v_right_mm_s)
        if pid == 42:
            return struct.pack(">h", self.v_left_mm_s)
        if pid == 43:
            return struct.pack(">H", self.encoders[0])
        if pid == 44:
            return struct.pack(">H", self.encoders[1])
        return bytes(size)

    # ------------------------------------------------------------------ commands
    def _command(self, op: int, data: bytes) -> bytes:
        self.commands.append(op)
        if op == 128:
            self.mode = max(self.mode, MODE_PASSIVE) if self.mode else MODE_PASSIVE
        elif op in (131, 130):
            self.mode = MODE_SAFE if self.mode else self.mode
        elif op == 132:
            self.mode = MODE_FULL if self.mode else self.mode
        elif op == 133:
            self.mode = MODE_PASSIVE if self.mode else self.mode
        elif op in (173, 7):
            self.mode = MODE_OFF if op == 173 else MODE_PASSIVE
            self.v_left_mm_s = self.v_right_mm_s = 0
            self._stream_on = False
            if op == 7:
                return b"bl-start\r\nSTR730\r\nemulated Create 2 (tagorder)\r\n"
        elif op in (145, 146, 137):
            if self.mode in (MODE_SAFE, MODE_FULL):
                a, b = struct.unpack(">hh", data)
                if op == 145:
                    vr, vl = a, b
                elif op == 146:  # PWM ±255 -> proportional speed
                    vr, vl = a * 500 // 255, b * 500 // 255
                else:  # DRIVE velocity, radius
                    vr, vl = _drive_to_wheels(a, b)
                self.v_right_mm_s = max(-500, min(500, vr))
                self.v_left_mm_s = max(-500, min(500, vl))
        elif op == 142:
            return self._packet(data[0])
        elif op == 149:
            return b"".join(self._packet(p) for p in data[1:])
        elif op == 148:
            self._stream = list(data[1:])
            self._stream_on = True
        elif op == 150:
            self._stream_on = bool(data[0])
        return b""

    def _stream_frame(self) -> bytes:
        body = b"".join(bytes([p]) + self._packet(p) for p in self._stream)
        frame = bytes([19, len(body)]) + body
        return frame + bytes([(-sum(frame)) & 0xFF])

    def _run(self) -> None:
        buf = bytearray()
        next_stream = time.monotonic()
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self.master], [], [], 0.005)
            except (OSError, ValueError):
                return
            with self._lock:
                self._integrate()
                out = b""
                if ready:
                    try:
                        chunk = os.read(self.master, 4096)
                    except OSError:
                        return
                    buf += chunk
                    out += self._parse(buf)
                if self._stream_on and self._stream and time.monotonic() >= next_stream:
                    out += self._stream_frame()
                    next_stream = time.monotonic() + 0.015
            if out:
                try:
                    os.write(self.master, out)
                except OSError:
                    return

    def _parse(self, buf: bytearray) -> bytes:
        out = b""
        while buf:
            op = buf[0]
            n = ARGS.get(op, 0)
            if op == 140:  # song: number, length, 2 bytes per note
                n = 2 + 2 * buf[2] if len(buf) >= 3 else None
            elif op in (148, 149):
                n = 1 + buf[1] if len(buf) >= 2 else None
            if n is None or len(buf) < 1 + n:
                break
            data = bytes(buf[1:1 + n])
            del buf[:1 + n]
            out += self._command(op, data)
        return out


def _drive_to_wheels(velocity: int, radius: int) -> tuple[int, int]:
    """OI DRIVE (velocity mm/s, radius mm; 32767/32768 straight, ±1 spin) → (right, left)."""
    if radius in (32767, -32768):
        return velocity, velocity
    if radius == 1:
        return velocity, -velocity
    if radius == -1:
        return -velocity, velocity
    half = WHEEL_BASE_MM / 2
    return (int(round(velocity * (radius + half) / radius)),
            int(round(velocity * (radius - half) / radius)))
