"""Pseudo points are drawn uniformly from all valid pixels of all cameras, anew per sample (#15).

The reference everywhere is the plain definition: lift every pixel of every camera
(``lift_depth_map`` at stride 1), drop the far rays, then subsample the cloud with the strategy.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from queryocc_pl.classes import DYNAMIC_TRAIN_IDS
from queryocc_pl.formats.pixel_maps import RasterPixelMap, ShuffledPixelMap, shuffled_bytes
from queryocc_pl.supervision import PointCloud, lift_depth_map, subsample
from queryocc_pl.supervision.builder import build_supervision
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation
from queryocc_pl.supervision.pixel_draw import draw_frame_pixels
from queryocc_pl.supervision.pseudo_points import pseudo_points

SIZES = [(60, 100), (45, 80), (60, 100)]  # (h, w) per camera: unequal cameras
MAX_DEPTH_M = 60.0


def _camera(yaw_rad: float, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    intrinsics = torch.tensor([[0.8 * w, 0.0, w / 2], [0.0, 0.8 * w, h / 2], [0.0, 0.0, 1.0]])
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    ego_SE3_cam = torch.eye(4)
    forward = torch.tensor([c, s, 0.0])
    left = torch.tensor([-s, c, 0.0])
    ego_SE3_cam[:3, :3] = torch.stack([-left, torch.tensor([0.0, 0.0, -1.0]), forward], dim=1)
    ego_SE3_cam[:3, 3] = torch.tensor([1.0, 0.0, 1.5])
    return intrinsics, ego_SE3_cam


def _frame(seed: int = 0) -> FrameObservation:
    """Three cameras whose maps have invalid pixels (0, NaN), sky (far) rows and class structure:
    cars (dynamic) in a band, road below, unknown elsewhere."""
    rng = np.random.default_rng(seed)
    depths, sems, ks, poses = [], [], [], []
    for i, (h, w) in enumerate(SIZES):
        k, pose = _camera(i * 2.1, h, w)
        depth = rng.uniform(2.0, 50.0, (h, w)).astype(np.float32)
        depth[: h // 6] = 150.0  # sky: beyond max_depth
        depth[rng.random((h, w)) < 0.15] = 0.0  # no depth
        depth[rng.random((h, w)) < 0.02] = np.nan
        sem = np.full((h, w), 255, np.uint8)
        sem[h // 2 :] = 10  # driveable surface
        sem[h // 3 : h // 2, : w // 4] = 4  # a car
        depths.append(depth)
        sems.append(sem)
        ks.append(k)
        poses.append(pose)
    return FrameObservation(
        time_s=0.0,
        ego_SE3_cam=torch.stack(poses),
        intrinsics=torch.stack(ks),
        image_hw=list(SIZES),
        cam_time_s=torch.zeros(len(SIZES)),
        depth_m=depths,
        semantics=sems,
        vfm=[None] * len(SIZES),
    )


def _config(**kwargs) -> SupervisionConfig:
    base = {"offsets": (0,), "points_per_frame": 1500, "max_depth_m": MAX_DEPTH_M}
    return SupervisionConfig(**{**base, **kwargs})


def _reference(frame: FrameObservation, config: SupervisionConfig, seed: int) -> PointCloud:
    """Every pixel lifted, far rays dropped, then subsampled (the plain definition)."""
    clouds = [
        lift_depth_map(
            frame.depth_m[c],
            frame.intrinsics[c],
            frame.ego_SE3_cam[c],
            semantics=frame.semantics[c],
        )
        for c in range(len(SIZES))
    ]
    cloud = PointCloud.concat(clouds)
    near = (cloud.points_ego - cloud.origins_ego).norm(dim=1) <= config.max_depth_m
    return subsample(
        cloud.select(near),
        config.points_per_frame,
        strategy=config.strategy,
        dynamic_factor=config.dynamic_factor,
        generator=torch.Generator().manual_seed(seed),
    )


def _draws(frame: FrameObservation, config: SupervisionConfig, seeds: range) -> list[PointCloud]:
    return [pseudo_points(frame, config, torch.Generator().manual_seed(s)).surface for s in seeds]


def _histogram(values: torch.Tensor, edges: np.ndarray) -> np.ndarray:
    counts, _ = np.histogram(values.numpy(), bins=edges)
    return counts / counts.sum()


def _features(cloud: PointCloud) -> dict[str, torch.Tensor]:
    ray = cloud.points_ego - cloud.origins_ego
    return {
        "range": ray.norm(dim=1),
        "x": cloud.points_ego[:, 0],
        "z": cloud.points_ego[:, 2],
    }


def _total_variation(ours: list[PointCloud], ref: list[PointCloud]) -> dict[str, float]:
    a, b = PointCloud.concat(ours), PointCloud.concat(ref)
    out = {}
    for name in ("range", "x", "z"):
        edges = np.quantile(_features(b)[name].numpy(), np.linspace(0, 1, 13))
        edges[0], edges[-1] = -np.inf, np.inf
        out[name] = (
            0.5
            * np.abs(
                _histogram(_features(a)[name], edges) - _histogram(_features(b)[name], edges)
            ).sum()
        )
    edges = np.arange(-1.5, 15.5)
    out["sem"] = (
        0.5 * np.abs(_histogram(a.sem.float(), edges) - _histogram(b.sem.float(), edges)).sum()
    )
    return out


def test_drawn_pixels_are_valid_distinct_and_cover_the_whole_image_with_no_lattice() -> None:
    frame = _frame()
    maps = [np.asarray(d) for d in frame.depth_m]
    rasters = [RasterPixelMap(m) for m in maps]
    ks = [k.double().numpy() for k in frame.intrinsics]
    draw = draw_frame_pixels(rasters, ks, 3000, torch.Generator().manual_seed(1), MAX_DEPTH_M)
    assert sum(len(p) for p in draw.surface) == 3000
    for camera in range(len(SIZES)):
        h, w = SIZES[camera]
        pixel = np.concatenate([p.pixel for p in draw.surface if p.camera == camera])
        assert np.unique(pixel).size == pixel.size  # without replacement
        depth = maps[camera].reshape(-1)[pixel]
        assert np.isfinite(depth).all()
        assert (depth > 0).all()  # valid only
        row, col = np.divmod(pixel, w)
        # the whole image: nearly every row and column of the valid area is hit in one draw
        assert np.unique(col).size >= 0.95 * w
        assert np.unique(row).size >= 0.9 * (h - h // 6)
        # no lattice (the old stride-k lift gave residue 0 only): every residue mod 8 of rows and
        # columns is drawn about equally often
        for coord in (row, col):
            residues = np.bincount(coord % 8, minlength=8) / coord.size
            assert residues.min() > 0.5 / 8, residues
    # each camera's share follows its valid pixels (camera 1 is smaller)
    per_camera = np.array([sum(len(p) for p in draw.surface if p.camera == c) for c in range(3)])
    valid = np.array(
        [(np.isfinite(m) & (m > 0) & (np.nan_to_num(m) < 100)).sum() for m in maps],
        dtype=float,
    )
    np.testing.assert_allclose(per_camera / 3000, valid / valid.sum(), atol=0.04)


def test_the_draw_differs_between_seeds_and_repeats_for_one_seed() -> None:
    frame, config = _frame(), _config()
    a, b = _draws(frame, config, range(2))
    (again,) = _draws(frame, config, range(1))
    assert torch.equal(a.points_ego, again.points_ego)
    assert not torch.equal(a.points_ego, b.points_ego)
    # consecutive seeds (epochs) share about as many pixels as independent draws would
    rasters = [RasterPixelMap(np.asarray(d)) for d in frame.depth_m]
    ks = [k.double().numpy() for k in frame.intrinsics]

    def pixels(seed: int) -> set[tuple[int, int]]:
        draw = draw_frame_pixels(
            rasters, ks, 1500, torch.Generator().manual_seed(seed), MAX_DEPTH_M
        )
        return {(p.camera, int(i)) for p in draw.surface for i in p.pixel}

    valid = sum(
        len(p)
        for p in draw_frame_pixels(
            rasters, ks, 1, torch.Generator(), MAX_DEPTH_M, whole=True
        ).surface
    )
    draws = [pixels(seed) for seed in range(21)]
    shared = np.mean([len(draws[i] & draws[i + 1]) for i in range(20)])
    independent = 1500 * 1500 / valid
    assert 0.4 * independent < shared < 2.0 * independent, (shared, independent)


@pytest.mark.parametrize(
    ("strategy", "factor"),
    [("uniform", 2.0), ("dynamic", 2.0), ("dynamic", 5.0), ("dynamic", 10.0), ("voxel", 2.0)],
)
def test_draws_match_the_lift_every_pixel_reference_in_distribution(strategy, factor) -> None:
    frame = _frame()
    config = _config(strategy=strategy, dynamic_factor=factor)
    ours = _draws(frame, config, range(24))
    ref = [_reference(frame, config, 1000 + s) for s in range(24)]
    assert [len(c) for c in ours] == [len(c) for c in ref]
    tv = _total_variation(ours, ref)
    assert max(tv.values()) < 0.03, tv
    if strategy == "dynamic":  # and the strategy did something: more cars than uniform draws
        share = lambda clouds: float(  # noqa: E731
            torch.isin(PointCloud.concat(clouds).sem, torch.tensor(DYNAMIC_TRAIN_IDS))
            .float()
            .mean()
        )
        uniform = _draws(frame, _config(), range(8))
        assert share(ours) > 1.5 * share(uniform)


def test_raster_and_shuffled_maps_give_identical_supervision(tmp_path) -> None:
    frame = _frame()
    shuffled = replace(frame, depth_m=[], semantics=[])
    for c, (depth, sem) in enumerate(zip(frame.depth_m, frame.semantics, strict=True)):
        for name, array in (("depth", depth.astype(np.float16)), ("sem", sem)):
            path = tmp_path / f"{name}{c}.shuffled.npy"
            path.write_bytes(shuffled_bytes(array))
            (shuffled.depth_m if name == "depth" else shuffled.semantics).append(
                ShuffledPixelMap(path)
            )
    raster = replace(frame, depth_m=[d.astype(np.float16) for d in frame.depth_m])
    config = SupervisionConfig(offsets=(0,), points_per_frame=2000, n_queries=20_000)
    outs = [
        build_supervision(
            [f], 0, f.ego_SE3_cam, f.intrinsics, (32, 48), config, torch.Generator().manual_seed(4)
        )
        for f in (raster, shuffled)
    ]
    for name in ("queries", "occ", "sem", "depth"):
        assert torch.equal(getattr(outs[0], name), getattr(outs[1], name)), name


def test_union_takes_up_to_points_per_frame_from_each_source() -> None:
    frame = _frame()
    lidar = torch.randn(900, 3) * 8 + torch.tensor([0.0, 0.0, 1.0])
    frame.lidar_points = lidar
    frame.lidar_origin = torch.tensor([1.0, 0.0, 1.9])
    counts = {}
    for source in ("pseudo", "lidar", "union"):
        config = SupervisionConfig(
            source=source, offsets=(0,), points_per_frame=700, n_queries=10_000, use_semantics=False
        )
        targets = build_supervision(
            [frame],
            0,
            frame.ego_SE3_cam,
            frame.intrinsics,
            (32, 48),
            config,
            torch.Generator().manual_seed(0),
        )
        counts[source] = targets.num_points
    assert counts["pseudo"] == 700
    assert counts["lidar"] == 700  # of 900 points (all in front of the lidar)
    assert counts["union"] == counts["pseudo"] + counts["lidar"]
