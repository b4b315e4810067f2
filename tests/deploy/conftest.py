"""Tiny modules, rigs and one shared export for the deployment tests (2-core CPU sized)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import torch
from shape_checks import shape_checks_off

from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
)

#: the tiny network's input size (divisible by 16) and its camera count
IMAGE_HW = (32, 64)
CAMERAS = ("CAM_FRONT", "CAM_BACK", "CAM_LEFT")


def _make_tiny_network(vfm_dim: int = 4) -> NetworkConfig:
    """Every stage the paper network has (point encoding, contraction, dynamic convolutions,
    deformable attention, decoder offsets), each as small as it goes: timm's ``test_resnet``,
    width 16, a 16 x 16 BEV."""
    return NetworkConfig(
        hidden_dim=16,
        encoder=EncoderConfig(backbone="test_resnet", pretrained=False, calib_hidden_dim=8),
        lcs=LCSConfig(n_depth_bins=8, grid_size=16, fourier_bands=2),
        bev=BEVConfig(
            n_resblocks=2,
            n_deformable_layers=1,
            attention_strides=(2, 4),
            n_heads=2,
            n_points=1,
            dynamic_kernels=2,
        ),
        decoder=DecoderConfig(n_offsets=2, n_refine_blocks=1, fourier_bands=2, vfm_dim=vfm_dim),
    )


def _make_module(seed: int = 0, **kwargs: Any) -> Any:
    """A :class:`QueryOccModule` of the tiny network (random weights), eval mode."""
    from queryocc_pl.model.lightning_module import QueryOccModule

    torch.manual_seed(seed)
    kwargs.setdefault("network", _make_tiny_network())
    return QueryOccModule(**kwargs).eval()


def _make_rig(
    batch: int = 1, cameras: int = 3, image_hw: tuple[int, int] = IMAGE_HW, seed: int = 0
) -> tuple[torch.Tensor, ...]:
    """Random images and a horizontal ring of cameras 1.6 m up: the encoder graph's inputs
    ``(images, intrinsics, ego_SE3_cam, cam_time_s)``."""
    height, width = image_hw
    generator = torch.Generator().manual_seed(seed)
    focal = 0.5 * width / math.tan(math.radians(35.0))
    k = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
    forward = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    ego_SE3_cam = torch.eye(4).repeat(batch, cameras, 1, 1)
    for i in range(cameras):
        yaw = 2.0 * math.pi * i / cameras + 0.1 * seed
        c, s = math.cos(yaw), math.sin(yaw)
        rotation = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        ego_SE3_cam[:, i, :3, :3] = rotation @ forward
        ego_SE3_cam[:, i, :3, 3] = torch.tensor([0.3 * c, 0.3 * s, 1.6])
    images = torch.randn(batch, cameras, 3, height, width, generator=generator)
    cam_time_s = 0.02 * torch.randn(batch, cameras, generator=generator)
    return images, k.expand(batch, cameras, 3, 3).clone(), ego_SE3_cam, cam_time_s


def _as_numpy(rig: tuple[torch.Tensor, ...]) -> dict[str, Any]:
    """The rig as the encoder graph's feeds."""
    names = ("images", "intrinsics", "ego_SE3_cam", "cam_time_s")
    return {name: t.numpy() for name, t in zip(names, rig, strict=True)}


@pytest.fixture
def tracing() -> Iterator[None]:
    """For a test that exports: the shape checks off while it runs (``torch.export`` traces with
    symbolic sizes, which an ``int`` annotation refuses; production runs unchecked)."""
    with shape_checks_off():
        yield


@pytest.fixture
def make_module() -> Callable[..., Any]:
    """``make_module(seed=0, **QueryOccModule kwargs)``: a tiny module, eval mode."""
    return _make_module


@pytest.fixture
def make_rig() -> Callable[..., tuple[torch.Tensor, ...]]:
    """``make_rig(batch, cameras, image_hw, seed)``: the encoder graph's inputs."""
    return _make_rig


@pytest.fixture
def rig_feeds() -> Callable[[tuple[torch.Tensor, ...]], dict[str, Any]]:
    """``rig_feeds(rig)``: a rig as the encoder graph's NumPy feeds."""
    return _as_numpy


@pytest.fixture(scope="session")
def tiny_module() -> Any:
    return _make_module()


@pytest.fixture(scope="session")
def tiny_export(
    tiny_module: Any, shared_build: Callable[[str, Callable[[Path], object]], Path]
) -> Path:
    """The tiny module exported once per session, shared by the xdist workers (dynamic batch
    and camera count, float32; the module is seeded, so every worker's ``tiny_module`` is the
    exported one)."""
    from queryocc_pl.deploy.export import export_model

    def build(out: Path) -> None:
        with shape_checks_off():
            export_model(
                tiny_module,
                out,
                image_hw=IMAGE_HW,
                cameras=CAMERAS,
                batch=None,
                num_cameras=None,
                voxel_chunk_size=640_000,  # one decoder pass: a smaller graph
                config_files=["tiny (tests/deploy/conftest.py)"],
            )

    return shared_build("tiny-export", build)


@pytest.fixture
def deployed(tiny_export: Path) -> Callable[..., Any]:
    """``deployed(**kwargs)``: a :class:`DeployedModel` of the shared tiny export."""
    from queryocc_pl.deploy.runtime import DeployedModel

    return lambda **kwargs: DeployedModel(tiny_export, **kwargs)
