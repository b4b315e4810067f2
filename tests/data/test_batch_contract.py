"""The batch contract follows its one field table: the docs, the dataclasses, the collate rules
and the supervision keys of a sample."""

import dataclasses
import pickle
from pathlib import Path

import pytest
import torch

from queryocc_pl.data import QueryOccBatch, QueryOccSample, collate_samples
from queryocc_pl.data.batch_fields import FIELDS, Collate, markdown_table
from queryocc_pl.data.keyframe_dataset import supervision_fields
from queryocc_pl.supervision.builder import SupervisionTargets
from queryocc_pl.supervision.render_rays import RenderRays

ARCHITECTURE = Path(__file__).parents[2] / "docs" / "architecture.md"


def _make_sample(n_cams: int, q: int = 8, token: str = "t", **extra) -> QueryOccSample:
    g = torch.Generator().manual_seed(n_cams)
    return QueryOccSample(
        images=torch.randn(n_cams, 3, 32, 64, generator=g),
        intrinsics=torch.eye(3).repeat(n_cams, 1, 1),
        ego_SE3_cam=torch.eye(4).repeat(n_cams, 1, 1),
        cam_time_s=torch.zeros(n_cams),
        queries=torch.randn(q, 4, generator=g),
        occ=torch.ones(q),
        sem=torch.zeros(q, dtype=torch.int64),
        depth=torch.rand(n_cams, 2, 4, generator=g),
        dataset="nuscenes",
        token=token,
        **extra,
    )


def _render(r: int, d: int | None = None) -> dict[str, torch.Tensor]:
    fields = {"render_rays": torch.ones(r, 8), "render_sem": torch.full((r,), 3)}
    if d is not None:
        fields |= {"render_vfm": torch.ones(r, d), "render_vfm_mask": torch.ones(r, dtype=bool)}
    return fields


def test_the_docs_table_is_the_field_table() -> None:
    text = ARCHITECTURE.read_text(encoding="utf-8")
    section = text.split("\n## The unified batch\n", 1)[1].split("\n## ", 1)[0]
    table = markdown_table()
    assert table in section, f"regenerate the docs table from batch_fields:\n{table}"
    rows = [line for line in section.splitlines() if line.startswith("|")]
    assert rows == [line for line in table.splitlines() if line.startswith("|")]
    assert len(rows) == 2 + len(FIELDS) == 26


def test_the_dataclasses_have_the_tables_fields_in_its_order() -> None:
    sample = [(f.name, f.default) for f in dataclasses.fields(QueryOccSample)]
    assert sample == [
        (row.name, None if row.optional else dataclasses.MISSING) for row in FIELDS if row.in_sample
    ]
    batch = [f.name for f in dataclasses.fields(QueryOccBatch)]
    assert batch == [row.name for row in FIELDS]
    assert batch[:2] == ["images", "camera_mask"]
    assert batch[-1] == "bad_tokens"
    assert QueryOccBatch.__module__ == QueryOccSample.__module__ == "queryocc_pl.data.batch"
    assert "render_vfm_mask: ``(b, rend)`` bool, where `render_vfm` is valid." in (
        QueryOccBatch.__doc__ or ""
    )


def test_the_table_is_consistent() -> None:
    names = [row.name for row in FIELDS]
    assert len(set(names)) == len(names) == 24
    first_optional = next(i for i, row in enumerate(FIELDS) if row.optional)
    assert all(row.optional for row in FIELDS[first_optional:-1])  # bad_tokens: default []
    for row in FIELDS:
        assert row.group is None or row.optional, row.name
        assert (row.fill == "identity") == (row.name in ("intrinsics", "ego_SE3_cam")), row.name
        assert row.is_tensor or row.collate in (Collate.LIST, Collate.BATCH), row.name
    groups = {row.group: [r.name for r in FIELDS if r.group == row.group] for row in FIELDS}
    assert groups.pop(None)
    assert groups == {
        "vfm": ["vfm", "vfm_mask"],
        "render": ["render_rays", "render_sem"],
        "render_vfm": ["render_vfm", "render_vfm_mask"],
        "lidarseg": ["lidarseg_points", "lidarseg_labels"],
    }


def test_sample_and_batch_pickle_for_loader_workers() -> None:
    sample = _make_sample(2, **_render(4, d=3))
    batch = collate_samples([sample, _make_sample(3, token="u", **_render(4))])
    for original in (sample, batch):
        copy = pickle.loads(pickle.dumps(original))
        assert type(copy) is type(original)
        for f in dataclasses.fields(original):
            a, b = getattr(original, f.name), getattr(copy, f.name)
            assert torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b, f.name


def test_render_vfm_missing_in_one_sample_is_zeros_and_masked() -> None:
    batch = collate_samples([_make_sample(2, **_render(4, d=3)), _make_sample(3, **_render(4))])
    assert batch.render_vfm.shape == (2, 4, 3)
    assert batch.render_vfm.dtype == torch.float32
    assert batch.render_vfm[0].eq(1).all()
    assert batch.render_vfm[1].eq(0).all()
    assert batch.render_vfm_mask.tolist() == [[True] * 4, [False] * 4]
    assert batch.render_sem.tolist() == [[3] * 4] * 2
    with pytest.raises(ValueError, match="'render_vfm': samples have different feature widths"):
        collate_samples([_make_sample(2, **_render(4, d=3)), _make_sample(2, **_render(4, d=5))])


def test_a_batch_checks_the_groups_as_a_sample_does() -> None:
    batch = collate_samples([_make_sample(2)])
    with pytest.raises(ValueError, match="batch keys 'vfm' and 'vfm_mask' must be given together"):
        dataclasses.replace(batch, vfm=torch.zeros(1, 8, 4))
    with pytest.raises(ValueError, match="'render_rays', 'render_sem' must be given together"):
        dataclasses.replace(batch, render_rays=torch.zeros(1, 4, 8))


def test_supervision_fields_are_the_rows_with_a_source() -> None:
    q = {
        "queries": torch.zeros(2, 4),
        "occ": torch.zeros(2),
        "sem": torch.zeros(2, dtype=torch.int64),
        "depth": torch.zeros(1, 2, 4),
    }
    targets = SupervisionTargets(**q, vfm=None, vfm_mask=None, num_points=0)
    fields = supervision_fields(targets)
    assert list(fields) == [*q, "vfm", "vfm_mask", "depth_rays", *_render(1, d=1)]
    assert all(fields[name] is value for name, value in q.items())
    assert all(fields[name] is None for name in list(fields)[4:])
    render = RenderRays(rays=torch.ones(3, 8), sem=torch.ones(3, dtype=torch.int64))
    fields = supervision_fields(dataclasses.replace(targets, render=render))
    assert fields["render_rays"] is render.rays
    assert fields["render_sem"] is render.sem
    assert fields["render_vfm"] is None
    depth_rays = torch.ones(5, 8)
    fields = supervision_fields(dataclasses.replace(targets, depth_rays=depth_rays))
    assert fields["depth_rays"] is depth_rays
