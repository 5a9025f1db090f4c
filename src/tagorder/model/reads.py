"""Columnar tag reads: one numpy array per column, never a Python object per read."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

READ_COLUMNS = ("time_s", "epc", "antenna", "frequency_hz", "phase_rad")
"""Required columns of ``reads.csv`` / ``reads.parquet`` (survey-format.md)."""
OPTIONAL_READ_COLUMNS = ("rssi_dbm", "channel", "doppler_hz")


@dataclass(frozen=True, eq=False)
class Reads:
    """All reads of a survey, sorted by time.

    EPCs are dictionary-encoded: ``epcs`` holds each distinct EPC once (upper-case hex
    strings, never numbers) and ``epc_index`` points into it.

    Attributes
    ----------
    time_s : ndarray, shape (n,), float64
        Read time, seconds since the survey began.
    epc_index : ndarray, shape (n,), int32
        Index into ``epcs``.
    epcs : ndarray, shape (n_tags,), str
        Distinct EPCs.
    antenna : ndarray, shape (n,), int32
        Reader antenna port.
    frequency_hz : ndarray, shape (n,), float64
        Carrier frequency of the read.
    phase_rad : ndarray, shape (n,), float64
        Reported phase in [0, 2π).
    rssi_dbm : ndarray, shape (n,), float64
        Peak RSSI, NaN where not reported.
    channel : ndarray, shape (n,), int32
        Reader channel index, -1 where not reported.
    doppler_hz : ndarray, shape (n,), float64
        Reported Doppler shift, NaN where not reported.
    antenna_xyz_m : ndarray, shape (n, 3), float64, optional
        The antenna phase centre at each read in the survey frame, once resolved
        (:func:`tagorder.model.geometry.resolve_antenna_positions`).
    """

    time_s: np.ndarray
    epc_index: np.ndarray
    epcs: np.ndarray
    antenna: np.ndarray
    frequency_hz: np.ndarray
    phase_rad: np.ndarray
    rssi_dbm: np.ndarray = field(default=None)  # type: ignore[assignment]
    channel: np.ndarray = field(default=None)  # type: ignore[assignment]
    doppler_hz: np.ndarray = field(default=None)  # type: ignore[assignment]
    antenna_xyz_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.time_s)
        if self.rssi_dbm is None:
            object.__setattr__(self, "rssi_dbm", np.full(n, np.nan))
        if self.channel is None:
            object.__setattr__(self, "channel", np.full(n, -1, dtype=np.int32))
        if self.doppler_hz is None:
            object.__setattr__(self, "doppler_hz", np.full(n, np.nan))
        for name in ("epc_index", "antenna", "frequency_hz", "phase_rad", "rssi_dbm",
                     "channel", "doppler_hz"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Reads.{name} has {len(getattr(self, name))} rows, expected {n}")

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_columns(
        cls,
        *,
        time_s: np.ndarray,
        epc: np.ndarray | list[str],
        antenna: np.ndarray,
        frequency_hz: np.ndarray,
        phase_rad: np.ndarray,
        rssi_dbm: np.ndarray | None = None,
        channel: np.ndarray | None = None,
        doppler_hz: np.ndarray | None = None,
        sort: bool = True,
    ) -> Reads:
        """Build from plain columns; EPC strings are upper-cased and dictionary-encoded.

        Parameters
        ----------
        epc : array-like of str, shape (n,)
            EPCs as strings (hex). Numbers are refused: an EPC must stay a string.
        sort : bool
            Sort rows by time (stable), as survey-format.md asks of a loader.
        """
        epc_arr = np.asarray(epc)
        if epc_arr.dtype.kind not in ("U", "S", "O"):
            raise TypeError("EPCs must be strings, not numbers (a leading zero would be lost)")
        # dictionary-encode first, upper-case only the distinct EPCs (fast for 1 M reads)
        raw, raw_index = np.unique(epc_arr.astype(str), return_inverse=True)
        epcs, remap = np.unique(np.char.upper(raw), return_inverse=True)
        epc_index = remap[raw_index]
        reads = cls(
            time_s=np.asarray(time_s, dtype=np.float64),
            epc_index=epc_index.astype(np.int32),
            epcs=epcs,
            antenna=np.asarray(antenna, dtype=np.int32),
            frequency_hz=np.asarray(frequency_hz, dtype=np.float64),
            phase_rad=np.asarray(phase_rad, dtype=np.float64),
            rssi_dbm=None if rssi_dbm is None else np.asarray(rssi_dbm, dtype=np.float64),
            channel=None if channel is None else np.asarray(channel, dtype=np.int32),
            doppler_hz=None if doppler_hz is None else np.asarray(doppler_hz, dtype=np.float64),
        )
        return reads.sorted_by_time() if sort else reads

    # ------------------------------------------------------------------ basics
    def __len__(self) -> int:
        return len(self.time_s)

    @property
    def n_tags(self) -> int:
        """Number of distinct EPCs."""
        return len(self.epcs)

    @property
    def epc(self) -> np.ndarray:
        """The EPC string of every read, shape (n,) (materialised on demand)."""
        return self.epcs[self.epc_index]

    def take(self, idx: np.ndarray) -> Reads:
        """Rows ``idx`` (indices or boolean mask), same EPC dictionary."""
        return replace(
            self,
            time_s=self.time_s[idx],
            epc_index=self.epc_index[idx],
            antenna=self.antenna[idx],
            frequency_hz=self.frequency_hz[idx],
            phase_rad=self.phase_rad[idx],
            rssi_dbm=self.rssi_dbm[idx],
            channel=self.channel[idx],
            doppler_hz=self.doppler_hz[idx],
            antenna_xyz_m=None if self.antenna_xyz_m is None else self.antenna_xyz_m[idx],
        )

    def sorted_by_time(self) -> Reads:
        """Rows sorted by ``time_s`` (stable, so equal times keep their file order)."""
        order = np.argsort(self.time_s, kind="stable")
        if np.all(order == np.arange(len(order))):
            return self
        return self.take(order)

    def with_positions(self, antenna_xyz_m: np.ndarray) -> Reads:
        """A copy with the resolved antenna positions, shape (n, 3)."""
        return replace(self, antenna_xyz_m=np.asarray(antenna_xyz_m, dtype=np.float64))

    def compact(self) -> Reads:
        """Drop EPCs that no row refers to any more (after a selection)."""
        used, new_index = np.unique(self.epc_index, return_inverse=True)
        return replace(self, epcs=self.epcs[used], epc_index=new_index.astype(np.int32))

    def by_tag(self) -> Iterator[TagReads]:
        """Each tag's reads (time-ordered), in EPC order."""
        order = np.argsort(self.epc_index, kind="stable")
        codes = self.epc_index[order]
        bounds = np.flatnonzero(np.diff(codes)) + 1
        starts = np.concatenate(([0], bounds))
        stops = np.concatenate((bounds, [len(codes)]))
        for a, b in zip(starts, stops, strict=True):
            if b > a:
                rows = order[a:b]
                yield TagReads(epc=str(self.epcs[codes[a]]), reads=self.take(rows))

    def for_epc(self, epc: str) -> TagReads:
        """The reads of one EPC; ``KeyError`` if the survey never saw it."""
        hits = np.flatnonzero(self.epcs == epc.upper())
        if len(hits) == 0:
            raise KeyError(epc)
        return TagReads(epc=epc.upper(), reads=self.take(self.epc_index == hits[0]))


@dataclass(frozen=True, eq=False)
class TagReads:
    """One tag's reads (a :class:`Reads` whose rows all share one EPC)."""

    epc: str
    reads: Reads

    def __len__(self) -> int:
        return len(self.reads)
