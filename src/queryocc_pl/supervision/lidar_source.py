"""Camera-lidar supervision: a lidar sweep labelled by projection into the cameras (paper sec. 3.2).

Each point is projected into every camera of its frame. A camera may see a point's pixel but not
the point itself: the camera sits elsewhere than the lidar, so a point behind a nearer surface
(as seen from the camera) projects onto that surface's pixels and would steal its label. The
min-depth filter (as in GASP) removes these: per camera, a min-depth image is built from the
projected lidar itself (``scatter_reduce("amin")`` over the pixel index), eroded by a min filter
over a ``(2k+1)^2`` neighbourhood (sparse lidar rarely hits the very same pixel twice), and a point
deeper than that neighbourhood minimum by more than ``min_depth_margin_m`` takes no label from
that camera. Among the cameras that do see a point, the one in which it lies nearest the image
centre gives its semantic id and VFM feature (overlaps are narrow; the centre is least distorted).
Points seen by no camera keep ``sem = -1`` and ``vfm_mask = False`` but still supervise occupancy.

The filter's constants are ours (the paper gives none): a 5 x 5 neighbourhood and 1 m margin.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

import numpy as np
import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float
from torch import Tensor

from queryocc_pl.classes import UNKNOWN_TRAIN_ID
from queryocc_pl.geometry import in_image, project, se3_apply, se3_inverse, se3_translation
from queryocc_pl.supervision.image_sampling import (
    as_tensor,
    sample_features,
    sample_nearest,
    semantic_ids_from_map,
)
from queryocc_pl.supervision.point_cloud import PointCloud

DEFAULT_MIN_DEPTH_MARGIN_M: Final[float] = 1.0
DEFAULT_NEIGHBOURHOOD_PX: Final[int] = 2
#: Points nearer than this to a camera centre are not projected (behind or on the image plane).
MIN_CAMERA_DEPTH_M: Final[float] = 0.1

ArrayLike = Tensor | np.ndarray


def min_depth_visibility(
    uv_px: Float[Tensor, "p 2"],
    depth_m: Float[Tensor, " p"],
    valid: Bool[Tensor, " p"],
    image_hw: tuple[int, int],
    min_depth_margin_m: float = DEFAULT_MIN_DEPTH_MARGIN_M,
    neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX,
) -> Bool[Tensor, " p"]:
    """Which projected points one camera actually sees, by the min-depth filter.

    Args:
        uv_px: ``(p, 2)`` projected pixel positions in the image.
        depth_m: ``(p,)`` z-depth in this camera, metres.
        valid: ``(p,)`` points in front of the camera and inside the image.
        image_hw: ``(h, w)`` of the image the min-depth image is built at.
        min_depth_margin_m: tolerated depth above the neighbourhood minimum, metres.
        neighbourhood_px: half-size ``k`` of the ``(2k+1) x (2k+1)`` min filter (0 = pixel only).

    Returns:
        ``(p,)`` visible: valid and not more than the margin behind the nearest lidar return in
        the neighbourhood of its pixel.
    """
    h, w = image_hw
    col = uv_px[:, 0].floor().long().clamp(0, w - 1)
    row = uv_px[:, 1].floor().long().clamp(0, h - 1)
    pixel = row * w + col
    inf = torch.tensor(float("inf"), device=depth_m.device)
    min_depth = torch.full((h * w,), float("inf"), device=depth_m.device)
    min_depth.scatter_reduce_(0, pixel[valid], depth_m[valid], reduce="amin", include_self=True)
    if neighbourhood_px > 0:
        k = neighbourhood_px
        # min filter = -maxpool(-x); max_pool2d pads with -inf, i.e. +inf after negation: empty.
        min_depth = -F.max_pool2d(-min_depth.view(1, 1, h, w), 2 * k + 1, stride=1, padding=k)
        min_depth = min_depth.view(-1)
    reference = torch.where(valid, min_depth[pixel], inf)
    return valid & (depth_m <= reference + min_depth_margin_m)


def label_lidar_points(
    points: Float[Tensor, "p 3"],
    intrinsics: Float[Tensor, "n_cams 3 3"],
    ego_SE3_cam: Float[Tensor, "n_cams 4 4"],
    image_hw: Sequence[tuple[int, int]] | tuple[int, int],
    origin_ego: Float[Tensor, "3"] | Float[Tensor, "p 3"] | None = None,
    ego_SE3_lidar: Float[Tensor, "4 4"] | None = None,
    time_s: float | Float[Tensor, " p"] = 0.0,
    semantics: Sequence[ArrayLike | None] | None = None,
    vfm: Sequence[ArrayLike | None] | None = None,
    min_depth_margin_m: float = DEFAULT_MIN_DEPTH_MARGIN_M,
    neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX,
    vfm_mode: str = "bilinear",
) -> PointCloud:
    """Label one lidar sweep by projection into the cameras of its frame.

    Args:
        points: ``(p, 3)`` points in metres: in the ego frame, or in the lidar frame when
            ``ego_SE3_lidar`` is given.
        intrinsics: ``(n, 3, 3)`` intrinsics of each camera's image at ``image_hw``, px.
        ego_SE3_cam: ``(n, 4, 4)`` camera -> ego.
        image_hw: ``(h, w)`` per camera, or one pair for all.
        origin_ego: sensor centre in the ego frame, ``(3,)`` or per point ``(p, 3)`` (e.g. AV2's
            two merged lidars); defaults to the translation of ``ego_SE3_lidar``.
        ego_SE3_lidar: ``(4, 4)`` lidar -> ego, when ``points`` are in the lidar frame.
        time_s: capture time, one for the sweep or ``(p,)`` per point (relative).
        semantics: per camera a uint8 trained-id map (255 unknown) at any resolution, or ``None``.
        vfm: per camera a ``(h_v, w_v, d)`` feature map, or ``None``.
        min_depth_margin_m, neighbourhood_px: the min-depth filter (:func:`min_depth_visibility`).
        vfm_mode: ``"bilinear"`` or ``"nearest"`` feature sampling.

    Returns:
        A :class:`PointCloud` in the ego frame with every input point (none are dropped).

    Raises:
        ValueError: on inconsistent shapes (named by argument) or no origin.
    """
    points = as_tensor("label_lidar_points: points", points, 2).float()
    if points.shape[1] != 3:
        raise ValueError(f"label_lidar_points: points must be (p, 3), got {tuple(points.shape)}")
    p = points.shape[0]
    device = points.device
    if ego_SE3_lidar is not None:
        ego_SE3_lidar = ego_SE3_lidar.float().to(device)
        points = se3_apply(ego_SE3_lidar, points)
        if origin_ego is None:
            origin_ego = se3_translation(ego_SE3_lidar)
    if origin_ego is None:
        raise ValueError("label_lidar_points: give origin_ego or ego_SE3_lidar (the ray origin)")
    origins = origin_ego.float().to(device)
    if origins.shape == (3,):
        origins = origins.expand(p, 3).contiguous()
    elif tuple(origins.shape) != (p, 3):
        raise ValueError(
            f"label_lidar_points: origin_ego must be (3,) or ({p}, 3), got {tuple(origins.shape)}"
        )
    n = intrinsics.shape[0]
    if tuple(intrinsics.shape) != (n, 3, 3) or tuple(ego_SE3_cam.shape) != (n, 4, 4):
        raise ValueError(
            "label_lidar_points: expected intrinsics (n, 3, 3) and ego_SE3_cam (n, 4, 4), got "
            f"{tuple(intrinsics.shape)} and {tuple(ego_SE3_cam.shape)}"
        )
    sizes = [tuple(image_hw)] * n if isinstance(image_hw[0], int) else [tuple(s) for s in image_hw]
    for name, seq in (("image_hw", sizes), ("semantics", semantics), ("vfm", vfm)):
        if seq is not None and len(seq) != n:
            raise ValueError(f"label_lidar_points: {name} has {len(seq)} entries for {n} cameras")
    times = (
        torch.full((p,), float(time_s), device=device)
        if isinstance(time_s, (int, float))
        else time_s.float().to(device)
    )
    if all(s is None for s in semantics or ()) and all(v is None for v in vfm or ()):
        # Nothing to take from the cameras: every point keeps sem -1 and no VFM target, so the
        # projection and the full-resolution min-depth images (seconds per AV2 frame) are skipped.
        sem = torch.full((p,), UNKNOWN_TRAIN_ID, dtype=torch.int64, device=device)
        return PointCloud(points_ego=points, origins_ego=origins, time_s=times, sem=sem)

    # Project into every camera at once: (n, p, 3).
    cam_SE3_ego = se3_inverse(ego_SE3_cam.float().to(device))
    points_cam = se3_apply(cam_SE3_ego, points.unsqueeze(0).expand(n, p, 3))
    uv_px, depth_m = project(points_cam, intrinsics.float().to(device))
    visible = torch.zeros(n, p, dtype=torch.bool, device=device)
    centre_dist = torch.full((n, p), float("inf"), device=device)
    for cam, (h, w) in enumerate(sizes):  # a loop over cameras (<= 9), not over points
        valid = (depth_m[cam] > MIN_CAMERA_DEPTH_M) & in_image(uv_px[cam], w, h)
        visible[cam] = min_depth_visibility(
            uv_px[cam], depth_m[cam], valid, (h, w), min_depth_margin_m, neighbourhood_px
        )
        offset = uv_px[cam] / uv_px.new_tensor([w, h]) - 0.5
        centre_dist[cam] = torch.where(visible[cam], offset.abs().amax(dim=-1), centre_dist[cam])
    best_cam = centre_dist.argmin(dim=0)
    seen = visible.any(dim=0)

    sem = torch.full((p,), UNKNOWN_TRAIN_ID, dtype=torch.int64, device=device)
    vfm_points = vfm_mask = None
    widths = {as_tensor("vfm", v, 3).shape[2] for v in vfm if v is not None} if vfm else set()
    if len(widths) > 1:
        raise ValueError(f"label_lidar_points: vfm maps of different widths {sorted(widths)}")
    if widths:
        vfm_points = torch.zeros(p, widths.pop(), device=device)
        vfm_mask = torch.zeros(p, dtype=torch.bool, device=device)
    for cam in range(n):
        mine = seen & (best_cam == cam)
        if not bool(mine.any()):
            continue
        uv_mine = uv_px[cam][mine]
        if semantics is not None and semantics[cam] is not None:
            sem_map = semantic_ids_from_map(f"label_lidar_points: semantics[{cam}]", semantics[cam])
            sem[mine] = sample_nearest(sem_map.to(device), uv_mine, sizes[cam])
        if vfm_points is not None and vfm is not None and vfm[cam] is not None:
            feat_map = as_tensor(f"label_lidar_points: vfm[{cam}]", vfm[cam], 3).to(device)
            vfm_points[mine] = sample_features(feat_map, uv_mine, sizes[cam], vfm_mode)  # type: ignore[arg-type]
            vfm_mask[mine] = True  # type: ignore[index]
    return PointCloud(
        points_ego=points,
        origins_ego=origins,
        time_s=times,
        sem=sem,
        vfm=vfm_points,
        vfm_mask=vfm_mask,
    )
