"""PCA pictures against a numpy reference; camera overlay z-buffer and colours; PNG writing."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from queryocc_pl.geometry import VoxelGrid
from queryocc_pl.viz import (
    camera_overlay,
    denormalise_image,
    pca_components,
    pca_picture,
    project_labels,
    write_png,
)


def _make_features(seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(5, 3, generator=g)
    scores = torch.randn(3, 6 * 7, generator=g) * torch.tensor([[5.0], [2.0], [1.0]])
    return (base @ scores + 0.01 * torch.randn(5, 42, generator=g)).reshape(5, 6, 7)


def test_pca_components_match_numpy_svd_up_to_the_fixed_sign() -> None:
    features = _make_features()
    scores = pca_components(features, 3).numpy().reshape(-1, 3)
    flat = features.reshape(5, -1).T.double().numpy()
    centred = flat - flat.mean(axis=0)
    _, _, vh = np.linalg.svd(centred, full_matrices=False)
    for k in range(3):
        direction = vh[k] * np.sign(vh[k][np.argmax(np.abs(vh[k]))])
        np.testing.assert_allclose(scores[:, k], centred @ direction, rtol=1e-4, atol=1e-4)
    assert np.var(scores[:, 0]) > np.var(scores[:, 1]) > np.var(scores[:, 2])


def test_pca_picture_is_uint8_full_range_and_sign_stable() -> None:
    features = _make_features()
    picture = pca_picture(features)
    assert picture.shape == (6, 7, 3)
    assert picture.dtype == np.uint8
    assert picture[..., 0].min() == 0
    assert picture[..., 0].max() == 255
    np.testing.assert_array_equal(pca_picture(features.clone()), picture)
    with pytest.raises(ValueError, match="NaN or inf"):
        pca_picture(torch.full((2, 3, 3), float("nan")))


def test_projected_labels_keep_the_nearest_voxel() -> None:
    grid = VoxelGrid(lower_m=(0.0, -0.5, -0.5), voxel_size_m=1.0, shape=(8, 1, 1))
    labels = np.full((8, 1, 1), 17, dtype=np.uint8)
    labels[3], labels[6] = 4, 7  # a car at x = 3.5 m hides a pedestrian at x = 6.5 m
    ego_SE3_cam = np.eye(4)
    ego_SE3_cam[:3, :3] = [[0, 0, 1], [-1, 0, 0], [0, -1, 0]]  # looking along ego +x
    intrinsics = np.array([[10.0, 0, 4.0], [0, 10.0, 4.0], [0, 0, 1]])
    cls, depth = project_labels(labels, intrinsics, ego_SE3_cam, 8, 8, grid)
    assert cls[4, 4] == 4
    assert depth[4, 4] == pytest.approx(3.5)
    assert (cls >= 0).sum() == 1  # both centres project to the principal point
    image = np.zeros((8, 8, 3), dtype=np.uint8)
    overlay = camera_overlay(image, labels, intrinsics, ego_SE3_cam, alpha=0.5, grid=grid)
    assert overlay[4, 4].tolist() == [0, 75, 122]  # half of the car's (0, 150, 245)
    assert overlay.sum() == 197


def test_denormalise_inverts_imagenet_normalisation() -> None:
    from queryocc_pl.data.image_transform import normalise

    rgb = np.random.default_rng(0).integers(0, 256, (4, 5, 3), dtype=np.uint8)
    np.testing.assert_array_equal(denormalise_image(normalise(rgb)), rgb)


def test_write_png_round_trips_and_rejects_bad_arrays(tmp_path: Path) -> None:
    picture = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    path = write_png(tmp_path / "a" / "b.png", picture)
    np.testing.assert_array_equal(np.asarray(Image.open(path)), picture)
    assert not list((tmp_path / "a").glob(".*tmp"))
    with pytest.raises(ValueError, match="expected \\(h, w, 3\\) uint8"):
        write_png(tmp_path / "c.png", picture.astype(np.float32))
