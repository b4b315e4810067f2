"""Poses between recorded poses: SE(3) interpolation of a pose stream at any sensor time.

A rig's sensors are not triggered together, and its pose stream (INS, odometry) has its own
clock, so every image and sweep needs ``world_SE3_ego`` at its own capture time. Between two
recorded poses the rotation is spherically interpolated (slerp, ``scipy.spatial.transform``) and
the translation linearly: the constant-velocity motion of a rigid body over a short interval,
exact at the recorded times. Times are integer nanoseconds; they are made relative to the
first pose before going to float64, which holds hours of nanoseconds exactly (absolute epoch
nanoseconds, ~1.7e18, would not fit float64's 53-bit mantissa).
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float64, Int64
from scipy.spatial.transform import Rotation, Slerp

from queryocc_pl.errors import QueryOccInputError


def interpolate_poses(
    timestamps_ns: Int64[np.ndarray, " _"],
    world_SE3_ego: Float64[np.ndarray, "_ 4 4"],
    query_ns: Int64[np.ndarray, "*batch"],
    what: str = "poses",
) -> Float64[np.ndarray, "*batch 4 4"]:
    """``world_SE3_ego`` at ``query_ns``, interpolated in SE(3) between the recorded poses.

    Args:
        timestamps_ns: the recorded pose times, strictly increasing.
        world_SE3_ego: the recorded poses (rigid ``(4, 4)``, float64).
        query_ns: the wanted times, each within ``[timestamps_ns[0], timestamps_ns[-1]]``.
        what: names the pose stream in errors (e.g. the ``poses.csv`` path).

    Returns:
        float64 poses: rotation slerped and translation linear between the two bracketing
        poses; a recorded time gives its recorded pose (to float64 rounding).

    Raises:
        QueryOccInputError: no poses, times not strictly increasing, shapes that disagree, or
            a query outside the recorded span (no extrapolation: the caller decides what to do
            with such times).
    """
    times = np.asarray(timestamps_ns, dtype=np.int64)
    poses = np.asarray(world_SE3_ego, dtype=np.float64)
    query = np.asarray(query_ns, dtype=np.int64)
    if times.ndim != 1 or len(times) == 0 or poses.shape != (len(times), 4, 4):
        raise QueryOccInputError(
            f"{what}: expected n >= 1 times and (n, 4, 4) poses, got {times.shape} and {poses.shape}"
        )
    if len(times) > 1 and not (np.diff(times) > 0).all():
        row = int(np.flatnonzero(np.diff(times) <= 0)[0]) + 1
        raise QueryOccInputError(
            f"{what}: pose times must increase strictly; time {row} ({times[row]} ns) follows "
            f"{times[row - 1]} ns"
        )
    outside = (query < times[0]) | (query > times[-1])
    if outside.any():
        raise QueryOccInputError(
            f"{what}: {int(outside.sum())} time(s) outside the recorded poses' span "
            f"{times[0]}..{times[-1]} ns, e.g. {int(query[outside].flat[0])} ns (no extrapolation)"
        )
    flat = query.reshape(-1)
    out = np.tile(np.eye(4), (len(flat), 1, 1))
    if len(times) == 1:  # every query is the one recorded time
        out[:] = poses[0]
        return out.reshape(*query.shape, 4, 4)
    # float64 relative nanoseconds: exact up to ~104 days
    relative = (times - times[0]).astype(np.float64)
    query_rel = (flat - times[0]).astype(np.float64)
    slerp = Slerp(relative, Rotation.from_matrix(poses[:, :3, :3]))
    out[:, :3, :3] = slerp(query_rel).as_matrix()
    for axis in range(3):
        out[:, axis, 3] = np.interp(query_rel, relative, poses[:, axis, 3])
    return out.reshape(*query.shape, 4, 4)
