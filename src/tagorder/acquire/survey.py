"""``tagorder survey``: drive the robot along the shelf, read, write the bundle as it goes.

:func:`run_survey` is the loop. It owns one :class:`~tagorder.acquire.reader.ReaderClient`
and one :class:`~tagorder.acquire.robot.Robot` and, every loop turn, reads the encoders
(a pose), drains the reader's queue (reads, mapped onto survey time by
:class:`~tagorder.acquire.reader.ReaderTimeMap`, duplicates dropped), steps the motion
plan and, once a second, appends to the bundle (:class:`LiveBundleWriter`).

Motion plans: ``continuous`` (drive at ``speed_m_s`` until the odometry reaches the
length) and ``stop`` (stop-and-go: drive ``step_m``, stop, dwell ``dwell_s`` reading).
Both start and end with ``settle_s`` standing still while reading.

Faults:

- reader connection lost: the robot stops where it is, the client reconnects (every
  ``reconnect_every_s``, up to ``reconnect_timeout_s``), the plan resumes where it was;
  reads are keyed by (EPC, antenna, reader timestamp) so none is counted twice;
- robot serial link lost: a stop is commanded (if the link lets it through), the survey
  ends with what was recorded and says so;
- Ctrl-C (KeyboardInterrupt): the robot is stopped first, then the files are closed.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tagorder.acquire.bundle_writer import LiveBundleWriter
from tagorder.acquire.clock import Clock
from tagorder.acquire.reader import ReaderClient, ReaderError, ReaderTimeMap
from tagorder.acquire.robot import Robot, RobotError
from tagorder.model import Antenna, Catalog, SpeedCalibration, Survey

DEFAULT_ANTENNAS = {1: ((0.0, 0.0, 0.30), (0.0, 1.0, 0.0)),
                    2: ((0.0, 0.0, 0.60), (0.0, 1.0, 0.0))}
"""MobiTagbot's mast: two antennas 0.30 and 0.60 m high looking to the left (+y)."""


@dataclass
class SurveyPlan:
    """What to do. Lengths in metres, speeds in m/s, times in (emulated) seconds."""

    length_m: float
    mode: str = "continuous"
    speed_m_s: float = 0.05
    step_m: float = 0.02
    dwell_s: float = 1.0
    settle_s: float = 1.0
    flush_s: float = 1.0
    poll_s: float = 0.02
    reconnect_every_s: float = 0.5
    reconnect_timeout_s: float = 30.0

    def __post_init__(self) -> None:
        if self.mode not in ("continuous", "stop"):
            raise ValueError(f"mode must be 'continuous' or 'stop', got {self.mode!r}")
        if not self.length_m > 0 or not 0 < self.speed_m_s <= 0.5:
            raise ValueError(f"need length_m > 0 and 0 < speed_m_s <= 0.5, got "
                             f"{self.length_m!r}, {self.speed_m_s!r}")


@dataclass
class SurveyStatus:
    """What happened; ``live`` is what the display shows."""

    distance_m: float = 0.0
    reads: int = 0
    duplicates: int = 0
    early: int = 0
    per_antenna: Counter = field(default_factory=Counter)
    per_channel: Counter = field(default_factory=Counter)
    tags: set = field(default_factory=set)
    reconnects: int = 0
    ended: str = "done"
    notes: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0
    time_left_s: float = 0.0
    rate_per_s: float = 0.0


def make_survey(antennas: dict[int, tuple] | None = None, *, shelf_y_m: float | None = None,
                calibration: SpeedCalibration | None = None,
                hop_hz: np.ndarray | None = None) -> Survey:
    """survey.json for a live survey: the antennas' mounting, the reader's hop table, the
    speed calibration."""
    ants = {int(p): Antenna(np.asarray(o, float), np.asarray(b, float) / np.linalg.norm(b))
            for p, (o, b) in (antennas or DEFAULT_ANTENNAS).items()}
    return Survey(antennas=ants, frequencies_hz=None if hop_hz is None else np.sort(hop_hz),
                  speed_calibration=calibration, shelf_y_m=shelf_y_m,
                  extra={"motion": {"kind": "robot"},
                         "generator": {"name": "tagorder.acquire.survey"}})


class _Plan:
    """The motion state machine."""

    def __init__(self, plan: SurveyPlan) -> None:
        self.p = plan
        self.phase = "settle"
        self.until_s = plan.settle_s
        self.next_stop_m = plan.step_m
        self.moving = False

    def step(self, t_s: float, x_m: float) -> float | None:
        """The speed to command now (None: no change)."""
        p = self.p
        if self.phase == "settle":
            if t_s >= self.until_s:
                self.phase = "move"
                self.moving = True
                return p.speed_m_s
            return None
        if self.phase == "move":
            target = p.length_m if p.mode == "continuous" else min(self.next_stop_m, p.length_m)
            if x_m >= target - 1e-4:
                self.moving = False
                if x_m >= p.length_m - 1e-4:
                    self.phase, self.until_s = "final", t_s + p.settle_s
                else:
                    self.phase, self.until_s = "dwell", t_s + p.dwell_s
                    self.next_stop_m += p.step_m
                return 0.0
            return None
        if self.phase == "dwell" and t_s >= self.until_s:
            self.phase = "move"
            self.moving = True
            return p.speed_m_s
        if self.phase == "final" and t_s >= self.until_s:
            self.phase = "done"
        return None

    def time_left_s(self, x_m: float) -> float:
        p = self.p
        left = max(p.length_m - x_m, 0.0)
        t = left / p.speed_m_s + p.settle_s
        if p.mode == "stop":
            t += np.ceil(left / p.step_m) * p.dwell_s
        return float(t)


def run_survey(reader: ReaderClient, robot: Robot, plan: SurveyPlan, out: str | Path, *,
               clock: Clock | None = None, catalog: Catalog | None = None,
               antennas: dict[int, tuple] | None = None, shelf_y_m: float | None = None,
               calibration: SpeedCalibration | None = None, takeover: bool = False,
               on_update: Callable[[SurveyStatus], None] | None = None,
               reader_factory: Callable[[], ReaderClient] | None = None) -> SurveyStatus:
    """Run a survey and write the bundle at ``out`` (module docstring).

    Returns
    -------
    SurveyStatus
        ``ended`` is ``"done"``, ``"robot link lost"``, ``"reader lost"`` or
        ``"interrupted"``; ``notes`` say what was recovered.

    Raises
    ------
    ReaderError, RobotError
        When the reader or the robot cannot be started at all (nothing is written).
    """
    clock = clock or Clock()
    st = SurveyStatus()
    reader.connect(takeover=takeover)
    try:
        robot.start()
    except RobotError:
        reader.close()
        raise
    survey = make_survey(antennas, shelf_y_m=shelf_y_m, calibration=calibration,
                         hop_hz=reader.hop_hz)
    writer = LiveBundleWriter(out, survey, catalog)
    tmap = ReaderTimeMap(calibrate_s=min(plan.settle_s, 1.0))
    seen: set[tuple[str, int, int]] = set()
    pending: list = []  # converted batches waiting for the time map
    mp = _Plan(plan)
    t_start = clock.now_s()
    mono0 = time.monotonic()
    next_flush = plan.flush_s
    x = 0.0
    first_pose_s = np.inf
    last_rate = (0.0, 0)

    def now_s() -> float:
        return clock.now_s() - t_start

    def host_s(mono: float) -> float:
        return (mono - mono0) * clock.scale

    def pose() -> None:
        nonlocal x, first_pose_s
        t_a = now_s()
        x_, y_, h_ = robot.read_odometry()
        t_p = 0.5 * (t_a + now_s())
        first_pose_s = min(first_pose_s, t_p)
        x = x_
        writer.add_pose(t_p, x_, y_, 0.0, h_)

    def take_reads() -> None:
        for mono, conv in reader.drain():
            tmap.observe(host_s(mono), int(conv.time_us.max()))
            pending.append(conv)
        if tmap.offset_s is None:
            return
        while pending:
            conv = pending.pop(0)
            keys = list(zip(conv.epc.tolist(), conv.antenna.tolist(), conv.time_us.tolist(),
                            strict=True))
            fresh = np.array([k not in seen for k in keys], dtype=bool)
            st.duplicates += int((~fresh).sum())
            seen.update(k for k, f in zip(keys, fresh, strict=True) if f)
            t_c = tmap.survey_s(conv.time_us)
            early = t_c < first_pose_s
            st.early += int((fresh & early).sum())
            c = conv.take(np.flatnonzero(fresh & ~early))
            if not len(c):
                continue
            writer.add_reads(tmap.survey_s(c.time_us), c.epc, c.antenna, c.frequency_hz,
                             c.phase_rad, c.rssi_dbm, c.channel, c.doppler_hz)
            st.reads += len(c)
            st.per_antenna.update(c.antenna.tolist())
            st.per_channel.update(c.channel.tolist())
            st.tags.update(c.epc.tolist())

    def reconnect() -> bool:
        nonlocal reader
        robot.stop()
        pose()
        st.notes.append(f"reader connection lost at x = {x:.3f} m (t = {now_s():.1f} s): "
                        "robot paused, reconnecting")
        deadline = time.monotonic() + plan.reconnect_timeout_s
        while time.monotonic() < deadline:
            take_reads()  # whatever arrived before the drop
            try:
                fresh = reader_factory() if reader_factory else reader
                fresh.connect(timeout_s=5.0, takeover=True, takeover_wait_s=2.0)
            except ReaderError:
                time.sleep(plan.reconnect_every_s)
                continue
            if fresh is not reader:
                reader.close(polite=False)
                reader = fresh
            st.reconnects += 1
            st.notes.append(f"reader reconnected after {now_s():.1f} s; survey resumed")
            return True
        return False

    try:
        try:
            while mp.phase != "done":
                pose()
                take_reads()
                if not reader.connected:
                    if not reconnect():
                        st.ended = "reader lost"
                        st.notes.append("reader did not come back: survey ended with what "
                                        "was recorded")
                        break
                    if mp.moving:
                        robot.drive(plan.speed_m_s)
                cmd = mp.step(now_s(), x)
                if cmd is not None:
                    if cmd > 0:
                        robot.drive(cmd)
                    else:
                        robot.stop()
                t = now_s()
                if t >= next_flush:
                    writer.flush()
                    next_flush = t + plan.flush_s
                    st.elapsed_s, st.distance_m = t, x
                    st.time_left_s = mp.time_left_s(x)
                    st.rate_per_s = (st.reads - last_rate[1]) / max(t - last_rate[0], 1e-9)
                    last_rate = (t, st.reads)
                    if on_update:
                        on_update(st)
                clock.sleep(plan.poll_s)
        except RobotError as exc:
            robot.try_stop()
            st.ended = "robot link lost"
            st.notes.append(f"{exc}: stop commanded; survey ended with what was recorded "
                            f"(x = {x:.3f} m)")
        except KeyboardInterrupt:
            robot.try_stop()
            st.ended = "interrupted"
            st.notes.append(f"interrupted at x = {x:.3f} m: robot stopped, files closed")
        # the last reads in flight, then a closing pose so that every read is in span
        time.sleep(0.05)
        take_reads()
        if st.ended != "robot link lost":
            try:
                pose()
            except RobotError:
                pass
        else:
            writer.add_pose(now_s(), x, 0.0, 0.0, 0.0)
    finally:
        robot.try_stop()
        reader.close()
        robot.close()
        writer.finish()
    st.elapsed_s, st.distance_m = now_s(), x
    st.notes.extend(tmap.notes)
    if reader.dropped_batches:
        st.notes.append(f"{reader.dropped_batches} report batches dropped (queue full)")
    if st.early:
        st.notes.append(f"{st.early} reads from before the first pose dropped (the reader "
                        "started inventory before the robot's first odometry)")
    if st.duplicates:
        st.notes.append(f"{st.duplicates} duplicate reads dropped (same EPC, antenna and "
                        "reader timestamp)")
    return st
