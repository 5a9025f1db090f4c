"""Reader client: an Impinj reader over LLRP through sllurp's library API.

:class:`ReaderClient` connects, reads the reader's capabilities (antennas, transmit power
table, FrequencyHopTable), configures antennas, power, channels and the Impinj search
mode, and asks for every read with AntennaID, ChannelIndex, PeakRSSI,
FirstSeenTimestampUTC and the Impinj extensions (RF phase angle, peak RSSI, Doppler).

sllurp calls back on its socket thread: the callback only puts the raw report list on a
bounded queue (``put_nowait``; a full queue drops the batch and counts it, it never
blocks the socket thread). :meth:`ReaderClient.drain` converts what is queued on the
caller's thread with :func:`convert_reports`, exactly:

- ``phase_rad = ImpinjRFPhaseAngle / 4096 · 2π``
- ``rssi_dbm = ImpinjPeakRSSI / 100``
- ``doppler_hz = ImpinjRFDopplerFrequency / 16``
- ``frequency_hz`` = the reader's FrequencyHopTable entry at ``ChannelIndex`` (1-based;
  kHz in LLRP), never a formula
- ``time_us = FirstSeenTimestampUTC`` (µs on the reader's clock; :class:`ReaderTimeMap`
  maps it onto survey time)
- ``epc`` upper-case hex.
"""

from __future__ import annotations

import logging
import math
import queue
import socket
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from tagorder.errors import TagorderError

log = logging.getLogger(__name__)

TWO_PI = 2.0 * math.pi
Y2001_UTC_US = 978_307_200_000_000
SEARCH_MODES = {"reader-selected": 0, "single-target": 1, "dual-target": 2,
                "single-target-suppression": 3}


class ReaderError(TagorderError):
    """The reader refused, lacks a capability, or sent something unusable."""


@dataclass
class ConvertedReads:
    """Columns of converted reads, shape (n,) each."""

    time_us: np.ndarray
    epc: np.ndarray
    antenna: np.ndarray
    channel: np.ndarray
    frequency_hz: np.ndarray
    phase_rad: np.ndarray
    rssi_dbm: np.ndarray
    doppler_hz: np.ndarray

    def __len__(self) -> int:
        return len(self.time_us)

    def take(self, idx: np.ndarray) -> ConvertedReads:
        return ConvertedReads(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def _one(v):
    while isinstance(v, tuple | list) and len(v) == 1:
        v = v[0]
    return v


def _epc_hex(v) -> str:
    v = _one(v)
    if isinstance(v, bytes | bytearray):
        s = bytes(v).decode("ascii")  # sllurp gives the EPC as hexlified bytes
    else:
        s = str(v)
    return s.upper()


def hop_table_hz(capabilities: dict, hop_table_id: int = 1) -> np.ndarray:
    """The reader's channel list from its GET_READER_CAPABILITIES_RESPONSE (as sllurp
    decodes it): the FrequencyHopTable with ``hop_table_id`` (else the first), or the
    FixedFrequencyTable of a non-hopping region. Hz, in the table's order (entry
    ``ChannelIndex - 1``).

    Raises
    ------
    ReaderError
        When the capabilities hold neither table.
    """
    try:
        info = capabilities["RegulatoryCapabilities"]["UHFBandCapabilities"][
            "FrequencyInformation"]
    except (KeyError, TypeError):
        raise ReaderError("the reader's capabilities have no FrequencyInformation: cannot "
                          "map ChannelIndex to a frequency") from None
    tables = info.get("FrequencyHopTable") or []
    if isinstance(tables, dict):
        tables = [tables]
    for t in tables:
        if t.get("HopTableId") == hop_table_id:
            return np.asarray(t["Frequency"], dtype=np.float64) * 1e3
    if tables:
        return np.asarray(tables[0]["Frequency"], dtype=np.float64) * 1e3
    fixed = info.get("FixedFrequencyTable")
    if fixed and fixed.get("Frequency"):
        return np.asarray(fixed["Frequency"], dtype=np.float64) * 1e3
    raise ReaderError("the reader's FrequencyInformation has no hop table and no fixed "
                      "frequency table")


def convert_reports(reports: Sequence[dict], hop_hz: np.ndarray) -> ConvertedReads:
    """Convert sllurp TagReportData dicts to read columns (module docstring).

    Raises
    ------
    ReaderError
        A report without ImpinjRFPhaseAngle (the Impinj extensions are off or absent),
        without ChannelIndex or FirstSeenTimestampUTC, or a ChannelIndex outside the
        hop table; the message names the report and the field.
    """
    n = len(reports)
    t = np.empty(n, dtype=np.int64)
    ant = np.empty(n, dtype=np.int64)
    chan = np.empty(n, dtype=np.int64)
    code = np.empty(n, dtype=np.float64)
    rssi = np.full(n, np.nan)
    dop = np.full(n, np.nan)
    epc = np.empty(n, dtype=object)
    for i, r in enumerate(reports):
        try:
            code[i] = _one(r["ImpinjRFPhaseAngle"])
        except KeyError:
            raise ReaderError(
                f"tag report {i} has no ImpinjRFPhaseAngle: phase reporting needs the "
                "Impinj LLRP extensions (an Impinj reader with extensions enabled)") from None
        for key in ("ChannelIndex", "FirstSeenTimestampUTC", "AntennaID"):
            if key not in r:
                raise ReaderError(f"tag report {i} has no {key}; enable it in the "
                                  "ROSpec's TagReportContentSelector")
        t[i] = _one(r["FirstSeenTimestampUTC"])
        ant[i] = _one(r["AntennaID"])
        chan[i] = _one(r["ChannelIndex"])
        if "ImpinjPeakRSSI" in r:
            rssi[i] = _one(r["ImpinjPeakRSSI"]) / 100.0
        if "ImpinjRFDopplerFrequency" in r:
            dop[i] = _one(r["ImpinjRFDopplerFrequency"]) / 16.0
        epc[i] = _epc_hex(r.get("EPC", r.get("EPC-96")))
    bad = np.flatnonzero((chan < 1) | (chan > len(hop_hz)))
    if len(bad):
        raise ReaderError(f"tag report {bad[0]}: ChannelIndex {chan[bad[0]]} is outside the "
                          f"reader's hop table (1..{len(hop_hz)})")
    return ConvertedReads(time_us=t, epc=epc.astype(str), antenna=ant, channel=chan,
                          frequency_hz=hop_hz[chan - 1] if n else np.zeros(0),
                          phase_rad=code / 4096.0 * TWO_PI, rssi_dbm=rssi, doppler_hz=dop)


@dataclass
class ReaderTimeMap:
    """Reader clock (µs) → survey time (s).

    The offset is ``min(host receipt time − newest read time in the report)`` over the
    reports of the first ``calibrate_s`` seconds (the least-delayed report bounds it
    best), then frozen; the survey holds its reads until then, so that no read is ever
    written with another offset than the rest. A reader clock before 2001 means
    it was never set: mapped the same way onto the host clock, with a note.
    """

    calibrate_s: float = 1.0
    offset_s: float | None = None
    frozen: bool = False
    first_host_s: float | None = None
    notes: list[str] = field(default_factory=list)

    def observe(self, host_s: float, newest_us: int) -> None:
        if self.frozen:
            return
        if self.first_host_s is None:
            self.first_host_s = host_s
            if newest_us < Y2001_UTC_US:
                self.notes.append(
                    "the reader's clock is not set (timestamps in the year "
                    f"{time.gmtime(newest_us / 1e6).tm_year}): its timestamps were mapped onto "
                    "the host clock by their offset at the start of the survey")
        cand = host_s - newest_us / 1e6
        self.offset_s = cand if self.offset_s is None else min(self.offset_s, cand)
        if host_s - self.first_host_s >= self.calibrate_s:
            self.frozen = True

    def survey_s(self, time_us: np.ndarray) -> np.ndarray:
        if self.offset_s is None:
            raise RuntimeError("no report observed yet")
        return np.asarray(time_us, dtype=np.float64) / 1e6 + self.offset_s


class ReaderClient:
    """An LLRP reader driven through sllurp's :class:`~sllurp.llrp.LLRPReaderClient`.

    Parameters
    ----------
    host : str
        Reader address; ``HOST:PORT`` is accepted.
    port : int
    antennas : sequence of int
        Antenna ports to use.
    tx_power_dbm : float, optional
        Transmit power (the closest level of the reader's table); default its maximum.
    channels : sequence of int, optional
        A fixed channel list (1-based ChannelIndex); only where the region allows it
        (the reader refuses it otherwise). Default: hop over the whole table.
    search_mode : str
        Impinj inventory search mode, a key of :data:`SEARCH_MODES`.
    queue_size : int
        Report batches held between sllurp's thread and :meth:`drain`.
    report_every_n_tags : int
        Reads per RO_ACCESS_REPORT.
    """

    def __init__(self, host: str, port: int = 5084, *, antennas: Sequence[int] = (1, 2),
                 tx_power_dbm: float | None = None, channels: Sequence[int] | None = None,
                 search_mode: str = "dual-target", queue_size: int = 1024,
                 report_every_n_tags: int = 64, keepalive_ms: int = 10_000) -> None:
        if ":" in host:
            host, p = host.rsplit(":", 1)
            port = int(p)
        if search_mode not in SEARCH_MODES:
            raise ValueError(f"search_mode must be one of {sorted(SEARCH_MODES)}, got "
                             f"{search_mode!r}")
        self.host, self.port = host, int(port)
        self.antennas = [int(a) for a in antennas]
        self.tx_power_dbm = tx_power_dbm
        self.channels = list(channels) if channels else None
        self.search_mode = search_mode
        self.report_every_n_tags = report_every_n_tags
        self.keepalive_ms = keepalive_ms
        self.queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self.dropped_batches = 0
        self.hop_hz: np.ndarray | None = None
        self.capabilities: dict = {}
        self._client = None
        self._inventorying = threading.Event()
        self._lost = threading.Event()
        self._deleted = threading.Event()  # DELETE_ROSPEC_RESPONSE seen
        self.close_notes: list[str] = []
        """What went wrong while stopping the reader (for the survey's notes)."""
        self._error: str | None = None
        self._error_kind = ""
        self.clock_marks: list[tuple[float, int]] = []
        """(host monotonic receipt time, reader UTC µs) of each reader event."""

    # ------------------------------------------------------------------ sllurp side
    def _config(self):
        from sllurp.llrp import LLRPReaderConfig

        cfg = {
            "antennas": self.antennas,
            "tx_power": 0,
            "report_every_n_tags": self.report_every_n_tags,
            "report_timeout_ms": 0,
            "impinj_reports": True,
            "impinj_search_mode": SEARCH_MODES[self.search_mode],
            "impinj_tag_content_selector": {"EnableRFPhaseAngle": True,
                                            "EnablePeakRSSI": True,
                                            "EnableRFDopplerFrequency": True},
            "tag_content_selector": {"EnableROSpecID": False, "EnableSpecIndex": False,
                                     "EnableInventoryParameterSpecID": False,
                                     "EnableAntennaID": True, "EnableChannelIndex": True,
                                     "EnablePeakRSSI": True,
                                     "EnableFirstSeenTimestamp": True,
                                     "EnableLastSeenTimestamp": False,
                                     "EnableTagSeenCount": False,
                                     "EnableAccessSpecID": False},
            "keepalive_interval": self.keepalive_ms,
            "reconnect": False,
            "start_inventory": True,
            "reset_on_connect": True,
        }
        if self.tx_power_dbm is not None:
            cfg["tx_power_dbm"] = float(self.tx_power_dbm)
        if self.channels:
            cfg["frequencies"] = {"HopTableId": 1, "ChannelList": self.channels,
                                  "Automatic": False}
        return LLRPReaderConfig(cfg)

    def _on_reports(self, _reader, reports) -> None:  # sllurp's socket thread
        try:
            self.queue.put_nowait((time.monotonic(), list(reports)))
        except queue.Full:
            self.dropped_batches += 1

    def _on_message(self, _reader, lmsg) -> None:  # sllurp's socket thread
        name = lmsg.getName()
        md = lmsg.msgdict.get(name, {})
        if name == "READER_EVENT_NOTIFICATION":
            data = md.get("ReaderEventNotificationData", {})
            ts = data.get("UTCTimestamp", {})
            if isinstance(ts, dict) and "Microseconds" in ts:
                # the reader stamps events with its own clock: a clock sync point
                self.clock_marks.append((time.monotonic(), int(ts["Microseconds"])))
            ev = data.get("ConnectionAttemptEvent")
            if ev and ev.get("Status") != "Success":
                status = str(ev.get("Status"))
                if "already exists" in status:
                    self._error = (f"reader {self.host}:{self.port} refused the connection: "
                                   f"{status}. Another client holds the reader; stop it (or "
                                   "pass --takeover to wait for it to let go)")
                    self._error_kind = "busy"
                elif status != "Another connection attempted":
                    self._error = f"reader {self.host}:{self.port}: {status}"
        elif name == "ERROR_MESSAGE" or (name == "IMPINJ_ENABLE_EXTENSIONS_RESPONSE"
                                         and not lmsg.isSuccess()):
            if self._client is not None and not self.capabilities:
                self._error = (f"reader {self.host}:{self.port} does not support the Impinj "
                               "LLRP extensions (IMPINJ_ENABLE_EXTENSIONS refused): phase "
                               "reporting (ImpinjRFPhaseAngle) needs them")
                self._error_kind = "no-impinj"
        elif name == "ADD_ROSPEC_RESPONSE" and not lmsg.isSuccess():
            why = md.get("LLRPStatus", {}).get("ErrorDescription", b"")
            why = why.decode(errors="replace") if isinstance(why, bytes) else str(why)
            self._error = (f"reader {self.host}:{self.port} refused the inventory settings "
                           f"(ADD_ROSPEC): {why}")
        elif name == "DELETE_ROSPEC_RESPONSE":
            self._deleted.set()
        elif name == "GET_READER_CAPABILITIES_RESPONSE":
            self.capabilities = md
            try:
                self.hop_hz = hop_table_hz(md)
            except ReaderError as exc:
                self._error = str(exc)

    def _on_state(self, _reader, state) -> None:
        from sllurp.llrp import LLRPReaderState

        if state == LLRPReaderState.STATE_INVENTORYING:
            self._inventorying.set()

    def _on_disconnected(self, _reader) -> None:
        self._inventorying.clear()
        self._lost.set()

    # ------------------------------------------------------------------ public
    def connect(self, timeout_s: float = 10.0, *, takeover: bool = False,
                takeover_wait_s: float = 30.0) -> None:
        """Connect and start inventory; return once the reader is inventorying.

        ``takeover``: when another client holds the reader, keep trying until it lets
        go (up to ``takeover_wait_s``) instead of failing at once.

        Raises
        ------
        ReaderError
            Refused, no Impinj extensions, no hop table, or not inventorying within
            ``timeout_s``.
        """
        deadline = time.monotonic() + takeover_wait_s
        while True:
            try:
                self._connect_once(timeout_s)
                return
            except ReaderError:
                if (takeover and getattr(self, "_error_kind", "") == "busy"
                        and time.monotonic() < deadline):
                    time.sleep(0.5)
                    continue
                raise

    def _connect_once(self, timeout_s: float) -> None:
        from sllurp.llrp import LLRPReaderClient, LLRPReaderState

        self._error, self._error_kind = None, ""
        self._inventorying.clear()
        self._lost.clear()
        self.capabilities = {}
        client = LLRPReaderClient(self.host, self.port, self._config(), timeout=timeout_s)
        client.add_tag_report_callback(self._on_reports)
        client.add_disconnected_callback(self._on_disconnected)
        for name in ("READER_EVENT_NOTIFICATION", "ERROR_MESSAGE", "ADD_ROSPEC_RESPONSE",
                     "IMPINJ_ENABLE_EXTENSIONS_RESPONSE", "GET_READER_CAPABILITIES_RESPONSE",
                     "DELETE_ROSPEC_RESPONSE"):
            client.add_message_callback(name, self._on_message)
        client.add_state_callback(LLRPReaderState.STATE_INVENTORYING, self._on_state)
        self._client = client
        try:
            client.connect()
        except Exception as exc:  # socket errors, sllurp's ReaderConfigurationError
            self._client = None
            raise ReaderError(f"cannot connect to reader {self.host}:{self.port}: {exc}"
                              ) from None
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self._error:
                self.close(polite=False)
                raise ReaderError(self._error)
            if self._inventorying.is_set():
                if self.hop_hz is None:
                    self.close(polite=False)
                    raise ReaderError("the reader sent no capabilities with a hop table")
                return
            if self._lost.is_set() or not client.is_alive():
                self.close(polite=False)
                raise ReaderError(self._error or f"reader {self.host}:{self.port} closed "
                                  "the connection before inventory started")
            time.sleep(0.01)
        self.close(polite=False)
        raise ReaderError(f"reader {self.host}:{self.port} did not start inventory within "
                          f"{timeout_s:g} s")

    @property
    def connected(self) -> bool:
        """Inventorying and the connection alive."""
        c = self._client
        return (c is not None and self._inventorying.is_set() and not self._lost.is_set()
                and c.is_alive())

    def drain(self) -> list[tuple[float, ConvertedReads]]:
        """Every queued report batch, converted: ``(host monotonic receipt time, reads)``."""
        out = []
        while True:
            try:
                t, reps = self.queue.get_nowait()
            except queue.Empty:
                return out
            if reps:
                out.append((t, convert_reports(reps, self.hop_hz)))

    def close(self, *, polite: bool = True, timeout_s: float = 10.0) -> None:
        """Stop inventory and disconnect. Politely, DELETE_ROSPEC is sent and its response
        awaited (up to ``timeout_s``): the reader sends no report after it, and sllurp's
        thread handles the messages in order, so every report the reader sent is in the
        queue when this returns.

        Not sllurp's ``disconnect()``: its ``stopPolitely`` registers the callback for each
        response after sending the request, so a response that its socket thread handles
        first (the calling thread preempted in between, as on a loaded machine) is never
        seen. The close then hung for twice ``timeout_s`` with the ROSpec still running,
        and the reads sent meanwhile arrived after the survey's last drain (measured:
        thousands of reads the emulator sent missing from the bundle; reproduced by
        delaying the calling thread 0.3 s after sending DELETE_ACCESSSPEC)."""
        c, self._client = self._client, None
        if c is None:
            return
        try:
            if polite and c.is_alive() and c.llrp is not None:
                from sllurp.llrp import LLRPReaderState

                self._deleted.clear()
                c.llrp.setState(LLRPReaderState.STATE_SENT_DELETE_ROSPEC)
                c.llrp.sendMessage({"DELETE_ROSPEC": {"ROSpecID": 0}})
                if not self._deleted.wait(timeout_s):
                    self.close_notes.append(
                        f"reader {self.host}:{self.port} did not answer DELETE_ROSPEC within "
                        f"{timeout_s:g} s: reads it sent after the close are not in the "
                        "bundle")
            c.disconnect_requested.set()  # the end of the link is not a lost connection
            sock = getattr(c, "_socket", None)
            if sock is not None:  # wake sllurp's select with EOF: its thread ends itself
                try:
                    sock.shutdown(socket.SHUT_RDWR)
                except OSError:
                    pass
            c.join(timeout_s)
            c.hard_disconnect()  # closes the socket (after the thread, not under its select)
        except Exception:  # noqa: BLE001 - closing a dead link
            log.debug("closing the reader connection", exc_info=True)
