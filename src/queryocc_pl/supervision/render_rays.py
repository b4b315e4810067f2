"""Camera rays of the rendering supervision, drawn from a sample's pseudo points.

The rendering baseline (supplement "Rendering Supervision Details") supervises per camera pixel;
its pixels here are a uniform subset of the pseudo points the query supervision draws (every
valid pixel of every camera of the window equally likely, :mod:`.pixel_draw`), so both modes see
the same pixels and labels. A pseudo point ``p`` observed from camera centre ``o`` at time ``t``
is the ray ``o + s * (p - o) / |p - o|`` with depth target ``|p - o|`` (metres along the ray),
its semantic id and VFM feature. Pixels beyond ``max_depth_m`` (the sky) give no ray.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from queryocc_pl.supervision.point_cloud import PointCloud


@dataclass(frozen=True)
class RenderRays:
    """``n`` rays: ``rays`` (n, 8) = origin xyz [m], unit direction xyz, time [s], depth target
    [m] (0 = no target, only when the window had no point at all); ``sem`` (n,) trained ids (-1
    none); ``vfm`` (n, d) and ``vfm_mask`` (n,) when the points carry features."""

    rays: Float[Tensor, "rend 8"]
    sem: Int[Tensor, " rend"]
    vfm: Float[Tensor, "rend f"] | None = None
    vfm_mask: Bool[Tensor, " rend"] | None = None


def draw_render_rays(cloud: PointCloud, n: int, generator: torch.Generator) -> RenderRays:
    """``n`` rays of ``cloud``'s points, uniformly without replacement (with replacement when
    the cloud has fewer than ``n``; zero rays with no target when it is empty)."""
    p = len(cloud)
    if p == 0:
        return RenderRays(rays=torch.zeros(n, 8), sem=torch.full((n,), -1, dtype=torch.int64))
    if p >= n:
        index = torch.randperm(p, generator=generator)[:n]
    else:
        index = torch.randint(0, p, (n,), generator=generator)
    origins = cloud.origins_ego[index]
    offset = cloud.points_ego[index] - origins
    depth_m = offset.norm(dim=-1)
    direction = offset / depth_m.clamp(min=1e-6)[:, None]
    rays = torch.cat([origins, direction, cloud.time_s[index, None], depth_m[:, None]], dim=1)
    vfm = vfm_mask = None
    if cloud.vfm is not None:
        vfm = cloud.vfm[index]
        vfm_mask = (
            cloud.vfm_mask[index] if cloud.vfm_mask is not None else torch.ones(n, dtype=torch.bool)
        )
    return RenderRays(rays=rays.float(), sem=cloud.sem[index], vfm=vfm, vfm_mask=vfm_mask)
