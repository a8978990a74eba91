"""Image / LiDAR backbones from timm, built offline (no download at import or construction by default)."""

from __future__ import annotations

import os

import timm
import torch
from torch import nn

TINY_RESNET = "tiny_resnet"


def make_backbone(name: str, in_chans: int, pretrained: bool = False, weights_dir: str = "") -> nn.Module:
    """A timm feature extractor whose ``forward_features`` returns the stride-32 map (B, C, H/32, W/32).

    ``tiny_resnet`` is a timm ResNet with one basic block per stage and 16-128 channels (about 0.7 M
    parameters).  With ``pretrained``, weights come from ``weights_dir/<name>.safetensors`` or ``.pth``
    when a folder is given, otherwise from timm's cache or hub (which fails offline, with timm's error).
    """
    if name == TINY_RESNET:
        from timm.models.resnet import BasicBlock, ResNet

        if pretrained:
            raise ValueError("tiny_resnet has no pretrained weights; set backbone_pretrained=False")
        return ResNet(
            BasicBlock,
            [1, 1, 1, 1],
            num_classes=0,
            in_chans=in_chans,
            channels=(16, 32, 64, 128),
            stem_width=16,
            global_pool="",
        )
    if name not in timm.list_models():
        raise ValueError(f"unknown timm backbone {name!r} (image_backbone / lidar_backbone)")
    use_hub = pretrained and not weights_dir
    model = timm.create_model(name, pretrained=use_hub, num_classes=0, global_pool="", in_chans=in_chans)
    if pretrained and weights_dir:
        load_local_weights(model, name, weights_dir, in_chans)
    return model


def load_local_weights(model: nn.Module, name: str, weights_dir: str, in_chans: int) -> None:
    """Load ``<weights_dir>/<name>.safetensors`` (or ``.pth``) into a timm model; the classifier is dropped and a
    3-channel stem is summed over its input channels for a ``in_chans``-channel input."""
    for ext in (".safetensors", ".pth", ".bin"):
        path = os.path.join(weights_dir, name + ext)
        if os.path.isfile(path):
            break
    else:
        raise FileNotFoundError(
            f"no weights for backbone {name!r} in backbone_weights_dir={weights_dir!r} "
            f"(expected {name}.safetensors or {name}.pth)"
        )
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file

        state = load_file(path)
    else:
        state = torch.load(path, map_location="cpu", weights_only=True)
    state = {k: v for k, v in state.items() if not k.startswith(("fc.", "head.", "classifier."))}
    own = model.state_dict()
    for key, value in list(state.items()):
        if key in own and value.ndim == 4 and value.shape[1] != own[key].shape[1] and own[key].shape[1] == in_chans:
            state[key] = value.sum(dim=1, keepdim=True).repeat(1, in_chans, 1, 1) / in_chans
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing:
        raise ValueError(f"weights {path} miss {len(missing)} keys of {name}, e.g. {missing[:3]}")


def feature_channels(model: nn.Module) -> int:
    return int(model.num_features)
