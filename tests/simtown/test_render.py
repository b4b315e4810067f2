"""Renderer: analytic depths, and the culled fast path against the uncullled reference."""

from __future__ import annotations

import numpy as np
import pytest
from _helpers import TID, make_forward_camera, make_ground, make_prims, make_wall_world

from simtown.camera_render import camera_rays, render_camera
from simtown.layout import generate_world
from simtown.lidar_render import lidar_rays, render_lidar
from simtown.primitives import BOX, intersect_all
from simtown.raycast import GROUND_INDEX, UNKNOWN_ID
from simtown.rig import make_rig


def test_camera_depth_of_wall_and_ground_is_analytic() -> None:
    cam = make_forward_camera(64, 36, height_m=1.5)
    image = render_camera(make_wall_world(20.0), 1, make_ground(), cam.ego_SE3_cam, cam)
    # Above the horizon every ray ends on the wall: z-depth = 20 m exactly.
    wall_rows = image.depth_m[:18]
    np.testing.assert_allclose(wall_rows, 20.0, rtol=1e-6)
    assert (image.train_id[:18] == TID["manmade"]).all()
    # Below, ground rows at z-depth h * f / (v - cy) when that is nearer than the wall.
    v = np.arange(36) + 0.5
    expected = 1.5 * 32.0 / (v - 18.0)
    ground_rows = np.flatnonzero((v > 18.0) & (expected < 20.0))
    assert len(ground_rows) >= 10
    np.testing.assert_allclose(
        image.depth_m[ground_rows], expected[ground_rows, None].repeat(64, 1), rtol=1e-5
    )
    assert (image.train_id[ground_rows] == TID["driveable_surface"]).all()
    assert image.rgb.shape == (36, 64, 3)
    assert image.rgb.dtype == np.uint8


def test_sky_has_no_depth_and_unknown_class() -> None:
    cam = make_forward_camera(32, 18)
    image = render_camera(
        make_prims([(BOX, (50.0, 0.0, 0.5), (0.5, 0.5, 0.5), 0.0, "car")]),
        1,
        make_ground(),
        cam.ego_SE3_cam,
        cam,
    )
    assert (image.depth_m[0] == 0).all()
    assert (image.train_id[0] == UNKNOWN_ID).all()
    assert (image.object_id[0] == -1).all()
    sky_rgb = image.rgb[0].astype(int)
    assert (sky_rgb[:, 2] > sky_rgb[:, 0]).all()  # sky is blue


def test_culled_camera_render_equals_reference_on_generated_world() -> None:
    world = generate_world(np.random.default_rng(3), 3)
    prims = world.primitives_at(0.5)
    rig = make_rig(64, 36)
    n_objects = len(world.objects.train_id)
    for cam in rig.cameras[:3]:
        town_T_cam = world.town_SE3_ego(0.5) @ cam.ego_SE3_cam
        image = render_camera(prims, n_objects, world.ground, town_T_cam, cam, with_rgb=False)
        origin, dirs = camera_rays(town_T_cam, cam)
        t_ref, idx_ref = intersect_all(prims, origin, dirs.reshape(-1, 3))
        with np.errstate(divide="ignore"):
            t_ground = np.where(dirs[..., 2] < -1e-9, -origin[2] / dirs[..., 2], np.inf).reshape(-1)
        ground_first = t_ground < t_ref
        t_ref = np.where(ground_first, t_ground, t_ref)
        t_ref = np.where(t_ref < 250.0, t_ref, 0.0)
        np.testing.assert_allclose(image.depth_m.reshape(-1), t_ref, rtol=1e-5)
        obj_ref = np.where(
            ground_first | (idx_ref < 0), -1, prims.object_id[np.maximum(idx_ref, 0)]
        )
        obj_ref = np.where(t_ref > 0, obj_ref, -1)
        agree = (image.object_id.reshape(-1) == obj_ref).mean()
        assert agree > 0.999  # equal-distance ties between touching parts may differ


def test_culled_lidar_equals_reference_and_ground_is_at_ego_z0() -> None:
    world = generate_world(np.random.default_rng(4), 3)
    prims = world.primitives_at(0.0)
    rig = make_rig(64, 36, n_azimuth=256)
    town_T_lidar = world.town_SE3_ego(0.0) @ rig.lidar.ego_SE3_lidar
    sweep = render_lidar(prims, len(world.objects.train_id), world.ground, town_T_lidar, rig.lidar)
    origin, dirs = lidar_rays(town_T_lidar, rig.lidar)
    t_ref, _ = intersect_all(prims, origin, dirs.reshape(-1, 3))
    with np.errstate(divide="ignore"):
        t_ground = np.where(dirs[..., 2] < -1e-9, -origin[2] / dirs[..., 2], np.inf).reshape(-1)
    t_ref = np.minimum(t_ref, t_ground)
    t_ref = np.where(t_ref < rig.lidar.max_range_m, t_ref, rig.lidar.max_range_m)
    np.testing.assert_allclose(sweep.range_image_m.reshape(-1), t_ref, rtol=1e-5)
    assert len(sweep.points) == int((t_ref < rig.lidar.max_range_m).sum())
    # Ground returns lie on the ego's z = 0 plane; rings are 0..31 and ranges below max.
    ego_pts = (
        sweep.points[:, :3] @ rig.lidar.ego_SE3_lidar[:3, :3].T + rig.lidar.ego_SE3_lidar[:3, 3]
    )
    ground = sweep.object_id == -1
    assert ground.sum() > 1000
    np.testing.assert_allclose(ego_pts[ground, 2], 0.0, atol=2e-3)
    assert set(np.unique(sweep.points[:, 4])) <= set(range(32))
    assert np.linalg.norm(sweep.points[:, :3], axis=1).max() < rig.lidar.max_range_m


def test_silhouette_counts_occluded_object() -> None:
    # A car hidden behind a wall has silhouette pixels but no visible pixels.
    prims = make_prims(
        [
            (BOX, (10.2, 0.0, 3.0), (0.2, 10.0, 3.0), 0.0, "manmade"),
            (BOX, (15.0, 0.0, 0.8), (2.0, 1.0, 0.6), 0.0, "car"),
        ]
    )
    cam = make_forward_camera(64, 36)
    counted = np.array([False, True])
    image = render_camera(prims, 2, make_ground(), cam.ego_SE3_cam, cam, count_objects=counted)
    alone = render_camera(prims.subset(np.array([1])), 2, make_ground(), cam.ego_SE3_cam, cam)
    assert (alone.object_id == 1).sum() == 12  # the car's unoccluded footprint
    assert image.silhouette_px[1] == 12
    assert image.silhouette_px[0] == 0  # not counted
    assert (image.object_id == 1).sum() == 0
    assert GROUND_INDEX == -2


@pytest.mark.parametrize("size", [(400, 225), (160, 90)])
def test_rig_intrinsics_scale_from_full_size(size: tuple[int, int]) -> None:
    rig = make_rig(*size)
    front = rig.camera("CAM_FRONT")
    s = size[0] / 1600
    assert front.intrinsics[0, 0] == pytest.approx(1266.417203046554 * s)
    assert front.intrinsics[0, 2] == pytest.approx(816.2670197447984 * s)
    assert front.intrinsics[1, 2] == pytest.approx(491.50706579294757 * size[1] / 900)
    np.testing.assert_allclose(rig.lidar.ego_SE3_lidar[:3, 3], [0.943713, 0.0, 1.84023])
    assert len(rig.cameras) == 6
