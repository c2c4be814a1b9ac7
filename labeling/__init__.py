"""labeling: validity with reasons and labels for every eye crop that ingest wrote; validity reports.

Public face:

* :func:`label_work_dir` -> :class:`LabelRunSummary`: write ``WORK_DIR/labels/<session>/<take>.parquet``
  (LABEL_SCHEMA) for every ingested ok take, incrementally; :func:`label_take` is the per-take function.
* :func:`read_labels`, :func:`label_shards`: read them back (join crops on take_id, frame_index, eye).
* :func:`score_crops` -> :class:`Validity`: scores and reasons for crop measurements (a table or one crop),
  with :class:`Thresholds` from :func:`thresholds_from_protocol`; :func:`with_take_measures` first adds
  the measures relative to the take (a whole take's crop rows).
* :func:`calibrate` -> :class:`Calibration`: fit thresholds to a hand-labelled CSV.
* :func:`write_report`: the self-contained HTML validity report.
* :func:`mirror_evidence` -> :class:`MirrorEvidence`: whether a session's pose takes say its selfies are
  mirror images ingest was not told of (``ciskit label`` warns, the report shows it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class LabelingError(Exception):
    """Labelling cannot go on: bad thresholds, unreadable inputs or a take that does not fit its protocol."""


from labeling.calibrate import Calibration, calibrate, read_hand_labels  # noqa: E402
from labeling.checks import MirrorEvidence, mirror_evidence  # noqa: E402
from labeling.run import LabelRunSummary, label_take, label_work_dir  # noqa: E402
from labeling.schema import LABEL_SCHEMA, LABEL_SCHEMA_VERSION, REASONS  # noqa: E402
from labeling.store import label_shards, labels_path, read_labels  # noqa: E402
from labeling.validity import (  # noqa: E402
    REASON_THRESHOLDS,
    Thresholds,
    Validity,
    parse_overrides,
    score_crops,
    thresholds_from_protocol,
    with_take_measures,
)


def write_report(work_dir: Path | str, out_dir: Path | str, **kwargs: Any) -> Path:
    """Write ``OUT_DIR/report.html`` for a labelled work dir; see :func:`labeling.report.write_report`."""
    from labeling.report import write_report as _write

    return _write(work_dir, out_dir, **kwargs)


__all__ = [
    "LABEL_SCHEMA",
    "LABEL_SCHEMA_VERSION",
    "REASONS",
    "REASON_THRESHOLDS",
    "Calibration",
    "LabelRunSummary",
    "LabelingError",
    "MirrorEvidence",
    "Thresholds",
    "Validity",
    "calibrate",
    "label_shards",
    "label_take",
    "label_work_dir",
    "labels_path",
    "mirror_evidence",
    "parse_overrides",
    "read_hand_labels",
    "read_labels",
    "score_crops",
    "with_take_measures",
    "thresholds_from_protocol",
    "write_report",
]
