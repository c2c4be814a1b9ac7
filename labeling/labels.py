"""Labels per crop: what the take row and the protocol say about every frame of a take.

Everything but the key and the time is constant over a take, so it is computed once per take and
broadcast; positions come from the protocol (``FieldSpec.region_centre_m`` / ``position_m``) in the field's
world frame (protocols.schema conventions: x along the wall, z distance from the highlight plane).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from labeling import LabelingError
from labeling.schema import LABEL_SCHEMA, REASONS
from labeling.validity import Validity
from protocols import PositionSpec, Protocol, ProtocolError, load_protocol

# Columns a label table takes from the crop shard, besides the measurements validity reads.
CROP_KEY_COLUMNS: tuple[str, ...] = ("take_id", "session_id", "frame_index", "eye", "time_s")


class ProtocolCache:
    """Resolve a take's ``protocol`` ("name@vN") to a loaded protocol once; or use one given protocol."""

    def __init__(self, given: Protocol | None = None):
        self.given = given
        self._loaded: dict[str, Protocol] = {}

    def for_take(self, take: Mapping[str, Any]) -> Protocol:
        if self.given is not None:
            return self.given
        ref = str(take["protocol"])
        if ref not in self._loaded:
            name, _, version = ref.partition("@v")
            try:
                proto = load_protocol(name)
            except ProtocolError as exc:
                raise LabelingError(
                    f"take {take['take_id']}: its protocol {ref!r} cannot be loaded ({exc}); pass --protocol FILE"
                ) from exc
            if version and version != str(proto.version):
                raise LabelingError(
                    f"take {take['take_id']} was ingested with {ref} but {proto.source} is {proto.ref}; "
                    "pass --protocol with the file it was ingested with"
                )
            self._loaded[ref] = proto
        return self._loaded[ref]


def take_labels(take: Mapping[str, Any], protocol: Protocol) -> dict[str, Any]:
    """The label values shared by every crop of one take (LABEL_SCHEMA names)."""
    tid = take["take_id"]
    try:
        fspec = protocol.field_spec(str(take["field"]))
        row, col = int(take["region_row"]), int(take["region_col"])
        cx, cz = fspec.region_centre_m(row, col, protocol.grid)
        px, pz = fspec.position_m(row, col, str(take["position"]), protocol.grid, protocol.positions)
    except (KeyError, ValueError) as exc:
        raise LabelingError(f"take {tid}: does not fit protocol {protocol.ref}: {exc}") from exc
    hl = fspec.highlight
    return {
        "session_id": take["session_id"],
        "video_id": str(take["video_sha256"])[:16],
        "subject": take["subject"],
        "height_m": take["height_m"],
        "field": take["field"],
        "highlight_width_m": hl.width_m,
        "highlight_height_m": hl.height_m,
        "highlight_area_m2": hl.area_m2,
        "kind": take["kind"],
        "region_row": row,
        "region_col": col,
        "region_centre_x_m": cx,
        "region_centre_z_m": cz,
        "position": take["position"],
        "position_x_m": px,
        "position_z_m": pz,
        "yaw_deg": take["yaw_deg"],
        "pitch_deg": take["pitch_deg"],
        "roll_deg": take["roll_deg"],
        "split_role": PositionSpec.split_role(str(take["position"])),
    }


def label_table(
    take: Mapping[str, Any],
    protocol: Protocol,
    crops: pa.Table,
    validity: Validity,
    thresholds_sha256: str,
) -> pa.Table:
    """One LABEL_SCHEMA row per crop of ``crops`` (the take's crop shard, any columns incl. the key)."""
    n = crops.num_rows
    const = take_labels(take, protocol)
    session = pa.repeat(pa.scalar(str(take["session_id"])), n)
    frame = crops.column("frame_index").cast(pa.int32())
    eye = crops.column("eye")
    tid = crops.column("take_id")
    crop_id = pc.binary_join_element_wise(session, tid, frame.cast(pa.string()), eye, "/")
    cols: dict[str, Any] = {
        "take_id": tid,
        "frame_index": frame,
        "eye": eye,
        "crop_id": crop_id,
        "time_s": crops.column("time_s"),
        "valid": pa.array(validity.valid, type=pa.bool_()),
        "reasons": validity.reasons_array(),
        "thresholds_sha256": pa.repeat(pa.scalar(thresholds_sha256), n),
    }
    for r in REASONS:
        cols[f"score_{r}"] = pa.array(validity.scores[r], type=pa.float32())
    arrays = []
    for field in LABEL_SCHEMA:
        if field.name in cols:
            arr = cols[field.name]
        else:
            arr = pa.repeat(pa.scalar(const[field.name], type=field.type), n)
        arrays.append(arr.cast(field.type) if arr.type != field.type else arr)
    table = pa.Table.from_arrays(arrays, schema=LABEL_SCHEMA)
    bad_take = np.asarray(pc.not_equal(tid, str(take["take_id"])).to_numpy(zero_copy_only=False))
    if n and bad_take.any():
        raise LabelingError(f"crop shard of take {take['take_id']} holds rows of another take")
    return table
