"""Live-survey benchmark: ``tagorder survey``'s loop against both emulators, many seeds.

For each seed and motion mode: the reader and robot emulators in this process (the
reader's scene following the robot's true motion, the wheels slipping by the scene's
speed drift), :func:`tagorder.acquire.survey.run_survey` over the whole shelf, then
``locate`` (method ``default``) on the bundle it wrote, scored against the scene's truth
with the papers' metrics. Time-scaled (``--time-scale``), so the numbers include whatever
the emulators lose when the machine is slow (late reports, stop latency).
"""

from __future__ import annotations

import json
import shlex
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def _one(seed: int, mode: str, scale: float, preset: str) -> dict:
    from tagorder.acquire.clock import Clock
    from tagorder.acquire.livescene import LiveScene, MotionTrack
    from tagorder.acquire.reader import ReaderClient
    from tagorder.acquire.reader_emulator import ReaderEmulator
    from tagorder.acquire.robot import Robot
    from tagorder.acquire.robot_emulator import Create2Emulator
    from tagorder.acquire.survey import SurveyPlan, run_survey
    from tagorder.io import load_bundle
    from tagorder.pipeline import locate_bundle
    from tagorder.score import score_result
    from tagorder.sim import scene_for

    live = LiveScene(scene_for(preset, seed))
    clock = Clock(scale)
    track = MotionTrack()
    robot_emu = Create2Emulator(clock, track, slip=live.speed_drift).start()
    reader_emu = ReaderEmulator(live, track, clock, port=0).start()
    plan = (SurveyPlan(length_m=round(live.path_length_m, 2), speed_m_s=0.05)
            if mode == "continuous" else
            SurveyPlan(length_m=round(live.path_length_m, 2), mode="stop", step_m=0.02,
                       dwell_s=0.5, speed_m_s=0.05))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        try:
            st = run_survey(ReaderClient("127.0.0.1", reader_emu.port),
                            Robot(robot_emu.path, settle_s=0.02), plan, Path(tmp) / "b",
                            clock=clock, shelf_y_m=live.scene.shelf_distance_m,
                            shelf_z_m=(0.25, 0.65))
        finally:
            reader_emu.close()
            robot_emu.close()
        wall = time.perf_counter() - t0
        b = load_bundle(Path(tmp) / "b")
        t1 = time.perf_counter()
        s = score_result(locate_bundle(b).to_json(), live.truth())
        t_loc = time.perf_counter() - t1
    return {"seed": seed, "mode": mode, "ended": st.ended, "reads": st.reads,
            "tags": len(st.tags), "duration_s": round(st.elapsed_s, 2),
            "survey_wall_s": round(wall, 2), "locate_s": round(t_loc, 2),
            "exact": s.exact, "within1": s.within1, "x_err_median_m": s.x_err_median_m,
            "x_err_p90_m": s.x_err_p90_m}


def run(out: Path, *, seeds: int = 10, scale: float = 5.0,
        preset: str = "mobitagbot-prevalent", modes: tuple[str, ...] = ("continuous", "stop")
        ) -> dict:
    """Run the benchmark; writes ``survey.json`` and ``survey.md`` under ``out``."""
    rows = [_one(seed, mode, scale, preset) for mode in modes for seed in range(seeds)]
    summary = {}
    for mode in modes:
        r = [x for x in rows if x["mode"] == mode]
        summary[mode] = {k: float(np.mean([x[k] for x in r])) for k in
                         ("exact", "within1", "x_err_median_m", "x_err_p90_m",
                          "survey_wall_s", "duration_s")}
        summary[mode]["n"] = len(r)
        summary[mode]["all_done"] = all(x["ended"] == "done" for x in r)
    res = {"command": "tagorder " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
           "preset": preset, "time_scale": scale, "summary": summary, "runs": rows}
    out.mkdir(parents=True, exist_ok=True)
    (out / "survey.json").write_text(json.dumps(res, indent=1) + "\n")
    lines = [f"# Live survey against the emulators ({preset}, time scale {scale:g})", "",
             f"`{res['command']}`", "",
             "| mode | seeds | exact | ±1 | x err median (cm) | x err p90 (cm) | "
             "emulated s | wall s |", "|---|---|---|---|---|---|---|---|"]
    for mode, m in summary.items():
        lines.append(f"| {mode} | {m['n']} | {100 * m['exact']:.1f} % | "
                     f"{100 * m['within1']:.1f} % | {100 * m['x_err_median_m']:.2f} | "
                     f"{100 * m['x_err_p90_m']:.2f} | {m['duration_s']:.1f} | "
                     f"{m['survey_wall_s']:.1f} |")
    lines += ["", "Per run: `survey.json`. The localization error includes the odometry's "
              "uncorrected wheel slip (no speed calibration given) and the reader-clock "
              "offset estimate; the order is what the survey is for."]
    (out / "survey.md").write_text("\n".join(lines) + "\n")
    return res
