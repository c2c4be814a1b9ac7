"""Train/test splits stored as data: ``splits/<name>.parquet`` (one row per take) + parameters in info.json.

Schemes:

* ``protocol``: the paper's split: the training positions of every region (t1..) train, the region centre
  tests. Deterministic; the seed is recorded but changes nothing.
* ``subject``: subject-disjoint: ``test_subjects`` subjects (default a fifth, at least one), drawn with the
  seed, test; the others train.
* ``field``: leave one field out: ``test_field`` (or one drawn with the seed) tests; the others train.

Splits are made at take granularity (a take is one video), so no video can fall on both sides; every
split is checked for leakage (take, video, and for subject / field splits the subject / field) when made,
read and verified. ``exclude_indistinguishable`` drops takes in the rows a field's protocol marks
indistinguishable (``FieldSpec.indistinguishable_rows``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from dataset.errors import DatasetError
from dataset.layout import SPLIT_SCHEMA, check_name, split_path
from dataset.reader import CiskitDataset, open_dataset
from dataset.store import commit, sha256_file, utc_now, writer_lock
from protocols import POSITION_CENTRE, atomic_path

SCHEMES = ("protocol", "subject", "field")
SIDES = ("train", "test")


@dataclass(frozen=True)
class SplitReport:
    """A stored split: its name, parameters and per-side counts (takes, crops, valid crops)."""

    name: str
    path: Path
    params: dict[str, Any]
    counts: dict[str, dict[str, int]]

    def lines(self) -> list[str]:
        out = [f"split {self.name}: {self.params['scheme']} (seed {self.params['seed']}) -> {self.path}"]
        for side in SIDES:
            c = self.counts[side]
            out.append(f"  {side:5s}: {c['takes']} takes, {c['crops']} crops, {c['valid']} valid")
        if self.params.get("excluded_takes"):
            out.append(f"  excluded (indistinguishable rows): {self.params['excluded_takes']} takes")
        return out


def default_name(
    scheme: str, seed: int, exclude: bool, test_subjects: int | None, test_field: str | None
) -> str:
    base = {
        "protocol": "protocol",
        "subject": f"subject-k{test_subjects}-seed{seed}" if test_subjects else f"subject-seed{seed}",
        "field": f"field-{test_field}" if test_field else f"field-seed{seed}",
    }[scheme]
    return f"{base}-distinguishable" if exclude else base


def check_leakage(table: pa.Table, scheme: str, where: str) -> None:
    """DatasetError when a take, a video or (by scheme) a subject or field sits on both sides."""
    keys = ["take_uid", "video_id"] + {"subject": ["subject"], "field": ["field"]}.get(scheme, [])
    if table.num_rows != pc.count_distinct(table["take_uid"]).as_py():
        raise DatasetError(f"{where}: a take is listed twice")
    train = table.filter(pc.field("side") == "train")
    test = table.filter(pc.field("side") == "test")
    bad_side = table.filter(~pc.field("side").isin(list(SIDES)))
    if bad_side.num_rows:
        raise DatasetError(f"{where}: side must be train or test, found {bad_side['side'][0].as_py()!r}")
    for key in keys:
        both = set(train[key].to_pylist()) & set(test[key].to_pylist())
        if both:
            raise DatasetError(
                f"{where}: leakage: {len(both)} {key} value(s) on both sides, e.g. {sorted(both)[0]!r}"
            )
    if scheme == "protocol":
        wrong = test.filter(pc.field("position") != POSITION_CENTRE).num_rows
        wrong += train.filter(pc.field("position") == POSITION_CENTRE).num_rows
        if wrong:
            raise DatasetError(f"{where}: {wrong} takes on the wrong side of the protocol split")


def _side_counts(split: pa.Table, takes: pa.Table) -> dict[str, dict[str, int]]:
    crops = dict(zip(takes["take_uid"].to_pylist(), takes["crop_rows"].to_pylist()))
    valid = dict(zip(takes["take_uid"].to_pylist(), takes["valid_rows"].to_pylist()))
    out = {}
    for side in SIDES:
        uids = split.filter(pc.field("side") == side)["take_uid"].to_pylist()
        out[side] = {
            "takes": len(uids),
            "crops": sum(int(crops.get(u, 0)) for u in uids),
            "valid": sum(int(valid.get(u, 0)) for u in uids),
        }
    return out


def _assign(takes: pa.Table, scheme: str, seed: int, test_subjects: int | None, test_field: str | None):
    rng = np.random.default_rng(seed)
    params: dict[str, Any] = {}
    if scheme == "protocol":
        side = np.where(np.asarray(takes["position"].to_pylist()) == POSITION_CENTRE, "test", "train")
    elif scheme == "subject":
        subjects = sorted(set(takes["subject"].to_pylist()))
        k = test_subjects if test_subjects is not None else max(1, round(len(subjects) / 5))
        if len(subjects) < 2 or not 1 <= k < len(subjects):
            raise DatasetError(
                f"a subject split needs 1 <= test subjects < subjects; asked {k} of {len(subjects)} subjects"
            )
        chosen = sorted(str(s) for s in rng.choice(subjects, size=k, replace=False))
        params.update(test_subjects=k, test_subject_ids=chosen)
        side = np.where(np.isin(np.asarray(takes["subject"].to_pylist()), chosen), "test", "train")
    elif scheme == "field":
        fields = sorted(set(takes["field"].to_pylist()))
        if len(fields) < 2:
            raise DatasetError(f"leave-one-field-out needs at least two fields; the dataset has {fields}")
        if test_field is None:
            test_field = str(rng.choice(fields))
        elif test_field not in fields:
            raise DatasetError(f"--test-field {test_field!r} is not a field of the dataset {fields}")
        params.update(test_field=test_field)
        side = np.where(np.asarray(takes["field"].to_pylist()) == test_field, "test", "train")
    else:
        raise DatasetError(f"unknown split scheme {scheme!r}; schemes are {SCHEMES}")
    return side, params


def make_split(
    dataset: CiskitDataset | str | Path,
    scheme: str,
    *,
    seed: int = 0,
    name: str | None = None,
    exclude_indistinguishable: bool = False,
    test_subjects: int | None = None,
    test_field: str | None = None,
) -> SplitReport:
    """Make, check and store a split of the dataset's included takes; returns its counts."""
    ds = dataset if isinstance(dataset, CiskitDataset) else open_dataset(dataset)
    if scheme not in SCHEMES:
        raise DatasetError(f"unknown split scheme {scheme!r}; schemes are {SCHEMES}")
    if test_subjects is not None and scheme != "subject":
        raise DatasetError("--test-subjects belongs to the subject scheme")
    if test_field is not None and scheme != "field":
        raise DatasetError("--test-field belongs to the field scheme")
    name = check_name(
        name or default_name(scheme, seed, exclude_indistinguishable, test_subjects, test_field), "split name"
    )
    root = ds.root
    with writer_lock(root):
        ds = open_dataset(root)  # what is committed now, under the lock
        takes = ds.takes(filter=pc.field("dataset_status") == "included")
        excluded = 0
        if exclude_indistinguishable:
            pfields = (ds.info.get("protocol") or {}).get("fields", {})
            rows = np.asarray(takes["region_row"].to_pylist(), dtype=int)
            flds = takes["field"].to_pylist()
            drop = np.array(
                [r in pfields.get(f, {}).get("indistinguishable_rows", []) for r, f in zip(rows, flds)],
                dtype=bool,
            )
            excluded = int(drop.sum())
            takes = takes.filter(pa.array(~drop))
        if takes.num_rows == 0:
            raise DatasetError(f"{root}: no included takes to split")
        side, params = _assign(takes, scheme, seed, test_subjects, test_field)
        table = takes.select([n for n in SPLIT_SCHEMA.names if n != "side"]).append_column(
            "side", pa.array(side)
        )
        table = table.cast(SPLIT_SCHEMA)
        rel = split_path(name)
        check_leakage(table, scheme, rel)
        counts = _side_counts(table, takes)
        for s in SIDES:
            if counts[s]["takes"] == 0:
                raise DatasetError(f"split {name}: the {s} side would be empty")
        with atomic_path(root / rel) as tmp:
            pq.write_table(table, tmp, compression="zstd")
        params.update(
            scheme=scheme,
            seed=seed,
            exclude_indistinguishable=exclude_indistinguishable,
            excluded_takes=excluded,
            created_utc=utc_now(),
            counts=counts,
        )
        manifest = ds.manifest
        manifest["splits"][name] = {
            "path": rel,
            "rows": table.num_rows,
            "row_groups": pq.ParquetFile(root / rel).metadata.num_row_groups,
            "bytes": (root / rel).stat().st_size,
            "sha256": sha256_file(root / rel),
        }
        info = ds.info
        info.setdefault("splits", {})[name] = params
        commit(root, manifest, info)
    return SplitReport(name, root / rel, params, counts)


def list_splits(root: str | Path) -> list[str]:
    """Names of the dataset's stored splits."""
    return sorted(open_dataset(root).manifest["splits"])


def read_split(root: str | Path | CiskitDataset, name: str) -> pa.Table:
    """A stored split: take_uid, session_id, take_id, video_id, subject, field, kind, region, position,
    pose and side ('train' | 'test'), one row per take; checked for leakage on reading."""
    ds = root if isinstance(root, CiskitDataset) else open_dataset(root)
    rec = ds.manifest["splits"].get(name)
    if rec is None:
        raise DatasetError(f"{ds.root}: no split {name!r}; splits are {sorted(ds.manifest['splits'])}")
    path = ds.root / rec["path"]
    try:
        table = pq.read_table(path, schema=SPLIT_SCHEMA)
    except (OSError, pa.ArrowException) as exc:
        raise DatasetError(f"{path}: unreadable split: {exc}") from exc
    scheme = ds.info.get("splits", {}).get(name, {}).get("scheme", "protocol")
    check_leakage(table, scheme, str(path))
    return table
