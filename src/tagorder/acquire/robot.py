"""The robot base: an iRobot Create 2 through pycreate2, with encoder odometry.

pycreate2 (0.8) drives the Open Interface: ``start``, ``safe``/``full``, ``drive_direct``
(mm/s, right then left), ``drive_stop`` and ``get_sensors`` (packet 100, which holds the
encoder counts of packets 43/44). It works over a pseudo-terminal as over a USB serial
port, with two caveats handled here: its destructor (``__del__``) drives, sleeps ~2 s and
toggles DTR, which a pty refuses, so :class:`_Create2` replaces it with nothing and
:meth:`Robot.close` cleans up explicitly; and its mode commands sleep ``sleep_timer``
(0.5 s) of wall time, which the time-scaled tests shorten.

Odometry (:class:`EncoderOdometry`) integrates the 16-bit encoder counts, unwrapping each
difference into [-32768, 32767] counts, never the angle packet (which the Create 2 reports
coarsely and loses between reads).
"""

from __future__ import annotations

import contextlib
import io
import math
import threading
from dataclasses import dataclass

from tagorder.acquire.robot_emulator import MM_PER_COUNT, WHEEL_BASE_MM
from tagorder.errors import TagorderError


class RobotError(TagorderError):
    """The robot's serial link failed or the robot refused a command."""


def _create2_class():
    from pycreate2 import Create2

    class _Create2(Create2):
        def __del__(self) -> None:  # pycreate2's drives and sleeps; see module doc
            pass

    return _Create2


def unwrap_counts(prev: int, now: int) -> int:
    """Signed difference of two 16-bit encoder readings (wrap-around at 65536)."""
    d = (now - prev) & 0xFFFF
    return d - 0x10000 if d >= 0x8000 else d


@dataclass
class EncoderOdometry:
    """Differential-drive dead reckoning from the wheel encoders (body frame at start:
    x forward, heading 0)."""

    mm_per_count: float = MM_PER_COUNT
    wheel_base_mm: float = WHEEL_BASE_MM
    x_m: float = 0.0
    y_m: float = 0.0
    heading_rad: float = 0.0
    _last: tuple[int, int] | None = None

    def update(self, left: int, right: int) -> tuple[float, float, float]:
        """Feed a new (left, right) encoder reading; returns (x_m, y_m, heading_rad)."""
        if self._last is None:
            self._last = (left, right)
            return self.x_m, self.y_m, self.heading_rad
        dl = unwrap_counts(self._last[0], left) * self.mm_per_count / 1000
        dr = unwrap_counts(self._last[1], right) * self.mm_per_count / 1000
        self._last = (left, right)
        d = 0.5 * (dl + dr)
        dth = (dr - dl) / (self.wheel_base_mm / 1000)
        mid = self.heading_rad + 0.5 * dth
        self.x_m += d * math.cos(mid)
        self.y_m += d * math.sin(mid)
        self.heading_rad += dth
        return self.x_m, self.y_m, self.heading_rad


class Robot:
    """A Create 2 on a serial port (USB cable or the emulator's pty).

    Parameters
    ----------
    port : str
        ``/dev/ttyUSB0`` for the USB cable, ``/dev/pts/N`` for the emulator.
    mode : {"safe", "full"}
        OI mode to drive in (safe stops on cliffs and wheel drops).
    settle_s : float
        Wall seconds pycreate2 waits after mode commands (0.5 on hardware).
    """

    def __init__(self, port: str, *, mode: str = "safe", settle_s: float = 0.5) -> None:
        if mode not in ("safe", "full"):
            raise ValueError(f"mode must be 'safe' or 'full', got {mode!r}")
        self.port, self.mode = port, mode
        self.odometry = EncoderOdometry()
        self._lock = threading.Lock()
        self.lost = False
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # pycreate2 prints a banner
                self.bot = _create2_class()(port)
        except Exception as exc:  # serial.SerialException, OSError
            raise RobotError(f"cannot open the robot's serial port {port}: {exc}") from None
        self.bot.sleep_timer = settle_s

    def _io(self, what: str, fn, *args):
        with self._lock:
            if self.lost:
                raise RobotError(f"robot serial link {self.port} is lost")
            try:
                return fn(*args)
            except Exception as exc:  # noqa: BLE001 - any serial failure is a lost link
                self.lost = True
                raise RobotError(f"robot serial link {self.port} lost during {what}: "
                                 f"{exc}") from None

    def start(self) -> None:
        """OI start, then safe (or full) mode; reset the odometry to the current pose."""
        self._io("start", self.bot.start)
        self._io(self.mode, self.bot.safe if self.mode == "safe" else self.bot.full)
        self.odometry = EncoderOdometry()
        self.read_odometry()

    def drive(self, speed_m_s: float) -> None:
        """Drive straight at ``speed_m_s`` (drive direct, both wheels; ±0.5 m/s)."""
        mm = int(round(max(-0.5, min(0.5, speed_m_s)) * 1000))
        self._io("drive_direct", self.bot.drive_direct, mm, mm)

    def stop(self) -> None:
        """Both wheels to 0 mm/s."""
        self._io("drive_stop", self.bot.drive_direct, 0, 0)

    def read_odometry(self) -> tuple[float, float, float]:
        """Read the encoders (sensor packet 100's packets 43/44) and integrate:
        ``(x_m, y_m, heading_rad)`` since :meth:`start`."""
        s = self._io("get_sensors", self.bot.get_sensors)
        return self.odometry.update(s.encoder_counts_left, s.encoder_counts_right)

    def try_stop(self) -> bool:
        """Command a stop whatever the link's state; True if it was sent."""
        try:
            with self._lock:
                self.bot.drive_direct(0, 0)
            return True
        except Exception:  # noqa: BLE001
            return False

    def close(self) -> None:
        """Stop the wheels, passive mode, close the port (no DTR games on a pty)."""
        if not self.lost:
            self.try_stop()
            with contextlib.suppress(Exception):
                self.bot.power()
        with contextlib.suppress(Exception), contextlib.redirect_stdout(io.StringIO()):
            self.bot.SCI.close()
