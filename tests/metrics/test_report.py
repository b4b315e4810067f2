"""The metrics report: its keys, the NaN policy (null in JSON, ``-`` in tables, not logged), the
strict JSON file, and the plain-text tables."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.metrics.report import (
    RAY_KEYS,
    SCALAR_KEYS,
    VOXEL_KEYS,
    build_metrics_report,
    format_class_table,
    format_report,
    loggable_scalars,
    write_metrics_report,
)

NAN = float("nan")


def _make_voxel() -> dict[str, torch.Tensor]:
    per_class = torch.full((18,), NAN, dtype=torch.float64)
    per_class[4] = 0.5  # car
    per_class[11] = 0.75  # driveable_surface
    per_class[17] = 0.9  # free
    return {
        "mIoU": torch.tensor(0.625, dtype=torch.float64),
        "mIoU_dynamic": torch.tensor(0.5, dtype=torch.float64),
        "IoU_geo": torch.tensor(0.3, dtype=torch.float64),
        "per_class": per_class,
    }


def _make_rays() -> dict[str, torch.Tensor]:
    per_class = torch.full((3, 17), NAN, dtype=torch.float64)
    per_class[:, 4] = torch.tensor([0.1, 0.2, 0.4], dtype=torch.float64)
    per_class[:, 0] = torch.tensor(
        [0.7, 0.7, 0.7], dtype=torch.float64
    )  # others: counted, not scored (15 classes)
    return {
        "RayIoU": torch.tensor(0.2, dtype=torch.float64),
        "RayIoU@1": torch.tensor(0.1, dtype=torch.float64),
        "RayIoU@2": torch.tensor(0.2, dtype=torch.float64),
        "RayIoU@4": torch.tensor(0.4, dtype=torch.float64),
        "RayIoU_dynamic": torch.tensor(NAN, dtype=torch.float64),
        "RayIoU_geo": torch.tensor(0.6, dtype=torch.float64),
        "per_class": per_class,
    }


def test_report_keys_values_and_nan_as_null() -> None:
    report = build_metrics_report(
        _make_voxel(),
        _make_rays(),
        protocol="self_supervised",
        num_samples=3,
        bad_tokens=["b", "a"],
        source={"command": "test", "occ_threshold": 0.5},
    )
    assert list(report) == [
        "protocol",
        "num_samples",
        "bad_samples",
        "bad_tokens",
        *VOXEL_KEYS,
        *RAY_KEYS,
        "per_class",
        "source",
    ]
    assert (report["num_samples"], report["bad_samples"], report["bad_tokens"]) == (
        3,
        2,
        ["a", "b"],
    )
    assert report["mIoU"] == 0.625
    assert report["RayIoU@4"] == 0.4
    assert report["RayIoU_dynamic"] is None  # NaN -> null
    assert list(report["per_class"]) == list(OCC3D_CLASS_NAMES)
    assert report["per_class"]["car"] == {
        "IoU": 0.5,
        "RayIoU@1": 0.1,
        "RayIoU@2": 0.2,
        "RayIoU@4": 0.4,
    }
    assert report["per_class"]["bus"] == dict.fromkeys(("IoU", "RayIoU@1", "RayIoU@2", "RayIoU@4"))
    # a class the protocol does not score is null, though its rays were counted
    assert report["per_class"]["others"]["RayIoU@1"] is None
    assert report["per_class"]["free"] == {
        "IoU": 0.9,
        "RayIoU@1": None,
        "RayIoU@2": None,
        "RayIoU@4": None,
    }
    assert report["source"] == {"command": "test", "occ_threshold": 0.5}
    occ3d = build_metrics_report(
        _make_voxel(), _make_rays(), protocol="occ3d", num_samples=3, source={}
    )
    assert occ3d["per_class"]["others"]["RayIoU@1"] == 0.7


def test_undefined_scalars_are_not_logged() -> None:
    report = build_metrics_report(
        _make_voxel(), _make_rays(), protocol="occ3d", num_samples=1, source={}
    )
    logged = loggable_scalars(report)
    assert set(logged) == set(SCALAR_KEYS) - {"RayIoU_dynamic"}
    assert all(math.isfinite(v) for v in logged.values())


def test_missing_metrics_leave_their_keys_out() -> None:
    counts_only = build_metrics_report(
        None, None, protocol="occ3d", num_samples=0, bad_tokens=["x"], source={"command": "test"}
    )
    assert counts_only == {
        "protocol": "occ3d",
        "num_samples": 0,
        "bad_samples": 1,
        "bad_tokens": ["x"],
        "source": {"command": "test"},
    }
    assert format_report(counts_only) == "no sample was scored: no metrics"
    voxel_only = build_metrics_report(
        _make_voxel(), None, protocol="occ3d", num_samples=1, source={}
    )
    assert not set(RAY_KEYS) & set(voxel_only)
    assert voxel_only["per_class"]["car"] == {"IoU": 0.5}
    with pytest.raises(ValueError, match="protocol"):
        build_metrics_report(None, None, protocol="nuscenes", num_samples=0, source={})


def test_the_file_is_strict_json_and_the_table_prints_dashes(tmp_path: Path) -> None:
    report = build_metrics_report(
        _make_voxel(), _make_rays(), protocol="self_supervised", num_samples=1, source={}
    )
    path = write_metrics_report(report, tmp_path / "sub" / "metrics.json")
    text = path.read_text()
    assert "NaN" not in text
    assert json.loads(text) == report
    with pytest.raises(ValueError, match="Out of range float"):
        write_metrics_report({"mIoU": NAN}, tmp_path / "nan.json")
    assert not (tmp_path / "nan.json").exists()
    lines = format_report(report).splitlines()
    rows = {line.split("|")[0].strip(): line.split("|")[1:] for line in lines if "|" in line}
    assert "others" not in rows  # the self-supervised protocol's 15 classes
    assert [c.strip() for c in rows["car"]] == ["50.00", "10.00", "20.00", "40.00"]
    assert [c.strip() for c in rows["bus"]] == ["-", "-", "-", "-"]
    assert [c.strip() for c in rows["mean"]] == ["62.50", "10.00", "20.00", "40.00"]
    scalars = {
        line.split()[0]: line.split()[1]
        for line in lines
        if line and "|" not in line and "-" * 5 not in line
    }
    assert scalars["RayIoU_dynamic"] == "-"
    assert scalars["IoU_geo"] == "30.00"


def test_class_table_formatting():

    values = [float("nan")] * 18
    values[4] = 0.5
    table = format_class_table({"IoU": values}, {"mean": [0.5]}, class_ids=(3, 4))
    lines = table.splitlines()
    assert lines[0].split("|")[1].strip() == "IoU"
    assert lines[2].split() == ["bus", "|", "-"]
    assert lines[3].split() == ["car", "|", "50.00"]
    assert lines[-1].split() == ["mean", "|", "50.00"]
