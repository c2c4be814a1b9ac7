"""The dataset stage's named error (re-exported as ``dataset.DatasetError``)."""

from __future__ import annotations


class DatasetError(Exception):
    """The dataset cannot be built, read or changed as asked; the message names the file and the problem."""
