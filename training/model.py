"""VGG16 regressing position and pose from an eye crop and the highlight size (the paper's baseline).

The convolutional trunk is torchvision's VGG16 layer table (``cfgs["D"]``), built with ``weights=None``;
``width_multiplier`` scales every layer's channels so tests can train it on two CPU cores. The highlight
size enters the head beside the pooled image features. Outputs are standardised targets (see
``training.data.TARGETS`` and ``Normalisation``).
"""

from __future__ import annotations

import logging
from pathlib import Path

import torch
from torch import nn
from torchvision.models import vgg

from training.config import TrainConfig
from training.errors import TrainingError

log = logging.getLogger(__name__)

N_TARGETS = 5  # position_x_m, position_z_m, height_m, yaw_deg, pitch_deg
N_AUX = 2  # highlight_width_m, highlight_height_m


def vgg16_layers(width_multiplier: float) -> list[int | str]:
    """torchvision's VGG16 layer table with every channel count scaled (at least 4 channels)."""
    return [c if c == "M" else max(4, int(round(int(c) * width_multiplier))) for c in vgg.cfgs["D"]]


class CornealNet(nn.Module):
    """VGG16 trunk + head on [pooled features, highlight size] -> 5 standardised targets."""

    def __init__(
        self,
        *,
        width_multiplier: float = 1.0,
        batch_norm: bool = True,
        pool_px: int = 7,
        hidden: int = 4096,
        dropout: float = 0.5,
    ):
        super().__init__()
        if width_multiplier == 1.0:
            # torchvision's own model, untrained; only its trunk is kept.
            tv = (vgg.vgg16_bn if batch_norm else vgg.vgg16)(weights=None)
            self.features = tv.features
        else:
            self.features = vgg.make_layers(vgg16_layers(width_multiplier), batch_norm=batch_norm)
        channels = [c for c in vgg16_layers(width_multiplier) if c != "M"][-1]
        assert isinstance(channels, int)
        self.avgpool = nn.AdaptiveAvgPool2d((pool_px, pool_px))
        self.head = nn.Sequential(
            nn.Linear(channels * pool_px * pool_px + N_AUX, hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(hidden, hidden),
            nn.ReLU(inplace=True),
            nn.Dropout(dropout),
            nn.Linear(hidden, N_TARGETS),
        )
        self._init_weights()

    def _init_weights(self) -> None:
        # torchvision's VGG initialisation, applied to the whole net so every width starts alike.
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.constant_(m.bias, 0)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.constant_(m.weight, 1)
                nn.init.constant_(m.bias, 0)
            elif isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, 0, 0.01)
                nn.init.constant_(m.bias, 0)

    def forward(self, image: torch.Tensor, aux: torch.Tensor) -> torch.Tensor:
        """image: (N, 3, H, W) float, normalised; aux: (N, 2) standardised highlight size -> (N, 5)."""
        x = self.avgpool(self.features(image))
        x = torch.flatten(x, 1)
        return self.head(torch.cat([x, aux.to(x.dtype)], dim=1))


def build_model(config: TrainConfig) -> CornealNet:
    """The model a config describes, with local trunk weights loaded where ``weights_path`` is set."""
    model = CornealNet(
        width_multiplier=config.width_multiplier,
        batch_norm=config.batch_norm,
        pool_px=config.pool_px,
        hidden=config.hidden,
        dropout=config.dropout,
    )
    if config.weights_path:
        load_trunk_weights(model, Path(config.weights_path))
    return model


def load_trunk_weights(model: CornealNet, path: Path) -> None:
    """Load the conv layers from a local torchvision vgg16 / vgg16_bn state dict (``features.*`` keys)."""
    if not path.is_file():
        raise TrainingError(f"{path}: weights file not found")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a bad file
        raise TrainingError(f"{path}: not a torch state dict: {exc}") from None
    if isinstance(state, dict) and "model" in state and isinstance(state["model"], dict):
        state = state["model"]
    trunk = {k.removeprefix("features."): v for k, v in state.items() if k.startswith("features.")}
    if not trunk:
        raise TrainingError(f"{path}: no 'features.*' tensors (expected a torchvision vgg16 state dict)")
    try:
        model.features.load_state_dict(trunk, strict=True)
    except RuntimeError as exc:
        raise TrainingError(
            f"{path}: its layers do not fit this model (width_multiplier and batch_norm must match the file): "
            f"{str(exc).splitlines()[0]}"
        ) from None
    log.info("loaded %d trunk tensors from %s", len(trunk), path)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
