"""Which pseudo-labelled pixels of a frame are supervised: uniform over all of them, anew per sample.

The paper lifts every pixel of every camera and subsamples 30k points per frame. Lifting
~8.6M pixels per nuScenes frame to keep 30k is the cost this module avoids without changing the
draw: each camera's depth map is read by windows of its fixed pseudo-random pixel order
(:mod:`queryocc_pl.formats.pixel_maps`), starting at a position drawn from the sample's generator. All
cameras are read to the same fraction of their pixels, so the valid pixels found are a uniform
sample of the frame's valid pixels (every valid pixel equally likely, whatever camera it is in);
the fraction grows until ``n_points`` valid pixels are found (or every pixel was read), and
``n_points`` of them are kept uniformly at random. A pixel is *valid* (a surface point) when its
depth is finite, positive and its ray no longer than ``max_depth_m``; a pixel whose ray is longer
is *far* (the sky, where a metric-depth model returns its far limit) and is collected alongside.

With ``whole=True`` every pixel is read (the dynamic and voxel strategies weigh all pixels).
The draw needs only the generator: the same seed gives the same pixels for a raster and a
shuffled cache.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from queryocc_pl.formats.pixel_maps import PixelMap

#: the first window reads this many times the pixels wanted (most pixels are valid)
FIRST_READ_FACTOR: float = 1.15


@dataclass
class CameraPixels:
    """Pixels of one camera's depth map (raster indices ``row * w + col`` of that map)."""

    camera: int
    pixel: np.ndarray
    depth_m: np.ndarray
    sem: np.ndarray | None = None

    def select(self, keep: np.ndarray) -> CameraPixels:
        sem = None if self.sem is None else self.sem[keep]
        return CameraPixels(self.camera, self.pixel[keep], self.depth_m[keep], sem)

    def __len__(self) -> int:
        return int(self.pixel.shape[0])


@dataclass
class FrameDraw:
    """One frame's drawn pixels.

    Attributes:
        surface: at most ``n_points`` valid pixels, per camera.
        far: the far pixels met in the same windows (at most ``n_points``), per camera.
        surface_seen, far_seen: valid and far pixels met in the windows: their ratio is the
            frame's share of far pixels (exact with ``whole``, else a uniform-sample estimate).
        pixels_read: pixels read (all cameras); pixels_total: pixels of all maps.
    """

    surface: list[CameraPixels]
    far: list[CameraPixels]
    surface_seen: int
    far_seen: int
    pixels_read: int
    pixels_total: int

    def estimated_counts(self) -> tuple[float, float]:
        """The frame's numbers of valid and far pixels, estimated from the windows."""
        scale = self.pixels_total / max(self.pixels_read, 1)
        return self.surface_seen * scale, self.far_seen * scale


def normalised_coords(
    pixel: np.ndarray, hw: tuple[int, int], intrinsics: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Row, column and the float32 normalised coordinates ``(x_n, y_n)`` of pixel centres given
    by raster index: ``K^-1 (u + 0.5, v + 0.5, 1) = (x_n, y_n, 1)`` (``K`` upper triangular with
    ``K[2] = (0, 0, 1)``, as every pinhole here; ``unproject``'s formula in numpy)."""
    row, col = np.divmod(pixel, hw[1])
    (fx, skew, cx), (_, fy, cy) = (intrinsics[0].tolist(), intrinsics[1].tolist())
    y_n = (row.astype(np.float32) + np.float32(0.5 - cy)) / np.float32(fy)
    x_n = (col.astype(np.float32) + np.float32(0.5 - cx) - np.float32(skew) * y_n) / np.float32(fx)
    return row, col, x_n, y_n


def ray_length_factor(pixel: np.ndarray, hw: tuple[int, int], intrinsics: np.ndarray) -> np.ndarray:
    """``|K^-1 (u + 0.5, v + 0.5, 1)|`` per raster index: ray length per metre of z-depth."""
    _, _, x_n, y_n = normalised_coords(pixel, hw, intrinsics)
    return np.sqrt(1.0 + x_n * x_n + y_n * y_n)


def select_parts(parts: list[CameraPixels], keep: np.ndarray) -> list[CameraPixels]:
    """``parts`` restricted by one boolean mask over their concatenation."""
    out, first = [], 0
    for part in parts:
        out.append(part.select(keep[first : first + len(part)]))
        first += len(part)
    return out


def _merge(parts: list[CameraPixels]) -> list[CameraPixels]:
    """One part per camera (in camera order), the pixels of its parts concatenated."""
    by_camera: dict[int, list[CameraPixels]] = {}
    for part in parts:
        by_camera.setdefault(part.camera, []).append(part)
    merged = []
    for camera in sorted(by_camera):
        group = by_camera[camera]
        if len(group) == 1:
            merged.append(group[0])
            continue
        sems = [p.sem for p in group]
        merged.append(
            CameraPixels(
                camera,
                np.concatenate([p.pixel for p in group]),
                np.concatenate([p.depth_m for p in group]),
                None if any(x is None for x in sems) else np.concatenate(sems),  # type: ignore[arg-type]
            )
        )
    return merged


def _choose(parts: list[CameraPixels], n: int, generator: torch.Generator) -> list[CameraPixels]:
    """``n`` of the pixels of ``parts`` uniformly without replacement (all of them if fewer)."""
    total = sum(len(p) for p in parts)
    if total <= n:
        return parts
    keep = np.zeros(total, dtype=bool)
    keep[torch.randperm(total, generator=generator)[:n].numpy()] = True
    return select_parts(parts, keep)


def draw_frame_pixels(
    depth: Sequence[PixelMap | None],
    intrinsics: Sequence[np.ndarray],
    n_points: int,
    generator: torch.Generator,
    max_depth_m: float = math.inf,
    semantics: Sequence[PixelMap | None] | None = None,
    whole: bool = False,
) -> FrameDraw:
    """Draw ``n_points`` of the valid pixels of a frame's cameras, uniformly (see the module).

    Args:
        depth: per camera the depth map (metres, z-depth; 0 / non-finite = none) or None.
        intrinsics: per camera ``(3, 3)`` intrinsics of its depth map's resolution.
        n_points: valid pixels kept.
        generator: the sample's randomness (window starts and the final choice).
        max_depth_m: rays longer than this are far pixels, not surface points.
        semantics: per camera a semantic map of the *same size* as its depth map (read at the
            same pixels) or None.
        whole: read every pixel (the surface is then all valid pixels, not ``n_points``).
    """
    cams = [c for c, d in enumerate(depth) if d is not None]
    sizes = {c: depth[c].hw[0] * depth[c].hw[1] for c in cams}  # type: ignore[union-attr]
    total = sum(sizes.values())
    u = torch.rand(len(cams), generator=generator, dtype=torch.float64).tolist()
    starts = {c: min(int(u_c * sizes[c]), sizes[c] - 1) for c, u_c in zip(cams, u, strict=True)}
    read = dict.fromkeys(cams, 0)
    surface: list[CameraPixels] = []
    far: list[CameraPixels] = []
    n_surface = n_far = 0
    fraction = 1.0 if whole or total == 0 else min(1.0, FIRST_READ_FACTOR * n_points / total)
    while total:
        for c in cams:
            target = sizes[c] if fraction >= 1.0 else min(sizes[c], math.ceil(fraction * sizes[c]))
            count = target - read[c]
            if count <= 0:
                continue
            depth_map = depth[c]
            assert depth_map is not None
            pixel, z = depth_map.take(starts[c] + read[c], count)
            sem_map = semantics[c] if semantics is not None else None
            sem = sem_map.take(starts[c] + read[c], count)[1] if sem_map is not None else None
            read[c] = target
            z = z.astype(np.float32)
            valid = np.flatnonzero((z > 0) & (z < np.inf))  # NaN fails both
            if math.isfinite(max_depth_m):
                length = z[valid] * ray_length_factor(pixel[valid], depth_map.hw, intrinsics[c])
                is_far = length > max_depth_m
                near, beyond = valid[~is_far], valid[is_far]
            else:
                near, beyond = valid, valid[:0]
            for index, out in ((near, surface), (beyond, far)):
                out.append(
                    CameraPixels(c, pixel[index], z[index], None if sem is None else sem[index])
                )
            n_surface += len(near)
            n_far += len(beyond)
        if fraction >= 1.0 or n_surface >= n_points:
            break
        rate = n_surface / max(sum(read.values()), 1)
        needed = FIRST_READ_FACTOR * n_points / (rate * total) if rate > 0 else fraction * 8
        fraction = min(1.0, max(needed, fraction * 1.25))
    surface, far = _merge(surface), _merge(far)
    kept = surface if whole else _choose(surface, n_points, generator)
    return FrameDraw(
        surface=kept,
        far=_choose(far, n_points, generator),
        surface_seen=n_surface,
        far_seen=n_far,
        pixels_read=sum(read.values()),
        pixels_total=total,
    )
