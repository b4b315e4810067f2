"""The predicted occupancy marched along sensor rays: the depth of its first threshold crossing.

For the ground-truth-free depth figures (:mod:`queryocc_pl.metrics.depth_error`, which says why
the decoder and not the voxel grid, and the step): each ray ``o + s u`` of a sample's
``depth_rays`` is sampled at ``s = DEPTH_STEP_M, 2 DEPTH_STEP_M, ..., DEPTH_MAX_M`` at the
ray's time, the sensor origin counting as free (probability 0), and the first crossing of the
occupancy threshold is placed between two samples by :func:`first_crossing`.

The march runs in chunks of :data:`STEPS_PER_CHUNK` samples and decodes only the rays still
without a crossing: its cost follows the predicted depths (a near surface ends a ray early),
not the range. The decoder answers each query alone, so the chunking changes no result.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Final

import torch
from jaxtyping import Bool, Float
from torch import Tensor

from queryocc_pl.metrics.depth_error import DEPTH_MAX_M, DEPTH_STEP_M, first_crossing

#: Samples per ray decoded at a time (5 m at the 0.2 m step).
STEPS_PER_CHUNK: Final[int] = 25

#: occupancy probability at ``(b, q, 4)`` queries (x, y, z [m] in ego t0, t [s]) -> ``(b, q)``
Occupancy = Callable[[Tensor], Tensor]


def march_depths(
    occupancy: Occupancy,
    rays: Float[Tensor, "b drays 8"],
    active: Bool[Tensor, "b drays"],
    threshold: float,
    step_m: float = DEPTH_STEP_M,
    max_depth_m: float = DEPTH_MAX_M,
    steps_per_chunk: int = STEPS_PER_CHUNK,
) -> tuple[Float[Tensor, "b drays"], Bool[Tensor, "b drays"]]:
    """The predicted depth of every active ray: where the occupancy first exceeds ``threshold``.

    Args:
        occupancy: the model's occupancy on one batch's scenes.
        rays: ``depth_rays`` rows: origin xyz [m], unit direction, time [s], depth [m].
        active: the rays to march (the others keep ``max_depth_m``, not crossed).
        threshold: the occupancy threshold (``occ_threshold``).
        step_m, max_depth_m: the samples' spacing and the march's range.
        steps_per_chunk: samples per ray decoded at a time.

    Returns:
        ``depth_m`` (``max_depth_m`` where no crossing) and ``crossed``.
    """
    b, r, _ = rays.shape
    device = rays.device
    n_steps = round(max_depth_m / step_m)
    depth = torch.full((b, r), max_depth_m, dtype=torch.float32, device=device)
    crossed = torch.zeros(b, r, dtype=torch.bool, device=device)
    last_prob = torch.zeros(b, r, dtype=torch.float32, device=device)  # the origin is free
    todo = active.clone()
    for start in range(0, n_steps, steps_per_chunk):
        counts = todo.sum(dim=1)
        a = int(counts.max())
        if a == 0:
            break
        k = min(steps_per_chunk, n_steps - start)
        # each sample's rays still to march first (stable: in ray order), padded to the most
        order = torch.argsort((~todo).to(torch.int8), dim=1, stable=True)[:, :a]  # (b, a)
        live = torch.arange(a, device=device)[None, :] < counts[:, None]  # (b, a)
        chosen = rays.gather(1, order[..., None].expand(b, a, 8))  # (b, a, 8)
        steps = torch.arange(start, start + k + 1, dtype=torch.float64, device=device)
        depths_m = (steps * step_m).float()  # (k + 1,): the previous sample, then k new ones
        points = chosen[..., None, 0:3] + depths_m[1:, None] * chosen[..., None, 3:6]
        times = chosen[..., None, 6:7].expand(b, a, k, 1)
        queries = torch.cat([points, times], dim=-1).reshape(b, a * k, 4)
        prob = occupancy(queries).float().reshape(b, a, k)
        prob = torch.cat([last_prob.gather(1, order)[..., None], prob], dim=-1)  # (b, a, k + 1)
        hit_depth, hit = first_crossing(prob, depths_m, threshold)
        hit = hit & live
        depth.scatter_(1, order, torch.where(hit, hit_depth, depth.gather(1, order)))
        crossed.scatter_(1, order, hit | crossed.gather(1, order))
        last_prob.scatter_(1, order, prob[..., -1])
        todo.scatter_(1, order, live & ~hit)
    return depth, crossed
