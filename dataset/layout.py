"""The dataset's on-disk layout: version, Arrow schemas, path templates, ``meta/info.json`` and the manifest.

::

    DATASET/
      meta/info.json          layout version, schemas, protocol (name, version, sha256, fields), toolkit
                              version, counts, path templates, split parameters (lerobot's model)
      meta/manifest.json      the commit point: every live data file with rows, bytes and sha256
      meta/audit.jsonl        erasures: time, keyed hash of the pseudonym, what was removed
      crops/{subject}/{field}/{session_id}-g{generation}.parquet   crops + labels + validity
      takes/{subject}/{field}/{session_id}-g{generation}.parquet   index: one row per take
      errors/{subject}/{field}/{session_id}-g{generation}.parquet  ingest + dataset errors
      splits/{name}.parquet   one row per take: its side ('train' | 'test') and the split's keys
      cache/                  derived data only (any stage may write here); erase wipes it

Files are partitioned by subject and field (one session is one subject in one field), so erasing a subject
deletes one directory and a subject/field query opens only its files. Inside a file rows are sorted by
(region_row, region_col, yaw_deg, pitch_deg, position, take_id, frame_index, eye) and written in row groups
of about ``ROW_GROUP_ROWS`` rows with min/max statistics, cut at take boundaries where possible, so a
(region, pose) query reads only the footers and the few row groups that hold it. Every key is a real
column even where it is also a directory name. The directories are plain names, not hive ``key=value``:
pyarrow and pandas infer hive keys as dictionary columns that clash with the real ``subject`` column
(``pd.read_parquet(DATASET/"crops")`` would fail), and Hugging Face ``datasets`` ignores them anyway.
"""

from __future__ import annotations

import importlib.metadata
import json
import re
from pathlib import Path
from typing import Any

import pyarrow as pa

from capture.records import CROP_SCHEMA, ERROR_SCHEMA, TAKE_SCHEMA
from dataset.errors import DatasetError
from labeling import LABEL_SCHEMA

LAYOUT_NAME = "ciskit-dataset"
LAYOUT_VERSION = 1
ROW_GROUP_ROWS = 1024

META_DIR = "meta"
INFO_FILE = "meta/info.json"
MANIFEST_FILE = "meta/manifest.json"
AUDIT_FILE = "meta/audit.jsonl"
LOCK_FILE = "meta/.lock"
CACHE_DIR = "cache"
SPLITS_DIR = "splits"
TABLES = ("crops", "takes", "errors")
UNKNOWN_SUBJECT = "unknown"  # errors of a session whose subject is unknown; never a pseudonym (no digits)

PATH_TEMPLATES = {
    "crops": "crops/{subject}/{field}/{session_id}-g{generation:06d}.parquet",
    "takes": "takes/{subject}/{field}/{session_id}-g{generation:06d}.parquet",
    "errors": "errors/{subject}/{field}/{session_id}-g{generation:06d}.parquet",
    "split": "splits/{name}.parquet",
    "subject_dir": "{table}/{subject}",
}

SORT_KEYS = ("region_row", "region_col", "yaw_deg", "pitch_deg", "position", "take_id", "frame_index", "eye")

# Names that become directory or file names: no separators, no leading dot/underscore (readers skip those).
_SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9.+=-]*$")

IMAGE_TYPE = pa.struct([pa.field("bytes", pa.binary()), pa.field("path", pa.string())])
# Hugging Face datasets decodes a struct{bytes, path} column as an Image when the schema says so.
HF_METADATA = {b"huggingface": json.dumps({"info": {"features": {"image": {"_type": "Image"}}}}).encode()}

_CROP_KEY = ("take_id", "session_id", "frame_index", "time_s", "eye")  # in both ingest's and labelling's rows


def _crops_schema() -> pa.Schema:
    """The dataset's crop rows: a global take key, labelling's labels and validity, ingest's measurements.

    Derived from the producers' schemas (they own those columns), plus ``take_uid`` and ``image``.
    """
    fields: list[pa.Field] = [pa.field("take_uid", pa.string(), nullable=False)]
    fields += list(LABEL_SCHEMA)
    have = set(LABEL_SCHEMA.names)
    for f in CROP_SCHEMA:
        if f.name == "crop_jpeg" or f.name in have:
            continue
        fields.append(f)
    # nullable struct: datasets only honours the Image feature when the field matches its own (nullable) one
    fields.append(pa.field("image", IMAGE_TYPE, nullable=True))
    return pa.schema(fields, metadata=HF_METADATA)


CROPS_SCHEMA = _crops_schema()

TAKE_STATUSES = ("included", "ingest_failed", "unlabelled", "unreadable", "label_mismatch")

TAKES_SCHEMA = pa.schema(
    [
        pa.field("take_uid", pa.string(), nullable=False),  # "<session_id>/<take_id>": unique in a dataset
        *TAKE_SCHEMA,
        pa.field("video_id", pa.string(), nullable=False),  # labelling's: sha256 of the video, 16 hex digits
        pa.field("dataset_status", pa.string(), nullable=False),  # one of TAKE_STATUSES
        pa.field("dataset_error", pa.string()),
        pa.field("crop_rows", pa.int64(), nullable=False),  # rows of this take in the crops table
        pa.field("image_rows", pa.int64(), nullable=False),  # ... that carry an image
        pa.field("valid_rows", pa.int64(), nullable=False),  # ... that are valid
        pa.field("crops_file", pa.string()),  # relative path of the crops file that holds them
    ]
)

ERRORS_SCHEMA = pa.schema(
    [
        *ERROR_SCHEMA,
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("subject", pa.string()),  # null when the session's subject is unknown
        pa.field("field", pa.string()),
        pa.field("source", pa.string(), nullable=False),  # ingest | dataset
    ]
)

SPLIT_SCHEMA = pa.schema(
    [
        pa.field("take_uid", pa.string(), nullable=False),
        pa.field("session_id", pa.string(), nullable=False),
        pa.field("take_id", pa.string(), nullable=False),
        pa.field("video_id", pa.string(), nullable=False),
        pa.field("subject", pa.string(), nullable=False),
        pa.field("field", pa.string(), nullable=False),
        pa.field("kind", pa.string(), nullable=False),
        pa.field("region_row", pa.int16(), nullable=False),
        pa.field("region_col", pa.int16(), nullable=False),
        pa.field("position", pa.string(), nullable=False),
        pa.field("yaw_deg", pa.float32(), nullable=False),
        pa.field("pitch_deg", pa.float32(), nullable=False),
        pa.field("side", pa.string(), nullable=False),  # train | test
    ]
)

SCHEMAS = {"crops": CROPS_SCHEMA, "takes": TAKES_SCHEMA, "errors": ERRORS_SCHEMA, "split": SPLIT_SCHEMA}


def toolkit_version() -> str:
    try:
        return importlib.metadata.version("ciskit")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def check_name(value: str, what: str) -> str:
    """A subject, field, session id or split name that is safe as a path component, or DatasetError."""
    if not isinstance(value, str) or not _SAFE_NAME.match(value):
        raise DatasetError(
            f"{what} {value!r} cannot name a file: use letters, digits and . + = - (not leading . or _)"
        )
    if value == UNKNOWN_SUBJECT and what in ("subject", "field"):
        raise DatasetError(f"{what} {value!r} is reserved for sessions whose subject is unknown")
    return value


def data_path(table: str, subject: str, field: str, session_id: str, generation: int) -> str:
    """Relative path of one session's file of ``table`` (crops, takes or errors)."""
    return PATH_TEMPLATES[table].format(
        subject=subject, field=field, session_id=session_id, generation=generation
    )


def split_path(name: str) -> str:
    return PATH_TEMPLATES["split"].format(name=check_name(name, "split name"))


def schema_to_json(schema: pa.Schema) -> list[dict[str, Any]]:
    """The schema as plain JSON for info.json: name, Arrow type string, nullability."""
    return [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in schema]


def read_json(path: Path, what: str) -> dict[str, Any]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise DatasetError(f"{path}: missing; is this a ciskit dataset? ({what})") from exc
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{path}: unreadable {what}: {exc}") from exc
    if not isinstance(doc, dict):
        raise DatasetError(f"{path}: expected a JSON object ({what}), found {type(doc).__name__}")
    return doc


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json`` of a dataset; DatasetError when missing, unreadable or of an unknown layout."""
    info = read_json(Path(root) / INFO_FILE, "dataset info")
    if info.get("layout") != LAYOUT_NAME:
        raise DatasetError(f"{Path(root) / INFO_FILE}: not a {LAYOUT_NAME} (layout {info.get('layout')!r})")
    version = info.get("layout_version")
    if version != LAYOUT_VERSION:
        raise DatasetError(
            f"{Path(root) / INFO_FILE}: layout version {version!r}; this ciskit reads version "
            f"{LAYOUT_VERSION} (rebuild the dataset from its work dir with `ciskit dataset build --rebuild`)"
        )
    return info


def empty_manifest() -> dict[str, Any]:
    return {"layout_version": LAYOUT_VERSION, "generation": 0, "sessions": {}, "splits": {}}


def read_manifest(root: Path) -> dict[str, Any]:
    """``meta/manifest.json``: {generation, sessions: {session_id: record}, splits: {name: file record}}."""
    man = read_json(Path(root) / MANIFEST_FILE, "dataset manifest")
    for key in ("generation", "sessions", "splits"):
        if key not in man:
            raise DatasetError(f"{Path(root) / MANIFEST_FILE}: no {key!r} entry")
    return man


def manifest_files(manifest: dict[str, Any], table: str | None = None) -> list[dict[str, Any]]:
    """File records (path, rows, bytes, sha256, ...) of the live data files, optionally of one table."""
    out = []
    for rec in manifest["sessions"].values():
        for t, f in rec["files"].items():
            if table is None or t == table:
                out.append(f)
    if table in (None, "split"):
        out += list(manifest["splits"].values())
    return sorted(out, key=lambda f: f["path"])
