"""The LLRP reader emulator against a plain sllurp client and tagorder's reader client."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tagorder.acquire.clock import Clock
from tagorder.acquire.livescene import LiveScene, ScriptedTrack
from tagorder.acquire.reader import ReaderClient, ReaderError, convert_reports
from tagorder.acquire.reader_emulator import ReaderEmulator
from tagorder.sim import scene_for

SCALE = 10.0


@pytest.fixture(scope="module")
def live():
    return LiveScene(scene_for("mobitagbot-prevalent", 3))


def _emulator(live, **kw):
    sc = live.scene
    v = sc.speed_m_s * (1 + sc.speed_drift)
    track = ScriptedTrack(v, live.path_length_m * (1 + sc.speed_drift))
    return ReaderEmulator(live, track, Clock(SCALE), port=0, **kw).start()


def _wait_for_reads(emu, n: int, timeout_s: float = 60.0) -> None:
    """Until the emulator has sent ``n`` reads (a loaded machine is slow to)."""
    end = time.monotonic() + timeout_s
    while len(emu.sent_reads) < n and time.monotonic() < end:
        time.sleep(0.05)


def test_convert_reports_exact():
    hop = np.array([915.25e6, 903.0e6, 926.75e6])
    reps = [{"EPC": b"e200aabb", "AntennaID": 2, "ChannelIndex": 3,
             "FirstSeenTimestampUTC": 1_700_000_000_123_456, "ImpinjRFPhaseAngle": 1024,
             "ImpinjPeakRSSI": -4850, "ImpinjRFDopplerFrequency": -40},
            {"EPC-96": b"00112233445566778899aabb", "AntennaID": (1,), "ChannelIndex": 1,
             "FirstSeenTimestampUTC": 5, "ImpinjRFPhaseAngle": 4095, "ImpinjPeakRSSI": 0,
             "ImpinjRFDopplerFrequency": 16}]
    r = convert_reports(reps, hop)
    assert list(r.epc) == ["E200AABB", "00112233445566778899AABB"]
    assert r.phase_rad[0] == pytest.approx(math.pi / 2)
    assert r.phase_rad[1] == pytest.approx(4095 / 4096 * 2 * math.pi)
    assert list(r.rssi_dbm) == [-48.5, 0.0]
    assert list(r.doppler_hz) == [-2.5, 1.0]
    assert list(r.frequency_hz) == [926.75e6, 915.25e6]  # the table's entries, 1-based
    assert list(r.time_us) == [1_700_000_000_123_456, 5]
    assert list(r.antenna) == [2, 1]
    with pytest.raises(ReaderError, match="ImpinjRFPhaseAngle.*Impinj LLRP extensions"):
        convert_reports([{k: v for k, v in reps[0].items() if k != "ImpinjRFPhaseAngle"}],
                        hop)
    with pytest.raises(ReaderError, match="ChannelIndex 4 is outside"):
        convert_reports([dict(reps[0], ChannelIndex=4)], hop)


def test_plain_sllurp_client_lists_every_tag(live):
    """Someone else's sllurp client: LLRPReaderClient, impinj_reports on (the phase, peak
    RSSI and Doppler selector, as sllurp's own inventory command sets it), default ROSpec."""
    from sllurp.llrp import LLRPReaderClient, LLRPReaderConfig

    emu = _emulator(live)
    cfg = LLRPReaderConfig({"impinj_reports": True, "impinj_tag_content_selector": {
        "EnableRFPhaseAngle": True, "EnablePeakRSSI": True, "EnableRFDopplerFrequency": True}})
    reader = LLRPReaderClient("127.0.0.1", emu.port, cfg)
    seen: dict[str, list[dict]] = {}
    reader.add_tag_report_callback(
        lambda _r, reps: [seen.setdefault(t["EPC"].decode().upper(), []).append(t)
                          for t in reps])
    reader.connect()
    try:
        time.sleep(35 / SCALE)  # the whole scripted pass
    finally:
        reader.disconnect(timeout=60)  # DELETE_ROSPEC: all reports sent before it arrive
        emu.close()
    shelf = {str(e) for e in live.truth().epc}
    assert shelf <= set(seen)
    for reps in seen.values():
        for t in reps[:5]:
            assert 0 <= t["ImpinjRFPhaseAngle"] < 4096
            assert 1 <= t["ChannelIndex"] <= len(live.freq_hz)
            assert -9000 < t["ImpinjPeakRSSI"] < -1000
    assert sum(map(len, seen.values())) == len(emu.sent_reads)


def test_reader_client_converts_what_the_reader_sent(live):
    emu = _emulator(live)
    rc = ReaderClient("127.0.0.1", emu.port, antennas=(1, 2))
    rc.connect()
    try:
        _wait_for_reads(emu, 300)
    finally:
        rc.close()  # DELETE_ROSPEC first: every report sent before it is received
        emu.close()
    batches = rc.drain()
    got = [b for _, b in batches]
    n = sum(map(len, got))
    assert n > 100 and rc.dropped_batches == 0
    assert n == len(emu.sent_reads)  # none sent after the close, none lost before it
    # the FrequencyHopTable lists the channels in hop order, not ascending
    assert not np.all(np.diff(rc.hop_hz) > 0)
    sent = emu.sent_values[:n]
    keys = emu.sent_reads[:n]
    ch = np.array([s[0] for s in sent])
    ph = np.array([s[1] for s in sent])
    rssi = np.array([s[2] for s in sent])
    dop = np.array([s[3] for s in sent])
    cat = {f: np.concatenate([getattr(b, f) for b in got]) for f in
           ("epc", "antenna", "time_us", "frequency_hz", "phase_rad", "rssi_dbm",
            "doppler_hz")}
    assert list(cat["epc"]) == [k[0] for k in keys]
    assert list(cat["antenna"]) == [k[1] for k in keys]
    assert list(cat["time_us"]) == [k[2] for k in keys]
    assert np.array_equal(cat["frequency_hz"], live.freq_hz[emu.hop_order][ch - 1])
    err = np.angle(np.exp(1j * (cat["phase_rad"] - ph)))
    assert np.max(np.abs(err)) <= np.pi / 4096 + 1e-12  # 12-bit quantisation only
    assert np.max(np.abs(cat["rssi_dbm"] - rssi)) <= 0.005 + 1e-9
    assert np.max(np.abs(cat["doppler_hz"] - dop)) <= 1 / 32 + 1e-9


def test_close_gets_every_read_when_the_caller_is_preempted(live, monkeypatch):
    """The calling thread preempted right after it sends the stop (as on a loaded
    machine): sllurp's own stopPolitely then missed the response, hung 2 x 10 s with the
    ROSpec running and the reads sent meanwhile came after the last drain. The client's
    own DELETE_ROSPEC waits for the response it already listens for: all reads, at once.
    """
    import sllurp.llrp as sl

    send = sl.LLRPClient.sendMessage

    def preempted(self, msg):
        out = send(self, msg)
        if any(k.startswith("DELETE_") for k in msg):
            time.sleep(0.3)
        return out

    monkeypatch.setattr(sl.LLRPClient, "sendMessage", preempted)
    emu = _emulator(live)
    rc = ReaderClient("127.0.0.1", emu.port, antennas=(1, 2))
    rc.connect()
    try:
        _wait_for_reads(emu, 300)
        t0 = time.monotonic()
        rc.close()
        took = time.monotonic() - t0
        time.sleep(5 * emu.slice_s / SCALE)  # a report slice later: still nothing sent
        n_sent = len(emu.sent_reads)
    finally:
        emu.close()
    assert took < 5.0 and not rc.close_notes
    # the wait returns once 300 are sent; a prompt close may stop at exactly that many
    assert sum(len(b) for _, b in rc.drain()) == n_sent >= 300


def test_reader_without_impinj_extensions_is_a_clear_error(live):
    emu = _emulator(live, impinj=False)
    try:
        with pytest.raises(ReaderError, match="Impinj LLRP extensions.*phase"):
            ReaderClient("127.0.0.1", emu.port).connect(timeout_s=5)
    finally:
        emu.close()


def test_second_client_refused_then_takeover_when_free(live):
    emu = _emulator(live)
    first = ReaderClient("127.0.0.1", emu.port)
    first.connect()
    try:
        with pytest.raises(ReaderError, match="already exists.*--takeover"):
            ReaderClient("127.0.0.1", emu.port).connect(timeout_s=5)
        second = ReaderClient("127.0.0.1", emu.port)
        import threading

        threading.Timer(1.0, first.close).start()
        t0 = time.monotonic()
        second.connect(timeout_s=5, takeover=True, takeover_wait_s=10)
        assert second.connected and time.monotonic() - t0 >= 0.9
        second.close()
    finally:
        first.close()
        emu.close()


def test_fixed_channel_list_only_where_the_region_allows_it():
    hopping = LiveScene(scene_for("mobitagbot-low", 2, n_tags=6))
    emu = _emulator(hopping)
    try:
        with pytest.raises(ReaderError, match="fixed channel list is not allowed"):
            ReaderClient("127.0.0.1", emu.port, channels=[1, 2]).connect(timeout_s=5)
    finally:
        emu.close()
    etsi = LiveScene(scene_for("mobitagbot-low", 2, n_tags=6, channel_plan="etsi"))
    emu = _emulator(etsi)
    rc = ReaderClient("127.0.0.1", emu.port, channels=[2, 4], tx_power_dbm=25.0)
    try:
        rc.connect(timeout_s=5)
        _wait_for_reads(emu, 50)
    finally:
        rc.close()
        emu.close()
    got = np.concatenate([b.frequency_hz for _, b in rc.drain()])
    assert len(got) > 20
    allowed = rc.hop_hz[[1, 3]]
    assert set(np.unique(got)) <= set(allowed)
