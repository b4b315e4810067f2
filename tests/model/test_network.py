"""The assembled network: shapes, padded cameras, gradients, input checks, paper config size."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from torch import Tensor

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.config import load_network_config
from queryocc_pl.model.network import QueryOccNetwork
from queryocc_pl.model.pretrained import skip_pretrained_weights
from queryocc_pl.supervision.model_outputs import QueryOutputs

CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "model"


def _heads(out: QueryOutputs) -> dict[str, Tensor]:
    """The fields of ``out`` that hold a tensor, by name."""
    values = {f.name: getattr(out, f.name) for f in dataclasses.fields(out)}
    return {name: value for name, value in values.items() if value is not None}


def _pad_with_garbage_camera(
    rig: dict[str, torch.Tensor], seed: int = 5
) -> dict[str, torch.Tensor]:
    """Append a 7th camera with random image and calibration, masked out."""
    generator = torch.Generator().manual_seed(seed)
    b = rig["images"].shape[0]
    garbage = {
        "images": torch.randn(b, 1, *rig["images"].shape[2:], generator=generator) * 100,
        "camera_mask": torch.zeros(b, 1, dtype=torch.bool),
        "intrinsics": torch.randn(b, 1, 3, 3, generator=generator) * 50,
        "ego_SE3_cam": torch.randn(b, 1, 4, 4, generator=generator) * 10,
        "cam_time_s": torch.full((b, 1), 3.0),
    }
    return {key: torch.cat([rig[key], garbage[key]], dim=1) for key in rig}


@pytest.mark.parametrize("training", [False, True])
def test_padded_camera_changes_nothing(
    training: bool, make_tiny_config: Callable, make_rig: Callable, make_queries: Callable
) -> None:
    torch.manual_seed(0)
    network = QueryOccNetwork(make_tiny_config()).train(training)
    rig6 = make_rig(cameras=6)
    rig7 = _pad_with_garbage_camera(rig6)
    queries = make_queries(n=50)
    scene6, out6 = network(CameraRig(**rig6), queries)
    scene7, out7 = network(CameraRig(**rig7), queries)
    assert scene6.bev.shape == scene7.bev.shape == (1, 16, 32, 32)
    assert scene6.depth_logits.shape == (1, 6, 8, 4, 8)
    assert scene7.depth_logits.shape == (1, 7, 8, 4, 8)
    assert torch.allclose(scene6.lifted_bev, scene7.lifted_bev, atol=1e-5)
    assert torch.allclose(scene6.bev, scene7.bev, atol=1e-5)
    assert torch.allclose(scene6.depth_logits, scene7.depth_logits[:, :6], atol=1e-5)
    assert set(_heads(out6)) == set(_heads(out7))
    for key, value in _heads(out6).items():
        assert torch.allclose(value, getattr(out7, key), atol=1e-5)


def test_batch_mixes_six_and_seven_camera_rigs(
    make_tiny_config: Callable, make_rig: Callable, make_queries: Callable
) -> None:
    torch.manual_seed(0)
    network = QueryOccNetwork(make_tiny_config()).eval()
    rig6 = _pad_with_garbage_camera(make_rig(cameras=6, seed=0))
    rig7 = make_rig(cameras=7, seed=1)
    batch = {key: torch.cat([rig6[key], rig7[key]]) for key in rig6}
    queries = make_queries(batch=2, n=20)
    with torch.no_grad():
        scene, out = network(CameraRig(**batch), queries)
        alone, out_alone = network(CameraRig(**rig7), queries[1:])
    assert out.occ_logit.shape == (2, 20)
    assert out.sem_logits.shape == (2, 20, 15)
    assert out.vfm.shape == (2, 20, 4)
    assert torch.allclose(scene.bev[1:], alone.bev, atol=1e-5)
    assert torch.allclose(out.occ_logit[1:], out_alone.occ_logit, atol=1e-5)


def test_every_parameter_of_tiny_config_gets_a_gradient(
    make_rig: Callable, make_queries: Callable
) -> None:
    torch.manual_seed(0)
    network = QueryOccNetwork(load_network_config(CONFIGS / "tiny.yaml")).train()
    rig = make_rig(cameras=6, height=64, width=128)
    queries = make_queries(n=2000, extent_m=120.0)
    scene, out = network(CameraRig(**rig), queries)
    occ = torch.randint(0, 2, (1, 2000), generator=torch.Generator().manual_seed(0)).float()
    sem = torch.randint(0, 15, (1, 2000), generator=torch.Generator().manual_seed(1))
    hf, wf = 64 // network.feature_stride, 128 // network.feature_stride
    depth_target = torch.randint(0, 24, (1, 6, hf, wf), generator=torch.Generator().manual_seed(2))
    loss = (
        torch.nn.functional.binary_cross_entropy_with_logits(out.occ_logit, occ)
        + torch.nn.functional.cross_entropy(out.sem_logits.flatten(0, 1), sem.flatten())
        + torch.nn.functional.cross_entropy(
            scene.depth_logits.flatten(0, 1), depth_target.flatten(0, 1)
        )
    )
    loss.backward()
    missing = [
        name
        for name, p in network.named_parameters()
        if p.requires_grad and (p.grad is None or p.grad.abs().max().item() == 0.0)
    ]
    assert missing == []
    assert network.feature_stride == 8  # tiny.yaml lifts stride-8 features
    assert network.depth_bins_m.shape == (24,)
    assert network.depth_bins_m[-1].item() == 180.0


def test_image_size_divisible_by_16_not_32(make_tiny_config: Callable, make_rig: Callable) -> None:
    network = QueryOccNetwork(make_tiny_config()).eval()
    rig = make_rig(cameras=2, height=80, width=208)  # 5 x 13 feature cells
    with torch.no_grad():
        scene = network.encode_scene(CameraRig(**rig))
    assert scene.depth_logits.shape == (1, 2, 8, 5, 13)
    with pytest.raises(ValueError, match="divisible by 16"):
        network.encode_scene(CameraRig(**make_rig(cameras=2, height=72, width=128)))


@pytest.mark.usefixtures("hand_checks")
def test_bad_inputs_name_the_argument(make_tiny_config: Callable, make_rig: Callable) -> None:
    network = QueryOccNetwork(make_tiny_config())
    rig = make_rig(cameras=2)
    rig["intrinsics"] = rig["intrinsics"][:, :1]
    with pytest.raises(ValueError, match="intrinsics: expected shape"):
        network.encode_scene(CameraRig(**rig))
    rig = make_rig(cameras=2)
    rig["camera_mask"] = rig["camera_mask"].float()
    with pytest.raises(ValueError, match="camera_mask: expected dtype"):
        network.encode_scene(CameraRig(**rig))


def test_bf16_autocast_forward_is_finite(
    make_tiny_config: Callable, make_rig: Callable, make_queries: Callable
) -> None:
    network = QueryOccNetwork(make_tiny_config()).eval()
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        scene, out = network(CameraRig(**make_rig(cameras=2)), make_queries(n=30))
    assert scene.lifted_bev.dtype == torch.float32  # the splat accumulates in float32
    assert all(bool(v.float().isfinite().all()) for v in _heads(out).values())


def test_paper_config_builds_with_expected_size() -> None:
    config = load_network_config(CONFIGS / "queryocc.yaml")
    # The meta device builds the real module tree (timm ConvNeXt-Base included) without
    # initialising 93 M weights; a real build takes ~4.5 s on the 2-core CPU box.
    assert config.encoder.pretrained is True  # DINOv3 weights: not on this machine
    with torch.device("meta"), skip_pretrained_weights():
        network = QueryOccNetwork(config)
    params_m = sum(p.numel() for p in network.parameters()) / 1e6
    assert params_m == pytest.approx(93.066, abs=0.01)
    encoder_m = sum(p.numel() for p in network.encoder.parameters()) / 1e6
    assert encoder_m == pytest.approx(88.104, abs=0.01)
    assert network.lcs.grid.grid_size == 625
    assert network.lcs.grid.inner_cell_size_m == pytest.approx(0.16)
    assert network.decoder.vfm_head is None


@pytest.mark.parametrize("name", ["tiny", "lss"])
def test_config_forward_with_far_queries_is_finite(
    name: str, make_rig: Callable, make_queries: Callable
) -> None:
    torch.manual_seed(0)
    network = QueryOccNetwork(load_network_config(CONFIGS / f"{name}.yaml")).eval()
    queries = make_queries(n=6)
    queries[0, :3, :3] = torch.tensor([[1e4, 1e4, 1e4], [-1e4, 1e4, -1e4], [1e4, -1e4, 0.0]])
    with torch.no_grad():
        scene, out = network(CameraRig(**make_rig(cameras=2, height=32, width=64)), queries)
    assert scene.bev.shape == (1, 32, 96, 96)
    assert all(bool(v.isfinite().all()) for v in _heads(out).values())
    assert bool(scene.lifted_bev.isfinite().all())


def test_feature_stride_8_lifts_four_times_the_cells(
    make_tiny_config: Callable, make_rig: Callable, make_queries: Callable
) -> None:
    torch.manual_seed(0)
    config = make_tiny_config()
    config.encoder.feature_stride = 8
    network = QueryOccNetwork(config).eval()
    assert network.feature_stride == 8
    scene, out = network(CameraRig(**make_rig(cameras=6)), make_queries(n=50))
    assert scene.depth_logits.shape == (1, 6, 8, 8, 16)  # 64 x 128 input at stride 8
    assert scene.bev.shape == (1, 16, 32, 32)
    assert out.occ_logit.shape == (1, 50)
    # denser lifting: strictly more BEV cells receive frustum points than at stride 16
    torch.manual_seed(0)
    network16 = QueryOccNetwork(make_tiny_config()).eval()
    scene16, _ = network16(CameraRig(**make_rig(cameras=6)), make_queries(n=50))
    filled8 = int((scene.lifted_bev.abs().sum(1) > 0).sum())
    filled16 = int((scene16.lifted_bev.abs().sum(1) > 0).sum())
    assert filled8 > filled16


def test_unsupported_feature_stride_is_rejected(make_tiny_config: Callable) -> None:
    config = make_tiny_config()
    config.encoder.feature_stride = 4
    with pytest.raises(ValueError, match=r"encoder\.feature_stride must be one of"):
        config.__post_init__()
