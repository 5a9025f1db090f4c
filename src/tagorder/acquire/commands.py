"""The acquisition commands: ``survey``, ``emulate-reader``, ``emulate-robot``, ``emulate``
and ``calibrate-speed``. :func:`register` adds them to the ``tagorder`` Typer app."""

from __future__ import annotations

import json
import signal
import sys
import threading
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

console = Console()
err = Console(stderr=True)

TimeScale = Annotated[float, typer.Option(
    "--time-scale", help="Emulated seconds per wall second (tests); every process of one "
    "run must use the same value.")]


def _fail(msg: str) -> None:
    err.print("[bold red]error:[/] ", end="")
    err.print(msg, markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


def _wait_forever(closers: list) -> None:
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    try:
        while not done.wait(0.2):
            pass
    except KeyboardInterrupt:
        pass
    for c in closers:
        c()


def _scene(preset: str, seed: int):
    from tagorder.acquire.livescene import LiveScene
    from tagorder.sim import scene_for

    try:
        return LiveScene(scene_for(preset, seed))
    except (KeyError, TypeError, ValueError) as exc:
        _fail(str(exc))


def _write_truth(live, truth: Path | None, catalog: Path | None) -> None:
    from tagorder.io._meta import truth_to_json

    if truth is not None:
        truth.write_text(json.dumps(truth_to_json(live.truth()), indent=1) + "\n")
        console.print(f"truth: {truth}")
    if catalog is not None:
        cat = live.catalog()
        rows = ["epc,shelf,position,label"] + [
            f"{e},{s},{int(p)},{lab}" for e, s, p, lab in
            zip(cat.epc, cat.shelf, cat.position, cat.label, strict=True)]
        catalog.write_text("\n".join(rows) + "\n")
        console.print(f"catalog: {catalog}")


def emulate_reader(
    preset: Annotated[str, typer.Option(help="Scene preset (tagorder simulate --list).")]
    = "mobitagbot-prevalent",
    seed: Annotated[int, typer.Option(help="Scene seed.")] = 0,
    port: Annotated[int, typer.Option(help="LLRP port on 127.0.0.1 (0: any free).")] = 5084,
    time_scale: TimeScale = 1.0,
    truth: Annotated[Path | None, typer.Option(help="Write the scene's truth.json here.")]
    = None,
    no_impinj: Annotated[bool, typer.Option(help="Emulate a reader without the Impinj "
                                                 "extensions.")] = False,
    clock_unset: Annotated[bool, typer.Option(help="The reader's clock was never set "
                                                   "(timestamps from 2000).")] = False,
) -> None:
    """An LLRP reader on loopback; the antennas move along the scene's scripted path."""
    from tagorder.acquire.clock import Clock
    from tagorder.acquire.livescene import ScriptedTrack
    from tagorder.acquire.reader_emulator import ReaderEmulator

    live = _scene(preset, seed)
    sc = live.scene
    track = ScriptedTrack(sc.speed_m_s * (1 + sc.speed_drift),
                          live.path_length_m * (1 + sc.speed_drift))
    emu = ReaderEmulator(live, track, Clock(time_scale), port=port, impinj=not no_impinj,
                         clock_unset=clock_unset).start()
    _write_truth(live, truth, None)
    console.print(f"reader: 127.0.0.1:{emu.port}", highlight=False)
    sys.stdout.flush()
    _wait_forever([emu.close])


def emulate_robot(
    floor: Annotated[str, typer.Option(help="Floor type: tile, wood, carpet, concrete.")]
    = "tile",
    time_scale: TimeScale = 1.0,
) -> None:
    """A Create 2 on a pseudo-terminal; prints its path (/dev/pts/N)."""
    from tagorder.acquire.clock import Clock
    from tagorder.acquire.robot_emulator import Create2Emulator

    try:
        emu = Create2Emulator(Clock(time_scale), floor=floor).start()
    except ValueError as exc:
        _fail(str(exc))
    console.print(f"robot: {emu.path}", highlight=False)
    sys.stdout.flush()
    _wait_forever([emu.close])


def emulate(
    preset: Annotated[str, typer.Option(help="Scene preset.")] = "mobitagbot-prevalent",
    seed: Annotated[int, typer.Option(help="Scene seed.")] = 0,
    port: Annotated[int, typer.Option(help="LLRP port (0: any free).")] = 5084,
    time_scale: TimeScale = 1.0,
    truth: Annotated[Path | None, typer.Option(help="Write the scene's truth.json here.")]
    = None,
    catalog: Annotated[Path | None, typer.Option(help="Write the scene's catalog.csv "
                                                      "here.")] = None,
    floor: Annotated[str | None, typer.Option(
        help="Floor type (its wheel slip); default the scene's own speed drift.")] = None,
) -> None:
    """Both emulators: the reader's scene follows the robot's true motion. Prints the
    reader's address and the robot's pseudo-terminal."""
    from tagorder.acquire.clock import Clock
    from tagorder.acquire.livescene import MotionTrack
    from tagorder.acquire.reader_emulator import ReaderEmulator
    from tagorder.acquire.robot_emulator import Create2Emulator

    live = _scene(preset, seed)
    clock = Clock(time_scale)
    track = MotionTrack()
    try:
        robot = Create2Emulator(clock, track, floor=floor or "tile",
                                slip=None if floor else live.speed_drift).start()
    except ValueError as exc:
        _fail(str(exc))
    reader = ReaderEmulator(live, track, clock, port=port).start()
    _write_truth(live, truth, catalog)
    console.print(f"reader: 127.0.0.1:{reader.port}", highlight=False)
    console.print(f"robot: {robot.path}", highlight=False)
    sys.stdout.flush()
    _wait_forever([reader.close, robot.close])


def _load_calibration(path: Path | None, floor: str | None):
    from tagorder.model import SpeedCalibration

    if floor is None:
        return None
    if path is None or not path.is_file():
        _fail(f"no speed calibration file {path} (run tagorder calibrate-speed first)")
    data = json.loads(path.read_text())
    if floor not in data.get("floors", {}):
        _fail(f"{path}: no calibration for floor {floor!r} (have "
              f"{sorted(data.get('floors', {}))})")
    c = data["floors"][floor]
    return SpeedCalibration(c["commanded_m_s"], c["duration_s"], c["measured_distance_m"])


def survey(
    reader: Annotated[str, typer.Option(help="Reader address HOST[:PORT].")],
    robot: Annotated[str, typer.Option(help="Robot serial port (/dev/ttyUSB0, /dev/pts/N).")],
    length: Annotated[float, typer.Option(help="Path length along the shelf, m.")],
    out: Annotated[Path, typer.Option(help="Bundle directory to write.")],
    mode: Annotated[str, typer.Option(help="continuous or stop (stop-and-go).")]
    = "continuous",
    speed: Annotated[float, typer.Option(help="Commanded speed, m/s.")] = 0.05,
    step: Annotated[float, typer.Option(help="Stop-and-go step, m.")] = 0.02,
    dwell: Annotated[float, typer.Option(help="Stop-and-go dwell, s.")] = 1.0,
    catalog: Annotated[Path | None, typer.Option(help="catalog.csv to copy into the "
                                                      "bundle (misplaced items).")] = None,
    antennas: Annotated[str, typer.Option(help="Antenna ports to use, comma-separated.")]
    = "1,2",
    tx_power: Annotated[float | None, typer.Option(
        help="Transmit power, dBm (the closest level the reader has; default its "
             "maximum).")] = None,
    channels: Annotated[str | None, typer.Option(
        help="A fixed channel list (1-based ChannelIndex, comma-separated), only where the "
             "region allows one; default: hop over the reader's table.")] = None,
    search_mode: Annotated[str, typer.Option(
        help="Impinj search mode: reader-selected, single-target, dual-target, "
             "single-target-suppression.")] = "dual-target",
    shelf_distance: Annotated[float | None, typer.Option(
        help="Nominal distance from the path to the shelf face, m.")] = None,
    shelf_z: Annotated[str | None, typer.Option(
        help="Height range of the tags, MIN,MAX in m (with --shelf-distance: the search "
             "region).")] = None,
    floor: Annotated[str | None, typer.Option(help="Floor name of a stored speed "
                                                   "calibration.")] = None,
    calibration: Annotated[Path | None, typer.Option(help="Speed calibration file.")]
    = Path("speed-calibration.json"),
    takeover: Annotated[bool, typer.Option(help="If another client holds the reader, wait "
                                                "for it to let go.")] = False,
    references: Annotated[Path | None, typer.Option(
        help="Reference tags of known position (CSV epc,x_m): calibrate the speed from "
             "them and store it in the bundle.")] = None,
    time_scale: TimeScale = 1.0,
    locate: Annotated[bool, typer.Option(help="Order the shelf when done.")] = True,
    upload: Annotated[str | None, typer.Option(
        help="A tagorder service's URL, e.g. http://host:8000: stream the survey there "
             "while it runs (a chunk a second, spooled in OUT/.upload, resent after a "
             "dropped connection; the survey never waits for the network), then file it "
             "there.")] = None,
    token: Annotated[str | None, typer.Option(help="The service's upload-scope token.")]
    = None,
    upload_wait: Annotated[float, typer.Option(
        help="After the survey, how long to wait for the upload to catch up, s (then "
             "`tagorder survey-upload` finishes it).")] = 120.0,
) -> None:
    """Drive the robot along the shelf, read, write the bundle as it goes, then order it
    (and, with --upload, stream it to the service as it goes)."""
    from rich.live import Live

    from tagorder.acquire.clock import Clock
    from tagorder.acquire.reader import ReaderClient, ReaderError
    from tagorder.acquire.robot import Robot, RobotError
    from tagorder.acquire.survey import DEFAULT_ANTENNAS, SurveyPlan, run_survey
    from tagorder.errors import TagorderError
    from tagorder.io import load_catalog

    if (upload is None) != (token is None):
        _fail("--upload and --token go together")
    try:
        plan = SurveyPlan(length_m=length, mode=mode, speed_m_s=speed, step_m=step,
                          dwell_s=dwell)
        ports = [int(p) for p in antennas.split(",")]
        chans = [int(c) for c in channels.split(",")] if channels else None
        rc = ReaderClient(reader, antennas=ports, tx_power_dbm=tx_power, channels=chans,
                          search_mode=search_mode)
        z_rng = tuple(float(v) for v in shelf_z.split(",")) if shelf_z else None
        if z_rng is not None and (len(z_rng) != 2 or z_rng[0] > z_rng[1]):
            raise ValueError(f"--shelf-z wants MIN,MAX, got {shelf_z!r}")
    except ValueError as exc:
        _fail(str(exc))
    cal = _load_calibration(calibration, floor)
    cat = None
    if catalog is not None:
        try:
            cat = load_catalog(catalog)
        except TagorderError as exc:
            _fail(str(exc))
    clock = Clock(time_scale)
    ant_geom = {p: DEFAULT_ANTENNAS.get(p, ((0.0, 0.0, 0.3), (0.0, 1.0, 0.0))) for p in ports}
    try:
        bot = Robot(robot, settle_s=min(0.5, 0.5 / time_scale))
    except RobotError as exc:
        _fail(str(exc))
    live = Live(console=err, transient=True, auto_refresh=False,
                redirect_stdout=False) if sys.stderr.isatty() else None

    def show(st) -> None:
        if live is None:
            return
        chans = " ".join(f"{c}:{n}" for c, n in sorted(st.per_channel.items()))
        ants = " ".join(f"{a}:{n}" for a, n in sorted(st.per_antenna.items()))
        sent = "" if sender is None else (
            f"\nupload: {sender.acked}/{sender.n_chunks} chunks acknowledged"
            + (f" (retrying: {sender.last_error})" if sender.pending > 2 and
               sender.last_error else ""))
        live.update(f"{st.distance_m:6.3f} m  {st.rate_per_s:5.0f} reads/s  tags "
                    f"{len(st.tags)}  left {st.time_left_s:5.1f} s\nantennas {ants}\n"
                    f"channels {chans}{sent}", refresh=True)

    sender = None
    if upload is not None:
        from tagorder.acquire.live_upload import LiveUpload

        sender = LiveUpload(upload, token or "")
    try:
        if live is not None:
            live.start()
        st = run_survey(rc, bot, plan, out, clock=clock, catalog=cat, antennas=ant_geom,
                        shelf_y_m=shelf_distance, shelf_z_m=z_rng, calibration=cal,
                        takeover=takeover, on_update=show, upload=sender)
    except (ReaderError, RobotError, FileExistsError) as exc:
        bot.close()
        if sender is not None:
            sender.close()
        _fail(str(exc))
    finally:
        if live is not None:
            live.stop()
    for note in st.notes:
        console.print(f"[yellow]note:[/] {note}")
    console.print(f"survey {st.ended}: {st.reads} reads of {len(st.tags)} tags over "
                  f"{st.distance_m:.3f} m in {st.elapsed_s:.1f} s -> {out}")
    failed = None
    if locate and st.reads:
        from tagorder.io import load_bundle
        from tagorder.pipeline import locate_bundle
        from tagorder.report import print_result

        try:
            b = load_bundle(out)
            result = locate_bundle(b)
            if references is not None:
                result = _calibrate_from_references(out, references, result, speed)
                b = load_bundle(out)
            print_result(console, result, b.catalog)
        except (TagorderError, ValueError) as exc:
            failed = str(exc)  # the survey is still sent
    if sender is not None and not st.reads:
        sender.close()
        console.print(f"[yellow]note:[/] no reads: nothing filed at {upload}")
    elif sender is not None:
        from tagorder.acquire.live_upload import UploadFailed

        try:
            ans = sender.finish(upload_wait)
        except UploadFailed as exc:
            _fail(f"upload to {upload} not finished (the bundle is kept in {out}; "
                  f"`tagorder survey-upload {out} --upload {upload} --token ...` finishes "
                  f"it): {exc}")
        finally:
            sender.close()
        console.print(f"uploaded to {upload}: survey {ans['id']} ({ans['status']}"
                      f"{', already there' if ans.get('duplicate') else ''})")
        if ans.get("digest_matches") is False:
            console.print("[yellow]note:[/] the service's copy differs byte-wise from "
                          f"{out} (another pyarrow?): do not upload {out} again")
    if failed is not None:
        _fail(failed)
    if st.ended != "done":
        raise typer.Exit(code=1)


def survey_upload(
    bundle: Annotated[Path, typer.Argument(help="The survey's bundle directory.")],
    upload: Annotated[str, typer.Option(help="The tagorder service's URL.")],
    token: Annotated[str, typer.Option(help="The service's upload-scope token.")],
    wait: Annotated[float, typer.Option(help="How long to keep trying, s.")] = 120.0,
) -> None:
    """Finish sending a survey to the service: the live upload that `tagorder survey
    --upload` left unfinished (BUNDLE/.upload), or else the whole bundle (resumable; also
    when the service has abandoned the live survey, which had no chunk for too long)."""
    import httpx

    from tagorder.acquire.live_upload import UploadFailed, send_survey

    try:
        ans, note = send_survey(bundle, upload, token, timeout_s=wait)
    except (UploadFailed, httpx.HTTPError, OSError) as exc:
        _fail(f"upload of {bundle} to {upload} failed (the bundle is kept): {exc}")
    if note:
        console.print("[yellow]note:[/] ", end="")
        console.print(note, markup=False, highlight=False)
    console.print(f"uploaded to {upload}: survey {ans['id']} ({ans['status']}"
                  f"{', already there' if ans.get('duplicate') else ''})")


def _calibrate_from_references(out: Path, references: Path, result, speed: float):
    """Speed calibration from reference tags: into survey.json, then locate again."""
    import csv
    from dataclasses import replace

    from tagorder.acquire.calibration import calibration_from_references
    from tagorder.io import load_bundle
    from tagorder.io._meta import survey_to_json
    from tagorder.pipeline import locate_bundle

    with open(references, newline="") as f:
        refs = {row["epc"].strip().upper(): float(row["x_m"]) for row in csv.DictReader(f)}
    cal = calibration_from_references(result, refs, commanded_m_s=speed)
    b = load_bundle(out)
    survey = replace(b.survey, speed_calibration=cal)
    (out / "survey.json").write_text(json.dumps(survey_to_json(survey), indent=2) + "\n")
    console.print(f"speed calibration from {len(refs)} reference tags: true/commanded "
                  f"{cal.scale:.4f} (stored in {out / 'survey.json'})")
    return locate_bundle(load_bundle(out))


def calibrate_speed(
    robot: Annotated[str, typer.Option(help="Robot serial port.")],
    floor: Annotated[str, typer.Option(help="Name of the floor this calibration is for.")],
    speed: Annotated[float, typer.Option(help="Commanded speed, m/s.")] = 0.05,
    duration: Annotated[float, typer.Option(help="Drive time, s.")] = 20.0,
    measured: Annotated[float | None, typer.Option(
        help="Measured distance, m (asked for when not given).")] = None,
    store: Annotated[Path, typer.Option(help="Calibration file to update.")]
    = Path("speed-calibration.json"),
    time_scale: TimeScale = 1.0,
) -> None:
    """MobiTagbot §5.2: drive ``duration`` s at ``speed``, measure how far the robot really
    went, store Δv = measured/duration − speed for this floor."""
    from tagorder.acquire.calibration import drive_for, store_calibration
    from tagorder.acquire.clock import Clock
    from tagorder.acquire.robot import Robot, RobotError

    try:
        bot = Robot(robot, settle_s=min(0.5, 0.5 / time_scale))
        odo, spent_s = drive_for(bot, speed, duration, Clock(time_scale))
    except (RobotError, ValueError) as exc:
        _fail(str(exc))
    console.print(f"drove {spent_s:.2f} s at {speed:g} m/s; the encoders say {odo:.4f} m")
    if measured is None:
        measured = typer.prompt("measured distance (m)", type=float)
    entry = store_calibration(store, floor, speed, spent_s, measured)
    console.print(f"floor {floor!r}: Δv = {entry['delta_v_m_s']:+.5f} m/s "
                  f"(true/commanded {entry['scale']:.4f}) -> {store}")


def bench_survey(
    out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
    seeds: Annotated[int, typer.Option(help="Seeded scenes per mode.")] = 10,
    time_scale: TimeScale = 5.0,
    preset: Annotated[str, typer.Option(help="Scene preset.")] = "mobitagbot-prevalent",
) -> None:
    """Live surveys against both emulators (continuous and stop-and-go), many seeds:
    order accuracy and localization error; writes survey.json and survey.md."""
    from tagorder.bench.survey import run

    console.print_json(json.dumps(run(out, seeds=seeds, scale=time_scale,
                                      preset=preset)["summary"]))


def register(app: typer.Typer, bench_app: typer.Typer | None = None) -> None:
    """Add the acquisition commands to ``app`` (and ``bench survey`` to ``bench_app``)."""
    if bench_app is not None:
        bench_app.command("survey")(bench_survey)
    app.command("survey")(survey)
    app.command("survey-upload")(survey_upload)
    app.command("emulate-reader")(emulate_reader)
    app.command("emulate-robot")(emulate_robot)
    app.command("emulate")(emulate)
    app.command("calibrate-speed")(calibrate_speed)
