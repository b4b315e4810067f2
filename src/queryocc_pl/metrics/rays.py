"""RayIoU rays: the protocol's lidar-like ray directions and a vectorised voxel traversal.

RayIoU (SparseOcc) casts 14040 rays from each origin through a predicted and a ground-truth
Occ3D grid and compares what each ray hits first. The reference is a CUDA/C++ extension
(Amanatides-Woo DDA, one thread per ray); this module reproduces it ray for ray in plain torch,
on CPU or CUDA, walking all rays of a sample at once and shrinking the active set as rays finish.

Reproduction notes (why the arithmetic looks the way it does):

* Origins are promoted to float64 whatever dtype the caller passes: the reference's origins are
  float64 numpy arrays, so its conversion to voxel units runs in float64 (float32 ray directions
  plus float64 origins, minus a float32 lower corner, divided by a float32 voxel size, all
  promoted to float64), then casts to float32; float32 origins no longer get float32
  arithmetic, which moved rays across voxel boundaries. The walk itself runs in float64, like
  the extension.
* The start voxel is C's ``int()`` (truncation towards zero), and the axis choice uses strict
  ``<`` comparisons with Z winning every tie, then Y over X.
* A ray's distance is the traversal parameter at which it leaves its hit voxel (voxel units),
  stored as float32 and scaled by the voxel size in float32, as the reference stores it.
* A ray that never enters the grid within ``MAX_DDA_ITERATIONS`` gets the reference's defaults:
  voxel (0, 0, 0) and distance -1 voxel.
* The ray length uses a correctly rounded square root and a true element-wise division (torch's
  CPU float64 ``sqrt`` can be one ulp off, and division by a one-element tensor becomes a
  reciprocal multiply); either would move exact voxel-boundary ties.
* The walk is identical on CPU and CUDA (same float64 operations in the same order).
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Final

import numpy as np
import torch
from jaxtyping import Bool, Float, Int, Integer
from torch import Tensor

from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid

#: Pitch k = 0..9 is ``-(pi/2 - atan(k + 1))``; then constant steps until the last is >= this.
RAY_BASE_PITCH_COUNT: Final[int] = 10
RAY_MAX_PITCH_RAD: Final[float] = 0.21
#: Azimuths 0, 1, ..., 359 degrees.
RAY_AZIMUTHS_DEG: Final[int] = 360
#: The reference stops a ray after this many traversal steps (it runs one more iteration).
MAX_DDA_ITERATIONS: Final[int] = 1001

# Cell codes of the traversal grid: bit b is set where grid b is occupied, and a one-voxel
# border with _OUTSIDE_BIT marks "left the grid" (a ray moves one voxel per step, so it cannot
# jump past the border). One uint8 code serves up to 7 grids walked together.
MAX_GRIDS_PER_WALK: Final[int] = 7
_OUTSIDE_BIT: Final[int] = 128
# Stands in for the reference's DBL_MAX on axes the ray does not move along: every comparison
# with a real traversal parameter gives the same answer, and unlike inf, 0 * _BIG is 0.
_BIG: Final[float] = 1e300


def lidar_ray_pitches_rad() -> tuple[float, ...]:
    """The protocol's 39 pitch angles in radians, lowest first (Python float arithmetic)."""
    pitches = [-(math.pi / 2 - math.atan(k + 1)) for k in range(RAY_BASE_PITCH_COUNT)]
    while pitches[-1] < RAY_MAX_PITCH_RAD:
        pitches.append(pitches[-1] + (pitches[-1] - pitches[-2]))
    return tuple(pitches)


@lru_cache(maxsize=1)
def _lidar_ray_directions_cpu() -> Tensor:
    # Scalar numpy float64 trigonometry, one ray at a time: array ufuncs may take SIMD paths
    # whose last bit differs, and the float32 directions must equal the reference's bit for bit.
    rows = []
    for pitch in lidar_ray_pitches_rad():
        for azimuth_deg in np.arange(0, RAY_AZIMUTHS_DEG, 1):
            azimuth = np.deg2rad(azimuth_deg)
            rows.append(
                (np.cos(pitch) * np.cos(azimuth), np.cos(pitch) * np.sin(azimuth), np.sin(pitch))
            )
    return torch.from_numpy(np.array(rows, dtype=np.float32))


def lidar_ray_directions(device: torch.device | str | None = None) -> Float[Tensor, "r 3"]:
    """Unit ray directions of the protocol, float32, pitch-major then azimuth (r = 39 * 360).

    Direction = ``(cos p cos a, cos p sin a, sin p)`` computed in float64, stored as float32.
    Computed once on the CPU (about 50 ms) and cached.
    """
    return _lidar_ray_directions_cpu().to(device)


def rays_to_voxel_units(
    origins_m: Float[Tensor, "k 3"],
    directions: Float[Tensor, "r 3"],
    grid: VoxelGrid = OCC3D_GRID,
) -> tuple[Float[Tensor, "k 3"], Float[Tensor, "k r 3"]]:
    """Origins and ray end points (origin + direction, metres, ego frame) in voxel units.

    The origins are promoted to float64 (the reference's dtype) and the arithmetic runs in
    float64 whatever their dtype, then casts to float32, as the reference does; float32 and
    float64 origins of the same values give the same bits.

    Returns:
        ``origin_v`` (k, 3) and ``end_v`` (k, r, 3), float32, voxel units from the lower corner.
    """
    if origins_m.ndim != 2 or origins_m.shape[-1] != 3:
        raise ValueError(f"origins_m: expected shape (k, 3), got {tuple(origins_m.shape)}")
    if not origins_m.is_floating_point():
        raise TypeError(f"origins_m: expected a float tensor, got {origins_m.dtype}")
    device = origins_m.device
    origins_m = origins_m.to(torch.float64)  # exact for every float dtype
    lower = torch.tensor(grid.lower_m, dtype=torch.float32, device=device)
    scale = torch.tensor([grid.voxel_size_m] * 3, dtype=torch.float32, device=device)
    directions = directions.to(device=device, dtype=torch.float32)
    ends_m = directions[None, :, :] + origins_m[:, None, :]
    origin_v = ((origins_m - lower) / scale).float()
    end_v = ((ends_m - lower) / scale).float()
    return origin_v, end_v


def _ieee_sqrt(x: Float[Tensor, " rays"]) -> Float[Tensor, " rays"]:
    """Correctly rounded float64 square root, as C's ``sqrt`` in the reference.

    torch's CPU ``sqrt`` for float64 (a vector-math library path) can be one ulp off, which
    moves voxel-boundary ties; numpy uses the hardware instruction. CUDA's double ``sqrt`` is
    correctly rounded.
    """
    if x.device.type == "cpu":
        return torch.from_numpy(np.sqrt(x.numpy()))
    return torch.sqrt(x)


def _cell_codes(occupied: Bool[Tensor, "g x y z"]) -> Tensor:
    """Flat uint8 codes of the padded grid, plus one trailing "sink" cell (code 0)."""
    g, nx, ny, nz = occupied.shape
    weights = (1 << torch.arange(g, device=occupied.device)).view(g, 1, 1, 1)
    bits = (occupied.to(torch.int64) * weights).sum(dim=0).to(torch.uint8)
    padded = torch.full(
        (nx + 2, ny + 2, nz + 2), _OUTSIDE_BIT, dtype=torch.uint8, device=occupied.device
    )
    padded[1:-1, 1:-1, 1:-1] = bits
    sink = torch.zeros(1, dtype=torch.uint8, device=occupied.device)
    return torch.cat((padded.reshape(-1), sink))


def traverse_first_hits(
    occupied: Bool[Tensor, "g x y z"],
    origin_v: Float[Tensor, "rays 3"],
    end_v: Float[Tensor, "rays 3"],
) -> tuple[Float[Tensor, "g rays"], Int[Tensor, "g rays 3"]]:
    """Walk m rays through g grids at once and return what each ray hits first in each grid.

    The voxel sequence of a ray depends only on its origin and direction, so the g grids (e.g.
    prediction and ground truth) share one walk; a ray stops once every grid has its hit.

    Args:
        occupied: g occupancy grids indexed ``[g, ix, iy, iz]`` (g <= 7).
        origin_v: ray origins in voxel units (float32, as the reference receives them).
        end_v: a second point on each ray in voxel units (float32); only its direction matters.

    Returns:
        ``distance_v``: float64 (g, m), traversal parameter (voxel units along the unit
        direction) at which the ray leaves its hit voxel in each grid: the first occupied voxel,
        else the last voxel inside the grid; -1 where the ray never entered the grid.
        ``voxel``: int64 (g, m, 3), ``[ix, iy, iz]`` of that voxel ((0, 0, 0) if never entered).
    """
    if occupied.ndim != 4 or occupied.dtype != torch.bool:
        raise ValueError(
            f"occupied: expected a bool tensor (g, x, y, z), got {occupied.dtype} "
            f"{tuple(occupied.shape)}"
        )
    g, nx, ny, nz = occupied.shape
    if not 1 <= g <= MAX_GRIDS_PER_WALK:
        raise ValueError(f"occupied: at most {MAX_GRIDS_PER_WALK} grids per walk, got {g}")
    m = origin_v.shape[0]
    if origin_v.shape != (m, 3) or end_v.shape != (m, 3):
        raise ValueError(
            f"origin_v, end_v: expected (m, 3) each, got {tuple(origin_v.shape)}, "
            f"{tuple(end_v.shape)}"
        )
    device = occupied.device
    codes = _cell_codes(occupied)
    sink = codes.numel() - 1
    stride = torch.tensor([(ny + 2) * (nz + 2), nz + 2, 1], dtype=torch.int64, device=device)
    shape = torch.tensor([nx, ny, nz], dtype=torch.int64, device=device)
    all_bits = (1 << g) - 1

    # Set-up in float64 from the float32 inputs, operation for operation as the reference.
    o = origin_v.to(device=device).double()
    ray = end_v.to(device=device).double() - o
    length = _ieee_sqrt(ray[:, 0] * ray[:, 0] + ray[:, 1] * ray[:, 1] + ray[:, 2] * ray[:, 2])
    # A materialised divisor: torch turns division by a one-element operand into multiplication
    # by its reciprocal, which can differ from the reference's division in the last bit.
    d = ray / length[:, None].expand(m, 3).contiguous()
    voxel = origin_v.to(device=device).long()  # C int(): truncation towards zero
    step = torch.where(d >= 0, 1, -1).to(torch.int64)
    moving = d != 0
    t_max = torch.where(moving, ((voxel + (step > 0).long()).double() - o) / d, _BIG)
    t_delta = torch.where(moving, step.double() / d, _BIG)

    # Defaults are the reference's "never entered": distance -1 at voxel (0, 0, 0).
    out_distance = torch.full((g, m), -1.0, dtype=torch.float64, device=device)
    out_lin = torch.full((g, m), int(stride.sum()), dtype=torch.int64, device=device)

    inside = ((voxel >= 0) & (voxel < shape)).all(dim=1)
    start_iteration = torch.zeros(m, dtype=torch.int64, device=device)
    outside_ids = (~inside).nonzero().squeeze(1)
    if outside_ids.numel() > 0:
        # Origins are filtered to the grid, so this is rare and may be slow and simple.
        entered_voxel, entered_t_max, entered_iteration, entered_ids = _enter_from_outside(
            outside_ids, voxel, step, t_max, t_delta, shape
        )
        voxel[entered_ids] = entered_voxel
        t_max[entered_ids] = entered_t_max
        start_iteration[entered_ids] = entered_iteration
        inside[entered_ids] = True

    # Per-ray state of the walk, one contiguous tensor per axis (column views are slow).
    ids = inside.nonzero().squeeze(1)
    lin = ((voxel[ids] + 1) * stride).sum(dim=1)
    tx, ty, tz = (t.contiguous() for t in t_max[ids].T)
    dtx, dty, dtz = (t.contiguous() for t in t_delta[ids].T)
    sx, sy, sz = (s.contiguous() for s in (step[ids] * stride).T)
    start = start_iteration[ids]
    max_start = int(start.max()) if ids.numel() > 0 else 0
    need = torch.full_like(lin, all_bits, dtype=torch.uint8)  # grids still without a hit
    code = codes.take(lin)
    walk_pass = 0
    frozen = 0
    while ids.numel() > 0:
        # Amanatides-Woo step with the reference's ties: Z beats Y beats X. The chosen tMax is
        # the minimum, and it is the exit distance of the current voxel.
        exit_v = torch.minimum(torch.minimum(tx, ty), tz)
        choose_z = tz == exit_v
        choose_y = (ty == exit_v) & ~choose_z
        choose_x = ~(choose_y | choose_z)
        tx = torch.where(choose_x, tx + dtx, tx)
        ty = torch.where(choose_y, ty + dty, ty)
        tz = torch.where(choose_z, tz + dtz, tz)
        next_lin = lin + torch.where(choose_x, sx, torch.where(choose_y, sy, sz))
        next_code = codes.take(next_lin)
        hit = code & need
        event = hit | (next_code & _OUTSIDE_BIT)
        if walk_pass >= MAX_DDA_ITERATIONS - 1 - max_start:
            # The reference's step budget: the last recorded voxel ends the ray like an exit.
            capped = (start + walk_pass) >= MAX_DDA_ITERATIONS - 1
            event = event | (capped.to(torch.uint8) * _OUTSIDE_BIT)
        events = event.nonzero().squeeze(1)
        if events.numel() > 0:
            leaving = (event[events] & _OUTSIDE_BIT) != 0
            record = torch.where(leaving, need[events], hit[events])
            rays, exits, lins = ids[events], exit_v[events], lin[events]
            for b in range(g):
                chosen = ((record >> b) & 1).bool()
                out_distance[b, rays[chosen]] = exits[chosen]
                out_lin[b, rays[chosen]] = lins[chosen]
            still_needed = need[events] & ~record
            need[events] = still_needed
            done = events[still_needed == 0]
            if done.numel() > 0:
                # Park finished rays on the sink cell until the next compaction.
                sx[done] = 0
                sy[done] = 0
                sz[done] = 0
                next_lin[done] = sink
                next_code[done] = 0
                frozen += done.numel()
        lin, code = next_lin, next_code
        walk_pass += 1
        if frozen * 4 > ids.numel():
            keep = (need != 0).nonzero().squeeze(1)
            ids, lin, code, need, start = ids[keep], lin[keep], code[keep], need[keep], start[keep]
            tx, ty, tz, dtx, dty, dtz = (
                tx[keep],
                ty[keep],
                tz[keep],
                dtx[keep],
                dty[keep],
                dtz[keep],
            )
            sx, sy, sz = sx[keep], sy[keep], sz[keep]
            frozen = 0

    padded_voxel = torch.stack(
        (out_lin // stride[0], (out_lin % stride[0]) // stride[1], out_lin % stride[1]), dim=-1
    )
    return out_distance, padded_voxel - 1


def _enter_from_outside(
    ids: Int[Tensor, " sel"],
    voxel0: Int[Tensor, "rays 3"],
    step: Int[Tensor, "rays 3"],
    t_max: Float[Tensor, "rays 3"],
    t_delta: Float[Tensor, "rays 3"],
    shape: Int[Tensor, " 3"],
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Advance rays that start outside the grid until they enter it.

    Returns ``(voxel, t_max, iterations, ids)`` of the rays that entered: their state at the
    first voxel inside and the number of reference iterations already spent. Rays that never
    enter are left out (they keep the "never entered" defaults).
    """
    device = voxel0.device
    voxel = voxel0[ids]
    tm = t_max[ids]
    td = t_delta[ids]
    st = step[ids]
    entered: list[tuple[Tensor, Tensor, Tensor, Tensor]] = []
    iteration = 0
    while ids.numel() > 0:
        tx, ty, tz = tm[:, 0], tm[:, 1], tm[:, 2]
        exit_v = torch.minimum(torch.minimum(tx, ty), tz)
        choose_z = tz == exit_v
        choose_y = (ty == exit_v) & ~choose_z
        choose_x = ~(choose_y | choose_z)
        choice = torch.stack((choose_x, choose_y, choose_z), dim=1)
        tm = torch.where(choice, tm + td, tm)
        voxel = voxel + choice.long() * st
        iteration += 1
        if iteration >= MAX_DDA_ITERATIONS:
            break  # the reference stops before recording a voxel entered this late
        inside = ((voxel >= 0) & (voxel < shape)).all(dim=1)
        if bool(inside.any()):
            count = int(inside.sum())
            entered.append(
                (
                    voxel[inside],
                    tm[inside],
                    torch.full((count,), iteration, dtype=torch.int64, device=device),
                    ids[inside],
                )
            )
        # Outside along an axis that the ray does not move towards: it can never enter.
        static = td >= _BIG
        never = (
            ((voxel < 0) & (static | (st < 0))) | ((voxel >= shape) & (static | (st > 0)))
        ).any(dim=1)
        keep = ~inside & ~never
        ids, voxel, tm, td, st = ids[keep], voxel[keep], tm[keep], td[keep], st[keep]
    if not entered:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return (
            torch.zeros(0, 3, dtype=torch.int64, device=device),
            torch.zeros(0, 3, dtype=torch.float64, device=device),
            empty,
            empty,
        )
    parts = list(zip(*entered, strict=False))
    return tuple(torch.cat(p) for p in parts)  # type: ignore[return-value]


def cast_rays(
    labels: Integer[Tensor, "g x y z"],
    origins_m: Float[Tensor, "k 3"],
    directions: Float[Tensor, "r 3"] | None = None,
    grid: VoxelGrid = OCC3D_GRID,
    free_label: int = 17,
) -> tuple[Int[Tensor, "g k r"], Float[Tensor, "g k r"]]:
    """Cast every ray from every origin through g label grids (e.g. prediction and GT).

    Args:
        labels: g integer label grids ``[g, ix, iy, iz]`` (g <= 7); ``free_label`` is free.
        origins_m: k ray origins, metres, ego frame (any float dtype, promoted to float64;
            see module notes).
        directions: r unit directions (float32); defaults to :func:`lidar_ray_directions`.
        grid: the voxel grid the labels live on.
        free_label: label of free space; every other label is occupied.

    Returns:
        ``label`` int64 (g, k, r): label of each ray's hit voxel, and ``distance_m`` float32
        (g, k, r): distance from the origin to where the ray leaves that voxel, metres.
    """
    if labels.ndim != 4 or tuple(labels.shape[1:]) != tuple(grid.shape):
        raise ValueError(
            f"labels: expected shape (g, {', '.join(map(str, grid.shape))}), "
            f"got {tuple(labels.shape)}"
        )
    device = labels.device
    if directions is None:
        directions = lidar_ray_directions(device)
    origins_m = origins_m.to(device)
    g = labels.shape[0]
    k, r = origins_m.shape[0], directions.shape[0]
    origin_v, end_v = rays_to_voxel_units(origins_m, directions, grid)
    distance_v, voxel = traverse_first_hits(
        labels != free_label,
        origin_v[:, None, :].expand(k, r, 3).reshape(-1, 3),
        end_v.reshape(-1, 3),
    )
    grid_index = torch.arange(g, device=device)[:, None]
    hit_label = labels[grid_index, voxel[..., 0], voxel[..., 1], voxel[..., 2]].long()
    # float32 storage, then a float32 scale, as the reference's distance tensor.
    distance_m = distance_v.to(torch.float32) * grid.voxel_size_m
    return hit_label.reshape(g, k, r), distance_m.reshape(g, k, r)
