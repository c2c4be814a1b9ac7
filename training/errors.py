"""The one error the training stage raises; importing it costs nothing (no torch)."""

from __future__ import annotations


class TrainingError(Exception):
    """A training or evaluation input is unusable; the message names the file or setting and the problem."""
