"""Ray directions and the vectorised DDA walk against the one-ray-at-a-time NumPy reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from rayiou_reference import ref_cast, ref_ray_directions, ref_walk

from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.metrics.rays import (
    cast_rays,
    lidar_ray_directions,
    lidar_ray_pitches_rad,
    rays_to_voxel_units,
    traverse_first_hits,
)

FREE = 17


def _make_grid(fill: int = FREE) -> torch.Tensor:
    return torch.full(OCC3D_GRID.shape, fill, dtype=torch.uint8)


def _make_scene(seed: int) -> torch.Tensor:
    """Ground at iz = 0..1, random boxes, sparse noise: a rough Occ3D-like label grid."""
    gen = torch.Generator().manual_seed(seed)
    grid = _make_grid()
    grid[:, :, 0:2] = 11
    for _ in range(30):
        x, y = (int(v) for v in torch.randint(0, 190, (2,), generator=gen))
        label = int(torch.randint(1, 17, (1,), generator=gen))
        grid[x : x + 8, y : y + 4, 2 : 2 + int(torch.randint(1, 10, (1,), generator=gen))] = label
    noise = torch.rand(OCC3D_GRID.shape, generator=gen) < 0.002
    grid[noise] = 16
    return grid


def _walk_both(occupied: np.ndarray, origin_v, end_v):
    """Vectorised and reference walk of one ray through one grid."""
    o = torch.tensor([origin_v], dtype=torch.float32)
    e = torch.tensor([end_v], dtype=torch.float32)
    distance, voxel = traverse_first_hits(torch.from_numpy(occupied)[None], o, e)
    ref_distance, ref_voxel = ref_walk(occupied, o[0].numpy(), e[0].numpy())
    return (float(distance[0, 0]), tuple(voxel[0, 0].tolist())), (ref_distance, ref_voxel)


def test_ray_directions_follow_the_protocol():
    pitches = lidar_ray_pitches_rad()
    assert len(pitches) == 39
    assert pitches[0] == pytest.approx(-math.pi / 4)
    assert pitches[9] == pytest.approx(-(math.pi / 2 - math.atan(10)))
    assert pitches[-2] < 0.21 <= pitches[-1]
    directions = lidar_ray_directions()
    assert directions.shape == (14040, 3)
    assert directions.dtype == torch.float32
    # Bit-identical to the independent reference generation.
    assert np.array_equal(directions.numpy(), ref_ray_directions())
    # Row 360 * i + a is pitch i, azimuth a degrees.
    p, a = pitches[3], math.radians(90)
    expected = (math.cos(p) * math.cos(a), math.cos(p) * math.sin(a), math.sin(p))
    assert directions[3 * 360 + 90].tolist() == pytest.approx(expected, abs=1e-7)


def test_wall_at_a_known_distance_in_metres():
    labels = _make_grid()
    labels[110, :, :] = 15  # a wall from x = 4.0 m to 4.4 m
    origin = torch.tensor([[0.1, 0.1, 1.9]], dtype=torch.float64)  # voxel x = 100.25
    direction = torch.tensor([[1.0, 0.0, 0.0]])
    label, distance = cast_rays(labels[None], origin, direction)
    assert int(label[0, 0, 0]) == 15
    # The ray leaves the wall voxel at x = 4.4 m, 4.3 m from the origin.
    assert float(distance[0, 0, 0]) == pytest.approx(4.3, abs=1e-6)
    assert float(distance[0, 0, 0]) == float(np.float32(10.75) * np.float32(0.4))


def test_no_hit_gives_the_last_voxel_in_the_grid():
    labels = _make_grid()
    origin = torch.tensor([[0.1, 0.1, 1.9]], dtype=torch.float64)
    label, distance = cast_rays(labels[None], origin, torch.tensor([[-1.0, 0.0, 0.0]]))
    assert int(label[0, 0, 0]) == FREE
    assert float(distance[0, 0, 0]) == pytest.approx(40.1, abs=1e-5)  # leaves at x = -40 m


def test_ray_along_a_voxel_edge_breaks_the_tie_towards_y():
    occupied = np.zeros(OCC3D_GRID.shape, dtype=bool)
    occupied[101, 100, 5] = True  # visited if the tie went to x first
    occupied[100, 101, 5] = True  # visited first with the reference's rule (y wins)
    got, ref = _walk_both(occupied, (100.0, 100.0, 5.5), (101.0, 101.0, 5.5))
    assert got == ref
    assert got[1] == (100, 101, 5)
    assert got[0] == pytest.approx(math.sqrt(2.0), abs=1e-12)  # exits at the next x face


def test_ray_through_voxel_corners_prefers_z_then_y():
    occupied = np.zeros(OCC3D_GRID.shape, dtype=bool)
    occupied[100, 101, 5] = True  # y-first would land here
    occupied[100, 100, 6] = True  # z wins the three-way tie
    got, ref = _walk_both(occupied, (100.0, 100.0, 5.0), (101.0, 101.0, 6.0))
    assert got == ref
    assert got[1] == (100, 100, 6)
    # Without the z voxel the walk goes z, then y (x < y is false), then x.
    occupied[100, 100, 6] = False
    occupied[100, 101, 5] = False
    occupied[100, 101, 6] = True
    got, ref = _walk_both(occupied, (100.0, 100.0, 5.0), (101.0, 101.0, 6.0))
    assert got == ref
    assert got[1] == (100, 101, 6)


def test_origin_outside_the_grid():
    occupied = np.zeros(OCC3D_GRID.shape, dtype=bool)
    occupied[:, :, 0] = True
    # Above the grid looking up: never enters, the reference's defaults.
    got, ref = _walk_both(occupied, (100.3, 100.6, 20.2), (100.5, 100.9, 21.0))
    assert got == ref == (-1.0, (0, 0, 0))
    # Above the grid looking down: enters through the top, hits the ground.
    got, ref = _walk_both(occupied, (100.3, 100.6, 20.2), (100.5, 100.9, 19.0))
    assert got == ref
    assert got[1][2] == 0
    # So far away that the reference's 1000-step budget runs out before entering.
    got, ref = _walk_both(occupied, (-1500.5, 100.5, 5.5), (-1499.5, 100.5, 5.5))
    assert got == ref == (-1.0, (0, 0, 0))
    # Negative coordinates truncate towards zero (C int()), so -0.5 starts in voxel 0.
    got, ref = _walk_both(occupied, (-0.5, 100.5, 5.5), (-0.5, 101.5, 5.0))
    assert got == ref


def test_voxel_units_are_computed_in_float64_whatever_the_origin_dtype():
    origin = torch.tensor([[3.3, -7.1, 1.84]], dtype=torch.float32)
    direction = lidar_ray_directions()[:360:7]
    lower = np.array([-40.0, -40.0, -1.0], dtype=np.float32)
    scale = np.array([0.4] * 3, dtype=np.float32)
    o_np = origin.numpy().astype(np.float64)  # the protocol's origins are float64
    expected_origin = ((o_np - lower) / scale).astype(np.float32)
    expected_end = ((direction.numpy() + o_np - lower) / scale).astype(np.float32)
    # float32 arithmetic rounds differently: the promotion is what makes the dtypes agree.
    end_in_float32 = (direction.numpy() + origin.numpy() - lower) / scale
    assert not np.array_equal(end_in_float32, expected_end)
    for dtype in (torch.float32, torch.float64):
        origin_v, end_v = rays_to_voxel_units(origin.to(dtype), direction)
        assert origin_v.dtype == end_v.dtype == torch.float32
        assert np.array_equal(origin_v.numpy(), expected_origin)
        assert np.array_equal(end_v[0].numpy(), expected_end)


@pytest.mark.parametrize("origin_dtype", [torch.float64, torch.float32])
def test_random_scene_matches_reference_ray_for_ray(origin_dtype):
    labels = torch.stack((_make_scene(0), _make_scene(1)))
    origins = torch.tensor([[0.98, 0.0, 1.84], [-12.3, 6.7, 1.9]], dtype=origin_dtype)
    rng = np.random.default_rng(3)
    all_directions = ref_ray_directions()
    chosen = rng.choice(len(all_directions), 120, replace=False)
    directions = torch.from_numpy(all_directions[chosen])
    label, distance = cast_rays(labels, origins, directions)
    mismatches = 0
    for g in range(2):
        grid = labels[g].numpy()
        for k in range(2):
            for r in range(len(chosen)):
                ref_label, ref_distance = ref_cast(
                    grid, origins[k].numpy(), all_directions[chosen[r]]
                )
                same_label = ref_label == int(label[g, k, r])
                mismatches += not (same_label and ref_distance == float(distance[g, k, r]))
    assert mismatches == 0
    assert label.shape == (2, 2, 120)
    assert distance.dtype == torch.float32


def test_walks_of_several_grids_equal_separate_walks():
    labels = torch.stack((_make_scene(4), _make_scene(5), _make_grid()))
    origins = torch.tensor([[1.0, 2.0, 1.8]], dtype=torch.float64)
    directions = lidar_ray_directions()[::7]
    label, distance = cast_rays(labels, origins, directions)
    for g in range(3):
        single_label, single_distance = cast_rays(labels[g : g + 1], origins, directions)
        assert torch.equal(single_label[0], label[g])
        assert torch.equal(single_distance[0], distance[g])


@pytest.mark.usefixtures("hand_checks")
def test_bad_inputs_raise_clear_errors():
    with pytest.raises(ValueError, match="labels: expected shape"):
        cast_rays(torch.zeros(1, 10, 10, 10, dtype=torch.uint8), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="origins_m: expected shape"):
        cast_rays(_make_grid()[None], torch.zeros(3))
    with pytest.raises(ValueError, match="at most 7 grids"):
        traverse_first_hits(
            torch.zeros(8, 4, 4, 4, dtype=torch.bool), torch.zeros(1, 3), torch.ones(1, 3)
        )


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_walk_equals_cpu_walk_bit_for_bit():
    labels = torch.stack((_make_scene(0), _make_scene(1)))
    origins = torch.tensor([[0.98, 0.0, 1.84], [-12.3, 6.7, 1.9]], dtype=torch.float64)
    cpu_label, cpu_distance = cast_rays(labels, origins)
    gpu_label, gpu_distance = cast_rays(labels.cuda(), origins.cuda())
    assert gpu_label.is_cuda
    assert torch.equal(cpu_label, gpu_label.cpu())
    assert torch.equal(cpu_distance, gpu_distance.cpu())


def test_real_occ3d_sample_matches_reference():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "data/occ3d-sample/gts/scene-1077"
    with np.load(path / "29796060110c4163b07f06eff4af0753/labels.npz") as data:
        gt = torch.from_numpy(data["semantics"])
    labels = torch.stack((gt, torch.roll(gt, shifts=(1, -1), dims=(0, 1))))
    origins = torch.tensor([[0.9437, 0.0, 1.8402]], dtype=torch.float64)
    all_directions = ref_ray_directions()
    chosen = np.random.default_rng(7).choice(len(all_directions), 200, replace=False)
    label, distance = cast_rays(labels, origins, torch.from_numpy(all_directions[chosen]))
    got = [(int(label[g, 0, r]), float(distance[g, 0, r])) for g in range(2) for r in range(200)]
    ref = [
        ref_cast(labels[g].numpy(), origins[0].numpy(), all_directions[chosen[r]])
        for g in range(2)
        for r in range(200)
    ]
    assert got == [(lab, float(d)) for lab, d in ref]
    assert len({lab for lab, _ in got}) > 3  # the rays see several classes
