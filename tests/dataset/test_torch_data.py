"""CropStream: every wanted crop exactly once across DataLoader workers and ranks, shuffled by seed."""

from __future__ import annotations

import numpy as np
import pyarrow.compute as pc
import pytest
import simplejpeg

torch = pytest.importorskip("torch")

from dataset import (  # noqa: E402
    CropStream,
    DatasetError,
    make_split,
    open_dataset,
    torch_data,  # noqa: E402
)


def _ids(samples):
    return [(s["take_uid"], int(s["frame_index"]), s["eye"]) for s in samples]


def _want(root, side=None, valid_only=True):
    ds = open_dataset(root)
    t = ds.table(columns=["take_uid", "frame_index", "eye", "valid", "position"])
    if valid_only:
        t = t.filter(pc.field("valid"))
    if side == "test":
        t = t.filter(pc.field("position") == "centre")
    elif side == "train":
        t = t.filter(pc.field("position") != "centre")
    return sorted(zip(t["take_uid"].to_pylist(), t["frame_index"].to_pylist(), t["eye"].to_pylist()))


@pytest.fixture
def split_ds(small):
    _, root = small
    make_split(root, "protocol")
    return root


def test_samples_carry_decoded_images_and_labels(split_ds):
    stream = CropStream(split_ds, split="protocol", side="test")
    samples = list(stream)
    assert sorted(_ids(samples)) == _want(split_ds, "test")
    s = samples[0]
    assert s["image"].dtype == np.uint8 and s["image"].shape == (32, 32, 3)
    row = open_dataset(split_ds).table(
        columns=["image", "position_z_m"],
        filter=(pc.field("take_uid") == s["take_uid"])
        & (pc.field("frame_index") == int(s["frame_index"]))
        & (pc.field("eye") == s["eye"]),
    )
    assert np.array_equal(
        s["image"], simplejpeg.decode_jpeg(row["image"][0].as_py()["bytes"], colorspace="RGB")
    )
    assert s["position_z_m"] == pytest.approx(row["position_z_m"][0].as_py())
    assert s["spot_bbox"].shape == (4,) and isinstance(s["take_id"], str)


def test_two_workers_read_each_crop_once(split_ds):
    stream = CropStream(split_ds, split="protocol", side="train", valid_only=False)
    loader = torch.utils.data.DataLoader(stream, batch_size=16, num_workers=2)
    seen = []
    for batch in loader:
        assert batch["image"].dtype == torch.uint8 and batch["image"].shape[1:] == (32, 32, 3)
        seen += list(zip(batch["take_uid"], batch["frame_index"].tolist(), batch["eye"]))
    assert sorted(seen) == _want(split_ds, "train", valid_only=False)


def test_ranks_split_the_work_without_overlap(split_ds, monkeypatch):
    parts = []
    for rank in (0, 1):
        monkeypatch.setattr(torch_data, "_rank_world", lambda rank=rank: (rank, 2))
        parts.append(_ids(CropStream(split_ds)))
    assert parts[0] and parts[1] and not set(parts[0]) & set(parts[1])
    assert sorted(parts[0] + parts[1]) == _want(split_ds)


def test_shuffle_follows_seed_and_epoch(split_ds):
    a = _ids(CropStream(split_ds, shuffle=True, seed=1))
    b = _ids(CropStream(split_ds, shuffle=True, seed=1))
    c = CropStream(split_ds, shuffle=True, seed=1)
    c.set_epoch(1)
    plain = _ids(CropStream(split_ds))
    assert a == b and a != plain and sorted(a) == sorted(plain)
    assert _ids(c) != a


def test_batch_mode_and_bad_arguments(split_ds):
    stream = CropStream(split_ds, batch_rows=50, columns=["position_x_m", "take_uid", "frame_index", "eye"])
    batches = list(stream)
    assert all(b["image"].shape[0] == 50 for b in batches[:-1]) and 0 < batches[-1]["image"].shape[0] <= 50
    assert batches[0]["position_x_m"].dtype == np.float32
    n = sum(b["image"].shape[0] for b in batches)
    assert n == len(_want(split_ds)) <= stream.max_rows
    with pytest.raises(DatasetError, match="both split and side"):
        CropStream(split_ds, split="protocol")
    with pytest.raises(DatasetError, match="no split"):
        CropStream(split_ds, split="nope", side="train")
    with pytest.raises(DatasetError, match="unknown label column"):
        CropStream(split_ds, columns=["image"])
