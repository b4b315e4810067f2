"""The viewer page's contents without a browser: panels, traces per keyframe, the encoding of
arrays, and the size of a dense full Occ3D grid (the figure of docs/commands.md, "The 3D viewer")."""

from __future__ import annotations

import base64
import json
import re

import numpy as np
import pytest

from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.viz.occupancy_errors import ERROR_KINDS
from queryocc_pl.viz.scene_page import (
    DRAWN_CLASSES,
    KeyframeView,
    build_scene_page,
    panels_of,
    typed_array,
)
from queryocc_pl.viz.supervision_view import SupervisionView

NAMES = {name: i for i, name in enumerate(OCC3D_CLASS_NAMES)}


def make_dense_grid(seed: int = 0) -> np.ndarray:
    """A full Occ3D grid of about 100k occupied voxels: a two-voxel-thick ground of road,
    sidewalk and terrain, and on it random buildings, trees and cars."""
    rng = np.random.default_rng(seed)
    labels = np.full((200, 200, 16), 17, dtype=np.uint8)
    ground = rng.choice(
        [NAMES["driveable_surface"], NAMES["sidewalk"], NAMES["terrain"]], size=(40, 40)
    )
    labels[:, :, 0:2] = np.kron(ground, np.ones((5, 5), dtype=np.int64))[:, :, None]
    for name, count, size, height in (
        ("manmade", 32, (6, 14), (4, 12)),
        ("vegetation", 120, (2, 5), (3, 7)),
        ("car", 80, (3, 5), (2, 4)),
    ):
        for _ in range(count):
            x, y = rng.integers(0, 200, size=2)
            sx, sy = rng.integers(*size, size=2)
            labels[x : x + sx, y : y + sy, 2 : 2 + rng.integers(*height)] = NAMES[name]
    return labels


def _frames(html: str) -> dict:
    match = re.search(r'<script type="application/json" id="queryocc-scene">(.*?)</script>', html)
    assert match
    return json.loads(match.group(1))


def _make_supervision() -> SupervisionView:
    return SupervisionView(
        queries=np.array([[1.0, 2.0, 0.5, -0.5], [3.0, 0.0, 1.0, 0.5], [90, 0, 0, 0]], np.float32),
        occ=np.array([1.0, 0.0, 1.0], np.float32),
        points_ego=np.array([[1.0, 2.0, 0.4], [5.0, 5.0, 0.0]], np.float32),
        points_time_s=np.zeros(2, np.float32),
        points_sem=np.array([3, -1]),
        points_lidar=np.array([False, True]),
        origins_ego=np.array([[1.0, 0.0, 1.6]], np.float32),
    )


def test_typed_arrays_round_trip() -> None:
    values = np.array([1.5, -2.0], dtype=np.float32)
    encoded = typed_array(values)
    assert encoded["dtype"] == "f4"
    assert np.frombuffer(base64.b64decode(encoded["bdata"]), np.float32).tolist() == [1.5, -2.0]
    with pytest.raises(ValueError, match="unsupported dtype float64"):
        typed_array(values.astype(np.float64))


def test_panels_follow_the_inputs() -> None:
    labels = np.full((200, 200, 16), 17, dtype=np.uint8)
    both = [KeyframeView("t", gt=labels, pred=labels)]
    assert panels_of(both, "side-by-side") == ["gt", "pred"]
    assert panels_of(both, "overlay") == ["overlay"]
    sup = [KeyframeView("t", pred=labels, supervision=_make_supervision())]
    assert panels_of(sup, "side-by-side") == ["pred", "supervision"]
    with pytest.raises(ValueError, match="nothing to show"):
        panels_of([KeyframeView("t")], "side-by-side")


def test_every_keyframe_fills_every_trace() -> None:
    gt = make_dense_grid(0)
    pred = gt.copy()
    pred[:, :, 5] = NAMES["car"]
    views = [
        KeyframeView("a", gt=gt, pred=pred, supervision=_make_supervision()),
        KeyframeView("b", gt=gt, pred=None),
    ]
    html, stats = build_scene_page(views, "scene-x", layout="overlay")
    data = _frames(html)
    assert stats.panels == ["overlay", "supervision"]
    # overlay: 17 classes + 3 error kinds + ego + frustums; supervision: 5 layers + ego + frustums
    n_traces = len(DRAWN_CLASSES) + len(ERROR_KINDS) + 2 + 5 + 2
    assert len(data["traces"]) == n_traces
    assert [len(f["traces"]) for f in data["frames"]] == [n_traces, n_traces]
    assert [f["token"] for f in data["frames"]] == ["a", "b"]
    # the added car layer is false positive where GT is free: 200 x 200 less what GT fills there
    fp = data["frames"][0]["traces"][len(DRAWN_CLASSES) + ERROR_KINDS.index("false_positive")]
    assert fp["quads"]["cells"]["dtype"] == "u4"
    names = [t["name"] for t in data["traces"] if t["showlegend"]]
    assert len(names) == len(set(names))  # one legend entry per group
    # supervision: the query beyond the grid is not drawn, positives keep their t range
    positives = data["frames"][0]["traces"][len(DRAWN_CLASSES) + len(ERROR_KINDS) + 2]
    assert len(base64.b64decode(positives["x"]["bdata"])) == 4  # one float32
    assert positives["marker"]["cmin"] == -0.5
    assert stats.voxels[1] < stats.voxels[0]


def test_dense_full_grid_size() -> None:
    """docs/commands.md's figure: a full grid of ~100k occupied voxels, one keyframe, one panel."""
    labels = make_dense_grid(0)
    occupied = int((labels != 17).sum())
    assert 95_000 < occupied < 115_000
    _, stats = build_scene_page([KeyframeView("dense", gt=labels)], "dense")
    _, solid = build_scene_page([KeyframeView("dense", gt=labels)], "dense", cull="solid")
    print(
        f"dense grid: {occupied} voxels, {stats.triangles[0]} triangles (class culling), "
        f"{solid.triangles[0]} (solid), page {stats.page_bytes / 1e6:.2f} MB"
    )
    assert stats.voxels == [occupied]
    # culling keeps a small fraction of the 12 triangles per voxel
    assert stats.triangles[0] < 3.5 * occupied
    assert solid.triangles[0] < stats.triangles[0]
    assert stats.page_bytes < 7e6  # plotly.js (~4.8 MB) + this keyframe
