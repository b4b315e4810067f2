"""Voxel meshes (face culling against a plain loop, closed outward surfaces), the comparison of
prediction and ground truth, the ego box and the camera frustums."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.geometry import VoxelGrid
from queryocc_pl.viz.occupancy_errors import (
    ERROR_KINDS,
    ERROR_STYLES,
    MIN_PALETTE_DISTANCE,
    compare_labels,
    error_counts,
)
from queryocc_pl.viz.palette import OCC3D_PALETTE
from queryocc_pl.viz.rig_view import (
    BOX_TRIANGLES,
    EGO_HEIGHT_M,
    EGO_LENGTH_M,
    EGO_WIDTH_M,
    CameraRigView,
    ego_box_corners,
    frustum_segments,
)
from queryocc_pl.viz.volume_scene import (
    FACE_DIRECTIONS,
    class_meshes,
    class_quads,
    mesh_totals,
)

GRID = VoxelGrid(lower_m=(0.0, 0.0, 0.0), voxel_size_m=0.5, shape=(5, 4, 3))
CAR = OCC3D_CLASS_NAMES.index("car")
ROAD = OCC3D_CLASS_NAMES.index("driveable_surface")


def _make_labels(seed: int = 0, shape: tuple[int, int, int] = (5, 4, 3)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    labels = rng.choice([CAR, ROAD, 16], size=shape).astype(np.uint8)
    labels[rng.random(shape) < 0.5] = 17
    return labels


def _reference_faces(labels: np.ndarray, cull: str) -> set[tuple[int, int, int, int]]:
    """(ix, iy, iz, direction) of every visible face, by a loop over voxels and neighbours."""
    faces = set()
    nx, ny, nz = labels.shape
    for ix in range(nx):
        for iy in range(ny):
            for iz in range(nz):
                here = labels[ix, iy, iz]
                if here == 17:
                    continue
                for d, (axis, sign) in enumerate(FACE_DIRECTIONS):
                    n = [ix, iy, iz]
                    n[axis] += sign
                    inside = 0 <= n[axis] < labels.shape[axis]
                    there = labels[tuple(n)] if inside else 17
                    hidden = there == here if cull == "class" else there != 17
                    if not hidden:
                        faces.add((ix, iy, iz, d))
    return faces


def _signed_volume(vertices: np.ndarray, triangles: np.ndarray) -> float:
    """Volume enclosed by a closed mesh; positive when its triangles wind outwards."""
    a, b, c = (vertices[triangles[:, k]].astype(np.float64) for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def test_one_voxel_is_a_cube_of_12_triangles_and_8_shared_corners() -> None:
    labels = np.full(GRID.shape, 17, dtype=np.uint8)
    labels[1, 2, 0] = CAR
    (mesh,) = class_meshes(labels, grid=GRID).values()
    assert (mesh.num_voxels, mesh.vertices_m.shape[0], mesh.num_triangles) == (1, 8, 12)
    np.testing.assert_allclose(mesh.vertices_m.min(axis=0), [0.5, 1.0, 0.0])
    np.testing.assert_allclose(mesh.vertices_m.max(axis=0), [1.0, 1.5, 0.5])
    assert _signed_volume(mesh.vertices_m, mesh.triangles) == pytest.approx(0.125)


@pytest.mark.parametrize("cull", ["class", "solid"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_culled_faces_match_a_plain_loop(cull: str, seed: int) -> None:
    labels = _make_labels(seed)
    quads = class_quads(labels, grid=GRID, cull=cull)
    found = set()
    for c, q in quads.items():
        index = np.stack(np.unravel_index(q.cells, GRID.shape), axis=1)
        assert (labels[tuple(index.T)] == c).all()
        found |= {(*map(int, i), int(d)) for i, d in zip(index, q.directions, strict=True)}
        assert q.num_voxels == int((labels == c).sum())
    assert found == _reference_faces(labels, cull)
    assert sum(q.num_faces for q in quads.values()) == len(found)  # no face twice


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_class_meshes_are_closed_and_wound_outwards(seed: int) -> None:
    labels = _make_labels(seed)
    for c, mesh in class_meshes(labels, grid=GRID).items():
        voxel_m3 = GRID.voxel_size_m**3
        volume = _signed_volume(mesh.vertices_m, mesh.triangles)
        assert volume == pytest.approx(int((labels == c).sum()) * voxel_m3), c
        # closed: each edge is walked as often one way as the other (voxels touching along an
        # edge only share it twice, so counts, not a set)
        edges = np.concatenate([mesh.triangles[:, [0, 1]], mesh.triangles[:, [1, 2]]])
        edges = np.concatenate([edges, mesh.triangles[:, [2, 0]]])
        forward = Counter(map(tuple, edges.tolist()))
        assert forward == Counter({(b, a): n for (a, b), n in forward.items()})


def test_two_neighbours_share_a_face_only_within_a_class() -> None:
    labels = np.full(GRID.shape, 17, dtype=np.uint8)
    labels[0, 0, 0] = labels[1, 0, 0] = CAR
    assert mesh_totals(class_meshes(labels, grid=GRID)) == (2, 12, 20)
    labels[1, 0, 0] = ROAD
    assert mesh_totals(class_meshes(labels, grid=GRID)) == (2, 16, 24)
    # one mesh per class: each open box keeps its own 8 corners
    assert mesh_totals(class_meshes(labels, grid=GRID, cull="solid")) == (2, 16, 20)


def test_mask_hides_voxels_and_bad_labels_are_named() -> None:
    labels = _make_labels(0)
    mask = np.zeros(GRID.shape, dtype=bool)
    assert class_meshes(labels, mask, grid=GRID) == {}
    with pytest.raises(ValueError, match=r"Occ3D ids 0\.\.17, got values in \[18, 18\]"):
        class_quads(np.full(GRID.shape, 18, dtype=np.uint8), grid=GRID)
    with pytest.raises(ValueError, match=r"labels shape \(5, 4, 3\) != grid shape"):
        class_quads(labels)


def test_compare_labels_puts_each_voxel_in_one_category() -> None:
    gt = np.full((4, 1, 1), 17, dtype=np.uint8)
    pred = gt.copy()
    gt[0], pred[0] = CAR, CAR  # correct
    gt[1], pred[1] = CAR, ROAD  # wrong class
    pred[2] = ROAD  # false positive
    gt[3] = ROAD  # false negative
    correct, errors = compare_labels(pred, gt)
    assert correct[:, 0, 0].tolist() == [CAR, 17, 17, 17]
    assert [ERROR_KINDS[e] if e < 17 else None for e in errors[:, 0, 0]] == [
        None,
        "wrong_class",
        "false_positive",
        "false_negative",
    ]
    assert error_counts(errors) == {"wrong_class": 1, "false_positive": 1, "false_negative": 1}
    mask = np.array([True, False, False, True]).reshape(4, 1, 1)
    assert error_counts(compare_labels(pred, gt, mask)[1])["false_positive"] == 0


def test_error_colours_are_not_palette_colours() -> None:
    palette = OCC3D_PALETTE.astype(np.float64)
    for name, colour, _ in ERROR_STYLES.values():
        distance = np.linalg.norm(palette - np.array(colour), axis=1).min()
        assert distance >= MIN_PALETTE_DISTANCE, name


def test_ego_box_is_the_nuscenes_car_wound_outwards() -> None:
    corners = ego_box_corners()
    extent = corners.max(axis=0) - corners.min(axis=0)
    np.testing.assert_allclose(extent, [EGO_LENGTH_M, EGO_WIDTH_M, EGO_HEIGHT_M], rtol=1e-6)
    volume = _signed_volume(corners, BOX_TRIANGLES)
    assert volume == pytest.approx(EGO_LENGTH_M * EGO_WIDTH_M * EGO_HEIGHT_M, rel=1e-5)


def test_frustum_of_a_forward_camera() -> None:
    # camera 1.5 m up looking along ego +x (camera z forward, x right = ego -y, y down = ego -z)
    ego_SE3_cam = np.eye(4)
    ego_SE3_cam[:3, :3] = [[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]
    ego_SE3_cam[:3, 3] = [1.0, 0.0, 1.5]
    intrinsics = np.array([[50.0, 0.0, 50.0], [0.0, 50.0, 25.0], [0.0, 0.0, 1.0]])
    rig = CameraRigView(intrinsics[None], ego_SE3_cam[None], image_hw=(50, 100))
    segments = frustum_segments(rig, depth_m=2.0)
    assert segments.shape == (8, 2, 3)
    np.testing.assert_allclose(segments[0, 0], [1.0, 0.0, 1.5])  # from the camera centre
    # to the top-left image corner: 2 m ahead, 2 m to the left (+y), 1 m up
    np.testing.assert_allclose(segments[0, 1], [3.0, 2.0, 2.5], atol=1e-6)


@pytest.mark.usefixtures("hand_checks")
def test_a_malformed_rig_is_a_clear_error() -> None:
    intrinsics = np.eye(3)
    with pytest.raises(ValueError, match=r"must be \(n, 3, 3\) and \(n, 4, 4\)"):
        CameraRigView(intrinsics[None], np.eye(4)[None, :3], image_hw=(50, 100))
