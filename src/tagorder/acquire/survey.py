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

import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tagorder.acquire.bundle_writer import LiveBundleWriter
from tagorder.acquire.clock import Clock
from tagorder.acquire.reader import ReaderClient, ReaderError, ReaderTimeMap
from tagorder.acquire.robot import Robot, RobotError
from tagorder.model import Antenna, Catalog, SearchRegion, SpeedCalibration, Survey

if TYPE_CHECKING:  # httpx costs ~0.3 s to import; only --upload needs it
    from tagorder.acquire.live_upload import LiveUpload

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
    catch_up_wall_s: float = 5.0
    clock_calibration_s: float = 1.5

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
                shelf_z_m: tuple[float, float] | None = None, length_m: float | None = None,
                calibration: SpeedCalibration | None = None,
                hop_hz: np.ndarray | None = None) -> Survey:
    """survey.json for a live survey: the antennas' mounting, the reader's hop table, the
    speed calibration, and where the tags can be when the shelf is described: x over the
    path ± 0.3 m, y the shelf's distance ± 0.2 m, z the given range."""
    ants = {int(p): Antenna(np.asarray(o, float), np.asarray(b, float) / np.linalg.norm(b))
            for p, (o, b) in (antennas or DEFAULT_ANTENNAS).items()}
    region = None
    if shelf_y_m is not None and shelf_z_m is not None and length_m is not None:
        region = SearchRegion(x_m=(-0.3, length_m + 0.3),
                              y_m=(shelf_y_m - 0.2, shelf_y_m + 0.2),
                              z_m=(float(shelf_z_m[0]), float(shelf_z_m[1])))
    return Survey(antennas=ants, frequencies_hz=None if hop_hz is None else np.sort(hop_hz),
                  speed_calibration=calibration, shelf_y_m=shelf_y_m, search_region=region,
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

    def step(self, t_s: float, x_m: float, lead_m: float = 0.0) -> float | None:
        """The speed to command now (None: no change). ``lead_m``: how far the robot goes
        before the next turn of the loop (a stop is commanded when the target lies
        closer than half of it)."""
        p = self.p
        if self.phase == "settle":
            if t_s >= self.until_s:
                self.phase = "move"
                self.moving = True
                return p.speed_m_s
            return None
        if self.phase == "move":
            target = p.length_m if p.mode == "continuous" else min(self.next_stop_m, p.length_m)
            if x_m + 0.5 * lead_m >= target - 1e-4:
                self.moving = False
                if x_m + 0.5 * lead_m >= p.length_m - 1e-4:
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
               shelf_z_m: tuple[float, float] | None = None,
               calibration: SpeedCalibration | None = None, takeover: bool = False,
               on_update: Callable[[SurveyStatus], None] | None = None,
               upload: LiveUpload | None = None) -> SurveyStatus:
    """Run a survey and write the bundle at ``out`` (module docstring).

    ``upload``: stream the bundle to a service as it is written
    (:class:`~tagorder.acquire.live_upload.LiveUpload`, started here; the caller
    finishes it). Sending happens on its own thread from a spool on disk: a network
    that is down never slows or stops the survey.

    The robot is driven by its own thread (encoders, plan, commands every ``poll_s``), so
    that a burst of reports never delays a stop; this thread takes the reads, reconnects
    the reader and writes the files.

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
    survey = make_survey(antennas, shelf_y_m=shelf_y_m, shelf_z_m=shelf_z_m,
                         length_m=plan.length_m, calibration=calibration, hop_hz=reader.hop_hz)
    writer = LiveBundleWriter(out, survey, catalog,
                              on_chunk=None if upload is None else upload.add)
    if upload is not None:
        upload.start(out)
    wlock = threading.Lock()
    tmap = ReaderTimeMap(calibrate_s=plan.clock_calibration_s)
    seen: set[tuple[str, int, int]] = set()
    pending: list = []  # converted batches waiting for the time map
    mp = _Plan(plan)
    t_start = clock.now_s()
    mono0 = time.monotonic()
    state = {"x": 0.0, "pose": (0.0, 0.0, 0.0), "first_pose": np.inf,
             "newest_read": -np.inf, "robot_error": None, "done": False}
    reader_ok = threading.Event()
    reader_ok.set()
    paused_ack = threading.Event()
    stop_all = threading.Event()

    def now_s() -> float:
        return clock.now_s() - t_start

    def host_s(mono: float) -> float:
        return (mono - mono0) * clock.scale

    def pose() -> None:
        t_a = now_s()
        x_, y_, h_ = robot.read_odometry()
        t_p = 0.5 * (t_a + now_s())
        state["first_pose"] = min(state["first_pose"], t_p)
        state["x"] = x_
        state["pose"] = (x_, y_, h_)
        with wlock:
            writer.add_pose(t_p, x_, y_, 0.0, h_)

    def drive_loop() -> None:
        paused = False
        t_last = now_s()
        try:
            while not stop_all.is_set() and mp.phase != "done":
                pose()
                if not reader_ok.is_set():
                    if not paused:
                        robot.stop()
                        paused = True
                        paused_ack.set()
                    clock.sleep(plan.poll_s)
                    t_last = now_s()
                    continue
                if paused:
                    paused = False
                    paused_ack.clear()
                    if mp.moving:
                        robot.drive(plan.speed_m_s)
                t = now_s()
                lead = plan.speed_m_s * (t - t_last) if mp.moving else 0.0
                t_last = t
                cmd = mp.step(t, state["x"], lead)
                if cmd is not None:
                    robot.drive(cmd) if cmd > 0 else robot.stop()
                clock.sleep(plan.poll_s)
            if not stop_all.is_set():
                pose()
        except RobotError as exc:
            state["robot_error"] = exc
            robot.try_stop()
        finally:
            state["done"] = True

    def take_reads(final: bool = False) -> None:
        while reader.clock_marks:  # reader events (connection): stamped, sent at once
            mono, us = reader.clock_marks.pop(0)
            tmap.observe(host_s(mono), us)
        for mono, conv in reader.drain():
            tmap.observe(host_s(mono), int(conv.time_us.max()))
            pending.append(conv)
        if not tmap.frozen and not final:
            return  # reads wait (in memory) until the clock offset is settled
        while pending and tmap.offset_s is not None:
            conv = pending.pop(0)
            keys = list(zip(conv.epc.tolist(), conv.antenna.tolist(), conv.time_us.tolist(),
                            strict=True))
            fresh = np.array([k not in seen for k in keys], dtype=bool)
            st.duplicates += int((~fresh).sum())
            seen.update(k for k, f in zip(keys, fresh, strict=True) if f)
            t_c = tmap.survey_s(conv.time_us)
            early = t_c < state["first_pose"]
            st.early += int((fresh & early).sum())
            c = conv.take(np.flatnonzero(fresh & ~early))
            if not len(c):
                continue
            state["newest_read"] = max(state["newest_read"], float(t_c.max()))
            with wlock:
                writer.add_reads(tmap.survey_s(c.time_us), c.epc, c.antenna, c.frequency_hz,
                                 c.phase_rad, c.rssi_dbm, c.channel, c.doppler_hz)
            st.reads += len(c)
            st.per_antenna.update(c.antenna.tolist())
            st.per_channel.update(c.channel.tolist())
            st.tags.update(c.epc.tolist())

    def reconnect() -> bool:
        reader_ok.clear()  # the drive thread stops the robot and waits
        paused_ack.wait(2.0)
        st.notes.append(f"reader connection lost at x = {state['x']:.3f} m (t = "
                        f"{now_s():.1f} s): robot paused, reconnecting")
        deadline = time.monotonic() + plan.reconnect_timeout_s
        while time.monotonic() < deadline and not state["done"]:
            take_reads()  # whatever arrived before the drop
            try:
                reader.connect(timeout_s=5.0, takeover=True, takeover_wait_s=2.0)
            except ReaderError:
                clock.sleep(plan.reconnect_every_s)
                continue
            st.reconnects += 1
            st.notes.append(f"reader reconnected at t = {now_s():.1f} s; survey resumed")
            reader_ok.set()
            return True
        return False

    driver = threading.Thread(target=drive_loop, daemon=True, name="survey-drive")
    next_flush = plan.flush_s
    last_rate = (0.0, 0)
    try:
        try:
            driver.start()
            catch_up = None
            while True:
                take_reads()
                if state["done"]:
                    if state["robot_error"] is not None:
                        st.ended = "robot link lost"
                        st.notes.append(f"{state['robot_error']}: stop commanded; survey "
                                        f"ended with what was recorded (x = "
                                        f"{state['x']:.3f} m)")
                        break
                    # wait (a little) for the reader's reports to catch up with the stop
                    catch_up = catch_up or time.monotonic() + plan.catch_up_wall_s
                    if (state["newest_read"] >= mp.until_s - 0.5 * plan.settle_s
                            or time.monotonic() > catch_up):
                        break
                elif not reader.connected and not reconnect():
                    st.ended = "reader lost"
                    st.notes.append("reader did not come back: survey ended with what was "
                                    "recorded")
                    break
                t = now_s()
                if t >= next_flush:
                    with wlock:
                        writer.flush()
                    next_flush = t + plan.flush_s
                    st.elapsed_s, st.distance_m = t, state["x"]
                    st.time_left_s = mp.time_left_s(state["x"])
                    st.rate_per_s = (st.reads - last_rate[1]) / max(t - last_rate[0], 1e-9)
                    last_rate = (t, st.reads)
                    if on_update:
                        on_update(st)
                clock.sleep(plan.poll_s)
        except KeyboardInterrupt:
            stop_all.set()
            robot.try_stop()
            st.ended = "interrupted"
            st.notes.append(f"interrupted at x = {state['x']:.3f} m: robot stopped, files "
                            "closed")
        stop_all.set()
        driver.join(5.0)
        reader.close()  # DELETE_ROSPEC: the reports sent before its response are all in
        take_reads(final=True)
        # the robot stands still now (or its link is gone): close the poses' span over
        # the last reads with its last known pose
        x_, y_, h_ = state["pose"]
        with wlock:
            writer.add_pose(max(now_s(), state["newest_read"]), x_, y_, 0.0, h_)
    finally:
        stop_all.set()
        robot.try_stop()
        reader.close()
        robot.close()
        with wlock:
            writer.finish()
    st.elapsed_s, st.distance_m = now_s(), state["x"]
    st.notes.extend(tmap.notes)
    st.notes.extend(reader.close_notes)
    if reader.dropped_batches:
        st.notes.append(f"{reader.dropped_batches} report batches dropped (queue full)")
    if st.early:
        st.notes.append(f"{st.early} reads from before the first pose dropped (the reader "
                        "started inventory before the robot's first odometry)")
    if st.duplicates:
        st.notes.append(f"{st.duplicates} duplicate reads dropped (same EPC, antenna and "
                        "reader timestamp)")
    return st
