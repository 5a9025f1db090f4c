"""Both emulators in one process, the reader following the robot's true motion: a
loopback survey rig for tests and demonstrations (``tagorder emulate`` runs the same pair
as a separate process)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tagorder.acquire.clock import Clock
from tagorder.acquire.livescene import LiveScene, MotionTrack
from tagorder.acquire.reader import ReaderClient
from tagorder.acquire.reader_emulator import ReaderEmulator
from tagorder.acquire.robot import Robot
from tagorder.acquire.robot_emulator import Create2Emulator
from tagorder.acquire.survey import SurveyPlan, SurveyStatus, run_survey


class Rig:
    """A simulated shelf (``preset``, ``seed``), the Create 2 emulator and the reader
    emulator on a loopback port, on one clock running ``scale`` times faster than the
    wall clock. ``reader_kw`` go to :class:`ReaderEmulator`."""

    def __init__(self, preset: str = "mobitagbot-prevalent", seed: int = 3, *,
                 scale: float = 5.0, **reader_kw) -> None:
        from tagorder.sim import scene_for

        self.live = LiveScene(scene_for(preset, seed))
        self.clock = Clock(scale)
        self.track = MotionTrack()
        self.robot_emu = Create2Emulator(self.clock, self.track,
                                         slip=self.live.speed_drift).start()
        self.reader_emu = ReaderEmulator(self.live, self.track, self.clock, port=0,
                                         **reader_kw).start()

    def survey(self, out: str | Path, plan: SurveyPlan, **kw) -> SurveyStatus:
        """:func:`run_survey` over this rig (shelf 1.0 m away, tags 0.3-0.6 m high)."""
        rc = ReaderClient("127.0.0.1", self.reader_emu.port)
        bot = Robot(self.robot_emu.path, settle_s=0.02)
        return run_survey(rc, bot, plan, out, clock=self.clock, shelf_y_m=1.0,
                          shelf_z_m=(0.3, 0.6), **kw)

    def close(self) -> None:
        self.reader_emu.close()
        self.robot_emu.close()


def start_emulate(args: list[str]) -> tuple[subprocess.Popen, dict[str, str]]:
    """``tagorder emulate ARGS`` as a separate process (as a user runs it), once it has
    printed where its reader and robot are: the process and ``{"reader": "HOST:PORT",
    "robot": "/dev/pts/N"}``.

    Raises
    ------
    RuntimeError
        The emulator exited before it said so (it is then reaped).
    """
    proc = subprocess.Popen([sys.executable, "-m", "tagorder.cli", "emulate", *args],
                            stdout=subprocess.PIPE, text=True)
    lines: dict[str, str] = {}
    assert proc.stdout is not None
    while "robot" not in lines:
        line = proc.stdout.readline()
        if not line:
            proc.wait(30)
            raise RuntimeError(f"tagorder emulate {' '.join(args)} exited "
                               f"({proc.returncode}) before saying where it is")
        k, _, v = line.partition(": ")
        lines[k] = v.strip()
    return proc, lines
