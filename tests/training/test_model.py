from __future__ import annotations

import pytest
import torch
from torchvision.models import vgg

from training import CornealNet, TrainingError, build_model, load_config
from training.model import load_trunk_weights, vgg16_layers


def test_small_model_maps_crop_and_highlight_to_five_targets():
    model = build_model(load_config("small"))
    out = model(torch.zeros(3, 3, 64, 64), torch.zeros(3, 2))
    assert out.shape == (3, 5)
    # the highlight size reaches the output
    assert not torch.equal(
        model.eval()(torch.zeros(1, 3, 64, 64), torch.ones(1, 2)),
        model(torch.zeros(1, 3, 64, 64), torch.zeros(1, 2)),
    )


@pytest.mark.parametrize("batch_norm", [True, False])
def test_full_width_trunk_is_torchvisions_vgg16(batch_norm):
    ours = CornealNet(width_multiplier=1.0, batch_norm=batch_norm, pool_px=7, hidden=8).features.state_dict()
    ref = (vgg.vgg16_bn if batch_norm else vgg.vgg16)(weights=None).features.state_dict()
    assert list(ours) == list(ref)
    assert [t.shape for t in ours.values()] == [t.shape for t in ref.values()]
    assert sum(t.numel() for t in ours.values()) == sum(t.numel() for t in ref.values())


def test_width_multiplier_scales_every_layer():
    assert vgg16_layers(0.25)[:3] == [16, 16, "M"]
    assert len(vgg16_layers(0.25)) == len(vgg.cfgs["D"])


def test_local_trunk_weights_load_and_mismatches_are_refused(tmp_path):
    src = CornealNet(width_multiplier=0.125, pool_px=1, hidden=8)
    path = tmp_path / "trunk.pth"
    torch.save({f"features.{k}": v for k, v in src.features.state_dict().items()}, path)
    config = load_config("small").replace(width_multiplier=0.125, hidden=8, weights_path=str(path))
    loaded = build_model(config)
    for k, v in src.features.state_dict().items():
        assert torch.equal(loaded.features.state_dict()[k], v)
    with pytest.raises(TrainingError, match="do not fit this model"):
        load_trunk_weights(CornealNet(width_multiplier=0.25, pool_px=1, hidden=8), path)
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(TrainingError, match="junk.pth: not a torch state dict"):
        load_trunk_weights(loaded, tmp_path / "junk.pth")
    with pytest.raises(TrainingError, match="weights file not found"):
        load_trunk_weights(loaded, tmp_path / "absent.pth")
