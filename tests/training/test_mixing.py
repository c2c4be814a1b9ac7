"""The loader's shuffle buffer and the region-balanced loss weights."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from training import make_loader
from training.data import CELL_COLUMNS, Normalisation, RegionWeights


class _InTableOrder:
    """The synthetic source, but its rows come in table order (regions one after another), as a ciskit
    dataset's row groups hand them out: takes stored together."""

    def __init__(self, inner):
        self.inner, self.name, self.pose_region = inner, inner.name, None

    def labels(self, side, *columns):
        return self.inner.labels(side, *columns)

    def stream(self, side, *, shuffle, seed, epoch=0):
        return self.inner.stream(side, shuffle=False, seed=seed, epoch=epoch)


def _batches(source, config, epoch=0):
    norm = Normalisation.from_labels(source.labels("train"))
    loader = make_loader(source, "train", config, norm, shuffle=True, epoch=epoch, frame_stride=1)
    return [list(zip(b["region_row"].tolist(), b["region_col"].tolist(), b["video_id"])) for b in loader]


def test_the_shuffle_buffer_mixes_regions_into_every_batch(source, tiny_config):
    ordered = _InTableOrder(source)
    plain = _batches(ordered, tiny_config.replace(shuffle_buffer=0))
    mixed = _batches(ordered, tiny_config.replace(shuffle_buffer=4096))
    regions_plain = np.mean([len({(r, c) for r, c, _ in b}) for b in plain])
    regions_mixed = np.mean([len({(r, c) for r, c, _ in b}) for b in mixed])
    # in table order a batch of 32 holds about two regions (2.2 measured); mixed, most of the 9 (8.5)
    assert regions_plain <= 3 and regions_mixed >= 6, (regions_plain, regions_mixed)
    # nothing lost or repeated
    assert sorted(x for b in plain for x in b) == sorted(x for b in mixed for x in b)
    # the draw depends on (seed, epoch) only
    assert mixed == _batches(ordered, tiny_config.replace(shuffle_buffer=4096))
    assert mixed != _batches(ordered, tiny_config.replace(shuffle_buffer=4096), epoch=1)
    assert mixed != _batches(ordered, tiny_config.replace(shuffle_buffer=4096, seed=4))


def test_region_weights_give_every_cell_the_same_total_weight(source):
    labels = source.labels("train")
    weights = RegionWeights(labels)
    rows = labels.to_pylist()
    w = np.array([weights.of(r) for r in rows])
    assert w.mean() == pytest.approx(1.0)
    totals: dict[tuple, float] = {}
    for r, wi in zip(rows, w):
        key = tuple(round(r[c], 1) if isinstance(r[c], float) else r[c] for c in CELL_COLUMNS)
        totals[key] = totals.get(key, 0.0) + wi
    assert len(totals) == len(weights.table) > 1
    assert np.allclose(list(totals.values()), next(iter(totals.values())))


def test_region_weights_follow_scarcity_after_the_frame_stride():
    # two cells: one with 8 frames, one with 2; every second frame kept -> 4 and 1 rows
    n = [8, 2]
    table = pa.table(
        {
            "field": ["D2"] * 10,
            "kind": ["position"] * 10,
            "region_row": [1] * 8 + [3] * 2,
            "region_col": [1] * 10,
            "yaw_deg": [0.0] * 10,
            "pitch_deg": [0.0] * 10,
            "frame_index": list(range(n[0])) + list(range(n[1])),
        }
    )
    weights = RegionWeights(table, frame_stride=2)
    near = {
        "field": "D2",
        "kind": "position",
        "region_row": 1,
        "region_col": 1,
        "yaw_deg": 0.0,
        "pitch_deg": 0.0,
    }
    far = near | {"region_row": 3}
    assert weights.of(near) == pytest.approx(5 / (2 * 4)) and weights.of(far) == pytest.approx(5 / (2 * 1))
    assert weights.of(near | {"region_col": 2}) == 1.0  # a cell the training side lacks


def test_balanced_batches_carry_weights_and_the_test_side_none(source, tiny_config):
    norm = Normalisation.from_labels(source.labels("train"))
    weights = RegionWeights(source.labels("train"))
    train = next(iter(make_loader(source, "train", tiny_config, norm, shuffle=True, weights=weights)))
    test = next(iter(make_loader(source, "test", tiny_config, norm, shuffle=False)))
    assert train["weight"].shape == (tiny_config.batch_size,) and float(train["weight"].min()) > 0
    assert "weight" not in test
