"""Shared tiny builders for the network tests (small enough for a 2-core CPU); the synthetic
samples of ``tests/ops/ops_synthetic.py`` are importable here too."""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
)

sys.path.insert(0, str(Path(__file__).parents[1] / "ops"))


def _make_tiny_config(**lcs_overrides: object) -> NetworkConfig:
    """A network of a few thousand parameters per stage on a 32 x 32 BEV grid."""
    lcs = LCSConfig(n_depth_bins=8, grid_size=32, fourier_bands=4, **lcs_overrides)  # type: ignore[arg-type]
    return NetworkConfig(
        hidden_dim=16,
        encoder=EncoderConfig(backbone="regnetx_002", pretrained=False, calib_hidden_dim=8),
        lcs=lcs,
        bev=BEVConfig(
            n_resblocks=2,
            n_deformable_layers=1,
            attention_strides=(2, 4),
            n_heads=2,
            n_points=2,
            dynamic_kernels=2,
        ),
        decoder=DecoderConfig(n_offsets=2, n_refine_blocks=1, fourier_bands=4, vfm_dim=4),
    )


def _make_rig(
    batch: int = 1, cameras: int = 6, height: int = 64, width: int = 128, seed: int = 0
) -> dict[str, torch.Tensor]:
    """Random images and a horizontal ring of cameras 1.6 m above the ego origin."""
    generator = torch.Generator().manual_seed(seed)
    focal = 0.5 * width / math.tan(math.radians(35.0))
    intrinsics = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]])
    forward = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    ego_SE3_cam = torch.eye(4).repeat(cameras, 1, 1)
    for i in range(cameras):
        yaw = 2.0 * math.pi * i / cameras
        rot = torch.tensor(
            [[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0, 0, 1.0]]
        )
        ego_SE3_cam[i, :3, :3] = rot @ forward
        ego_SE3_cam[i, :3, 3] = torch.tensor([0.0, 0.0, 1.6])
    return {
        "images": torch.randn(batch, cameras, 3, height, width, generator=generator),
        "camera_mask": torch.ones(batch, cameras, dtype=torch.bool),
        "intrinsics": intrinsics.expand(batch, cameras, 3, 3).clone(),
        "ego_SE3_cam": ego_SE3_cam.expand(batch, cameras, 4, 4).clone(),
        "cam_time_s": torch.linspace(-0.05, 0.05, cameras).expand(batch, cameras).clone(),
    }


def _make_queries(
    batch: int = 1, n: int = 64, seed: int = 1, extent_m: float = 40.0
) -> torch.Tensor:
    """Queries uniform in ±extent_m (x, y), z in [-1, 5.4] m, t in [-1.5, 1.5] s."""
    generator = torch.Generator().manual_seed(seed)
    u = torch.rand(batch, n, 4, generator=generator)
    lower = torch.tensor([-extent_m, -extent_m, -1.0, -1.5])
    size = torch.tensor([2 * extent_m, 2 * extent_m, 6.4, 3.0])
    return lower + u * size


@pytest.fixture
def make_tiny_config() -> Callable[..., NetworkConfig]:
    return _make_tiny_config


@pytest.fixture
def make_rig() -> Callable[..., dict[str, torch.Tensor]]:
    return _make_rig


@pytest.fixture
def make_queries() -> Callable[..., torch.Tensor]:
    return _make_queries
