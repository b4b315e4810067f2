import pytest
import torch

from queryocc_pl.data import (
    BadSample,
    QueryOccBatch,
    QueryOccSample,
    SkippedBatch,
    collate_samples,
)


def _make_sample(
    n_cams: int, q: int = 64, h: int = 32, w: int = 64, token: str = "t", **extra
) -> QueryOccSample:
    g = torch.Generator().manual_seed(n_cams)
    fields = dict(
        images=torch.randn(n_cams, 3, h, w, generator=g),
        intrinsics=torch.eye(3).repeat(n_cams, 1, 1) * 2.0,
        ego_SE3_cam=torch.eye(4).repeat(n_cams, 1, 1),
        cam_time_s=torch.linspace(0.0, 0.05, n_cams),
        queries=torch.randn(q, 4, generator=g),
        occ=(torch.rand(q, generator=g) > 0.5).float(),
        sem=torch.randint(-1, 15, (q,), generator=g),
        depth=torch.rand(n_cams, h // 16, w // 16, generator=g) * 50,
        dataset="nuscenes" if n_cams == 6 else "av2",
        token=token,
    )
    fields.update(extra)
    return QueryOccSample(**fields)


def test_collate_pads_a_6_and_a_7_camera_sample() -> None:
    six, seven = _make_sample(6, token="a"), _make_sample(7, token="b")
    batch = collate_samples([six, seven])
    assert isinstance(batch, QueryOccBatch)
    assert batch.images.shape == (2, 7, 3, 32, 64)
    assert batch.camera_mask.tolist() == [[True] * 6 + [False], [True] * 7]
    assert torch.equal(batch.images[0, :6], six.images)
    assert batch.images[0, 6].abs().sum() == 0
    assert torch.equal(batch.ego_SE3_cam[0, 6], torch.eye(4))
    assert torch.equal(batch.intrinsics[0, 6], torch.eye(3))
    assert batch.depth[0, 6].abs().sum() == 0
    assert torch.equal(batch.images[1], seven.images)
    assert batch.queries.shape == (2, 64, 4)
    assert batch.sem.dtype == torch.int64
    assert batch.dataset == ["nuscenes", "av2"]
    assert batch.token == ["a", "b"]
    assert batch.vfm is None
    assert not batch.has_eval_targets


def test_the_batch_cameras_are_one_rig_of_its_tensors() -> None:
    batch = collate_samples([_make_sample(6), _make_sample(7)])
    rig = batch.cameras
    assert (rig.batch_size, rig.num_cameras, rig.image_hw) == (2, 7, tuple(batch.images.shape[3:]))
    for name in ("images", "camera_mask", "intrinsics", "ego_SE3_cam", "cam_time_s"):
        assert getattr(rig, name) is getattr(batch, name)  # carried, not copied
    assert rig.camera_mask.tolist()[0] == [True] * 6 + [False]


def test_vfm_missing_in_one_sample_is_masked_not_faked() -> None:
    q = 64
    with_vfm = _make_sample(6, vfm=torch.ones(q, 16), vfm_mask=torch.ones(q, dtype=torch.bool))
    without = _make_sample(7)
    batch = collate_samples([with_vfm, without])
    assert batch.vfm.shape == (2, q, 16)
    assert batch.vfm_mask[0].all()
    assert not batch.vfm_mask[1].any()


def test_eval_targets_collate_and_origins_stay_a_list() -> None:
    ev = dict(
        occ3d_semantics=torch.full((200, 200, 16), 17, dtype=torch.uint8),
        mask_camera=torch.ones(200, 200, 16, dtype=torch.bool),
    )
    a = _make_sample(6, ray_origins=torch.zeros(3, 3, dtype=torch.float64), **ev)
    b = _make_sample(6, ray_origins=torch.zeros(8, 3, dtype=torch.float64), **ev)
    batch = collate_samples([a, b])
    assert batch.has_eval_targets
    assert batch.occ3d_semantics.shape == (2, 200, 200, 16)
    assert [o.shape[0] for o in batch.ray_origins] == [3, 8]
    with pytest.raises(ValueError, match="'occ3d_semantics'"):
        collate_samples([a, _make_sample(6)])


@pytest.mark.parametrize(
    ("key", "bad", "match"),
    [
        ("sem", torch.zeros(64), "'sem': expected dtype torch.int64"),
        ("queries", torch.zeros(64, 3), r"'queries': expected shape"),
        ("occ", torch.zeros(63), "'occ': dimension 'q'"),
        ("intrinsics", torch.zeros(5, 3, 3), "'intrinsics': dimension 'n'"),
        ("images", torch.zeros(6, 3, 32), "'images': expected 4 dims"),
        ("depth", [1.0], "'depth': expected a torch.Tensor"),
    ],
)
@pytest.mark.usefixtures("hand_checks")
def test_validation_names_the_key(key: str, bad: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _make_sample(6, **{key: bad})


def test_collate_rejects_mismatched_sizes_with_the_key() -> None:
    with pytest.raises(ValueError, match="'images'"):
        collate_samples([_make_sample(6), _make_sample(6, h=48)])
    with pytest.raises(ValueError, match="'queries'"):
        collate_samples([_make_sample(6), _make_sample(6, q=32)])
    with pytest.raises(ValueError, match="empty"):
        collate_samples([])
    with pytest.raises(ValueError, match="'vfm' and 'vfm_mask'"):
        _make_sample(6, vfm=torch.zeros(64, 4))


def test_to_and_pin_memory_keep_values() -> None:
    batch = collate_samples(
        [
            _make_sample(
                6,
                ray_origins=torch.ones(2, 3, dtype=torch.float64),
                occ3d_semantics=torch.zeros(200, 200, 16, dtype=torch.uint8),
                mask_camera=torch.zeros(200, 200, 16, dtype=torch.bool),
            )
        ]
    )
    moved = batch.to("cpu", non_blocking=True)
    assert torch.equal(moved.images, batch.images)
    assert torch.equal(moved.ray_origins[0], batch.ray_origins[0])
    moved64 = batch.to(torch.device("meta"))
    assert moved64.images.device.type == "meta"
    assert moved64.ray_origins[0].device.type == "meta"
    assert moved64.token == batch.token


def test_collate_drops_bad_samples_and_lists_their_tokens() -> None:
    good = [_make_sample(6, token="a"), _make_sample(6, token="c")]
    bad = BadSample(dataset="nuscenes", token="b", error="OSError: x.jpg: cannot decode")
    batch = collate_samples([good[0], bad, good[1]])
    assert isinstance(batch, QueryOccBatch)
    assert batch.batch_size == 2
    assert batch.token == ["a", "c"]
    assert batch.bad_tokens == ["b"]
    assert torch.equal(batch.images[1], good[1].images)
    assert collate_samples(good).bad_tokens == []
    assert batch.to("cpu").bad_tokens == ["b"]


def test_collate_of_only_bad_samples_is_a_skipped_batch() -> None:
    batch = collate_samples(
        [BadSample("nuscenes", "b", "ValueError: e"), BadSample("av2", "d", "OSError: e")]
    )
    assert isinstance(batch, SkippedBatch)
    assert batch.bad_tokens == ["b", "d"]
    assert batch.dataset == ["nuscenes", "av2"]
    assert batch.batch_size == 0
    assert not batch.has_eval_targets
    assert batch.to("cpu") is batch
    assert batch.pin_memory() is batch
