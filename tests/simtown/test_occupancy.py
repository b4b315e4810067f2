"""Occ3D ground truth: voxel classes under known solids and ray-cast visibility masks."""

from __future__ import annotations

import numpy as np
from _helpers import make_forward_camera, make_ground, make_prims, make_wall_world

from queryocc_pl.classes import OCC3D_CLASS_NAMES, OCC3D_FREE_ID
from queryocc_pl.geometry import OCC3D_GRID
from simtown.camera_render import render_camera
from simtown.lidar_render import render_lidar
from simtown.occupancy import camera_visibility, lidar_visibility, occupancy_semantics
from simtown.primitives import BOX, CYLINDER
from simtown.rig import make_rig
from simtown.world import GROUND_SIDEWALK

OCC = {name: i for i, name in enumerate(OCC3D_CLASS_NAMES)}


def _index(x_m: float, y_m: float, z_m: float) -> tuple[int, int, int]:
    lo, size = OCC3D_GRID.lower_m, OCC3D_GRID.voxel_size_m
    return int((x_m - lo[0]) // size), int((y_m - lo[1]) // size), int((z_m - lo[2]) // size)


def test_semantics_under_a_box_and_free_space() -> None:
    # A car box 4 x 2 x 1.2 m standing at (10, 5) on a sidewalk-classed ground.
    prims = make_prims([(BOX, (10.0, 5.0, 0.8), (2.0, 1.0, 0.6), 0.0, "car")])
    sem = occupancy_semantics(prims, make_ground(GROUND_SIDEWALK), np.eye(4))
    assert sem.dtype == np.uint8
    assert sem.shape == (200, 200, 16)
    assert sem[_index(10.0, 5.0, 0.7)] == OCC["car"]
    assert sem[_index(10.0, 5.0, 1.3)] == OCC["car"]
    assert sem[_index(10.0, 5.0, 2.0)] == OCC_FREE
    assert sem[_index(0.0, 0.0, 3.0)] == OCC_FREE
    # Ground: layers whose lower face is below z = 0 (iz 0, 1, 2) are sidewalk, iz 3 is free.
    ix, iy, _ = _index(-20.0, -20.0, 0.0)
    assert list(sem[ix, iy, :4]) == [OCC["sidewalk"]] * 3 + [OCC_FREE]
    # Footprint 4 x 2 m, heights 0.2..1.4 m: 10 x 5 columns; the sub-samples at +-0.1 m take
    # layers 3 (0.2..0.6 m, top sample at 0.5) to 5 (1.0..1.4), i.e. 3 layers.
    assert (sem == OCC["car"]).sum() == 10 * 5 * 3


OCC_FREE = OCC3D_FREE_ID


def test_thin_pole_is_not_lost_between_voxel_centres() -> None:
    # Radius 0.12 m at a point that is not a voxel centre; every layer up to 4 m is hit.
    prims = make_prims([(CYLINDER, (3.13, -7.07, 2.0), (0.12, 0.12, 2.0), 0.0, "manmade")])
    sem = occupancy_semantics(prims, make_ground(), np.eye(4))
    ix, iy, _ = _index(3.13, -7.07, 0.0)
    column = sem[ix - 1 : ix + 2, iy - 1 : iy + 2]
    layers = (column == OCC["manmade"]).any(axis=(0, 1))
    assert layers[3:12].all()  # z 0.2 .. 3.8 m
    assert not layers[13:].any()  # above 4.2 m


def test_semantics_follow_the_ego_pose() -> None:
    # The same box seen from an ego 10 m further along +x appears 10 m nearer.
    prims = make_prims([(BOX, (20.0, 0.0, 1.0), (1.0, 1.0, 1.0), 0.0, "truck")])
    town_T_ego = np.eye(4)
    town_T_ego[0, 3] = 10.0
    sem = occupancy_semantics(prims, make_ground(), town_T_ego)
    assert sem[_index(10.0, 0.0, 1.0)] == OCC["truck"]
    assert sem[_index(20.0, 0.0, 1.0)] == OCC_FREE


def test_mask_camera_excludes_voxels_behind_a_wall() -> None:
    cam = make_forward_camera(160, 90)
    prims = make_wall_world(20.0)
    image = render_camera(prims, 1, make_ground(), cam.ego_SE3_cam, cam, with_rgb=False)
    mask = camera_visibility(image.depth_m, cam, np.linalg.inv(cam.ego_SE3_cam))
    assert mask.shape == (200, 200, 16)
    assert mask.dtype == bool
    assert mask[_index(10.0, 0.0, 1.0)]
    assert mask[_index(19.9, 0.0, 3.0)]
    assert not mask[_index(21.0, 0.0, 1.0)]
    assert not mask[_index(30.0, 2.0, 3.0)]
    assert not mask[_index(-10.0, 0.0, 1.0)]  # behind the camera
    behind = mask[_index(21.0, 0.0, 0.0)[0] :, 150 : 250 - 150 + 100]
    assert not behind.any()


def _walk_reference(sem: np.ndarray, origin_ego: np.ndarray, dirs_ego: np.ndarray) -> np.ndarray:
    """Plain reference: march each ray in 2 cm steps and mark voxels up to the first occupied."""
    seen = np.zeros(sem.shape, bool)
    lower, size = np.array(OCC3D_GRID.lower_m), OCC3D_GRID.voxel_size_m
    steps = np.arange(0.0, 60.0, 0.02)
    for d in dirs_ego:
        idx = np.floor((origin_ego + steps[:, None] * d - lower) / size).astype(int)
        inside = ((idx >= 0) & (idx < np.array(sem.shape))).all(1)
        idx = idx[inside]
        occupied = sem[idx[:, 0], idx[:, 1], idx[:, 2]] != OCC_FREE
        stop = int(np.argmax(occupied)) + 1 if occupied.any() else len(idx)
        seen[idx[:stop, 0], idx[:stop, 1], idx[:stop, 2]] = True
    return seen


def test_mask_camera_agrees_with_voxel_walking_reference() -> None:
    cam = make_forward_camera(160, 90)
    prims = make_prims(
        [
            (BOX, (15.2, 0.0, 30.0), (0.2, 20.0, 30.0), 0.0, "manmade"),
            (BOX, (8.0, 3.0, 0.8), (2.0, 1.0, 0.6), 0.3, "car"),
        ]
    )
    ground = make_ground()
    sem = occupancy_semantics(prims, ground, np.eye(4))
    image = render_camera(prims, 2, ground, cam.ego_SE3_cam, cam, with_rgb=False)
    fast = camera_visibility(image.depth_m, cam, np.linalg.inv(cam.ego_SE3_cam))
    rows, cols = np.meshgrid(np.arange(0, 90, 3) + 0.5, np.arange(0, 160, 3) + 0.5, indexing="ij")
    pix = np.stack([cols.ravel(), rows.ravel(), np.ones(rows.size)], 1)
    dirs = (pix @ np.linalg.inv(cam.intrinsics).T) @ cam.ego_SE3_cam[:3, :3].T
    ref = _walk_reference(
        sem, cam.ego_SE3_cam[:3, 3], dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    )
    assert ref.sum() > 3000
    recall = (fast & ref).sum() / ref.sum()
    assert recall > 0.98
    # Fast-only voxels are next to reference ones (the reference samples every 3rd pixel).
    near_ref = ref.copy()
    for axis in range(3):
        near_ref |= np.roll(ref, 1, axis) | np.roll(ref, -1, axis)
    assert (fast & ~near_ref).sum() / fast.sum() < 0.05
    # Voxels well behind the first occupied voxel of every ray are never marked by the fast path.
    assert not fast[_index(16.5, 0.0, 1.0)]


def test_mask_lidar_sees_ground_near_and_not_behind_wall() -> None:
    rig = make_rig(64, 36)
    prims = make_wall_world(20.0)
    sweep = render_lidar(prims, 1, make_ground(), rig.lidar.ego_SE3_lidar, rig.lidar)
    mask = lidar_visibility(sweep.range_image_m, rig.lidar, np.linalg.inv(rig.lidar.ego_SE3_lidar))
    assert mask[_index(5.0, 0.0, 0.0)]  # ground 5 m ahead, hit by the lowest beams' neighbours
    assert not mask[_index(22.0, 0.0, 1.0)]
    assert not mask[_index(0.0, 0.0, 5.0)]  # straight above the lidar: no beam points there
    # Every voxel that a beam walks through (every 32nd azimuth, all rings) is in the mask.
    sem = occupancy_semantics(prims, make_ground(), np.eye(4))
    dirs_lidar = rig.lidar.directions_lidar[:, ::32].reshape(-1, 3)
    ego_T_lidar = rig.lidar.ego_SE3_lidar
    ref = _walk_reference(sem, ego_T_lidar[:3, 3], dirs_lidar @ ego_T_lidar[:3, :3].T)
    assert ref.sum() > 1000
    assert (mask & ref).sum() / ref.sum() > 0.99
