"""Figures like the paper's: LOffset against grid row (Fig. 9), POffset against orientation angle (Fig. 10),
and per-subject errors. Each takes the metrics dict of :func:`training.metrics.evaluate_predictions`.
"""

from __future__ import annotations

import io
from collections import defaultdict
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from protocols import write_bytes_atomic  # noqa: E402

MODEL_STYLE = {"vgg16": ("-", "o"), "mean": (":", "s"), "spot_ridge": ("--", "^")}
_COLOURS = plt.rcParams["axes.prop_cycle"].by_key()["color"]


def _style(model: str) -> tuple[str, str]:
    return MODEL_STYLE.get(model, ("-.", "x"))


def _fields(metrics: dict[str, Any]) -> list[str]:
    return sorted({f for m in metrics["models"].values() for f in m["fields"]})


def _save(fig: plt.Figure, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
    return path


def plot_loffset(metrics: dict[str, Any], path: Path) -> Path:
    """Fig. 9: LOffset(i) against row i, a colour per field and a line style per model; height beside it."""
    fig, (ax, axh) = plt.subplots(1, 2, figsize=(11, 4.2))
    for fi, field in enumerate(_fields(metrics)):
        colour = _COLOURS[fi % len(_COLOURS)]
        for model, m in metrics["models"].items():
            rows = m["fields"].get(field, {}).get("loffset", [])
            if not rows:
                continue
            ls, mk = _style(model)
            x = [r["row"] for r in rows]
            ax.errorbar(
                x,
                [r["loffset_m"] for r in rows],
                yerr=[r["video_position_error_m_std"] or 0 for r in rows],
                color=colour,
                ls=ls,
                marker=mk,
                capsize=3,
                label=f"{field} {model}",
            )
            axh.plot(
                x,
                [r["height_offset_m"] for r in rows],
                color=colour,
                ls=ls,
                marker=mk,
                label=f"{field} {model}",
            )
    ax.set(xlabel="grid row i (distance index to the highlight plane)", ylabel="LOffset(i) (m, floor plane)")
    ax.set_title("Position offset by distance (bars: per-video std)")
    axh.set(xlabel="grid row i", ylabel="height offset (m)", title="Height offset by distance")
    for a in (ax, axh):
        a.grid(alpha=0.3)
        a.xaxis.get_major_locator().set_params(integer=True)
        a.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_poffset(metrics: dict[str, Any], path: Path) -> Path:
    """Fig. 10: POffset(p) at the pose region against the orientation angle; points per pose, mean line."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    region = metrics.get("pose_region")
    for fi, field in enumerate(_fields(metrics)):
        colour = _COLOURS[fi % len(_COLOURS)]
        for model, m in metrics["models"].items():
            poses = m["fields"].get(field, {}).get("poffset", [])
            if not poses:
                continue
            ls, mk = _style(model)
            by_angle: dict[float, list[float]] = defaultdict(list)
            for p in poses:
                by_angle[p["orientation_angle_deg"]].append(p["poffset_deg"])
            angles = sorted(by_angle)
            ax.plot(
                angles,
                [sum(by_angle[a]) / len(by_angle[a]) for a in angles],
                color=colour,
                ls=ls,
                label=f"{field} {model}",
            )
            ax.scatter(
                [p["orientation_angle_deg"] for p in poses],
                [p["poffset_deg"] for p in poses],
                color=colour,
                marker=mk,
                s=18,
            )
    where = f"R({region[0]}, {region[1]})" if region else "the pose region"
    ax.set(
        xlabel="orientation angle (deg)",
        ylabel="POffset (deg, between orientation vectors)",
        title=f"Pose offset at {where}",
    )
    ax.grid(alpha=0.3)
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_subjects(metrics: dict[str, Any], path: Path) -> Path:
    """Per-subject position error (position runs) for every model, one group of bars per subject."""
    fig, ax = plt.subplots(figsize=(7, 4))
    models = list(metrics["models"])
    width = 0.8 / max(1, len(models))
    subjects: list[str] = []
    for mi, model in enumerate(models):
        errs: dict[str, list[float]] = defaultdict(list)
        for f in metrics["models"][model]["fields"].values():
            for s in f["subjects"]:
                if s["position_error_m"] is not None:
                    errs[s["subject"]].append(s["position_error_m"])
        subjects = sorted(set(subjects) | set(errs))
        ax.bar(
            [i + mi * width for i in range(len(subjects))],
            [sum(errs[s]) / len(errs[s]) if errs.get(s) else 0 for s in subjects],
            width,
            label=model,
        )
    ax.set_xticks([i + width * (len(models) - 1) / 2 for i in range(len(subjects))], subjects)
    ax.set(ylabel="mean per-video position error (m)", title="Per-subject position error")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)
