"""Image encoder: timm backbones, weight loading, stride-16 fusion, calibration conditioning."""

from __future__ import annotations

from dataclasses import replace

import pytest
import timm
import torch

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.config import EncoderConfig
from queryocc_pl.model.encoder import (
    CalibrationFiLM,
    ImageEncoder,
    create_backbone,
)
from queryocc_pl.model.pretrained import timm_name_and_weights


def _make_calibration(n: int = 2) -> tuple[torch.Tensor, torch.Tensor]:
    intrinsics = torch.tensor([[40.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
    return intrinsics.expand(1, n, 3, 3).clone(), torch.eye(4).expand(1, n, 4, 4).clone()


def test_missing_pretrained_file_is_a_clear_error(tmp_path) -> None:
    missing = tmp_path / "nope.safetensors"
    with pytest.raises(FileNotFoundError, match=r"nope\.safetensors"):
        create_backbone(EncoderConfig(backbone="regnetx_002", pretrained_file=str(missing)))


def test_pretrained_setting_resolves_timm_name_and_tag(tmp_path) -> None:
    base = EncoderConfig(backbone="convnext_base.dinov3_lvd1689m")
    assert timm_name_and_weights(base) == ("convnext_base.dinov3_lvd1689m", False, None)
    assert timm_name_and_weights(replace(base, pretrained=True))[:2] == (
        "convnext_base.dinov3_lvd1689m",
        True,
    )
    tagged = replace(base, pretrained="fb_in22k")
    assert timm_name_and_weights(tagged)[:2] == ("convnext_base.fb_in22k", True)
    full = replace(base, pretrained="convnext_small.dinov3_lvd1689m")
    assert timm_name_and_weights(full)[0] == "convnext_small.dinov3_lvd1689m"
    path = tmp_path / "w.pth"
    path.write_bytes(b"")
    assert timm_name_and_weights(replace(base, pretrained_file=str(path)))[2] == {"file": str(path)}


def test_pretrained_file_weights_are_loaded(tmp_path) -> None:
    torch.manual_seed(1)
    source = timm.create_model("regnetx_002", pretrained=False)
    path = tmp_path / "regnetx_002.pth"
    torch.save(source.state_dict(), path)
    backbone, _ = create_backbone(EncoderConfig(backbone="regnetx_002", pretrained_file=str(path)))
    loaded = dict(backbone.named_parameters())
    expected = source.state_dict()
    assert torch.equal(loaded["stem.conv.weight"], expected["stem.conv.weight"])
    assert torch.equal(loaded["s4.b1.conv3.bn.weight"], expected["s4.b1.conv3.bn.weight"])


def test_default_stages_are_strides_8_16_32() -> None:
    for name in ("regnetx_002", "resnet18"):
        encoder = ImageEncoder(EncoderConfig(backbone=name), channels=8)
        assert encoder.strides == (8, 16, 32)
    with torch.device("meta"):
        convnext = ImageEncoder(EncoderConfig(backbone="convnext_tiny"), channels=8)
    assert convnext.strides == (8, 16, 32)  # ConvNeXt stages 1-3
    assert convnext.selected == (1, 2, 3)


def test_from_scratch_backbone_has_no_zero_norm_scales() -> None:
    backbone, _ = create_backbone(EncoderConfig(backbone="resnet18"))
    assert backbone.layer1[0].bn2.weight.min().item() == 1.0
    kept, _ = create_backbone(EncoderConfig(backbone="resnet18", zero_init_last=True))
    assert kept.layer1[0].bn2.weight.abs().max().item() == 0.0


def _rig(images: torch.Tensor, mask: torch.Tensor, intrinsics, ego_SE3_cam) -> CameraRig:
    return CameraRig(images, mask, intrinsics, ego_SE3_cam, torch.zeros(mask.shape))


def test_calibration_changes_features_and_masks_padding() -> None:
    torch.manual_seed(0)
    encoder = ImageEncoder(EncoderConfig(backbone="regnetx_002"), channels=8).eval()
    images = torch.randn(1, 1, 3, 32, 64).expand(1, 2, 3, 32, 64).clone()
    intrinsics, ego_SE3_cam = _make_calibration()
    ego_SE3_cam[0, 1, :3, 3] = torch.tensor([1.0, 0.0, 1.6])
    mask = torch.tensor([[True, True]])
    with torch.no_grad():
        features = encoder(_rig(images, mask, intrinsics, ego_SE3_cam))
        masked = encoder(_rig(images, torch.tensor([[True, False]]), intrinsics, ego_SE3_cam))
    assert features.shape == (1, 2, 8, 2, 4)
    assert (features[0, 0] - features[0, 1]).abs().max().item() > 1e-4  # same image, other pose
    assert masked[0, 1].abs().max().item() == 0.0
    assert torch.allclose(masked[0, 0], features[0, 0], atol=1e-6)
    vector = CalibrationFiLM.calibration_vector(intrinsics, ego_SE3_cam, (32, 64))
    assert vector[0, 1, :4].tolist() == [40 / 64, 40 / 32, 0.5, 0.5]
    assert vector[0, 1, 4:].tolist() == pytest.approx([1, 0, 0, 1, 0, 1, 0, 0, 0, 0, 1, 1.6])


def test_skipping_padded_cameras_matters_in_training() -> None:
    torch.manual_seed(0)
    config = EncoderConfig(backbone="regnetx_002")
    images = torch.randn(1, 3, 3, 32, 64)
    intrinsics, ego_SE3_cam = _make_calibration(3)
    mask = torch.tensor([[True, True, False]])
    skip = ImageEncoder(config, channels=8).train()
    keep = ImageEncoder(replace(config, skip_padded_cameras=False), channels=8).train()
    keep.load_state_dict(skip.state_dict())
    a = skip(_rig(images, mask, intrinsics, ego_SE3_cam))
    b = skip(_rig(images[:, :2], mask[:, :2], intrinsics[:, :2], ego_SE3_cam[:, :2]))
    c = keep(_rig(images, mask, intrinsics, ego_SE3_cam))
    assert torch.allclose(a[:, :2], b, atol=1e-5)
    # Without skipping, the padded image enters the BatchNorm batch statistics.
    assert (c[:, :2] - b).abs().max().item() > 1e-3
