"""Pseudo-label noise at load time: inverse-depth noise and label flips (supplement, tab:supmat:
pseudo-label-noise), on the maps and through build_supervision."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from queryocc_pl.formats.pixel_maps import RasterPixelMap, ShuffledPixelMap, shuffled_bytes
from queryocc_pl.supervision.builder import build_supervision
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation
from queryocc_pl.supervision.label_noise import (
    MIN_INVERSE_DEPTH_PER_M,
    FlippedLabelMap,
    NoisyDepthMap,
    PseudoLabelNoise,
)


def _depth(h: int = 300, w: int = 400, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # inverse depth >= 1/15 m: 6.7 std of 1e-2, beyond Box-Muller's largest draw (6.66)
    depth = rng.uniform(1.0, 15.0, (h, w)).astype(np.float32)
    depth[rng.random((h, w)) < 0.1] = 0.0  # no depth
    depth[0, :5] = [np.nan, np.inf, -1.0, 0.0, 5.0]
    return depth


def _labels(h: int = 300, w: int = 400, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, NUM_TRAIN_CLASSES, (h, w)).astype(np.uint8)
    labels[rng.random((h, w)) < 0.2] = 255
    return labels


@pytest.mark.parametrize("std", [1e-3, 5e-3, 1e-2])
def test_inverse_depth_noise_has_the_asked_std(std: float) -> None:
    depth = _depth()
    noisy = NoisyDepthMap(RasterPixelMap(depth), std, key=12345).full()
    assert noisy.shape == depth.shape
    assert noisy.dtype == np.float32
    valid = (depth > 0) & np.isfinite(depth)
    # pixels without depth stay without (NaN stays NaN, inf and <= 0 as they were)
    np.testing.assert_array_equal(noisy[~valid], depth[~valid])
    kept = valid & (noisy > 0)
    diff = 1.0 / noisy[kept].astype(np.float64) - 1.0 / depth[kept].astype(np.float64)
    # no pixel is pushed past MIN_INVERSE_DEPTH_PER_M at these depths
    assert kept.sum() == valid.sum()
    n = diff.size
    assert abs(diff.mean()) < 4 * std / np.sqrt(n)
    assert diff.std() == pytest.approx(std, rel=0.02)
    # Gaussian: ~68.3 % within one std
    assert np.mean(np.abs(diff) < std) == pytest.approx(0.6827, abs=0.01)


def test_inverse_depth_past_zero_leaves_no_depth() -> None:
    depth = np.full((100, 100), 1000.0, np.float32)  # inverse 1e-3, std 1e-2: ~46 % <= 1e-4
    noisy = NoisyDepthMap(RasterPixelMap(depth), 1e-2, key=7).full()
    gone = noisy == 0
    assert 0.4 < gone.mean() < 0.52
    assert (1.0 / noisy[~gone] > MIN_INVERSE_DEPTH_PER_M).all()


def test_label_flips_hit_the_fraction_of_known_pixels_and_go_to_another_class() -> None:
    labels = _labels()
    for fraction in (0.05, 0.1, 0.2):
        flipped = FlippedLabelMap(RasterPixelMap(labels), fraction, key=99).full()
        assert flipped.dtype == np.uint8
        known = labels != 255
        assert (flipped[~known] == 255).all()  # unknown stays unknown
        changed = flipped != labels
        n = int(known.sum())
        rate = changed[known].mean()
        assert abs(rate - fraction) < 4 * np.sqrt(fraction * (1 - fraction) / n)
        assert (flipped[known] < NUM_TRAIN_CLASSES).all()
        # to one of the 14 other classes, uniformly
        shift = (flipped[changed].astype(int) - labels[changed].astype(int)) % NUM_TRAIN_CLASSES
        counts = np.bincount(shift, minlength=NUM_TRAIN_CLASSES)
        assert counts[0] == 0
        expected = changed.sum() / (NUM_TRAIN_CLASSES - 1)
        assert np.abs(counts[1:] - expected).max() < 5 * np.sqrt(expected)


def test_a_pixel_reads_one_value_by_window_and_whole_map(tmp_path) -> None:
    depth, labels = _depth(60, 70), _labels(60, 70)
    path = tmp_path / "depth.shuffled.npy"
    path.write_bytes(shuffled_bytes(depth))
    raster = NoisyDepthMap(RasterPixelMap(depth), 5e-3, key=3)
    shuffled = NoisyDepthMap(ShuffledPixelMap(path), 5e-3, key=3)
    full = raster.full()
    np.testing.assert_array_equal(shuffled.full(), full)
    for start, count in ((0, 100), (4150, 500), (17, 4200)):  # the last two wrap around
        for noisy in (raster, shuffled):
            index, values = noisy.take(start, count)
            np.testing.assert_array_equal(values, full.reshape(-1)[index])
    flips = FlippedLabelMap(RasterPixelMap(labels), 0.2, key=3)
    index, values = flips.take(123, 3000)
    np.testing.assert_array_equal(values, flips.full().reshape(-1)[index])
    # another key (sample, frame or camera) is other noise
    assert not np.array_equal(NoisyDepthMap(RasterPixelMap(depth), 5e-3, key=4).full(), full)


def _frame(h: int = 48, w: int = 96) -> FrameObservation:
    """One camera along +x seeing ground and walls at 5-40 m with random labels."""
    intrinsics = torch.tensor([[50.0, 0.0, w / 2], [0.0, 50.0, h / 2], [0.0, 0.0, 1.0]])
    ego_SE3_cam = torch.eye(4)
    ego_SE3_cam[:3, :3] = torch.tensor([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    rng = np.random.default_rng(5)
    return FrameObservation(
        time_s=0.0,
        ego_SE3_cam=ego_SE3_cam[None],
        intrinsics=intrinsics[None],
        image_hw=[(h, w)],
        cam_time_s=torch.zeros(1),
        depth_m=[rng.uniform(5.0, 40.0, (h, w)).astype(np.float32)],
        semantics=[_labels(h, w, seed=6)],
        vfm=[None],
    )


def _build(config: SupervisionConfig, seed: int = 0):
    frame = _frame()
    return build_supervision(
        [frame, replace(frame, time_s=0.5)],
        0,
        frame.ego_SE3_cam,
        frame.intrinsics,
        (48, 96),
        config,
        torch.Generator().manual_seed(seed),
        where="test",
    )


BASE = SupervisionConfig(offsets=(0, 1), points_per_frame=1500, n_queries=6000, max_depth_m=60.0)


def _fields(targets) -> list[torch.Tensor]:
    return [targets.queries, targets.occ, targets.sem, targets.depth]


def test_zero_noise_is_bit_identical_and_noise_is_deterministic() -> None:
    plain = _build(BASE)
    zero = _build(replace(BASE, inverse_depth_noise_std=0.0, label_flip_fraction=0.0))
    assert all(torch.equal(a, b) for a, b in zip(_fields(plain), _fields(zero), strict=True))
    noisy = replace(BASE, inverse_depth_noise_std=5e-3, label_flip_fraction=0.1)
    a, b, other = _build(noisy), _build(noisy), _build(noisy, seed=1)
    assert all(torch.equal(x, y) for x, y in zip(_fields(a), _fields(b), strict=True))
    assert not torch.equal(a.queries, other.queries)


def test_label_flips_change_only_labels_of_the_same_draw() -> None:
    changed = known = 0
    for seed in range(4):  # ~2000 distinct labelled pixels a sample: pooled for the rate
        plain = _build(BASE, seed)
        flipped = _build(replace(BASE, label_flip_fraction=0.2), seed)
        # the same pixels are drawn (the noise is keyed by the seed, not drawn from the generator)
        assert torch.equal(plain.queries, flipped.queries)
        assert torch.equal(plain.depth, flipped.depth)
        assert torch.equal(flipped.sem < 0, plain.sem < 0)
        changed += ((plain.sem != flipped.sem) & (plain.sem >= 0)).sum().item()
        known += (plain.sem >= 0).sum().item()
    assert changed / known == pytest.approx(0.2, abs=0.02)


def test_depth_noise_moves_points_along_their_rays_and_the_depth_targets() -> None:
    plain = _build(BASE)
    # inverse depths 1/40 .. 1/5 at std 1e-3: no pixel crosses max_depth_m (60 m), so the same
    # pixels are drawn (larger noise turns some into far pixels, another draw)
    noisy = _build(replace(BASE, inverse_depth_noise_std=1e-3))
    assert torch.equal(plain.sem, noisy.sem)
    assert torch.equal(plain.occ, noisy.occ)
    pos = plain.occ == 1
    # positives of the input frame's camera at the origin: same direction, other distance
    a, b = plain.queries[pos, :3], noisy.queries[pos, :3]
    cosine = torch.nn.functional.cosine_similarity(a - torch.tensor([0.0, 0, 0]), b, dim=1)
    assert cosine.min().item() > 0.999
    assert (a.norm(dim=1) - b.norm(dim=1)).abs().mean().item() > 0.1
    seen = plain.depth > 0
    assert torch.equal(seen, noisy.depth > 0)
    inverse = 1.0 / noisy.depth[seen] - 1.0 / plain.depth[seen]
    # a depth target is the nearest of its cell's pixels: biased, but of the noise's size
    assert 0.3e-3 < inverse.std().item() < 1.5e-3


def test_pseudo_label_noise_wraps_only_what_is_asked() -> None:
    depth = RasterPixelMap(_depth(10, 10))
    assert PseudoLabelNoise(0.0, 0.1, 5).depth(depth, 0, 0) is depth
    assert PseudoLabelNoise(1e-3, 0.0, 5).labels(depth, 0, 0) is depth
    assert PseudoLabelNoise(1e-3, 0.0, 5).depth(None, 0, 0) is None
    with pytest.raises(ValueError, match="label_flip_fraction"):
        SupervisionConfig(label_flip_fraction=1.5)
    with pytest.raises(ValueError, match="inverse_depth_noise_std"):
        SupervisionConfig(inverse_depth_noise_std=-1e-3)
