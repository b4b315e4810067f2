import pytest
import torch

from queryocc_pl.geometry import rotation_from_quaternion_wxyz, se3_from_rotation_translation
from queryocc_pl.supervision.point_cloud import PointCloud, gather_rows


def _make_cloud(p: int = 5, vfm_dim: int | None = None, seed: int = 0) -> PointCloud:
    g = torch.Generator().manual_seed(seed)
    return PointCloud(
        points_ego=torch.randn(p, 3, generator=g) * 10,
        origins_ego=torch.randn(p, 3, generator=g),
        time_s=torch.arange(p, dtype=torch.float32) * 0.5,
        sem=torch.arange(p) % 16 - 1,
        vfm=None if vfm_dim is None else torch.randn(p, vfm_dim, generator=g),
    )


def test_vfm_mask_defaults_to_all_true() -> None:
    cloud = _make_cloud(4, vfm_dim=3)
    assert cloud.vfm_mask is not None
    assert cloud.vfm_mask.tolist() == [True] * 4
    assert cloud.vfm_dim == 3
    assert len(cloud) == 4


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("sem", torch.zeros(5, dtype=torch.int32), "PointCloud.sem: expected dtype torch.int64"),
        ("sem", torch.full((5,), 15), "PointCloud.sem: expected trained ids 0..14 or -1, got 15"),
        ("origins_ego", torch.zeros(4, 3), r"PointCloud.origins_ego: expected shape \(5, 3\)"),
        ("time_s", torch.zeros(5, dtype=torch.float64), "PointCloud.time_s: expected dtype"),
        ("vfm_mask", torch.ones(5, dtype=torch.bool), "given without PointCloud.vfm"),
    ],
)
@pytest.mark.usefixtures("hand_checks")
def test_validation_names_the_field(field: str, value: torch.Tensor, message: str) -> None:
    cloud = _make_cloud(5)
    kwargs = {
        "points_ego": cloud.points_ego,
        "origins_ego": cloud.origins_ego,
        "time_s": cloud.time_s,
        "sem": cloud.sem,
        field: value,
    }
    with pytest.raises(ValueError, match=message):
        PointCloud(**kwargs)


def test_concat_fills_missing_vfm_with_invalid_zeros() -> None:
    a = _make_cloud(3, vfm_dim=2)
    b = _make_cloud(2, vfm_dim=None, seed=1)
    both = PointCloud.concat([a, b])
    assert len(both) == 5
    assert both.vfm is not None
    assert both.vfm_mask is not None
    assert both.vfm_mask.tolist() == [True, True, True, False, False]
    assert torch.equal(both.vfm[:3], a.vfm)
    assert both.vfm[3:].abs().sum().item() == 0.0
    assert torch.equal(both.sem, torch.cat([a.sem, b.sem]))
    with pytest.raises(ValueError, match="different widths"):
        PointCloud.concat([a, _make_cloud(2, vfm_dim=4)])
    with pytest.raises(ValueError, match="empty sequence"):
        PointCloud.concat([])


def test_transform_moves_points_and_origins_not_times() -> None:
    cloud = _make_cloud(6)
    rotation = rotation_from_quaternion_wxyz(torch.tensor([0.9, 0.1, -0.2, 0.3]))
    translation = torch.tensor([5.0, -2.0, 1.0])
    moved = cloud.transform(se3_from_rotation_translation(rotation, translation))
    assert torch.allclose(moved.points_ego, cloud.points_ego @ rotation.T + translation, atol=1e-5)
    assert torch.allclose(
        moved.origins_ego, cloud.origins_ego @ rotation.T + translation, atol=1e-5
    )
    assert torch.equal(moved.time_s, cloud.time_s)
    assert torch.equal(moved.sem, cloud.sem)
    # Rigid: ray lengths are preserved.
    lengths = (cloud.points_ego - cloud.origins_ego).norm(dim=1)
    assert torch.allclose((moved.points_ego - moved.origins_ego).norm(dim=1), lengths, atol=1e-4)


@pytest.mark.usefixtures("hand_checks")
def test_transform_by_a_non_se3_is_an_error() -> None:
    with pytest.raises(ValueError, match=r"expected dst_SE3_src \(4, 4\)"):
        _make_cloud(5).transform(torch.eye(3))


def test_select_by_mask_and_index() -> None:
    cloud = _make_cloud(5, vfm_dim=2)
    by_mask = cloud.select(torch.tensor([True, False, True, False, False]))
    assert torch.equal(by_mask.points_ego, cloud.points_ego[[0, 2]])
    by_index = cloud.select(torch.tensor([4, 4, -1, 0]))
    assert torch.equal(by_index.points_ego, cloud.points_ego[[4, 4, 4, 0]])
    assert torch.equal(by_index.vfm, cloud.vfm[[4, 4, 4, 0]])
    assert by_index.sem.tolist() == cloud.sem[[4, 4, 4, 0]].tolist()
    with pytest.raises(ValueError, match="mask has shape"):
        cloud.select(torch.ones(4, dtype=torch.bool))
    with pytest.raises(ValueError, match="out of range"):
        cloud.select(torch.tensor([5]))


@pytest.mark.parametrize("dtype", [torch.float32, torch.int64, torch.bool, torch.float16])
def test_gather_rows_matches_index_select(dtype: torch.dtype) -> None:
    values = (torch.arange(40).reshape(10, 4) % 7).to(dtype)
    index = torch.tensor([3, 3, 0, 9, 5])
    reference = values.index_select(0, index)
    assert torch.equal(gather_rows(values, index), reference)
    out = torch.empty(5, 4, dtype=dtype)
    assert gather_rows(values, index, out=out) is out
    assert torch.equal(out, reference)
    assert torch.equal(gather_rows(values[:, 0], index), values[:, 0][index])


def test_empty_cloud() -> None:
    cloud = PointCloud.empty(vfm_dim=8)
    assert len(cloud) == 0
    assert cloud.vfm is not None
    assert tuple(cloud.vfm.shape) == (0, 8)
