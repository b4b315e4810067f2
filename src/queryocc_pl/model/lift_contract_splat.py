"""Lift-contract-splat G (paper sec. 3.1): depth head, lifting, point encoding, contraction, splat.

Per camera and feature pixel (stride 16, or 8), a categorical depth head predicts ``p_d`` over
the depth bins (log-linear with an infinity bin, or uniform for the LSS ablation) beside a
context feature ``eps``. Each pixel centre (``stride * (j + 0.5)`` px in the pinhole convention of
:mod:`queryocc_pl.geometry.pinhole`) is lifted to one point per bin centre (z-depth), moved to
ego(t0) by ``ego_SE3_cam``, and carries either the point encoding ``P`` or LSS's raw
``p_d * eps``. Points of padded cameras or outside ``z_range_m`` are masked (bin centres are
positive z-depths, so no lifted point lies behind its camera);
x, y are contracted (or linearly mapped, farther points clamped to the border cells or dropped:
``out_of_range``) onto the BEV grid and summed per cell
(:mod:`queryocc_pl.model.splat`). Height is kept only through the point encoding (its ``z``
input); the BEV itself is 2D.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.geometry import (
    log_linear_depth_bins,
    se3_apply,
    uniform_depth_bins,
    unproject,
)
from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.geometry.strides import DEFAULT_FEATURE_STRIDE
from queryocc_pl.model.config import LCSConfig
from queryocc_pl.model.encoder import group_norm
from queryocc_pl.model.point_encoding import FourierFeatures, PointEncoding
from queryocc_pl.model.splat import BEVGridSpec, splat_ranks, splat_to_grid


def make_depth_bins(config: LCSConfig) -> Float[Tensor, " d"]:
    """The ``(config.n_depth_bins,)`` depth bin centres (metres) of the config's layout (its
    parameters are checked once, by :class:`~queryocc_pl.model.config.LCSConfig`)."""
    if config.depth_bins == "log_linear":
        return log_linear_depth_bins(
            config.n_depth_bins,
            config.d_min_m,
            config.d_near_m,
            config.d_far_m,
            config.alpha,
            config.infinity_m,
        )
    return uniform_depth_bins(config.n_depth_bins, config.d_min_m, config.d_max_m)


def grid_spec(config: LCSConfig) -> BEVGridSpec:
    """The BEV grid convention of an LCS config (shared with the BEV and the decoder)."""
    return BEVGridSpec(
        grid_size=config.grid_size,
        contraction=config.contraction,
        k_hr_m=config.k_hr_m,
        beta=config.beta,
        range_m=config.range_m,
        out_of_range=config.out_of_range,
    )


@dataclass
class LiftedFrustum:
    """Output of :meth:`LiftContractSplat.forward`.

    Attributes:
        bev: ``(b, c, X, Y)`` splatted features G.
        depth_logits: ``(b, n, n_bins, h, w)`` depth-head logits at the feature stride.
    """

    bev: Tensor
    depth_logits: Tensor


class LiftContractSplat(nn.Module):
    """G: from per-view stride-16 (or 8) features to the contracted BEV grid."""

    depth_bins_m: Tensor

    def __init__(
        self, config: LCSConfig, channels: int, feature_stride: int = DEFAULT_FEATURE_STRIDE
    ) -> None:
        super().__init__()
        self.config = config
        self.feature_stride = feature_stride
        self.grid = grid_spec(config)
        self.channels = channels
        self.register_buffer("depth_bins_m", make_depth_bins(config))
        n_bins = config.n_depth_bins
        self.depth_net = nn.Sequential(
            nn.Conv2d(channels, channels, 3, padding=1, bias=False),
            group_norm(channels),
            nn.SiLU(),
            nn.Conv2d(channels, n_bins + channels, 1),
        )
        self.point_encoding: PointEncoding | None = None
        if config.point_encoding:
            hidden = config.point_mlp_hidden_dim or channels
            fourier = FourierFeatures(
                config.fourier_bands, config.fourier_min_freq, config.fourier_max_freq
            )
            self.point_encoding = PointEncoding(channels, hidden, fourier)

    def frustum_points(
        self,
        feature_hw: tuple[int, int],
        intrinsics: Float[Tensor, "b n_cams 3 3"],
        ego_SE3_cam: Float[Tensor, "b n_cams 4 4"],
    ) -> Float[Tensor, "b n_cams h w d 3"]:
        """Ego(t0) position of every (pixel centre, depth bin) point, metres."""
        h, w = feature_hw
        device = intrinsics.device
        v_px = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) * self.feature_stride
        u_px = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) * self.feature_stride
        depth_m = self.depth_bins_m.float()
        d = depth_m.numel()
        vv, uu, dd = torch.meshgrid(v_px, u_px, depth_m, indexing="ij")  # (h, w, d) each
        uv_px = torch.stack([uu, vv], dim=-1).reshape(-1, 2)  # (h*w*d, 2)
        b, n = intrinsics.shape[:2]
        uv_px = uv_px.expand(b, n, -1, 2)
        points_cam = unproject(uv_px, dd.reshape(-1).expand(b, n, -1), intrinsics.float())
        points_ego = se3_apply(ego_SE3_cam.float(), points_cam)  # (b, n, h*w*d, 3)
        return points_ego.view(b, n, h, w, d, 3)

    def forward(self, features: Float[Tensor, "b n_cams c h w"], rig: CameraRig) -> LiftedFrustum:
        """Lift, encode, contract and splat all cameras of the batch.

        Args:
            features: image features at ``feature_stride`` (padded cameras are masked here anyway).
            rig: the cameras: ``camera_mask`` (real cameras), ``intrinsics`` (px, of the
                full-resolution input image), ``ego_SE3_cam`` (camera -> ego(t0)) and
                ``cam_time_s`` (capture time minus t0); its images are not read here.
        """
        b, n, c, h, w = features.shape
        out = self.depth_net(features.flatten(0, 1))  # (b*n, d + c, h, w)
        d = self.depth_bins_m.numel()
        depth_logits = out[:, :d].unflatten(0, (b, n))  # (b, n, d, h, w)
        context = out[:, d:].permute(0, 2, 3, 1).reshape(-1, c)  # (b*n*h*w, c)
        probs = depth_logits.float().softmax(dim=2).permute(0, 1, 3, 4, 2).reshape(-1, d)

        with torch.no_grad():
            points_ego = self.frustum_points(
                (h, w), rig.intrinsics, rig.ego_SE3_cam
            )  # (b,n,h,w,d,3)
            z_lo, z_hi = self.config.z_range_m
            z_m = points_ego[..., 2]
            valid = (z_m >= z_lo) & (z_m < z_hi) & rig.camera_mask[:, :, None, None, None]
            ranks = splat_ranks(
                points_ego[..., :2].reshape(b, -1, 2), valid.reshape(b, -1), self.grid
            )

        if self.point_encoding is not None:
            cum_probs = probs.cumsum(dim=-1)
            time_s = rig.cam_time_s[:, :, None, None].expand(b, n, h, w).reshape(-1).to(probs)
            z_unit = (2.0 * (z_m - z_lo) / (z_hi - z_lo) - 1.0).clamp(-1.0, 1.0)
            # Masked points (e.g. garbage calibration of a padded camera) must not feed NaN/inf
            # into P: their features are dropped, but 0 * NaN would still poison the gradients.
            z_unit = torch.where(valid, z_unit, torch.zeros_like(z_unit)).reshape(-1, d)
            point_features = self.point_encoding(
                context.to(probs), probs, cum_probs, time_s, z_unit
            )
        else:
            point_features = probs.unsqueeze(-1) * context.to(probs).unsqueeze(1)  # LSS p_d * eps
        bev = splat_to_grid(point_features.reshape(b, -1, c), ranks, self.grid.grid_size)
        return LiftedFrustum(bev=bev, depth_logits=depth_logits)
