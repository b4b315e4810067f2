import pytest
import torch

from queryocc_pl.data.batch import QueryOccSample
from queryocc_pl.supervision.point_cloud import PointCloud
from queryocc_pl.supervision.queries import (
    DEFAULT_DELTA_M,
    MIN_RAY_LENGTH_M,
    QueryDraws,
    QueryTargets,
    draw_queries,
    generate_queries,
)

DELTA_M = 0.3


def _make_cloud(with_vfm: bool = True) -> PointCloud:
    """Four points seen from two origins at different times; point 3 has no valid VFM."""
    points = torch.tensor(
        [[10.0, 0.0, 0.0], [0.0, -20.0, 1.0], [5.0, 5.0, -1.5], [-30.0, 2.0, 3.0]]
    )
    origins = torch.tensor([[0.0, 0.0, 1.8], [0.0, 0.0, 1.8], [2.0, 0.0, 1.8], [2.0, 0.0, 1.8]])
    vfm = torch.arange(8, dtype=torch.float32).view(4, 2) + 1.0
    return PointCloud(
        points_ego=points,
        origins_ego=origins,
        time_s=torch.tensor([-1.0, -1.0, 0.5, 0.5]),
        sem=torch.tensor([3, -1, 14, 7]),
        vfm=vfm if with_vfm else None,
        vfm_mask=torch.tensor([True, True, True, False]) if with_vfm else None,
    )


def _draws(
    cloud: PointCloud,
    n: int,
    seed: int,
    max_range_m: float | None = None,
    sampling: str = "ray",
    delta_m: float = DELTA_M,
) -> QueryDraws:
    """The point index and r of every query ``generate_queries`` makes with the same arguments
    and seed: its first step is this call of ``draw_queries``, on a fresh generator."""
    ray = cloud.points_ego - cloud.origins_ego
    usable = ray.norm(dim=-1) >= MIN_RAY_LENGTH_M
    generator = torch.Generator().manual_seed(seed)
    return draw_queries(cloud, ray, usable, n, delta_m, generator, max_range_m, sampling)  # type: ignore[arg-type]


def _generate(
    n: int = 10_000, seed: int = 0, **kwargs: object
) -> tuple[PointCloud, QueryTargets, QueryDraws]:
    cloud = _make_cloud()
    targets = generate_queries(
        cloud, n, delta_m=DELTA_M, generator=torch.Generator().manual_seed(seed), **kwargs
    )  # type: ignore[arg-type]
    return cloud, targets, _draws(cloud, n, seed, **kwargs)  # type: ignore[arg-type]


def _reference_queries(cloud: PointCloud, occ: torch.Tensor, draws: QueryDraws) -> torch.Tensor:
    """Eqs. 3 and 4 written plainly, from the drawn point index and r."""
    out = []
    for i in range(occ.shape[0]):
        j = int(draws.point_index[i])
        p, o, r = (
            cloud.points_ego[j].double(),
            cloud.origins_ego[j].double(),
            float(draws.ray_r[i]),
        )
        xyz = o + r * (p - o) if occ[i] == 0 else p + r * (p - o) / (p - o).norm()
        out.append(torch.cat([xyz, cloud.time_s[j].double().view(1)]))
    return torch.stack(out)


def test_shapes_and_exact_balance() -> None:
    _, targets, _ = _generate(10_001)
    assert targets.queries.shape == (10_001, 4)
    assert targets.queries.dtype == torch.float32
    assert targets.occ.dtype == torch.float32
    assert targets.sem.dtype == torch.int64
    assert targets.occ[:5000].sum().item() == 0.0
    assert targets.occ.sum().item() == 5001.0


def test_negatives_lie_strictly_between_origin_and_point() -> None:
    cloud, targets, draws = _generate()
    neg = targets.occ == 0
    j = draws.point_index[neg]
    q = targets.queries[neg, :3].double()
    p, o = cloud.points_ego[j].double(), cloud.origins_ego[j].double()
    ray = p - o
    # Collinear: (q - o) x (p - o) = 0, relative to the ray length.
    cross = torch.linalg.cross(q - o, ray).norm(dim=1) / ray.norm(dim=1) ** 2
    assert cross.max().item() < 1e-6
    r = ((q - o) * ray).sum(dim=1) / (ray * ray).sum(dim=1)
    assert r.min().item() > 0.0
    assert r.max().item() < 1.0
    assert torch.allclose(r, draws.ray_r[neg].double(), atol=1e-6)
    assert draws.ray_r[neg].min().item() > 0.0
    assert draws.ray_r[neg].max().item() < 1.0


def test_positives_lie_within_delta_behind_the_point() -> None:
    cloud, targets, draws = _generate()
    pos = targets.occ == 1
    j = draws.point_index[pos]
    q = targets.queries[pos, :3].double()
    p, o = cloud.points_ego[j].double(), cloud.origins_ego[j].double()
    unit = (p - o) / (p - o).norm(dim=1, keepdim=True)
    behind = q - p
    along = (behind * unit).sum(dim=1)
    assert torch.linalg.cross(behind, unit).norm(dim=1).max().item() < 1e-5  # same ray
    assert along.min().item() > 0.0
    assert along.max().item() <= DELTA_M + 1e-5
    assert torch.allclose(along, draws.ray_r[pos].double(), atol=1e-5)
    # r is spread over the whole buffer, not stuck at one end.
    assert along.mean().item() == pytest.approx(DELTA_M / 2, abs=0.02)


def test_fast_path_matches_the_plain_equations() -> None:
    cloud, targets, draws = _generate(400)
    reference = _reference_queries(cloud, targets.occ, draws)
    assert torch.allclose(targets.queries.double(), reference, atol=1e-5)


def test_targets_follow_the_points() -> None:
    cloud, targets, draws = _generate()
    pos = targets.occ == 1
    assert torch.equal(targets.sem[pos], cloud.sem[draws.point_index[pos]])
    assert (targets.sem[~pos] == -1).all()
    assert torch.equal(targets.queries[:, 3], cloud.time_s[draws.point_index])
    assert targets.vfm is not None
    assert targets.vfm_mask is not None
    expected_mask = pos & (draws.point_index != 3)
    assert torch.equal(targets.vfm_mask, expected_mask)
    assert torch.equal(targets.vfm[expected_mask], cloud.vfm[draws.point_index[expected_mask]])
    assert targets.vfm[~expected_mask].abs().sum().item() == 0.0
    no_vfm = generate_queries(_make_cloud(with_vfm=False), 100)
    assert no_vfm.vfm is None
    assert no_vfm.vfm_mask is None


def test_points_are_drawn_uniformly_for_each_half() -> None:
    _, _, draws = _generate(40_000)
    for half in (draws.point_index[:20_000], draws.point_index[20_000:]):
        counts = torch.bincount(half, minlength=4).float()
        # 5000 expected per point; binomial std ~ 61.
        assert (counts - 5000).abs().max().item() < 300


def test_deterministic_for_a_seed() -> None:
    _, a, a_draws = _generate(seed=7)
    _, b, b_draws = _generate(seed=7)
    _, c, _ = _generate(seed=8)
    assert torch.equal(a.queries, b.queries)
    assert torch.equal(a_draws.point_index, b_draws.point_index)
    assert not torch.equal(a.queries, c.queries)


def _in_square(queries: torch.Tensor, range_m: float) -> torch.Tensor:
    return (queries[:, :2].abs() <= range_m).all(dim=1)


@pytest.mark.parametrize("sampling", ["ray", "volume"])
def test_max_range_drops_far_queries_as_rejection_sampling(sampling: str) -> None:
    """Conditioned draws against the plain reference: draw without a range, reject far queries."""
    cloud = _make_cloud()
    # points 1 (|y| = 20) and 3 (|x| = 30) lie beyond 15 m; the near parts of their rays do not
    ranged = generate_queries(
        cloud, 200_000, DELTA_M, torch.Generator().manual_seed(1), 15.0, sampling
    )
    plain = generate_queries(
        cloud, 400_000, DELTA_M, torch.Generator().manual_seed(2), None, sampling
    )
    ranged_draws = _draws(cloud, 200_000, 1, 15.0, sampling)
    plain_draws = _draws(cloud, 400_000, 2, None, sampling)
    assert ranged.num_queries == 200_000
    assert ranged.occ.sum().item() == 100_000
    assert bool(_in_square(ranged.queries, 15.0 + 1e-4).all())
    # geometry: each query is eq. 3 / 4 of its point and r
    head = slice(99_900, 100_100)
    subset = QueryDraws(
        ranged_draws.point_index[head],
        ranged_draws.ray_r[head],
        n_negatives=100_000 - head.start,
    )
    reference = _reference_queries(cloud, ranged.occ[head], subset).float()
    assert torch.allclose(reference, ranged.queries[head], atol=1e-4)
    kept = _in_square(plain.queries, 15.0)
    for occupied in (0.0, 1.0):
        mine = ranged_draws.point_index[ranged.occ == occupied]
        ref_rows = kept & (plain.occ == occupied)
        ref = plain_draws.point_index[ref_rows]
        share = torch.bincount(mine, minlength=4).double() / mine.numel()
        ref_share = torch.bincount(ref, minlength=4).double() / ref.numel()
        assert torch.allclose(share, ref_share, atol=0.01), (occupied, share, ref_share)
        for j in range(4):  # r within each point: same mean and spread as the rejected draw
            r_mine = ranged_draws.ray_r[ranged.occ == occupied][mine == j]
            r_ref = plain_draws.ray_r[ref_rows][ref == j]
            if r_ref.numel() < 1000:
                assert r_mine.numel() < 0.01 * mine.numel()
                continue
            assert abs(r_mine.mean().item() - r_ref.mean().item()) < 0.01
            assert abs(r_mine.std().item() - r_ref.std().item()) < 0.01
    negatives = ranged_draws.point_index[ranged.occ == 0]
    assert set(negatives.tolist()) == {0, 1, 2, 3}  # far points keep their near free space
    assert set(ranged_draws.point_index[ranged.occ == 1].tolist()) == {0, 2}
    pos = ranged.occ == 1
    assert set(ranged.sem[pos].tolist()) == {3, 14}
    # the in-range share of point 1's ray (y from 0 to -20, cut at -15) is 0.75
    r1 = ranged_draws.ray_r[:100_000][negatives == 1]
    assert r1.max().item() <= 0.75 + 1e-6
    with pytest.raises(ValueError, match="no point's buffer"):
        generate_queries(cloud, 10, max_range_m=1.0)


def test_free_space_queries_within_range() -> None:
    from queryocc_pl.supervision.queries import free_space_queries

    rays = PointCloud(
        points_ego=torch.tensor([[100.0, 0.0, 2.0], [50.0, 60.0, 2.0], [-90.0, -90.0, 2.0]]),
        origins_ego=torch.tensor([[0.0, 0.0, 1.8], [50.0, 0.0, 1.8], [0.0, 0.0, 1.8]]),
        time_s=torch.zeros(3),
        sem=torch.full((3,), -1),
    )
    q = free_space_queries(rays, 60_000, torch.Generator().manual_seed(0), max_range_m=40.0)
    assert bool(_in_square(q, 40.0 + 1e-4).all())
    # rejection reference: ray 1 (x = 50) never enters the square; rays 0 and 2 for r < 0.4, 4/9
    plain = free_space_queries(rays, 200_000, torch.Generator().manual_seed(1))
    plain = plain[_in_square(plain, 40.0)]
    assert not bool(((q[:, 0] - 50.0).abs() < 1e-3).any())
    for got in (q, plain):
        on_x_axis = (got[:, 1].abs() < 1e-3).double().mean().item()
        assert abs(on_x_axis - 0.4 / (0.4 + 4 / 9)) < 0.01


def test_zero_length_rays_are_never_used() -> None:
    cloud = _make_cloud()
    degenerate = PointCloud.concat(
        [
            cloud,
            PointCloud(
                points_ego=torch.tensor([[1.0, 1.0, 1.0]]),
                origins_ego=torch.tensor([[1.0, 1.0, 1.0]]),
                time_s=torch.zeros(1),
                sem=torch.zeros(1, dtype=torch.int64),
                vfm=torch.zeros(1, 2),
            ),
        ]
    )
    targets = generate_queries(degenerate, 2000, generator=torch.Generator().manual_seed(0))
    draws = _draws(degenerate, 2000, 0, delta_m=DEFAULT_DELTA_M)
    assert 4 not in draws.point_index.tolist()
    assert torch.isfinite(targets.queries).all()


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="n_queries must be >= 2"):
        generate_queries(_make_cloud(), 1)
    with pytest.raises(ValueError, match="delta_m must be > 0"):
        generate_queries(_make_cloud(), 10, delta_m=0.0)
    assert 0.2 <= DEFAULT_DELTA_M <= 0.4


def test_targets_fill_a_batch_sample() -> None:
    _, targets, _ = _generate(64)
    sample = QueryOccSample(
        images=torch.zeros(1, 3, 16, 32),
        intrinsics=torch.eye(3).unsqueeze(0),
        ego_SE3_cam=torch.eye(4).unsqueeze(0),
        cam_time_s=torch.zeros(1),
        depth=torch.zeros(1, 1, 2),
        dataset="synthetic",
        token="t0",
        queries=targets.queries,
        occ=targets.occ,
        sem=targets.sem,
        vfm=targets.vfm,
        vfm_mask=targets.vfm_mask,
    )
    assert sample.queries.shape == (64, 4)
    assert sample.vfm is not None
    assert sample.vfm.shape == (64, 2)


def test_volume_negative_sampling_is_uniform_in_the_swept_cone() -> None:
    from queryocc_pl.supervision.queries import negative_fraction

    u = torch.rand(200_000, generator=torch.Generator().manual_seed(0))
    ray = negative_fraction(u, "ray")
    volume = negative_fraction(u, "volume")
    assert torch.equal(ray, u)
    # density 3 r^2 on (0, 1): mean 3/4, P(r < 1/2) = 1/8
    assert abs(volume.mean().item() - 0.75) < 0.003
    assert abs((volume < 0.5).float().mean().item() - 0.125) < 0.003
    assert (volume > 0).all()
    assert (volume < 1).all()


@pytest.mark.usefixtures("hand_checks")
def test_unknown_negative_sampling_is_an_error() -> None:
    from queryocc_pl.supervision.queries import negative_fraction

    with pytest.raises(ValueError, match="negative_sampling"):
        negative_fraction(torch.rand(8), "sphere")  # type: ignore[arg-type]
