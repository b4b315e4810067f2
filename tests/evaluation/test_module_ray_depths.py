"""``QueryOccModule.ray_depths`` (the chunked march over the rays still to cross) equals a plain
march of the same decoder (every sample of every ray decoded at once), and takes nothing from the
global random stream (validation must not change a training run's draws)."""

from __future__ import annotations

import numpy as np
import torch

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.metrics.depth_error import DEPTH_MAX_M, DEPTH_STEP_M
from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
)
from queryocc_pl.model.lightning_module import QueryOccModule

#: the march's sample depths, the origin first (float32 as the march computes them)
DEPTHS_M = (
    torch.arange(0, round(DEPTH_MAX_M / DEPTH_STEP_M) + 1, dtype=torch.float64) * DEPTH_STEP_M
).float()


def _make_module(threshold: float) -> QueryOccModule:
    torch.manual_seed(0)
    network = NetworkConfig(
        hidden_dim=16,
        encoder=EncoderConfig(backbone="regnetx_002", pretrained=False, calib_hidden_dim=8),
        lcs=LCSConfig(n_depth_bins=8, grid_size=32, fourier_bands=4),
        bev=BEVConfig(
            n_resblocks=1,
            n_deformable_layers=1,
            attention_strides=(2, 4),
            n_heads=2,
            n_points=2,
            dynamic_kernels=2,
        ),
        decoder=DecoderConfig(n_offsets=2, n_refine_blocks=1, fourier_bands=4),
    )
    return QueryOccModule(network=network, occ_threshold=threshold).eval()


def _make_rig(b: int) -> CameraRig:
    generator = torch.Generator().manual_seed(1)
    ego_SE3_cam = torch.eye(4).repeat(b, 1, 1, 1)
    ego_SE3_cam[..., :3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    intrinsics = torch.tensor([[40.0, 0.0, 32.0], [0.0, 40.0, 16.0], [0.0, 0.0, 1.0]])
    return CameraRig(
        images=torch.randn(b, 1, 3, 32, 64, generator=generator),
        camera_mask=torch.ones(b, 1, dtype=torch.bool),
        intrinsics=intrinsics.expand(b, 1, 3, 3).clone(),
        ego_SE3_cam=ego_SE3_cam,
        cam_time_s=torch.zeros(b, 1),
    )


def _make_rays(b: int, r: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(2)
    rays = torch.zeros(b, r, 8)
    rays[..., 2] = 1.8
    direction = torch.randn(b, r, 3, generator=generator)
    rays[..., 3:6] = direction / direction.norm(dim=-1, keepdim=True)
    rays[..., 6] = 0.1
    rays[..., 7] = 1.0 + 30.0 * torch.rand(b, r, generator=generator)
    rays[0, -3:, 7] = 0.0  # padding: not marched
    rays[1, -2:, 7] = 95.0  # beyond the evaluated range: not marched
    return rays


def _ray_probabilities(module: QueryOccModule, scene, rays: torch.Tensor) -> np.ndarray:
    """``(b, r, n + 1)`` occupancy at the origin (free: 0) and at every sample of every ray,
    decoded in one call."""
    n = round(DEPTH_MAX_M / DEPTH_STEP_M)
    b, r, _ = rays.shape
    points = rays[..., None, 0:3] + DEPTHS_M[1:, None] * rays[..., None, 3:6]
    times = rays[..., None, 6:7].expand(b, r, n, 1)
    queries = torch.cat([points, times], dim=-1).reshape(b, r * n, 4)
    with torch.no_grad():
        logits = module.network.decode(scene, queries).occ_logit
    prob = torch.sigmoid(logits.float()).reshape(b, r, n).double().numpy()
    return np.concatenate([np.zeros((b, r, 1)), prob], axis=-1)


def _plain_march(
    prob: np.ndarray, rays: torch.Tensor, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """The first sample above ``threshold`` of each evaluated ray, interpolated linearly."""
    b, r, _ = prob.shape
    grid = DEPTHS_M.double().numpy()
    out = np.full((b, r), DEPTH_MAX_M)
    crossed = np.zeros((b, r), dtype=bool)
    for i in range(b):
        for j in range(r):
            above = np.nonzero(prob[i, j] > threshold)[0]
            if not 0 < float(rays[i, j, 7]) <= DEPTH_MAX_M or len(above) == 0:
                continue
            k = above[0]
            fraction = (threshold - prob[i, j, k - 1]) / (prob[i, j, k] - prob[i, j, k - 1])
            out[i, j] = grid[k - 1] + fraction * (grid[k] - grid[k - 1])
            crossed[i, j] = True
    return out, crossed


def test_ray_depths_equal_a_plain_march_and_draw_nothing() -> None:
    b, r = 2, 24
    rays = _make_rays(b, r)
    module = _make_module(threshold=0.5)
    with torch.no_grad():
        scene = module.network.encode_scene(_make_rig(b))
    prob = _ray_probabilities(module, scene, rays)
    # a threshold the untrained field crosses on some rays and not on others: the median of
    # the rays' largest probabilities
    threshold = float(np.median(prob.max(axis=-1)))
    module.hparams.occ_threshold = threshold
    state = torch.random.get_rng_state()
    depth, crossed = module.ray_depths(scene, rays)
    assert torch.equal(torch.random.get_rng_state(), state)
    ref_depth, ref_crossed = _plain_march(prob, rays, threshold)
    assert 5 < ref_crossed.sum() < b * r - 10  # both kinds of ray among the marched ones
    np.testing.assert_array_equal(crossed.numpy(), ref_crossed)
    np.testing.assert_allclose(depth.numpy(), ref_depth, rtol=0, atol=1e-3)
    # padding and rays beyond the range are not marched: the range, not crossed
    assert depth[0, -3:].tolist() == [DEPTH_MAX_M] * 3
    assert not crossed[1, -2:].any()
