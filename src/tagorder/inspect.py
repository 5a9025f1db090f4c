"""Summaries of a bundle for people (``tagorder inspect``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from tagorder.model import Bundle


def summarize(bundle: Bundle) -> dict[str, Any]:
    """Counts per tag, channel and antenna; duration; RSSI. Columnar (bincount), so a
    million reads summarise in well under a second."""
    r = bundle.reads
    ants = sorted(int(a) for a in np.unique(r.antenna))
    freqs, ch = np.unique(r.frequency_hz, return_inverse=True)
    n_t = r.n_tags
    per_tag = np.bincount(r.epc_index, minlength=n_t)
    per_tag_ch = np.zeros((n_t, len(freqs)), dtype=np.int64)
    np.add.at(per_tag_ch, (r.epc_index, ch), 1)
    per_ant = {a: np.bincount(r.epc_index[r.antenna == a], minlength=n_t) for a in ants}
    tags = []
    order = np.argsort(-per_tag, kind="stable")
    for i in order:
        sel = r.epc_index == i
        rssi = r.rssi_dbm[sel]
        rssi = rssi[np.isfinite(rssi)]
        chans = int((per_tag_ch[i] > 0).sum())
        tags.append({
            "epc": str(r.epcs[i]),
            "reads": int(per_tag[i]),
            "channels": chans,
            "reads_per_channel": float(per_tag[i] / max(chans, 1)),
            "per_antenna": {a: int(per_ant[a][i]) for a in ants},
            "rssi_median_dbm": float(np.median(rssi)) if len(rssi) else None,
        })
    dur = float(r.time_s.max() - r.time_s.min()) if len(r) else 0.0
    return {"n_reads": len(r), "n_tags": n_t, "duration_s": dur, "n_channels": len(freqs),
            "antennas": ants, "tags": tags}
