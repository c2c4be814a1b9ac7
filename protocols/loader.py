"""Parse and validate protocol YAML files; the only place that reads them."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

from protocols.schema import (
    POSITION_CENTRE,
    ZERO_FACES,
    AprilTagSpec,
    FieldSpec,
    GridSpec,
    Highlight,
    PoseSpec,
    PositionSpec,
    Protocol,
    ProtocolError,
    RunSpec,
    TakeSpec,
)

# Threshold names that labelling and phone-pose checks understand; an unknown name is a typo, not a feature.
VALIDITY_KEYS = {
    "sharpness_min",
    "motion_blur_max",
    "sharpness_rel_min",
    "blur_openness_min",
    "blur_openness_rel_min",
    "openness_min",
    "spot_area_min_px",
    "spot_occluded_max",
    "spot_edge_cut_max",
    "spot_hidden_max",
    "spot_area_rel_min",
    "exposure_over_max",
    "exposure_under_max",
    "face_score_min",
}
PHONE_POSE_KEYS = {
    "tag_min_side_px",
    "tag_border_margin_px",
    "reprojection_max_px",
    "ambiguity_ratio_min",
    "decision_margin_min",
}


def shipped_protocols() -> dict[str, Path]:
    """Name -> path of the protocol files that ship with ciskit."""
    folder = resources.files("protocols") / "files"
    out: dict[str, Path] = {}
    for entry in folder.iterdir():
        if entry.name.endswith(".yaml"):
            out[entry.name.removesuffix(".yaml")] = Path(str(entry))
    return out


def resolve_protocol_path(name_or_path: str | Path) -> Path:
    """Accept a shipped protocol's name ('paper', 'demo') or a path to a YAML file."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ProtocolError(str(p), "<file>", "no such protocol file")
        return p
    shipped = shipped_protocols()
    if str(name_or_path) in shipped:
        return shipped[str(name_or_path)]
    raise ProtocolError(
        str(name_or_path), "<file>", f"not a file and not a shipped protocol {sorted(shipped)}"
    )


def load_protocol(name_or_path: str | Path) -> Protocol:
    """Load and validate a protocol by shipped name or path; raises :class:`ProtocolError`."""
    path = resolve_protocol_path(name_or_path)
    raw_bytes = path.read_bytes()
    try:
        raw = yaml.safe_load(raw_bytes)
    except yaml.YAMLError as exc:
        raise ProtocolError(str(path), "<file>", f"not valid YAML: {exc}") from exc
    return parse_protocol(raw, source=str(path), sha256=hashlib.sha256(raw_bytes).hexdigest())


class _Reader:
    """Typed access to a nested mapping that reports the dotted path of whatever is wrong."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path: str, problem: str) -> ProtocolError:
        return ProtocolError(self.source, path, problem)

    def mapping(self, obj: Any, path: str) -> Mapping[str, Any]:
        if not isinstance(obj, Mapping):
            raise self.fail(path, f"expected a mapping, found {type(obj).__name__} {obj!r}")
        return obj

    def get(self, obj: Mapping[str, Any], key: str, path: str) -> Any:
        if key not in obj:
            raise self.fail(f"{path}.{key}".lstrip("."), "missing")
        return obj[key]

    def number(
        self,
        obj: Mapping[str, Any],
        key: str,
        path: str,
        *,
        lo: float | None = None,
        hi: float | None = None,
        positive: bool = False,
        default: float | None = None,
    ) -> float:
        full = f"{path}.{key}".lstrip(".")
        if key not in obj and default is not None:
            return default
        val = self.get(obj, key, path)
        if isinstance(val, bool) or not isinstance(val, (int, float)):
            raise self.fail(full, f"expected a number, found {val!r}")
        v = float(val)
        if positive and v <= 0:
            raise self.fail(full, f"expected a positive number, found {val!r}")
        if lo is not None and v < lo:
            raise self.fail(full, f"expected at least {lo}, found {val!r}")
        if hi is not None and v > hi:
            raise self.fail(full, f"expected at most {hi}, found {val!r}")
        return v

    def integer(self, obj: Mapping[str, Any], key: str, path: str, *, lo: int = 1) -> int:
        full = f"{path}.{key}".lstrip(".")
        val = self.get(obj, key, path)
        if isinstance(val, bool) or not isinstance(val, int) or val < lo:
            raise self.fail(full, f"expected an integer >= {lo}, found {val!r}")
        return val

    def string(self, obj: Mapping[str, Any], key: str, path: str) -> str:
        val = self.get(obj, key, path)
        if not isinstance(val, str) or not val.strip():
            raise self.fail(f"{path}.{key}".lstrip("."), f"expected a non-empty string, found {val!r}")
        return val

    def numbers(
        self, obj: Mapping[str, Any], key: str, path: str, *, length: int | None = None
    ) -> tuple[float, ...]:
        full = f"{path}.{key}".lstrip(".")
        val = self.get(obj, key, path)
        if not isinstance(val, list) or not val:
            raise self.fail(full, f"expected a non-empty list of numbers, found {val!r}")
        if length is not None and len(val) != length:
            raise self.fail(full, f"expected {length} numbers, found {len(val)}: {val!r}")
        for i, v in enumerate(val):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.fail(f"{full}[{i}]", f"expected a number, found {v!r}")
        return tuple(float(v) for v in val)


def parse_protocol(raw: Any, *, source: str = "<memory>", sha256: str = "") -> Protocol:
    """Validate a parsed YAML document and build the :class:`Protocol`."""
    r = _Reader(source)
    doc = r.mapping(raw, "<root>")
    name = r.string(doc, "name", "")
    version = r.integer(doc, "version", "")
    description = str(doc.get("description", ""))

    grid_raw = r.mapping(r.get(doc, "grid", ""), "grid")
    grid = GridSpec(rows=r.integer(grid_raw, "rows", "grid"), cols=r.integer(grid_raw, "cols", "grid"))

    poses_raw = r.mapping(r.get(doc, "poses", ""), "poses")
    yaws = r.numbers(poses_raw, "yaw_deg", "poses")
    pitches = r.numbers(poses_raw, "pitch_deg", "poses")
    for label, values in (("yaw_deg", yaws), ("pitch_deg", pitches)):
        for i, v in enumerate(values):
            if abs(v) > 90:
                raise r.fail(f"poses.{label}[{i}]", f"expected an angle within +-90 degrees, found {v}")
        if len(set(values)) != len(values):
            raise r.fail(f"poses.{label}", f"duplicate angles in {list(values)}")
    zero_faces = r.string(poses_raw, "zero_faces", "poses") if "zero_faces" in poses_raw else "wall"
    if zero_faces not in ZERO_FACES:
        raise r.fail("poses.zero_faces", f"expected one of {list(ZERO_FACES)}, found {zero_faces!r}")
    poses = PoseSpec(
        yaw_deg=yaws,
        pitch_deg=pitches,
        roll_deg=r.number(poses_raw, "roll_deg", "poses", default=0.0),
        zero_faces=zero_faces,
    )

    pos_raw = r.mapping(r.get(doc, "positions", ""), "positions")
    train_raw = r.mapping(r.get(pos_raw, "training", "positions"), "positions.training")
    training: dict[str, tuple[float, float]] = {}
    for pname, _off in train_raw.items():
        if pname == POSITION_CENTRE:
            raise r.fail(
                f"positions.training.{pname}", "'centre' is the test position and cannot be a training one"
            )
        vals = r.numbers(train_raw, pname, "positions.training", length=2)
        if any(abs(v) > 0.5 for v in vals):
            raise r.fail(
                f"positions.training.{pname}",
                f"offsets must stay inside the region (|v| <= 0.5), found {list(vals)}",
            )
        training[str(pname)] = (vals[0], vals[1])
    positions = PositionSpec(training=training)

    take_raw = r.mapping(r.get(doc, "take", ""), "take")
    take = TakeSpec(
        min_duration_s=r.number(take_raw, "min_duration_s", "take", positive=True),
        fps=r.number(take_raw, "fps", "take", positive=True),
        width=int(r.number(take_raw, "width", "take", positive=True)),
        height=int(r.number(take_raw, "height", "take", positive=True)),
        fps_tolerance=r.number(take_raw, "fps_tolerance", "take", lo=0.0, default=0.5),
    )

    fields_raw = r.mapping(r.get(doc, "fields", ""), "fields")
    if not fields_raw:
        raise r.fail("fields", "at least one field is needed")
    fields: dict[str, FieldSpec] = {}
    for fname, fraw_any in fields_raw.items():
        fp = f"fields.{fname}"
        fraw = r.mapping(fraw_any, fp)
        hraw = r.mapping(r.get(fraw, "highlight", fp), f"{fp}.highlight")
        hl = Highlight(
            kind=r.string(hraw, "kind", f"{fp}.highlight"),
            width_m=r.number(hraw, "width_m", f"{fp}.highlight", positive=True, hi=20),
            height_m=r.number(hraw, "height_m", f"{fp}.highlight", positive=True, hi=20),
            centre_height_m=r.number(hraw, "centre_height_m", f"{fp}.highlight", positive=True, hi=10),
        )
        if hl.centre_height_m - hl.height_m / 2 < 0:
            raise r.fail(f"{fp}.highlight.centre_height_m", "the highlight would reach below the floor")
        traw = r.mapping(r.get(fraw, "apriltag", fp), f"{fp}.apriltag")
        tag = AprilTagSpec(
            family=r.string(traw, "family", f"{fp}.apriltag"),
            tag_id=r.integer(traw, "id", f"{fp}.apriltag", lo=0),
            size_m=r.number(traw, "size_m", f"{fp}.apriltag", positive=True),
            centre_world_m=(0.0, hl.centre_height_m, 0.0),
        )
        if tag.size_m > min(hl.width_m, hl.height_m):
            raise r.fail(
                f"{fp}.apriltag.size_m",
                f"a {tag.size_m} m tag does not fit on the {hl.width_m}x{hl.height_m} m highlight",
            )
        rows_raw = fraw.get("indistinguishable_rows", [])
        if not isinstance(rows_raw, list) or any(
            not isinstance(v, int) or not 1 <= v <= grid.rows for v in rows_raw
        ):
            raise r.fail(
                f"{fp}.indistinguishable_rows",
                f"expected a list of row numbers 1..{grid.rows}, found {rows_raw!r}",
            )
        fields[str(fname)] = FieldSpec(
            name=str(fname),
            highlight=hl,
            region_side_m=r.number(fraw, "region_side_m", fp, positive=True, hi=5),
            grid_near_m=r.number(fraw, "grid_near_m", fp, lo=0.05, hi=20),
            apriltag=tag,
            indistinguishable_rows=tuple(rows_raw),
        )

    runs_raw = r.mapping(r.get(doc, "runs", ""), "runs")
    pos_pose = r.numbers(runs_raw, "position_pose_deg", "runs", length=2)
    if pos_pose not in [tuple(p) for p in poses.all_poses()]:
        raise r.fail("runs.position_pose_deg", f"{list(pos_pose)} is not one of the protocol's poses")
    pose_region_f = r.numbers(runs_raw, "pose_region", "runs", length=2)
    pose_region = (int(pose_region_f[0]), int(pose_region_f[1]))
    try:
        grid.check_region(*pose_region)
    except ValueError as exc:
        raise r.fail("runs.pose_region", str(exc)) from exc
    pose_positions_raw = runs_raw.get("pose_positions", positions.names())
    if not isinstance(pose_positions_raw, list) or any(
        p not in positions.names() for p in pose_positions_raw
    ):
        raise r.fail(
            "runs.pose_positions", f"expected names from {positions.names()}, found {pose_positions_raw!r}"
        )
    runs = RunSpec(
        position_pose_deg=(pos_pose[0], pos_pose[1]),
        pose_region=pose_region,
        pose_positions=tuple(pose_positions_raw),
    )

    validity = _threshold_table(r, doc, "validity", VALIDITY_KEYS)
    phone_pose = _threshold_table(r, doc, "phone_pose", PHONE_POSE_KEYS)

    heights = (
        r.numbers(doc, "subject_heights_m", "", length=2) if "subject_heights_m" in doc else (1.50, 1.95)
    )
    if not 0.5 < heights[0] < heights[1] < 2.6:
        raise r.fail(
            "subject_heights_m", f"expected an increasing pair of plausible heights, found {list(heights)}"
        )

    return Protocol(
        name=name,
        version=version,
        description=description,
        fields=fields,
        grid=grid,
        poses=poses,
        positions=positions,
        take=take,
        runs=runs,
        validity=validity,
        phone_pose=phone_pose,
        source=source,
        sha256=sha256,
        subject_heights_m=(heights[0], heights[1]),
    )


def _threshold_table(r: _Reader, doc: Mapping[str, Any], key: str, allowed: set[str]) -> dict[str, float]:
    table = r.mapping(r.get(doc, key, ""), key)
    out: dict[str, float] = {}
    for name in table:
        if name not in allowed:
            raise r.fail(f"{key}.{name}", f"unknown threshold; known ones are {sorted(allowed)}")
        out[str(name)] = r.number(table, name, key)
    return out
