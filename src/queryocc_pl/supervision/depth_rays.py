"""The rays of the ground-truth-free depth figures: a fixed subset of the input frame's points.

Validation and test score the predicted occupancy's depth along the input frame's (t = 0)
sensor rays (``queryocc_pl.metrics.depth_error``): its lidar points when lidar is a supervision
source and the frame has a sweep, else its pseudo points (the frame's draw of the pseudo depth,
lifted; beyond ``max_depth_m`` none; with the ``dynamic`` or ``voxel`` strategy that strategy's
draw). This
module draws :data:`EVAL_DEPTH_RAYS` of them per sample, uniformly without replacement, as rows
of the rendering rays' layout: origin xyz [m], unit direction xyz, time [s], depth [m] along the
ray (``|p - o|``; 0 = padding, where the frame has fewer points).

The draw has a generator of its own, seeded from the sample's seed: it takes nothing from the
supervision's generator, so the sample's queries and targets are those it had without the rays.
"""

from __future__ import annotations

from typing import Final

import torch
from jaxtyping import Float
from torch import Tensor

from queryocc_pl.supervision.point_cloud import PointCloud

#: Rays per evaluation sample (validation, test): 512 rays of each of the demo's 20 validation
#: samples give 10k rays per validation; marching them took about a tenth of the time of the
#: Occ3D voxel queries on the demo config (tiny model, CPU, a one-step checkpoint).
EVAL_DEPTH_RAYS: Final[int] = 512
#: Mixed into the sample's seed so the draw's stream differs from the supervision's.
_SEED_SALT: Final[int] = 0x5DEECE66D


def draw_depth_rays(cloud: PointCloud, n: int, sample_seed: int) -> Float[Tensor, "drays 8"]:
    """``n`` rays of ``cloud``'s points (the input frame's), uniformly without replacement.

    Args:
        cloud: the input frame's points with their sensor origins and times, ego t0.
        n: rays per sample; a cloud with fewer points gives all of them, then zero rows.
        sample_seed: the sample's seed (the supervision generator's ``initial_seed()``).

    Returns:
        ``(n, 8)`` float32 rows: origin xyz [m], unit direction, time [s], depth [m] (0 = none).
    """
    rays = torch.zeros(n, 8)
    offset = cloud.points_ego - cloud.origins_ego
    depth_m = offset.norm(dim=-1)
    usable = (depth_m > 0).nonzero().squeeze(1)  # a point at its sensor has no ray
    if usable.numel() == 0:
        return rays
    generator = torch.Generator().manual_seed((sample_seed ^ _SEED_SALT) % (2**63))
    index = usable[torch.randperm(usable.numel(), generator=generator)[:n]]
    k = index.numel()
    rays[:k, 0:3] = cloud.origins_ego[index]
    rays[:k, 3:6] = offset[index] / depth_m[index, None]
    rays[:k, 6] = cloud.time_s[index]
    rays[:k, 7] = depth_m[index]
    return rays
