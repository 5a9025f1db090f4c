"""Turn columns parsed by an importer into a :class:`~tagorder.model.Bundle`."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from tagorder.errors import BundleError
from tagorder.io._meta import DEFAULT_BORESIGHT
from tagorder.io.bundle import TIME_TOLERANCE_S
from tagorder.model.reads import Reads
from tagorder.model.survey import Antenna, Bundle, Poses, Survey


def default_survey(ports: np.ndarray, frequencies_hz: np.ndarray) -> Survey:
    """Every port seen gets offset [0, 0, 0] and boresight [0, 1, 0] (geometry unknown)."""
    antennas = {int(p): Antenna(offset_m=np.zeros(3), boresight=np.array(DEFAULT_BORESIGHT))
                for p in np.unique(ports)}
    return Survey(antennas=antennas, frequencies_hz=np.unique(frequencies_hz))


def assemble(
    *,
    file: str,
    source: str,
    rows: np.ndarray,
    antenna_column: str,
    time_column: str,
    time_s: np.ndarray,
    epc: list[str],
    antenna: np.ndarray,
    frequency_hz: np.ndarray,
    phase_rad: np.ndarray,
    rssi_dbm: np.ndarray | None,
    channel: np.ndarray | None,
    doppler_hz: np.ndarray | None,
    survey: Survey | None,
    poses: Poses | None,
    notes: list[str],
) -> Bundle:
    """Check against the survey and poses, then build the bundle (reads sorted by time).

    Parameters
    ----------
    file : str
        Source named in errors.
    source : str
        What was imported (``"itemtest"``, ``"sllurp"``), recorded with the notes in
        ``survey.extra["import"]`` so they travel with a written bundle.
    rows : ndarray, shape (n,), int
        The source row (line or report number) of each read, for errors.
    antenna_column, time_column : str
        The source's names for the antenna and time fields, for errors.
    """
    if survey is None:
        survey = default_survey(antenna, frequency_hz)
        notes.append("antenna geometry unknown: every port at offset [0, 0, 0], "
                     "boresight [0, 1, 0]; pass a survey to set it")
    else:
        ports = np.array(sorted(survey.antennas))
        bad = np.flatnonzero(~np.isin(antenna, ports))
        if len(bad):
            i = int(bad[0])
            raise BundleError(f"antenna port {int(antenna[i])} is not in the survey's antennas "
                              f"({', '.join(str(int(p)) for p in ports)})",
                              file=file, row=int(rows[i]), column=antenna_column)
    if poses is None:
        poses = Poses.still()
        notes.append("motion unknown: a single still pose at the origin")
    elif len(poses) > 1:
        lo = poses.time_s[0] - TIME_TOLERANCE_S
        hi = poses.time_s[-1] + TIME_TOLERANCE_S
        bad = np.flatnonzero((time_s < lo) | (time_s > hi))
        if len(bad):
            i = int(bad[0])
            raise BundleError(f"read at {time_s[i]:g} s is outside the poses' time span "
                              f"[{poses.time_s[0]:g}, {poses.time_s[-1]:g}] s",
                              file=file, row=int(rows[i]), column=time_column)
    reads = Reads.from_columns(time_s=time_s, epc=np.array(epc, dtype=str), antenna=antenna,
                               frequency_hz=frequency_hz, phase_rad=phase_rad,
                               rssi_dbm=rssi_dbm, channel=channel, doppler_hz=doppler_hz)
    survey = replace(survey, extra={**survey.extra, "import": {
        "source": source, "file": Path(file).name, "notes": list(notes)}})
    return Bundle(survey=survey, reads=reads, poses=poses, notes=notes)
