"""Occ3D palette, semantic top view (against a plain loop), query-target top view, panels."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.geometry import VoxelGrid
from queryocc_pl.viz import (
    OCC3D_PALETTE,
    colourise,
    query_targets_top_view,
    semantic_top_view,
    side_by_side,
    top_labels,
)


def _make_labels(seed: int = 0, shape: tuple[int, int, int] = (6, 5, 4)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 17, size=shape).astype(np.uint8)
    labels[rng.random(shape) < 0.6] = 17
    labels[0, 0, :] = 17  # one fully free column
    return labels


def _top_labels_reference(labels: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    out = np.full(labels.shape[:2], 17, dtype=np.uint8)
    for i in range(labels.shape[0]):
        for j in range(labels.shape[1]):
            for k in reversed(range(labels.shape[2])):
                if labels[i, j, k] != 17 and (mask is None or mask[i, j, k]):
                    out[i, j] = labels[i, j, k]
                    break
    return out


def test_palette_is_fixed_and_named() -> None:
    assert OCC3D_PALETTE.shape == (18, 3)
    assert OCC3D_PALETTE.dtype == np.uint8
    assert OCC3D_PALETTE[OCC3D_CLASS_NAMES.index("car")].tolist() == [0, 150, 245]
    assert OCC3D_PALETTE[17].tolist() == [255, 255, 255]
    assert len({tuple(c) for c in OCC3D_PALETTE.tolist()}) == 18  # every class distinct
    assert colourise(np.array([[4, 17]])).tolist() == [[[0, 150, 245], [255, 255, 255]]]
    with pytest.raises(ValueError, match=r"Occ3D ids 0\.\.17, got \[18\]"):
        colourise(np.array([18]))


@pytest.mark.parametrize("with_mask", [False, True])
def test_top_labels_match_a_plain_loop(with_mask: bool) -> None:
    labels = _make_labels()
    mask = np.random.default_rng(1).random(labels.shape) < 0.7 if with_mask else None
    np.testing.assert_array_equal(top_labels(labels, mask), _top_labels_reference(labels, mask))


def test_top_view_orientation_forward_up_left_left() -> None:
    labels = np.full((4, 3, 2), 17, dtype=np.uint8)
    labels[3, 2, 0] = 4  # most forward (+x) and most left (+y) column: a car
    picture = semantic_top_view(labels)
    assert picture.shape == (4, 3, 3)
    assert picture[0, 0].tolist() == [0, 150, 245]  # top-left corner of the picture
    assert (picture.reshape(-1, 3) == 255).all(axis=1).sum() == 11


def test_query_targets_top_view_highest_query_wins() -> None:
    grid = VoxelGrid(lower_m=(0.0, 0.0, 0.0), voxel_size_m=1.0, shape=(2, 2, 4))
    queries = torch.tensor(
        [[0.5, 0.5, 0.2, 0.0], [0.5, 0.5, 2.5, 0.0], [1.5, 0.5, 1.0, 0.0], [1.5, 1.5, 1.0, 0.0]]
    )
    occ = torch.tensor([1.0, 1.0, 1.0, 0.0])
    sem = torch.tensor([10, 3, -1, 5])  # trained ids: 10 = driveable_surface, 3 = car
    picture = query_targets_top_view(queries, occ, sem, grid)
    # cell (0, 0) -> picture (1, 1): the higher query (car) wins over the ground one
    assert picture[1, 1].tolist() == [0, 150, 245]
    assert picture[0, 1].tolist() == [0, 0, 0]  # (x=1, y=0): unknown class drawn as "others"
    assert picture[0, 0].tolist() == [255, 255, 255]  # a free query paints nothing


def test_side_by_side_panels_and_gaps() -> None:
    a = np.zeros((2, 2, 3), dtype=np.uint8)
    b = np.full((4, 4, 3), 255, dtype=np.uint8)
    strip = side_by_side([a, b], size_px=8, gap_px=2)
    assert strip.shape == (8, 18, 3)
    assert (strip[:, :8] == 0).all()
    assert (strip[:, 8:10] == 128).all()
    assert (strip[:, 10:] == 255).all()
