"""Fixtures for the training tests: synthetic crop tables with known geometry and one short trained run."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("torch")

from training.synthetic import make_crop_table  # noqa: E402


@pytest.fixture(scope="session")
def crops():
    """(crops table with JPEG images, split table): 3 subjects, 3x3 grid, 4 frames x 2 eyes per take."""
    return make_crop_table(subjects=3, frames=4, px=48, seed=0)


@pytest.fixture(scope="session")
def source(crops):
    from training import TableSource

    return TableSource(*crops, name="synthetic")


@pytest.fixture
def tiny_config():
    """A config that trains in seconds on two cores."""
    from training import load_config

    return load_config("small").replace(
        epochs=2,
        input_px=32,
        width_multiplier=0.125,
        hidden=64,
        batch_size=32,
        frame_stride=2,
        seed=3,
        threads=1,
    )


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory, source) -> Path:
    """A run trained long enough to beat the mean predictor on the synthetic study."""
    from training import load_config, train_model

    out = tmp_path_factory.mktemp("run")
    config = load_config("small").replace(epochs=6, input_px=48, frame_stride=1, seed=0, threads=1)
    train_model(config, out, source=source)
    return out
