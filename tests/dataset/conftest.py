"""Factory fixtures: work dirs in ingest's and labelling's exact schemas (real JPEG crops), and datasets."""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from dataset import build_dataset
from dataset.synthetic import SyntheticWorkDir, write_work_dir


@pytest.fixture
def make_work_dir(tmp_path: Path) -> Callable[..., SyntheticWorkDir]:
    """``make_work_dir(name="w", **kwargs)``: a synthetic work dir under tmp_path (see write_work_dir)."""

    def make(name: str = "w", **kwargs: Any) -> SyntheticWorkDir:
        return write_work_dir(tmp_path / name, **kwargs)

    return make


@pytest.fixture(scope="session")
def _small_template(tmp_path_factory: pytest.TempPathFactory) -> tuple[SyntheticWorkDir, Path]:
    base = tmp_path_factory.mktemp("small-template")
    w = write_work_dir(
        base / "w", subjects=("S01", "S02", "S03"), frames=4, failed_takes=1, unlabelled_takes=1
    )
    build_dataset(w.root, base / "ds")
    return w, base / "ds"


@pytest.fixture
def small(_small_template: tuple[SyntheticWorkDir, Path], tmp_path: Path) -> tuple[SyntheticWorkDir, Path]:
    """Three subjects of the demo protocol (44 takes each, 4 frames x 2 eyes), one failed and one
    unlabelled take per session, built into tmp_path/ds (a private copy: tests may change it)."""
    w, ds = _small_template
    shutil.copytree(w.root, tmp_path / "w")
    shutil.copytree(ds, tmp_path / "ds")
    return dataclasses.replace(w, root=tmp_path / "w"), tmp_path / "ds"
