"""Image encoder E: a timm backbone, FPN-style fusion to one stride-16 map, calibration FiLM.

Any timm model that supports ``features_only=True`` works (ResNet-18/34/50/101, ConvNeXt-T/S/B).
Stages of stride 8, 16 and 32 are projected to the hidden width by 1x1 laterals, resized to the
stride-16 grid (area-pooling from stride 8, bilinear from stride 32) and summed, then mixed by a
3x3 convolution. With ``feature_stride: 8`` the same stages are fused on the stride-8 grid
(bilinear from 16 and 32) instead, for four times the lifted frustum points at small inputs.
Images of any H, W divisible by 16 are accepted: the stride-32 stage of an
odd ``H/16`` is simply resized to ``H/16``.

Camera calibration: a small MLP reads each camera's intrinsics normalised by the image size
(fx/W, fy/H, cx/W, cy/H) and its ``ego_SE3_cam`` (top 3x4 rows, flattened) and produces a FiLM
scale and shift applied to that camera's features.
"""

from __future__ import annotations

from typing import Final

import timm
import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.geometry.strides import DEFAULT_FEATURE_STRIDE
from queryocc_pl.model.config import EncoderConfig
from queryocc_pl.model.pretrained import (
    EncoderWeightsError,
    pretrained_weights_skipped,
    timm_name_and_weights,
)

#: The paper's feature stride (``EncoderConfig.feature_stride`` may choose 8 instead).
_FUSED_STRIDES: Final = (8, 16, 32)


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with the largest group count <= 32 dividing ``channels`` (per-sample statistics:
    padded cameras and batch composition never leak into other samples)."""
    groups = next(g for g in range(min(32, channels), 0, -1) if channels % g == 0)
    return nn.GroupNorm(groups, channels)


def _undo_zero_init_last(model: nn.Module) -> None:
    """Reset norm scales that timm initialised to exactly zero back to one.

    timm zero-initialises the last norm of every residual block of a from-scratch ResNet/RegNet
    (``zero_init_last``); the block's other weights then get no gradient on the first step.
    """
    for module in model.modules():
        if isinstance(module, nn.modules.batchnorm._NormBase | nn.GroupNorm | nn.LayerNorm):
            weight = getattr(module, "weight", None)
            if weight is None or weight.is_meta:
                continue
            if not bool(weight.detach().any()):
                nn.init.ones_(weight)


def create_backbone(config: EncoderConfig) -> tuple[nn.Module, tuple[int, ...]]:
    """``timm.create_model(..., features_only=True)`` and the indices of its fused stages.

    Without ``out_indices`` the model returns every stage (the early ones are computed anyway)
    and the stride-8/16/32 ones are selected, so building needs no probe model.

    Returns:
        The timm feature extractor and the positions (in its output list) of the stages to fuse.
    """
    name, pretrained, overlay = timm_name_and_weights(config)
    if pretrained_weights_skipped():
        pretrained, overlay = False, None  # a checkpoint's state dict replaces every weight
    kwargs: dict = {"features_only": True, "pretrained": pretrained}
    if config.out_indices is not None:
        kwargs["out_indices"] = tuple(config.out_indices)
    if overlay is not None:
        kwargs["pretrained_cfg_overlay"] = overlay
    try:
        model = timm.create_model(name, **kwargs)
    except Exception as err:
        if not pretrained:
            raise
        # the hub's LocalEntryNotFoundError is a FileNotFoundError too: always say what to do
        raise EncoderWeightsError(
            f"encoder: could not load pretrained weights for {name!r} through timm "
            f"({type(err).__name__}: {err}); they need the Hugging Face hub cache or network "
            "access, or set encoder.pretrained_file (see `queryocc_pl.model.pretrained`)"
        ) from err
    if not pretrained and not config.zero_init_last:
        _undo_zero_init_last(model)
    reductions = model.feature_info.reduction()
    if config.out_indices is not None:
        selected = tuple(range(len(reductions)))
    else:
        selected = tuple(i for i, r in enumerate(reductions) if r in _FUSED_STRIDES)
    if not selected:
        raise ValueError(f"encoder.backbone {name!r}: no stage of stride 8, 16 or 32")
    return model, selected


class CalibrationFiLM(nn.Module):
    """MLP from (normalised intrinsics, extrinsics) to a per-camera FiLM scale and shift."""

    N_INPUTS = 4 + 12

    def __init__(self, channels: int, hidden_dim: int) -> None:
        super().__init__()
        self.mlp = nn.Sequential(
            nn.Linear(self.N_INPUTS, hidden_dim),
            nn.SiLU(),
            nn.Linear(hidden_dim, 2 * channels),
        )

    @staticmethod
    def calibration_vector(
        intrinsics: Float[Tensor, "b n_cams 3 3"],
        ego_SE3_cam: Float[Tensor, "b n_cams 4 4"],
        image_hw_px: tuple[int, int],
    ) -> Float[Tensor, "b n_cams 16"]:
        """fx/W, fy/H, cx/W, cy/H and the 3x4 top of ``ego_SE3_cam`` (metres) per camera."""
        height_px, width_px = image_hw_px
        k = torch.stack(
            [
                intrinsics[..., 0, 0] / width_px,
                intrinsics[..., 1, 1] / height_px,
                intrinsics[..., 0, 2] / width_px,
                intrinsics[..., 1, 2] / height_px,
            ],
            dim=-1,
        )
        return torch.cat([k, ego_SE3_cam[..., :3, :].flatten(-2)], dim=-1)

    def forward(
        self, features: Float[Tensor, "b n_cams c h w"], calibration: Float[Tensor, "b n_cams 16"]
    ) -> Float[Tensor, "b n_cams c h w"]:
        scale, shift = self.mlp(calibration).chunk(2, dim=-1)
        return features * (1.0 + scale[..., None, None]) + shift[..., None, None]


class ImageEncoder(nn.Module):
    """E: per-view features (stride 16 or 8) of width ``channels``, conditioned on calibration."""

    def __init__(self, config: EncoderConfig, channels: int) -> None:
        super().__init__()
        self.config = config
        self.backbone, self.selected = create_backbone(config)
        in_channels = [self.backbone.feature_info.channels()[i] for i in self.selected]
        self.strides = tuple(self.backbone.feature_info.reduction()[i] for i in self.selected)
        self.laterals = nn.ModuleList(nn.Conv2d(c, channels, 1) for c in in_channels)
        self.fuse = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            group_norm(channels),
            nn.SiLU(),
        )
        self.calibration = CalibrationFiLM(channels, config.calib_hidden_dim)
        self.feature_stride = config.feature_stride

    def _backbone_features(
        self, images: Float[Tensor, "imgs 3 H W"]
    ) -> Float[Tensor, "imgs c h w"]:
        height, width = images.shape[-2:]
        size = (height // self.feature_stride, width // self.feature_stride)
        fused = None
        levels = self.backbone(images)
        for lateral, stride, index in zip(self.laterals, self.strides, self.selected, strict=True):
            level = levels[index]
            x = lateral(level)
            if x.shape[-2:] != size:
                if stride < self.feature_stride:
                    x = F.adaptive_avg_pool2d(x, size)
                else:
                    x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
            fused = x if fused is None else fused + x
        assert fused is not None
        return self.fuse(fused)

    def forward(self, rig: CameraRig) -> Float[Tensor, "b n_cams c h w"]:
        """Encode every camera of ``rig``; padded cameras (``camera_mask`` False) get zero
        features.

        Raises:
            ValueError: if H or W is not divisible by 16.
        """
        images, camera_mask = rig.images, rig.camera_mask
        b, n, _, height, width = images.shape
        if height % DEFAULT_FEATURE_STRIDE or width % DEFAULT_FEATURE_STRIDE:
            raise ValueError(
                f"images: H and W must be divisible by {DEFAULT_FEATURE_STRIDE}, got {height}x{width}"
            )
        flat_images = images.flatten(0, 1)
        flat_mask = camera_mask.flatten()
        if self.config.skip_padded_cameras:
            # One host sync: padded cameras never enter the backbone (BatchNorm statistics).
            real = self._backbone_features(flat_images[flat_mask])
            features = real.new_zeros((b * n, *real.shape[1:]))
            features[flat_mask] = real
        else:
            features = self._backbone_features(flat_images)
        features = features.view(b, n, *features.shape[1:])
        calibration = CalibrationFiLM.calibration_vector(
            rig.intrinsics, rig.ego_SE3_cam, (height, width)
        )
        features = self.calibration(features, calibration)
        return features * camera_mask[..., None, None, None].to(features.dtype)
