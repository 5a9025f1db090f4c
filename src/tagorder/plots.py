"""Pictures (matplotlib, Agg backend): phase profiles, a tag's hologram, the shelf."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tagorder.model import Bundle, Result  # noqa: E402


def plot_phase_profiles(bundle: Bundle, path: Path, *, max_tags: int = 6) -> Path:
    """Phase vs antenna x (or time) for the most-read tags, one colour per channel."""
    r = bundle.reads
    counts = np.bincount(r.epc_index, minlength=r.n_tags)
    top = np.argsort(-counts)[:max_tags]
    fig, axes = plt.subplots(len(top), 1, figsize=(9, 1.8 * len(top) + 0.5), sharex=True,
                             squeeze=False)
    xs = r.antenna_xyz_m[:, 0] if r.antenna_xyz_m is not None else r.time_s
    for ax, i in zip(axes[:, 0], top, strict=False):
        m = r.epc_index == i
        ax.scatter(xs[m], r.phase_rad[m], c=r.frequency_hz[m], s=1, cmap="viridis")
        ax.set_ylabel("phase (rad)")
        ax.set_title(str(r.epcs[i]), fontsize=8)
    axes[-1, 0].set_xlabel("antenna x (m)" if r.antenna_xyz_m is not None else "time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_hologram(xs: np.ndarray, ys: np.ndarray, img: np.ndarray, path: Path, *,
                  truth_xy: tuple[float, float] | None = None,
                  estimate_xy: tuple[float, float] | None = None, title: str = "") -> Path:
    """A 2D hologram (x along the shelf, y towards it) with the truth and estimate marked."""
    fig, ax = plt.subplots(figsize=(8, 3.6))
    im = ax.imshow(img.T, origin="lower", aspect="auto", cmap="inferno",
                   extent=(xs[0], xs[-1], ys[0], ys[-1]))
    fig.colorbar(im, ax=ax, label="normalised likelihood")
    if truth_xy is not None:
        ax.plot(*truth_xy, "c+", ms=14, mew=2, label="truth")
    if estimate_xy is not None:
        ax.plot(*estimate_xy, "wx", ms=10, mew=2, label="estimate")
    ax.set_xlabel("x along the shelf (m)")
    ax.set_ylabel("y towards the shelf (m)")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def plot_shelf(result: Result, bundle: Bundle, path: Path) -> Path:
    """The shelf as measured: each book at its estimated x, misplaced ones in red with an
    arrow to where they belong; truth marks when the bundle has truth."""
    labels = bundle.catalog.label_of() if bundle.catalog is not None else {}
    moved = {m.epc: m for m in result.misplacements}
    by = result.by_epc()
    fig, ax = plt.subplots(figsize=(11, 3.2))
    for t in result.tags:
        x = t.x_m if t.x_m is not None else float(t.rank or 0)
        colour = "tab:red" if t.epc in moved else "tab:blue"
        ax.bar(x, 1.0, width=0.008, color=colour)
        ax.text(x, 1.03, labels.get(t.epc, t.epc[-4:]), rotation=90, fontsize=6,
                ha="center", va="bottom")
    for i, m in enumerate(moved.values()):
        left, right = (by.get(e) for e in m.belongs_between)
        xs = [t.x_m for t in (left, right) if t is not None and t.x_m is not None]
        level = 0.25 + 0.5 * (i + 1) / (len(moved) + 1)
        if xs and m.found_x_m is not None:
            ax.annotate("", xy=(float(np.mean(xs)), level), xytext=(m.found_x_m, level),
                        arrowprops={"arrowstyle": "->", "color": "tab:red", "lw": 1.5})
    if bundle.truth is not None:
        ax.plot(bundle.truth.xyz_m[:, 0], np.full(len(bundle.truth.epc), -0.05), "k|",
                ms=10, label="true x")
        ax.legend(loc="lower right", fontsize=8)
    ax.set_ylim(-0.15, 2.2)
    ax.set_yticks([])
    ax.set_xlabel("x along the shelf (m)")
    ax.set_title(f"shelf as measured by {result.method}: red = misplaced, arrow = where it "
                 "belongs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
