"""``tagorder track``: registered on the main CLI by :func:`register`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def _vec(text: str | None, name: str) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"{name} wants comma-separated numbers, got {text!r}"
                                 ) from None
    if len(v) not in (2, 3):
        raise typer.BadParameter(f"{name} wants 2 or 3 numbers, got {text!r}")
    return v if len(v) == 3 else (*v, 0.0)


def register(app: typer.Typer, fail, console, bench_app: typer.Typer | None = None) -> None:
    """Add ``track`` to ``app`` and ``tracking`` to ``bench_app`` (``fail(exc)`` reports
    an error and exits)."""
    if bench_app is not None:
        @bench_app.command("tracking")
        def bench_tracking(
            out: Annotated[Path, typer.Option(help="Results folder.")] = Path("bench/results"),
            seeds: Annotated[int, typer.Option(help="Seeded scenes per setting.")] = 10,
            only: Annotated[str | None, typer.Option(
                help="Rerun one case (trackpoint, realtime, channel) into "
                     "tracking.json; aisle: copy the aisle target from speed.json "
                     "(tagorder bench speed --only aisle).")] = None,
        ) -> None:
            """Tagoram's tracking evaluation on the simulator: known and unknown tracks,
            TrackPoint order, real time; writes tracking.json/.md."""
            import json

            from tagorder.bench.tracking import rerun, run

            try:
                res = run(out, seeds=seeds) if only is None else rerun(out, only, seeds=seeds)
            except (ValueError, FileNotFoundError) as exc:
                fail(exc)
            console.print_json(json.dumps(res["targets"]))

    @app.command()
    def track(
        bundle_dir: Annotated[Path, typer.Argument(help="Survey bundle directory (fixed "
                                                   "antennas, moving tags).")],
        track_kind: Annotated[str, typer.Option("--track", help="linear | circular | "
                                                "unknown")] = "linear",
        speed: Annotated[float | None, typer.Option(help="Belt speed, or tangential speed "
                                                    "at --radius, m/s.")] = None,
        direction: Annotated[str | None, typer.Option(help="Linear: direction of travel "
                                                      "X,Y[,Z] (default -x).")] = None,
        centre: Annotated[str | None, typer.Option(help="Circular: centre X,Y[,Z], m.")]
        = None,
        radius: Annotated[float | None, typer.Option(help="Circular: track radius, m.")]
        = None,
        method: Annotated[str, typer.Option(help="Known track: localizer for the initial "
                                            "position.")] = "tagoram-dah",
        unknown_method: Annotated[str, typer.Option(
            help="Unknown track: fit (tagorder's trajectory fit), rts (the chain "
                 "smoothed), paper (Tagoram's chain).")] = "fit",
        step_s: Annotated[float, typer.Option(help="Known track: sample interval, s.")]
        = 0.1,
        out: Annotated[Path, typer.Option(help="tagorder-tracks/1 JSON to write.")]
        = Path("tracks.json"),
        plot: Annotated[Path | None, typer.Option(help="Write a PNG of the trajectories.")]
        = None,
    ) -> None:
        """Track moving tags (Tagoram): a known linear/circular track or an unknown one."""
        from tagorder.errors import TagorderError
        from tagorder.io import load_bundle
        from tagorder.track.known import track_known
        from tagorder.track.tracks import make_track
        from tagorder.track.tracksio import plot_tracks, write_tracks
        from tagorder.track.unknown import track_unknown

        try:
            bundle = load_bundle(bundle_dir)
            if track_kind == "unknown":
                res = track_unknown(bundle, method=unknown_method)
            else:
                motion = bundle.survey.extra.get("motion", {})
                tr = make_track(track_kind, speed_m_s=speed,
                                direction=_vec(direction, "--direction"),
                                centre_m=_vec(centre, "--centre"), radius_m=radius,
                                motion=motion if isinstance(motion, dict) else {})
                res = track_known(bundle, tr, method=method, step_s=step_s)
        except (TagorderError, ValueError) as exc:
            fail(exc)
        write_tracks(res, out)
        console.print(f"{len(res.tags)} tags tracked ({res.method}, {res.track['kind']} "
                      f"track), {len(res.unplaced)} not; wrote {out}")
        for epc, why in res.unplaced.items():
            console.print(f"[yellow]not tracked:[/] {epc}: {why}")
        if plot is not None:
            import numpy as np

            ants = np.array([a.offset_m for a in bundle.survey.antennas.values()])
            if len(bundle.poses):
                ants = ants + np.array([bundle.poses.x_m[0], bundle.poses.y_m[0], 0.0])
            plot_tracks(res, plot, antennas_m=ants)
            console.print(f"wrote {plot}")
