"""dataset: the versioned Parquet layout of eye crops with labels and validity, and everything that serves it.

Public face:

* :func:`build_dataset` -> :class:`BuildReport`: build or update ``DATASET/`` from a labelled work dir.
* :func:`open_dataset` -> :class:`CiskitDataset`: ``.info``, ``.root``, ``.table()``, ``.scan()``, ``.takes()``.
* :func:`query` -> :class:`QueryResult`: a (region, pose, subject, validity) slice with the bytes it read;
  :func:`export_jpegs` writes a slice as JPEG files.
* :func:`make_split`, :func:`read_split`, :func:`list_splits`: stored, seeded, leakage-checked splits.
* :func:`verify` -> :class:`VerifyReport`; :func:`erase_subject` -> :class:`ErasureReport`.
* :class:`CropStream`: a torch ``IterableDataset`` over the crops (imports torch on first use).

The layout, its path templates and the reasons for them are in :mod:`dataset.layout` and docs/dataset.md.
"""

from __future__ import annotations

from typing import Any

from dataset.build import build_dataset
from dataset.erase import ErasureReport, erase_subject
from dataset.errors import DatasetError
from dataset.layout import CROPS_SCHEMA, ERRORS_SCHEMA, LAYOUT_VERSION, SPLIT_SCHEMA, TAKES_SCHEMA
from dataset.query import QueryResult, crop_filter, export_jpegs, query
from dataset.reader import CiskitDataset, open_dataset
from dataset.splits import SCHEMES, SplitReport, list_splits, make_split, read_split
from dataset.verify import Problem, VerifyReport, verify
from dataset.writer import BuildReport

__all__ = [
    "CROPS_SCHEMA",
    "ERRORS_SCHEMA",
    "LAYOUT_VERSION",
    "SCHEMES",
    "SPLIT_SCHEMA",
    "TAKES_SCHEMA",
    "BuildReport",
    "CiskitDataset",
    "CropStream",
    "DatasetError",
    "ErasureReport",
    "Problem",
    "QueryResult",
    "SplitReport",
    "VerifyReport",
    "build_dataset",
    "crop_filter",
    "erase_subject",
    "export_jpegs",
    "list_splits",
    "make_split",
    "open_dataset",
    "query",
    "read_split",
    "verify",
]


def __getattr__(name: str) -> Any:
    # torch is optional: CropStream's module imports it, so it loads only when asked for
    if name == "CropStream":
        from dataset.torch_data import CropStream

        return CropStream
    raise AttributeError(f"module 'dataset' has no attribute {name!r}")
