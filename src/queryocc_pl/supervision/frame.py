"""One frame of a sample's temporal window as the supervision sources read it.

Every datamodule turns the frames of a window into :class:`FrameObservation`s (calibration and
poses already in ego t0, plus whatever pseudo-labels and lidar the dataset has); the pseudo-point
source (:mod:`.pseudo_points`) and the lidar source (:mod:`.lidar_points`) read them, and
:func:`~queryocc_pl.supervision.builder.build_supervision` assembles the sample from both.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from torch import Tensor

from queryocc_pl.formats.pixel_maps import PixelMap, RasterPixelMap
from queryocc_pl.geometry import scale_crop_intrinsics


@dataclass
class FrameObservation:
    """One frame of the window, all geometry already in ego t0.

    Attributes:
        time_s: the frame's reference time minus t0.
        ego_SE3_cam: ``(n, 4, 4)`` camera -> ego t0 at each camera's capture time.
        intrinsics: ``(n, 3, 3)`` of the stored (full-size) images, px.
        image_hw: per camera ``(h, w)`` of the stored images.
        cam_time_s: ``(n,)`` capture time minus t0.
        depth_m, semantics: per camera a pseudo-label map (any resolution): an ``(h, w)`` array
            or a :class:`~queryocc_pl.formats.pixel_maps.PixelMap` (the cache's opened entries, read
            by windows), or None. Semantics read at the drawn pixels need the depth's size;
            another size is looked up by position.
        vfm: per camera ``(h, w, f)`` features or None.
        lidar_points: ``(p, 3)`` lidar points in ego t0, or None.
        lidar_origin: ``(3,)`` or ``(p, 3)`` lidar origin(s) in ego t0.
        lidar_time_s: the sweep's time minus t0.
    """

    time_s: float
    ego_SE3_cam: Tensor
    intrinsics: Tensor
    image_hw: list[tuple[int, int]]
    cam_time_s: Tensor
    depth_m: list[np.ndarray | PixelMap | None] = field(default_factory=list)
    semantics: list[np.ndarray | PixelMap | None] = field(default_factory=list)
    vfm: list[np.ndarray | None] = field(default_factory=list)
    lidar_points: Tensor | None = None
    lidar_origin: Tensor | None = None
    lidar_time_s: float = 0.0


def map_intrinsics(
    intrinsics: Tensor, image_hw: tuple[int, int], map_hw: tuple[int, int]
) -> Tensor:
    """Intrinsics of a map stored at ``map_hw`` for an image of ``image_hw``.

    Args:
        intrinsics: ``(3, 3)`` of the image, px.
        image_hw: ``(h, w)`` of the image, px.
        map_hw: ``(h, w)`` of the map, px.

    Returns:
        ``(3, 3)`` of the map, px.
    """
    return scale_crop_intrinsics(intrinsics, map_hw[1] / image_hw[1], map_hw[0] / image_hw[0])


def as_pixel_map(name: str, value: object) -> PixelMap | None:
    """A frame's map entry as a :class:`PixelMap` (arrays and tensors are wrapped).

    Args:
        name: names the entry in error messages.
        value: an ``(h, w)`` array or tensor, a :class:`PixelMap`, or None.

    Raises:
        ValueError: on an array that is not ``(h, w)``.
    """
    if value is None:
        return None
    if isinstance(value, Tensor):
        value = value.cpu().numpy()
    if isinstance(value, np.ndarray):
        if value.ndim != 2:  # the cache reader checks its entries; this guards other callers
            raise ValueError(f"{name}: expected a (h, w) map, got shape {tuple(value.shape)}")
        return RasterPixelMap(value)
    return value  # type: ignore[return-value]
