import pytest
import torch

from queryocc_pl.classes import DYNAMIC_TRAIN_IDS, TRAIN_CLASS_NAMES
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.subsample import subsample, subsample_indices

CAR = TRAIN_CLASS_NAMES.index("car")
MANMADE = TRAIN_CLASS_NAMES.index("manmade")


def _make_cloud(points: torch.Tensor, sem: torch.Tensor) -> PointCloud:
    p = points.shape[0]
    return PointCloud(
        points_ego=points.float(),
        origins_ego=torch.zeros(p, 3),
        time_s=torch.zeros(p),
        sem=sem,
    )


def _make_labelled_cloud(p: int, dynamic_share: float, seed: int = 0) -> PointCloud:
    g = torch.Generator().manual_seed(seed)
    n_dyn = int(p * dynamic_share)
    sem = torch.cat(
        [
            torch.full((n_dyn,), CAR),
            torch.full((p - n_dyn - p // 10,), MANMADE),
            torch.full((p // 10,), -1),
        ]
    )
    return _make_cloud(torch.randn(p, 3, generator=g) * 20, sem)


def _make_voxel_cloud(points_per_voxel: list[int], voxel_size_m: float = 0.4) -> PointCloud:
    """Voxel i (along x) holds ``points_per_voxel[i]`` points strictly inside it."""
    g = torch.Generator().manual_seed(0)
    chunks = []
    for i, count in enumerate(points_per_voxel):
        inside = 0.05 + 0.3 * torch.rand(count, 3, generator=g)
        chunks.append((inside + torch.tensor([float(i), 3.0, -2.0])) * voxel_size_m)
    points = torch.cat(chunks)
    return _make_cloud(points, torch.zeros(points.shape[0], dtype=torch.int64))


def _voxel_counts(cloud: PointCloud, voxel_size_m: float = 0.4) -> torch.Tensor:
    cell = torch.floor(cloud.points_ego / voxel_size_m).long()
    return torch.unique(cell, dim=0, return_counts=True)[1]


def test_uniform_is_seeded_sorted_and_without_repeats() -> None:
    cloud = _make_labelled_cloud(1000, 0.1)
    a = subsample_indices(cloud, 300, generator=torch.Generator().manual_seed(5))
    b = subsample_indices(cloud, 300, generator=torch.Generator().manual_seed(5))
    c = subsample_indices(cloud, 300, generator=torch.Generator().manual_seed(6))
    assert a.shape == (300,)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert torch.equal(a, a.unique())  # increasing, unique
    assert len(subsample(cloud, 300, generator=torch.Generator().manual_seed(5))) == 300


@pytest.mark.parametrize("strategy", ["uniform", "dynamic", "voxel"])
def test_fewer_points_than_asked_keeps_all(strategy: str) -> None:
    cloud = _make_labelled_cloud(50, 0.2)
    assert subsample_indices(cloud, 30_000, strategy=strategy).tolist() == list(range(50))  # type: ignore[arg-type]


@pytest.mark.parametrize("factor", [1.0, 2.0, 5.0, 10.0])
def test_dynamic_factor_shifts_class_proportions(factor: float) -> None:
    p, n, share = 200_000, 2_000, 0.1
    cloud = _make_labelled_cloud(p, share)
    index = subsample_indices(
        cloud, n, "dynamic", dynamic_factor=factor, generator=torch.Generator().manual_seed(1)
    )
    picked = cloud.sem[index]
    got = torch.isin(picked, torch.tensor(DYNAMIC_TRAIN_IDS)).float().mean().item()
    expected = factor * share / (factor * share + (1 - share))  # 0.1, 0.18, 0.36, 0.53
    std = (expected * (1 - expected) / n) ** 0.5
    assert abs(got - expected) < 4 * std
    assert index.unique().numel() == n


def test_voxel_uniform_takes_one_point_per_voxel() -> None:
    cloud = _make_voxel_cloud([1 + (i % 7) * 10 for i in range(200)])
    index = subsample_indices(cloud, 150, "voxel", generator=torch.Generator().manual_seed(2))
    assert index.numel() == 150
    assert _voxel_counts(cloud.select(index)).max().item() == 1
    # More points than voxels: every voxel once, then a second point in some, never a third.
    index = subsample_indices(cloud, 300, "voxel", generator=torch.Generator().manual_seed(2))
    counts = _voxel_counts(cloud.select(index))
    assert counts.numel() == 200
    assert counts.min().item() == 1
    assert counts.max().item() == 2


def test_voxel_uniform_ignores_point_density() -> None:
    # 50 dense voxels (100 points each) and 50 sparse ones (1 point): uniform point sampling
    # would pick dense voxels 99 % of the time, voxel-uniform half of the time.
    cloud = _make_voxel_cloud([100] * 50 + [1] * 50)
    index = subsample_indices(cloud, 50, "voxel", generator=torch.Generator().manual_seed(3))
    dense = (index < 5000).sum().item()
    assert 15 <= dense <= 35  # hypergeometric mean 25, std 2.5
    uniform = subsample_indices(cloud, 50, "uniform", generator=torch.Generator().manual_seed(3))
    assert (uniform < 5000).sum().item() >= 45


@pytest.mark.usefixtures("hand_checks")
def test_bad_arguments() -> None:
    cloud = _make_labelled_cloud(100, 0.1)
    with pytest.raises(ValueError, match="strategy must be one of"):
        subsample_indices(cloud, 10, "random")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="n_points must be >= 1"):
        subsample_indices(cloud, 0)
    with pytest.raises(ValueError, match="dynamic_factor must be > 0"):
        subsample_indices(cloud, 10, "dynamic", dynamic_factor=0.0)
