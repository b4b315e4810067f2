"""The temporal window: adjacent frames (t-3 .. t+3) expressed in the ego frame at t0.

A sample supervises frames around its keyframe t0 (paper: 3 back, 3 forward). Each frame's cloud
is built in that frame's ego (sources), then moved here with

    ego_t0_SE3_ego_t = inv(global_SE3_ego_t0) @ global_SE3_ego_t

(points AND sensor origins: the free rays move with them), and its times are re-referenced to t0,
so the query time is ``capture time - t0``. Static geometry from every frame then coincides in
ego t0; moving objects do not, which is what the time coordinate of a query is for.

Times: timestamps are integers (nanoseconds) and are subtracted as integers before becoming
float seconds; a cloud's ``time_s`` is relative to its own frame's capture (0 for pseudo clouds,
the per-point sweep offset for lidar), and :func:`move_to_t0` adds ``capture - t0``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor

from queryocc_pl.geometry import se3_inverse
from queryocc_pl.supervision.point_cloud import PointCloud

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class TemporalWindow:
    """Which frame offsets around the keyframe supervise a sample.

    Attributes:
        offsets: frame offsets relative to t0 (0 = the keyframe), in increasing order, unique.
    """

    offsets: tuple[int, ...] = (-3, -2, -1, 0, 1, 2, 3)

    def __post_init__(self) -> None:
        offsets = tuple(int(o) for o in self.offsets)
        if not offsets:
            raise ValueError("TemporalWindow.offsets: empty; need at least one frame offset")
        if list(offsets) != sorted(set(offsets)):
            raise ValueError(
                f"TemporalWindow.offsets: expected unique increasing ints, got {offsets}"
            )
        object.__setattr__(self, "offsets", offsets)

    @classmethod
    def symmetric(cls, window: int = 3, stride: int = 1) -> TemporalWindow:
        """``window`` frames back and forward, every ``stride``-th frame: ``-w*s, .., 0, .., w*s``."""
        if window < 0 or stride < 1:
            raise ValueError(
                f"TemporalWindow: need window >= 0 and stride >= 1, got {window}, {stride}"
            )
        return cls(tuple(k * stride for k in range(-window, window + 1)))

    def frame_indices(self, t0_index: int, num_frames: int) -> list[int]:
        """Indices of the window's frames in a sequence of ``num_frames``, clipped at its ends.

        Frames before the first or after the last of the sequence (scene boundaries) are dropped,
        not repeated: a repeated frame would only duplicate supervision.
        """
        if not 0 <= t0_index < num_frames:
            raise ValueError(
                f"TemporalWindow: t0_index {t0_index} outside a sequence of {num_frames}"
            )
        return [t0_index + o for o in self.offsets if 0 <= t0_index + o < num_frames]


def relative_ego_pose(
    global_SE3_ego_t0: Float[Tensor, "*batch 4 4"], global_SE3_ego_t: Float[Tensor, "*batch 4 4"]
) -> Float[Tensor, "*batch 4 4"]:
    """``ego_t0_SE3_ego_t``: the transform from ego at t to ego at t0, computed in float64.

    Global (city / map) translations reach kilometres, where float32 keeps only millimetres;
    the relative pose is small and is returned in the input dtype.
    """
    dtype = global_SE3_ego_t.dtype
    relative = se3_inverse(global_SE3_ego_t0.double()) @ global_SE3_ego_t.double()
    return relative.to(dtype)


def time_offset_s(timestamp_ns: int, t0_timestamp_ns: int) -> float:
    """``capture - t0`` in seconds, subtracted as integers (exact) before the float conversion."""
    return (int(timestamp_ns) - int(t0_timestamp_ns)) / NS_PER_S


def move_to_t0(
    cloud: PointCloud,
    global_SE3_ego_t: Float[Tensor, "4 4"],
    global_SE3_ego_t0: Float[Tensor, "4 4"],
    time_shift_s: float,
) -> PointCloud:
    """Express a frame's cloud (in ego t) in ego t0, with times relative to t0.

    Args:
        cloud: points and origins in the ego frame at t; ``time_s`` relative to t's capture.
        global_SE3_ego_t: ``(4, 4)`` ego(t) -> global.
        global_SE3_ego_t0: ``(4, 4)`` ego(t0) -> global.
        time_shift_s: ``capture(t) - t0`` in seconds (:func:`time_offset_s`), added to ``time_s``.
    """
    moved = cloud.transform(relative_ego_pose(global_SE3_ego_t0, global_SE3_ego_t).float())
    return moved.shift_time(time_shift_s)


def assemble_window(
    clouds: Sequence[PointCloud],
    global_SE3_ego: Float[Tensor, "f 4 4"],
    timestamps_ns: Sequence[int],
    t0_position: int,
) -> PointCloud:
    """Move the clouds of a window's frames to ego t0 and concatenate them.

    Args:
        clouds: one cloud per frame, each in its own ego frame.
        global_SE3_ego: ``(f, 4, 4)`` each frame's ego -> global pose.
        timestamps_ns: each frame's capture timestamp, integer nanoseconds.
        t0_position: position of the keyframe t0 in these sequences.
    """
    f = len(clouds)
    if tuple(global_SE3_ego.shape) != (f, 4, 4) or len(timestamps_ns) != f:
        raise ValueError(
            f"assemble_window: {f} clouds but global_SE3_ego {tuple(global_SE3_ego.shape)} and "
            f"{len(timestamps_ns)} timestamps_ns"
        )
    if not 0 <= t0_position < f:
        raise ValueError(f"assemble_window: t0_position {t0_position} outside {f} frames")
    t0_pose = global_SE3_ego[t0_position]
    t0_ns = timestamps_ns[t0_position]
    moved = [
        move_to_t0(cloud, global_SE3_ego[i], t0_pose, time_offset_s(timestamps_ns[i], t0_ns))
        for i, cloud in enumerate(clouds)
    ]
    return PointCloud.concat(moved)


def stack_poses(poses: Sequence[Tensor]) -> Float[Tensor, "f 4 4"]:
    """Stack per-frame ``global_SE3_ego`` poses, kept in float64 (see :func:`relative_ego_pose`)."""
    return torch.stack([torch.as_tensor(p, dtype=torch.float64) for p in poses])
