"""What a sample is trained on, for the 3D viewer: its 4D queries, the points and the ray origins.

The dataset's sample holds the queries and their targets but not the point cloud they were made
from. :func:`capture_supervision` therefore builds the sample through the dataset itself (the one
of the config's datamodule, so it *is* the training supervision: same window, pseudo-label cache,
subsampling and seed) while recording two values the builder computes on the way:

* the window's :class:`~queryocc_pl.supervision.builder.FrameObservation` list, handed to
  :func:`~queryocc_pl.supervision.builder.build_supervision` (camera centres of every frame);
* the :class:`~queryocc_pl.supervision.point_cloud.PointCloud` handed to
  :func:`~queryocc_pl.supervision.generate_queries`: every point with its ray origin and time.

Both are read by wrapping those two functions for the duration of one ``dataset[position]`` call
(single-threaded; nothing else runs meanwhile), never by re-implementing the builder. A point is a
pseudo (camera) point when its origin is a camera centre of the window, else a lidar point.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import torch
from jaxtyping import Bool, Float32, Int64

from queryocc_pl.data import keyframe_dataset
from queryocc_pl.data.batch import BadSample, QueryOccSample
from queryocc_pl.supervision import builder

#: an origin this close to a camera centre is that camera's: pseudo points start there (up to the
#: float32 rounding of the window's poses, below a millimetre); a lidar sits decimetres away
CAMERA_ORIGIN_TOLERANCE_M: Final[float] = 0.05
#: origins closer than this are one origin in the view
ORIGIN_MERGE_M: Final[float] = 0.01


@dataclass(frozen=True)
class SupervisionView:
    """One sample's supervision, in the ego frame at t0.

    Attributes:
        queries: ``(q, 4)`` x, y, z [m] and t [s] of every query.
        occ: ``(q,)`` 1 occupied (positive) / 0 free (negative).
        points_ego: ``(p, 3)`` the surface points the queries were made from, metres.
        points_time_s: ``(p,)`` capture time of each point minus t0.
        points_sem: ``(p,)`` trained class id, -1 unknown.
        points_lidar: ``(p,)`` True for lidar points, False for pseudo (camera) points.
        origins_ego: ``(k, 3)`` the distinct ray origins (sensor centres), metres.
    """

    queries: Float32[np.ndarray, "q 4"]
    occ: Float32[np.ndarray, " q"]
    points_ego: Float32[np.ndarray, "p 3"]
    points_time_s: Float32[np.ndarray, " p"]
    points_sem: Int64[np.ndarray, " p"]
    points_lidar: Bool[np.ndarray, " p"]
    origins_ego: Float32[np.ndarray, "k 3"]

    @property
    def num_points(self) -> int:
        return int(self.points_ego.shape[0])


@contextlib.contextmanager
def _recording_builder() -> Iterator[dict[str, Any]]:
    """Wrap ``build_supervision`` (as the datasets call it) and ``generate_queries`` (as the
    builder calls it) so that their inputs are recorded; restored on exit."""
    seen: dict[str, Any] = {}
    build = keyframe_dataset.build_supervision
    generate = builder.generate_queries

    def recording_build(frames: list[builder.FrameObservation], *args: Any, **kwargs: Any) -> Any:
        seen["frames"] = list(frames)
        return build(frames, *args, **kwargs)

    def recording_generate(cloud: Any, *args: Any, **kwargs: Any) -> Any:
        seen["cloud"] = cloud
        return generate(cloud, *args, **kwargs)

    keyframe_dataset.build_supervision = recording_build  # type: ignore[assignment]
    builder.generate_queries = recording_generate  # type: ignore[assignment]
    try:
        yield seen
    finally:
        keyframe_dataset.build_supervision = build  # type: ignore[assignment]
        builder.generate_queries = generate  # type: ignore[assignment]


def capture_supervision(dataset: Any, position: int) -> tuple[QueryOccSample, SupervisionView]:
    """``dataset[position]`` and the supervision it was built from.

    Args:
        dataset: a :class:`~queryocc_pl.data.keyframe_dataset.KeyframeDataset` (the config's).
        position: the item (index into ``dataset.items``).

    Raises:
        ValueError: the item is unreadable (the dataset's own error) or the dataset does not
            build its supervision through ``build_supervision``.
    """
    with _recording_builder() as seen:
        sample = dataset[position]
    if isinstance(sample, BadSample):
        raise ValueError(f"sample {sample.token} is unreadable: {sample.error}")
    if "frames" not in seen or "cloud" not in seen:
        raise ValueError(
            f"{type(dataset).__name__}: the sample was not built through build_supervision / "
            "generate_queries, so its supervision cannot be shown"
        )
    cloud = seen["cloud"]
    centres = torch.cat([f.ego_SE3_cam[:, :3, 3].float() for f in seen["frames"]])
    origins = cloud.origins_ego.float()
    if len(centres) and len(origins):
        from_camera = torch.cdist(origins, centres).amin(dim=1) < CAMERA_ORIGIN_TOLERANCE_M
    else:
        from_camera = torch.zeros(len(origins), dtype=torch.bool)
    merged = np.unique(np.round(origins.numpy() / ORIGIN_MERGE_M).astype(np.int64), axis=0)
    view = SupervisionView(
        queries=sample.queries.numpy().astype(np.float32),
        occ=sample.occ.numpy().astype(np.float32),
        points_ego=cloud.points_ego.float().numpy(),
        points_time_s=cloud.time_s.float().numpy(),
        points_sem=cloud.sem.long().numpy(),
        points_lidar=(~from_camera).numpy(),
        origins_ego=(merged * ORIGIN_MERGE_M).astype(np.float32).reshape(-1, 3),
    )
    return sample, view
