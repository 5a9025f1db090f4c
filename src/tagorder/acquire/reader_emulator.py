"""An Impinj-like LLRP reader on loopback whose reads come from the simulator.

It speaks LLRP 1.0.1 over TCP (:mod:`tagorder.acquire.llrp`), as a Speedway reader does
to a client such as sllurp: on connect a READER_EVENT_NOTIFICATION (ConnectionAttemptEvent);
IMPINJ_ENABLE_EXTENSIONS; GET_READER_CAPABILITIES (antennas, a transmit power table, a
FrequencyHopTable listing the channels in hop order, an RF mode table); GET/SET_READER_CONFIG
(KeepaliveSpec honoured: KEEPALIVE every interval); ENABLE_EVENTS_AND_REPORTS;
ADD/ENABLE/START/STOP/DISABLE/DELETE_ROSPEC; DELETE_ACCESSSPEC; CLOSE_CONNECTION; and while
a ROSpec is active, RO_ACCESS_REPORTs whose TagReportData hold exactly the fields the
ROSpec's TagReportContentSelector and ImpinjTagReportContentSelector ask for (EPC-96,
AntennaID, ChannelIndex, PeakRSSI, First/LastSeenTimestampUTC, TagSeenCount, ROSpecID;
ImpinjRFPhaseAngle = round(phase/2π·4096) mod 4096, ImpinjPeakRSSI = dBm·100,
ImpinjRFDopplerFrequency = Hz·16). Reports go out every ``N`` tags when the ROSpec's
ROReportSpec sets N > 0, else once per inventory slice (``slice_s``, emulated time).

Reads: :class:`tagorder.acquire.livescene.LiveScene` at the robot's true position
(:class:`~tagorder.acquire.livescene.MotionTrack`, fed by the robot emulator, or a scripted
path). Faults for tests: :meth:`ReaderEmulator.drop_connection`, ``impinj=False`` (no
Impinj extensions: ERROR_MESSAGE UnsupportedMessage), ``clock_unset=True`` (timestamps
from 2000-01-01), a second client refused with "a Client initiated connection already
exists" (or, with ``allow_takeover``, the newcomer takes over and the first is closed).

Not modelled: the ROSpec's transmit power (the scene's ``tx_power_dbm`` sets the link
budget whatever the client asks), the RF mode table (one mode is advertised), access
specs (DELETE_ACCESSSPEC is acknowledged, ADD_ACCESSSPEC refused), held reports across a
reconnection (the ROSpec ends with the connection).
"""

from __future__ import annotations

import socket
import struct
import threading
from dataclasses import dataclass, field

import numpy as np

from tagorder.acquire import llrp as L
from tagorder.acquire.clock import Y2000_UTC_US, Clock
from tagorder.acquire.livescene import LiveScene, MotionTrack

TX_POWER_TABLE_CDBM = tuple(range(1000, 3251, 25))
"""Transmit power levels the emulator advertises, dBm × 100 (10.00-32.50 dBm)."""
MODEL_NAME = 2001002  # Speedway R420
FIXED_LIST_REGIONS = ("etsi",)
"""Regions whose regulations allow a fixed channel list (ImpinjFixedFrequencyList); in
the hopping regions (FCC, China) the reader refuses one."""


@dataclass
class ROSpecConfig:
    """What the emulator took from the client's ADD_ROSPEC."""

    rospec_id: int = 0
    antennas: list[int] = field(default_factory=list)
    report_n: int = 0
    selector: int = 0
    phase: bool = False
    peak_rssi: bool = False
    doppler: bool = False
    search_mode: int | None = None
    channels: list[int] | None = None
    tx_power_index: int = 0
    enabled: bool = False
    active: bool = False


def _parse_rospec(p: L.Param) -> ROSpecConfig:
    cfg = ROSpecConfig()
    cfg.rospec_id = struct.unpack_from(">I", p.body)[0]
    for c in p.children(6):
        if c.type == L.P_AISPEC:
            n = struct.unpack_from(">H", c.body)[0]
            cfg.antennas = list(struct.unpack_from(f">{n}H", c.body, 2))
            for ips in c.children(2 + 2 * n):
                if ips.type != L.P_INVENTORY_PARAMETER_SPEC:
                    continue
                for ac in ips.children(3):
                    if ac.type != L.P_ANTENNA_CONFIGURATION:
                        continue
                    for sub in ac.children(2):
                        if sub.type == L.P_RF_TRANSMITTER:
                            cfg.tx_power_index = struct.unpack_from(">HHH", sub.body)[2]
                        if sub.type == L.P_C1G2_INVENTORY_COMMAND:
                            for q in sub.children(1):
                                if q.type != L.TYPE_CUSTOM:
                                    continue
                                if q.subtype == L.IMPINJ_SEARCH_MODE:
                                    cfg.search_mode = struct.unpack_from(">H", q.body)[0]
                                if q.subtype == L.IMPINJ_FIXED_FREQUENCY_LIST:
                                    mode, _, cnt = struct.unpack_from(">HHH", q.body)
                                    if mode == 2:
                                        cfg.channels = list(struct.unpack_from(
                                            f">{cnt}H", q.body, 6))
        elif c.type == L.P_RO_REPORT_SPEC:
            _, cfg.report_n = struct.unpack_from(">BH", c.body)
            for s in c.children(3):
                if s.type == L.P_TAG_REPORT_CONTENT_SELECTOR:
                    cfg.selector = struct.unpack_from(">H", s.body)[0]
                elif s.type == L.TYPE_CUSTOM and s.subtype == L.IMPINJ_TAG_REPORT_CONTENT_SELECTOR:
                    for e in s.children(0):
                        on = e.body[:2] and struct.unpack_from(">H", e.body)[0] == 1
                        if e.subtype == L.IMPINJ_ENABLE_RF_PHASE_ANGLE:
                            cfg.phase = bool(on)
                        elif e.subtype == L.IMPINJ_ENABLE_PEAK_RSSI:
                            cfg.peak_rssi = bool(on)
                        elif e.subtype == L.IMPINJ_ENABLE_RF_DOPPLER:
                            cfg.doppler = bool(on)
    return cfg


# TagReportContentSelector bits (§16.2.7.1), most significant first
SEL_ROSPEC_ID, SEL_ANTENNA, SEL_CHANNEL, SEL_PEAK_RSSI = 1 << 15, 1 << 12, 1 << 11, 1 << 10
SEL_FIRST_SEEN, SEL_LAST_SEEN, SEL_SEEN_COUNT = 1 << 9, 1 << 8, 1 << 7


class ReaderEmulator:
    """An LLRP reader emulator serving one client at a time.

    Parameters
    ----------
    live : LiveScene
    track : MotionTrack
        The robot's true motion (emulated time of ``clock``).
    clock : Clock
    host, port : str, int
        Where to listen (port 0: any free port; see :attr:`port`).
    impinj : bool
        Support the Impinj extensions (else a plain LLRP reader without phase).
    clock_unset : bool
        The reader's clock was never set: timestamps start at 2000-01-01.
    allow_takeover : bool
        A second client takes over (the first is told "Another connection attempted"
        and closed) instead of being refused.
    slice_s : float
        Emulated seconds of inventory per simulation slice.
    """

    def __init__(self, live: LiveScene, track: MotionTrack, clock: Clock, *,
                 host: str = "127.0.0.1", port: int = 5084, impinj: bool = True,
                 clock_unset: bool = False, allow_takeover: bool = False,
                 slice_s: float = 0.2) -> None:
        self.live, self.track, self.clock = live, track, clock
        self.impinj, self.clock_unset, self.allow_takeover = impinj, clock_unset, allow_takeover
        self.slice_s = slice_s
        rng = np.random.default_rng(live.scene.seed + 7919)
        self.hop_order = rng.permutation(len(live.freq_hz))
        """The reader's FrequencyHopTable lists ``live.freq_hz[hop_order]``."""
        self.channel_index_of = np.empty(len(live.freq_hz), dtype=np.int64)
        self.channel_index_of[self.hop_order] = np.arange(1, len(live.freq_hz) + 1)
        self.hopping = live.scene.channel_plan not in FIXED_LIST_REGIONS
        self._srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._srv.bind((host, port))
        self._srv.listen(4)
        self.port = self._srv.getsockname()[1]
        self._lock = threading.RLock()
        self._client: socket.socket | None = None
        self._stop = threading.Event()
        self._rospec: ROSpecConfig | None = None
        self._keepalive_ms = 0
        self._msg_id = 1000
        self.sent_reads: list[tuple[str, int, int]] = []
        """(EPC, antenna, FirstSeenTimestampUTC µs) of every read sent, for tests."""
        self.sent_values: list[tuple[int, float, float, float]] = []
        """(ChannelIndex, phase rad, RSSI dBm, Doppler Hz) as simulated, per sent read."""
        self.connections = 0
        self._threads: list[threading.Thread] = []
        self._boot_s = clock.now_s()
        self._down_until = -np.inf

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> ReaderEmulator:
        for target in (self._accept_loop, self._inventory_loop, self._keepalive_loop):
            th = threading.Thread(target=target, daemon=True, name=f"llrp-emu-{target.__name__}")
            th.start()
            self._threads.append(th)
        return self

    def close(self) -> None:
        self._stop.set()
        try:
            self._srv.close()
        except OSError:
            pass
        self.drop_connection()

    def drop_connection(self, down_s: float = 0.0) -> None:
        """Fault: the reader drops the client's connection and (for ``down_s`` emulated
        seconds) accepts no new one, as when its LLRP service restarts. The ROSpec goes
        with the connection (no reads are made until a client sets up a new one); what
        was sent before the drop still reaches the client (FIN, not RST)."""
        with self._lock:
            c, self._client, self._rospec = self._client, None, None
            self._down_until = self.clock.now_s() + down_s
        if c is not None:
            try:
                c.shutdown(socket.SHUT_WR)
            except OSError:
                pass

    @property
    def connected(self) -> bool:
        return self._client is not None

    # ------------------------------------------------------------------ clock
    def reader_utc_us(self, t_s: float) -> int:
        """The reader's own clock at emulated time ``t_s`` (µs since the epoch)."""
        if self.clock_unset:
            return Y2000_UTC_US + int(round((t_s - self._boot_s) * 1e6))
        return self.clock.utc_us(t_s)

    # ------------------------------------------------------------------ sending
    def _next_id(self) -> int:
        self._msg_id += 1
        return self._msg_id

    def _send(self, sock: socket.socket, data: bytes) -> bool:
        try:
            sock.sendall(data)
            return True
        except OSError:
            return False

    def _event(self, conn_status: int) -> bytes:
        body = L.tlv(L.P_READER_EVENT_NOTIFICATION_DATA, b"",
                     L.tlv(L.P_UTC_TIMESTAMP, struct.pack(">Q", self.reader_utc_us(
                         self.clock.now_s()))),
                     L.tlv(L.P_CONNECTION_ATTEMPT_EVENT, struct.pack(">H", conn_status)))
        return L.message(L.READER_EVENT_NOTIFICATION, self._next_id(), body)

    # ------------------------------------------------------------------ connections
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._srv.accept()
            except OSError:
                return
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self.clock.now_s() < self._down_until:
                sock.close()
                continue
            with self._lock:
                old = self._client
                if old is not None and not self.allow_takeover:
                    self._send(sock, self._event(L.CONN_CLIENT_EXISTS))
                    self._send(old, self._event(L.CONN_ANOTHER_ATTEMPTED))
                    sock.close()
                    continue
                if old is not None:
                    self._send(old, self._event(L.CONN_ANOTHER_ATTEMPTED))
                    self.drop_connection()
                self._client = sock
                self._rospec = None
                self.connections += 1
            self._send(sock, self._event(L.CONN_SUCCESS))
            th = threading.Thread(target=self._serve, args=(sock,), daemon=True,
                                  name="llrp-emu-serve")
            th.start()

    def _serve(self, sock: socket.socket) -> None:
        buf = bytearray()
        while not self._stop.is_set():
            try:
                data = sock.recv(65536)
            except OSError:
                data = b""
            if not data:
                break
            buf += data
            try:
                msgs = L.split_messages(buf)
            except L.LLRPFramingError:
                break
            for m in msgs:
                reply = self._handle(m)
                if reply is not None and not self._send(sock, reply):
                    break
        with self._lock:
            if self._client is sock:
                self._client, self._rospec = None, None
        try:
            sock.close()
        except OSError:
            pass

    def _status_reply(self, m: L.Message, code: int = L.STATUS_SUCCESS, text: str = ""
                      ) -> bytes:
        return L.message(L.RESPONSE_OF[m.type], m.id, L.status(code, text))

    def _handle(self, m: L.Message) -> bytes | None:
        if m.type == L.TYPE_CUSTOM:
            if (self.impinj and m.vendor == L.VENDOR_IMPINJ
                    and m.subtype == L.IMPINJ_ENABLE_EXTENSIONS):
                return L.message(L.TYPE_CUSTOM, m.id, L.status(), vendor=L.VENDOR_IMPINJ,
                                 subtype=L.IMPINJ_ENABLE_EXTENSIONS_RESPONSE)
            return L.message(L.ERROR_MESSAGE, m.id, L.status(
                L.STATUS_UNSUPPORTED_MESSAGE, "custom message not supported"))
        if m.type == L.GET_READER_CAPABILITIES:
            return L.message(L.GET_READER_CAPABILITIES_RESPONSE, m.id, self._capabilities())
        if m.type in (L.GET_READER_CONFIG, L.DELETE_ACCESSSPEC, L.CLOSE_CONNECTION):
            return self._status_reply(m)
        if m.type == L.SET_READER_CONFIG:
            for p in L.parse_params(m.body[1:]):
                if p.type == L.P_KEEPALIVE_SPEC:
                    trig, interval = struct.unpack_from(">BI", p.body)
                    self._keepalive_ms = interval if trig == 1 else 0
            return self._status_reply(m)
        if m.type in (L.ENABLE_EVENTS_AND_REPORTS, L.KEEPALIVE_ACK):
            return None
        if m.type == L.ADD_ROSPEC:
            return self._add_rospec(m)
        if m.type in (L.ENABLE_ROSPEC, L.START_ROSPEC, L.STOP_ROSPEC, L.DISABLE_ROSPEC,
                      L.DELETE_ROSPEC):
            return self._rospec_op(m)
        return L.message(L.ERROR_MESSAGE, m.id, L.status(L.STATUS_UNSUPPORTED_MESSAGE,
                                                         f"message type {m.type}"))

    def _add_rospec(self, m: L.Message) -> bytes:
        params = L.parse_params(m.body)
        if not params or params[0].type != L.P_ROSPEC:
            return self._status_reply(m, L.STATUS_PARAMETER_ERROR, "no ROSpec")
        cfg = _parse_rospec(params[0])
        n_ports = len(self.live.ports)
        if any(a != 0 and not 1 <= a <= n_ports for a in cfg.antennas):
            return self._status_reply(m, L.STATUS_PARAMETER_ERROR,
                                      f"antennas {cfg.antennas}: this reader has {n_ports}")
        if cfg.channels is not None:
            if self.hopping:
                return self._status_reply(m, L.STATUS_PARAMETER_ERROR,
                                          "a fixed channel list is not allowed in this "
                                          "region (frequency hopping is required)")
            if any(not 1 <= c <= len(self.hop_order) for c in cfg.channels):
                return self._status_reply(m, L.STATUS_FIELD_ERROR,
                                          f"channel list {cfg.channels} out of range")
        with self._lock:
            self._rospec = cfg
        return self._status_reply(m)

    def _rospec_op(self, m: L.Message) -> bytes:
        rid = struct.unpack_from(">I", m.body)[0] if len(m.body) >= 4 else 0
        with self._lock:
            cfg = self._rospec
            if m.type == L.DELETE_ROSPEC:
                if cfg is not None and rid in (0, cfg.rospec_id):
                    self._rospec = None
                return self._status_reply(m)
            if cfg is None or rid not in (0, cfg.rospec_id):
                return self._status_reply(m, L.STATUS_PARAMETER_ERROR, f"no ROSpec {rid}")
            if m.type == L.ENABLE_ROSPEC:  # sllurp's ROSpec starts Immediate
                cfg.enabled = cfg.active = True
            elif m.type == L.START_ROSPEC:
                cfg.active = cfg.enabled
            elif m.type == L.STOP_ROSPEC:
                cfg.active = False
            elif m.type == L.DISABLE_ROSPEC:
                cfg.enabled = cfg.active = False
        return self._status_reply(m)

    def _capabilities(self) -> bytes:
        n_ant = len(self.live.ports)
        fw = b"7.3.0.240"
        gdc = L.tlv(L.P_GENERAL_DEVICE_CAPABILITIES,
                    struct.pack(">HHIIH", n_ant, (1 << 15) | (1 << 14), L.VENDOR_IMPINJ
                                if self.impinj else 0, MODEL_NAME, len(fw)) + fw,
                    L.tlv(L.P_RECEIVE_SENSITIVITY_ENTRY, struct.pack(">HH", 1, 0)),
                    *[L.tlv(L.P_PER_ANTENNA_AIR_PROTOCOL, struct.pack(">HHB", a, 1, 1))
                      for a in range(1, n_ant + 1)],
                    L.tlv(L.P_GPIO_CAPABILITIES, struct.pack(">HH", 4, 4)))
        llrpc = L.tlv(L.P_LLRP_CAPABILITIES, struct.pack(">BBHIIIII", 0, 1, 0, 1, 32, 1, 1, 1))
        khz = np.round(self.live.freq_hz[self.hop_order] / 1e3).astype(np.int64)
        if self.hopping:
            table = L.tlv(L.P_FREQUENCY_HOP_TABLE,
                          struct.pack(">BBH", 1, 0, len(khz)) + struct.pack(f">{len(khz)}I", *khz))
            finfo = L.tlv(L.P_FREQUENCY_INFORMATION, bytes([0x80]), table)
        else:
            table = L.tlv(L.P_FIXED_FREQUENCY_TABLE,
                          struct.pack(">H", len(khz)) + struct.pack(f">{len(khz)}I", *khz))
            finfo = L.tlv(L.P_FREQUENCY_INFORMATION, bytes([0x00]), table)
        power = [L.tlv(L.P_TX_POWER_ENTRY, struct.pack(">HH", i + 1, v))
                 for i, v in enumerate(TX_POWER_TABLE_CDBM)]
        mode = L.tlv(L.P_UHF_C1G2_RF_MODE_TABLE, b"",
                     L.tlv(L.P_UHF_C1G2_RF_MODE_ENTRY, struct.pack(
                         ">IBBBBIIIII", 1002, 0x40, 2, 0, 4, 320000, 2000, 6250, 25000, 0)))
        band = L.tlv(L.P_UHF_BAND_CAPABILITIES, b"", *power, finfo, mode)
        country = {"china": 156, "fcc": 840, "etsi": 276}.get(self.live.scene.channel_plan, 0)
        reg = L.tlv(L.P_REGULATORY_CAPABILITIES, struct.pack(">HH", country, 1), band)
        c1g2 = L.tlv(L.P_C1G2_LLRP_CAPABILITIES, struct.pack(">BH", 0, 2))
        return L.status() + gdc + llrpc + reg + c1g2

    # ------------------------------------------------------------------ reports
    def _tag_report(self, cfg: ROSpecConfig, epc: str, port: int, ch_index: int,
                    rssi_dbm: float, phase_rad: float, doppler_hz: float, ts_us: int) -> bytes:
        raw = bytes.fromhex(epc)
        parts = [L.tv(L.TV_EPC96, "12s", raw) if len(raw) == 12 else
                 L.tlv(L.P_EPC_DATA, struct.pack(">H", 8 * len(raw)) + raw)]
        sel = cfg.selector
        if sel & SEL_ROSPEC_ID:
            parts.append(L.tv(L.TV_ROSPEC_ID, "I", cfg.rospec_id))
        if sel & SEL_ANTENNA:
            parts.append(L.tv(L.TV_ANTENNA_ID, "H", port))
        if sel & SEL_PEAK_RSSI:
            parts.append(L.tv(L.TV_PEAK_RSSI, "b", int(np.clip(round(rssi_dbm), -128, 127))))
        if sel & SEL_CHANNEL:
            parts.append(L.tv(L.TV_CHANNEL_INDEX, "H", ch_index))
        if sel & SEL_FIRST_SEEN:
            parts.append(L.tv(L.TV_FIRST_SEEN_UTC, "Q", ts_us))
        if sel & SEL_LAST_SEEN:
            parts.append(L.tv(L.TV_LAST_SEEN_UTC, "Q", ts_us))
        if sel & SEL_SEEN_COUNT:
            parts.append(L.tv(L.TV_TAG_SEEN_COUNT, "H", 1))
        if self.impinj and cfg.phase:
            code = int(round(phase_rad / (2 * np.pi) * 4096)) % 4096
            parts.append(L.custom(L.IMPINJ_RF_PHASE_ANGLE, struct.pack(">H", code)))
        if self.impinj and cfg.peak_rssi:
            parts.append(L.custom(L.IMPINJ_PEAK_RSSI, struct.pack(
                ">h", int(round(rssi_dbm * 100)))))
        if self.impinj and cfg.doppler:
            parts.append(L.custom(L.IMPINJ_RF_DOPPLER, struct.pack(
                ">h", int(np.clip(round(doppler_hz * 16), -32768, 32767)))))
        return L.tlv(L.P_TAG_REPORT_DATA, b"", *parts)

    def _report_records(self, cfg: ROSpecConfig, epc: np.ndarray, port: np.ndarray,
                        ch_index: np.ndarray, rssi_dbm: np.ndarray, phase_rad: np.ndarray,
                        doppler_hz: np.ndarray, ts_us: np.ndarray) -> list[bytes] | None:
        """The TagReportData of many reads at once, as fixed-size big-endian records (what
        :meth:`_tag_report` builds one by one), when every EPC is 96 bits; else None."""
        if not all(len(e) == 24 for e in epc):
            return None
        sel = cfg.selector
        fields: list[tuple[str, str, object]] = [("h_t", ">u2", L.P_TAG_REPORT_DATA),
                                                 ("h_l", ">u2", 0),
                                                 ("epc_h", "u1", 0x80 | L.TV_EPC96),
                                                 ("epc", "S12", None)]

        def tv(name: str, t: int, fmt: str) -> None:
            fields.extend([(name + "_h", "u1", 0x80 | t), (name, fmt, None)])

        def cu(name: str, sub: int, fmt: str) -> None:
            fields.extend([(name + "_t", ">u2", L.TYPE_CUSTOM), (name + "_l", ">u2", 14),
                           (name + "_v", ">u4", L.VENDOR_IMPINJ), (name + "_s", ">u4", sub),
                           (name, fmt, None)])

        if sel & SEL_ROSPEC_ID:
            tv("rospec", L.TV_ROSPEC_ID, ">u4")
        if sel & SEL_ANTENNA:
            tv("ant", L.TV_ANTENNA_ID, ">u2")
        if sel & SEL_PEAK_RSSI:
            tv("prssi", L.TV_PEAK_RSSI, "i1")
        if sel & SEL_CHANNEL:
            tv("chan", L.TV_CHANNEL_INDEX, ">u2")
        if sel & SEL_FIRST_SEEN:
            tv("first", L.TV_FIRST_SEEN_UTC, ">u8")
        if sel & SEL_LAST_SEEN:
            tv("last", L.TV_LAST_SEEN_UTC, ">u8")
        if sel & SEL_SEEN_COUNT:
            tv("count", L.TV_TAG_SEEN_COUNT, ">u2")
        if self.impinj and cfg.phase:
            cu("phase", L.IMPINJ_RF_PHASE_ANGLE, ">u2")
        if self.impinj and cfg.peak_rssi:
            cu("irssi", L.IMPINJ_PEAK_RSSI, ">i2")
        if self.impinj and cfg.doppler:
            cu("dop", L.IMPINJ_RF_DOPPLER, ">i2")
        dt = np.dtype([(n, f) for n, f, _ in fields])
        rec = np.zeros(len(epc), dtype=dt)
        for n, _, const in fields:
            if const is not None:
                rec[n] = const
        rec["h_l"] = dt.itemsize
        rec["epc"] = [bytes.fromhex(e) for e in epc]
        values = {"rospec": cfg.rospec_id, "ant": port,
                  "prssi": np.clip(np.round(rssi_dbm), -128, 127), "chan": ch_index,
                  "first": ts_us, "last": ts_us, "count": 1,
                  "phase": np.mod(np.round(phase_rad / (2 * np.pi) * 4096), 4096),
                  "irssi": np.round(rssi_dbm * 100),
                  "dop": np.clip(np.round(doppler_hz * 16), -32768, 32767)}
        for n, v in values.items():
            if n in dt.names:
                rec[n] = v
        raw = rec.tobytes()
        size = dt.itemsize
        return [raw[i * size:(i + 1) * size] for i in range(len(epc))]

    def _inventory_loop(self) -> None:
        t_prev: float | None = None
        while not self._stop.is_set():
            self.clock.sleep(self.slice_s)
            with self._lock:
                cfg, sock = self._rospec, self._client
            if cfg is None or not cfg.active or sock is None:
                t_prev = None
                continue
            t_now = self.clock.now_s()
            if t_prev is None:
                t_prev = t_now
                continue
            ports = np.asarray([p for p in cfg.antennas if p != 0] or self.live.ports)
            r = self.live.reads(t_prev, t_now, self.track, ports=ports)
            t_prev = t_now
            idx = np.arange(len(r))
            if cfg.channels is not None:
                idx = idx[np.isin(self.channel_index_of[r.channel], cfg.channels)]
            if not len(idx):
                continue
            epc = self.live.epc[r.tag[idx]].astype(str)
            port = r.port[idx]
            chi = self.channel_index_of[r.channel[idx]]
            ts = np.array([self.reader_utc_us(float(t)) for t in r.time_s[idx]], dtype=np.int64)
            args = (epc, port, chi, r.rssi_dbm[idx], r.phase_rad[idx], r.doppler_hz[idx], ts)
            recs = self._report_records(cfg, *args)
            if recs is None:
                recs = [self._tag_report(cfg, *(a[i].item() if hasattr(a[i], "item") else a[i]
                                                for a in args)) for i in range(len(idx))]
            n_per = cfg.report_n if cfg.report_n > 0 else len(idx)
            for a in range(0, len(idx), n_per):
                sl = slice(a, a + n_per)
                msg = L.message(L.RO_ACCESS_REPORT, self._next_id(), b"".join(recs[sl]))
                with self._lock:
                    if self._client is not sock or self._rospec is not cfg or not cfg.active:
                        break  # stopped or deleted meanwhile: these reads are not reported
                    if self._send(sock, msg):
                        self.sent_reads.extend(zip(epc[sl].tolist(), port[sl].tolist(),
                                                   ts[sl].tolist(), strict=True))
                        self.sent_values.extend(zip(
                            chi[sl].tolist(), r.phase_rad[idx][sl].tolist(),
                            r.rssi_dbm[idx][sl].tolist(), r.doppler_hz[idx][sl].tolist(),
                            strict=True))

    def _keepalive_loop(self) -> None:
        import time

        while not self._stop.is_set():
            ms = self._keepalive_ms
            time.sleep(ms / 1000 if ms > 0 else 0.2)
            with self._lock:
                sock = self._client
            if ms > 0 and sock is not None:
                self._send(sock, L.message(L.KEEPALIVE, self._next_id()))
