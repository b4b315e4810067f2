"""Shared fixtures of the pseudo-label tests: the real one-keyframe nuScenes sample."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

SAMPLE_ROOT = Path(__file__).resolve().parents[1] / "data" / "nuscenes-mini-1sample"
VERSION = "v1.0-mini"
SAMPLE_TOKEN = "ca9a282c9e77460f8360f564131a8af5"
LIDAR_TOKEN = "9d9bf11fb0e144c8b446d54a8a00184f"


@pytest.fixture(scope="session")
def real_selection():
    """The six keyframe images of the real sample (devkit loaded once per session)."""
    from queryocc_pl.pseudolabels.images import select_images

    return select_images(SAMPLE_ROOT, VERSION)


@pytest.fixture
def sample_copy(tmp_path: Path) -> Path:
    """A writable copy of the real sample (tables, lidar and images)."""
    dst = tmp_path / "nuscenes"
    shutil.copytree(SAMPLE_ROOT, dst)
    return dst
