"""The report's figures as PNG bytes (matplotlib's Agg canvas; no pyplot, no global state)."""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import ScalarFormatter

DPI = 100


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    return buf.getvalue()


def region_heatmap(share: np.ndarray, title: str) -> bytes:
    """Valid share per region, shape (rows, cols) with NaN where no crop; row 1 (nearest the highlight) on top."""
    rows, cols = share.shape
    fig = Figure(figsize=(2.2 + 0.7 * max(cols, 5), 1.6 + 0.62 * max(rows, 5)))
    ax = fig.add_subplot()
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d9d9d9")
    im = ax.imshow(np.ma.masked_invalid(share * 100), cmap=cmap, vmin=0, vmax=100, origin="upper")
    for r in range(rows):
        for c in range(cols):
            if np.isfinite(share[r, c]):
                v = share[r, c] * 100
                ax.text(c, r, f"{v:.0f}", ha="center", va="center", fontsize=8, color="w" if v < 60 else "k")
            else:
                ax.text(c, r, "-", ha="center", va="center", fontsize=8, color="#777")
    ax.set_xticks(range(cols), [str(c + 1) for c in range(cols)])
    ax.set_yticks(range(rows), [str(r + 1) for r in range(rows)])
    ax.set_xlabel("column j (along the wall, x)")
    ax.set_ylabel("row i (distance from the highlight)")
    ax.set_title(title, fontsize=10, pad=30)
    ax.annotate(
        "highlight wall",
        xy=(0.5, 1.0),
        xycoords="axes fraction",
        xytext=(0, 6),
        textcoords="offset points",
        ha="center",
        fontsize=8,
        bbox={"boxstyle": "square", "fc": "#fff7bc", "ec": "#999"},
    )
    fig.colorbar(im, ax=ax, shrink=0.8, label="valid crops %")
    return _png(fig)


def bar_chart(
    labels: Sequence[str], values: Sequence[float], title: str, xlabel: str, xmax: float | None = 100.0
) -> bytes:
    """Horizontal bars, one per label; the axis ends at ``xmax`` (None: just past the longest bar)."""
    fig = Figure(figsize=(6.0, 0.6 + 0.32 * max(1, len(labels))))
    ax = fig.add_subplot()
    y = np.arange(len(labels))
    ax.barh(y, values, color="#3b75af")
    ax.set_yticks(y, list(labels))
    ax.invert_yaxis()
    for yi, v in enumerate(values):
        ax.text(v, yi, f" {v:.1f}", va="center", fontsize=8)
    ax.set_xlabel(xlabel)
    top = max([*values, 1e-9]) if xmax is None else max([xmax, *values])
    ax.set_xlim(0, top * 1.12)
    ax.set_title(title, fontsize=10)
    return _png(fig)


def phone_orientation(per_subject: Mapping[str, np.ndarray]) -> bytes:
    """Fig. 3: the rear camera's axis at the AprilTag photo, per subject; arrays (n, 3) of yaw, pitch, tilt deg."""
    fig = Figure(figsize=(10.0, 4.0))
    ax1, ax2 = fig.subplots(1, 2)
    names = sorted(per_subject)
    for name in names:
        a = per_subject[name]
        ax1.scatter(a[:, 0], a[:, 1], s=14, alpha=0.7, label=name)
    ax1.axhline(0, color="#999", lw=0.6)
    ax1.axvline(0, color="#999", lw=0.6)
    ax1.set_xlabel("yaw of the camera axis (deg, + to the right)")
    ax1.set_ylabel("pitch of the camera axis (deg, + up)")
    ax1.set_title("phone orientation while taking the selfie", fontsize=10)
    ax1.set_aspect("equal", adjustable="datalim")
    if len(names) <= 12:
        ax1.legend(fontsize=7, loc="best")
    ax2.boxplot([per_subject[n][:, 2] for n in names], tick_labels=names)
    ax2.set_ylabel("angle between camera axis and screen normal (deg)")
    ax2.set_title("tilt from parallel to the screen, per subject", fontsize=10)
    ax2.tick_params(axis="x", labelrotation=60, labelsize=7)
    return _png(fig)


def heights_histogram(heights_m: Sequence[float], limits_m: tuple[float, float]) -> bytes:
    """Fig. 5: one height per subject."""
    fig = Figure(figsize=(6.0, 3.2))
    ax = fig.add_subplot()
    h = np.asarray(heights_m, dtype=float) * 100
    lo, hi = limits_m[0] * 100, limits_m[1] * 100
    start = 5 * math.floor(min(lo, h.min(initial=lo)) / 5)
    stop = 5 * math.ceil(max(hi, h.max(initial=hi)) / 5) + 5
    ax.hist(h, bins=list(range(start, stop + 1, 5)), color="#6a9f58", ec="w")
    ax.set_xlabel("subject height (cm)")
    ax.set_ylabel("subjects")
    ax.set_title(f"height distribution of the {len(h)} subjects", fontsize=10)
    return _png(fig)


def spot_area_vs_distance(per_field: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> bytes:
    """Fig. 8 trend: reflected spot area (mm^2 on the cornea crop) against distance from the highlight.

    ``per_field``: field -> (distance_m (n,), area_mm2 (n,)); a power law is fitted per field.
    """
    fig = Figure(figsize=(7.0, 4.2))
    ax = fig.add_subplot()
    for name in sorted(per_field):
        z, area = per_field[name]
        keep = (z > 0) & (area > 0) & np.isfinite(area)
        z, area = z[keep], area[keep]
        if not len(z):
            continue
        pts = ax.scatter(z, area, s=4, alpha=0.25)
        colour = pts.get_facecolor()[0]
        uz = np.unique(np.round(z, 3))
        med = np.array([np.median(area[np.isclose(z, u, atol=5e-4)]) for u in uz])
        label = f"{name}: median per position"
        if len(uz) >= 2:
            k, _ = np.polyfit(np.log(uz), np.log(med), 1)
            label += f", area ~ D^{k:.2f}"
        ax.plot(uz, med, "o-", color=colour, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):  # plain numbers, not 2x10^0, on short log ranges
        axis.set_major_formatter(ScalarFormatter())
        axis.set_minor_formatter(ScalarFormatter())
    ax.set_xlabel("distance from the highlight plane z (m)")
    ax.set_ylabel("spot area (mm^2 in the eye crop)")
    ax.set_title("reflected spot shrinks with distance (valid crops, position runs)", fontsize=10)
    ax.legend(fontsize=8)
    return _png(fig)
