"""Reading a dataset: ``open_dataset`` and :class:`CiskitDataset`, over the files the manifest names.

Only files named by ``meta/manifest.json`` are read, so a build in progress or one that crashed is never
seen half-done. Subject and field choose files from the manifest without opening any; other predicates
go to pyarrow, which skips row groups by their min/max statistics.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.dataset as pds
import pyarrow.fs as pafs

from dataset.errors import DatasetError
from dataset.layout import SCHEMAS, TABLES, read_info, read_manifest, schema_to_json


def _as_set(value: str | Iterable[str] | None) -> set[str] | None:
    if value is None:
        return None
    return {value} if isinstance(value, str) else set(value)


class CiskitDataset:
    """An opened dataset: its ``info`` (meta/info.json), ``root``, and readers for its tables."""

    def __init__(self, root: Path, info: dict[str, Any], manifest: dict[str, Any]):
        self.root = root
        self.info = info
        self.manifest = manifest

    def __repr__(self) -> str:
        c = self.info.get("counts", {})
        return (
            f"CiskitDataset({str(self.root)!r}, {c.get('subjects', 0)} subjects, {c.get('takes', 0)} takes, "
            f"{c.get('crops', 0)} crops, {c.get('valid', 0)} valid)"
        )

    @property
    def subjects(self) -> list[str]:
        return sorted({r["subject"] for r in self.manifest["sessions"].values() if r.get("subject")})

    @property
    def fields(self) -> list[str]:
        return sorted({r["field"] for r in self.manifest["sessions"].values() if r.get("field")})

    def file_records(
        self,
        table: str = "crops",
        *,
        subjects: str | Iterable[str] | None = None,
        fields: str | Iterable[str] | None = None,
    ) -> list[dict[str, Any]]:
        """Manifest records (path, rows, row_groups, bytes, sha256) of ``table``'s files, optionally of
        some subjects and fields only."""
        if table not in TABLES:
            raise DatasetError(f"unknown table {table!r}; tables are {TABLES}")
        subs, flds = _as_set(subjects), _as_set(fields)
        out = []
        for rec in self.manifest["sessions"].values():
            if table not in rec["files"]:
                continue
            if subs is not None and rec.get("subject") not in subs:
                continue
            if flds is not None and rec.get("field") not in flds:
                continue
            out.append(rec["files"][table])
        return sorted(out, key=lambda f: f["path"])

    def files(
        self,
        table: str = "crops",
        *,
        subjects: str | Iterable[str] | None = None,
        fields: str | Iterable[str] | None = None,
    ) -> list[Path]:
        """Absolute paths of ``table``'s live files."""
        return [self.root / f["path"] for f in self.file_records(table, subjects=subjects, fields=fields)]

    def scan(
        self,
        table: str = "crops",
        *,
        subjects: str | Iterable[str] | None = None,
        fields: str | Iterable[str] | None = None,
        filesystem: pafs.FileSystem | None = None,
    ) -> pds.Dataset:
        """A pyarrow dataset over the live files of ``table`` (crops, takes or errors)."""
        paths = [str(p.resolve()) for p in self.files(table, subjects=subjects, fields=fields)]
        fmt = pds.ParquetFileFormat(
            default_fragment_scan_options=pds.ParquetFragmentScanOptions(pre_buffer=True)
        )
        return pds.dataset(paths, schema=SCHEMAS[table], format=fmt, filesystem=filesystem)

    def table(
        self,
        columns: list[str] | None = None,
        filter: pds.Expression | None = None,  # noqa: A002 - pyarrow's own name for it
        *,
        table: str = "crops",
        subjects: str | Iterable[str] | None = None,
        fields: str | Iterable[str] | None = None,
    ) -> pa.Table:
        """Read ``table`` (default the crops), only ``columns`` and rows matching ``filter``."""
        if columns is not None:
            unknown = [c for c in columns if c not in SCHEMAS[table].names]
            if unknown:
                raise DatasetError(f"unknown {table} column(s) {unknown}; columns are {SCHEMAS[table].names}")
        return self.scan(table, subjects=subjects, fields=fields).to_table(columns=columns, filter=filter)

    def takes(self, columns: list[str] | None = None, filter: pds.Expression | None = None) -> pa.Table:  # noqa: A002
        """The take index: one row per take with its status and crop counts."""
        return self.table(columns, filter, table="takes")

    def errors(self) -> pa.Table:
        """Every error row: ingest's, and the dataset's own (takes left out and why)."""
        return self.table(table="errors")


def open_dataset(root: str | Path) -> CiskitDataset:
    """Open the dataset at ``root``; DatasetError when it is not one, or was written by another layout."""
    root = Path(root)
    info = read_info(root)
    manifest = read_manifest(root)
    current = {name: schema_to_json(s) for name, s in SCHEMAS.items()}
    if info.get("schemas") != current:
        raise DatasetError(
            f"{root}: written with other column schemas than this ciskit reads; rebuild it with "
            "`ciskit dataset build --rebuild`"
        )
    return CiskitDataset(root, info, manifest)
