"""The viewer page's contents without a browser: panels, traces per keyframe (filled by name),
the encoding of arrays, the page's files (the script and template of ``viz/assets``, shipped in
the wheel), and the size of a dense full Occ3D grid (the figure of docs/commands.md, "The 3D
viewer")."""

from __future__ import annotations

import base64
import json
import re
from importlib.resources import files
from pathlib import Path
from string import Template

import numpy as np
import pytest
import tomllib

from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.viz import scene_page
from queryocc_pl.viz.occupancy_errors import ERROR_KINDS
from queryocc_pl.viz.scene_figure import figure_traces
from queryocc_pl.viz.scene_page import (
    DRAWN_CLASSES,
    KeyframeView,
    build_scene_page,
    page_asset,
    panels_of,
    typed_array,
)
from queryocc_pl.viz.supervision_view import SupervisionView
from queryocc_pl.viz.volume_scene import FACE_DIRECTIONS

REPO = Path(__file__).parents[2]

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


def _make_small_views() -> list[KeyframeView]:
    labels = np.full((200, 200, 16), 17, dtype=np.uint8)
    labels[10:14, 20:23, 0:2] = NAMES["car"]
    pred = labels.copy()
    pred[30:32, 30:32, 3] = NAMES["manmade"]
    return [KeyframeView("a", gt=labels, pred=pred, supervision=_make_supervision())]


def test_the_page_holds_the_viewer_script_and_the_face_table() -> None:
    """The page's script is the package's ``viewer.js``, verbatim, and the face directions it
    meshes with are the page's data, written from ``FACE_DIRECTIONS`` (no copy in the script)."""
    assets = files("queryocc_pl.viz") / "assets"
    script = (assets / "viewer.js").read_text(encoding="utf-8")
    page, _ = build_scene_page(_make_small_views(), "scene-x", notes=["a < b"])
    assert f'<script type="text/javascript">\n{script}</script>' in page
    data = _frames(page)
    assert data["face_directions"] == [[0, 1], [0, -1], [1, 1], [1, -1], [2, 1], [2, -1]]
    assert data["face_directions"] == [list(direction) for direction in FACE_DIRECTIONS]
    assert "const DIRS = DATA.face_directions;" in script
    assert "[[0, 1]" not in script
    # the template's placeholders are string.Template's, every one filled
    template = (assets / "scene_page.html").read_text(encoding="utf-8")
    placeholders = {m.group("named") for m in Template.pattern.finditer(template)}
    assert placeholders == {
        "title",
        "background",
        "plotly_js",
        "last",
        "notes",
        "data",
        "viewer_js",
    }
    assert re.findall(r"\{\w+\}", template + script) == []  # no str.format field
    assert "<title>scene-x</title>" in page
    assert '<div id="queryocc-notes">a &lt; b</div>' in page
    assert 'max="0"' in page


def test_the_wheel_ships_the_page_assets() -> None:
    """Every file of ``viz/assets`` is matched by a ``[tool.setuptools.package-data]`` glob
    (what puts it in the wheel and the sdist), and the page is built from the package's copy."""
    package_dir = REPO / "src" / "queryocc_pl"
    project = tomllib.loads((REPO / "pyproject.toml").read_text())
    globs = project["tool"]["setuptools"]["package-data"]["queryocc_pl"]
    shipped = {path for pattern in globs for path in package_dir.glob(pattern) if path.is_file()}
    assets = sorted(p for p in (package_dir / "viz" / "assets").iterdir() if p.is_file())
    assert [p.name for p in assets] == ["scene_page.html", "viewer.js"]
    assert set(assets) <= shipped
    for path in assets:
        assert page_asset(path.name) == path.read_text(encoding="utf-8")


def test_no_viz_module_holds_javascript() -> None:
    """The viewer's JavaScript lives in ``viz/assets/viewer.js`` only."""
    modules = sorted((REPO / "src" / "queryocc_pl" / "viz").glob("**/*.py"))
    assert len(modules) >= 10
    for path in modules:
        text = path.read_text(encoding="utf-8")
        assert not re.search(r"\bfunction\s*\w*\s*\(|=>\s*\{", text), path


def test_keyframe_data_follows_the_trace_names() -> None:
    """Each trace's data is the one of its name: looked up by ``uid``, not by position."""
    html, _ = build_scene_page(_make_small_views(), "scene-x", layout="side-by-side")
    data = _frames(html)
    uids = [t["uid"] for t in data["traces"]]
    assert len(uids) == len(set(uids)) == 2 * (len(DRAWN_CLASSES) + 2) + 5 + 2
    frame = dict(zip(uids, data["frames"][0]["traces"], strict=True))

    def cells(uid: str) -> int:
        return len(base64.b64decode(frame[uid]["quads"]["cells"]["bdata"])) // 4  # uint32

    # a 4 x 3 x 2 car box shows 2 (4 3 + 4 2 + 3 2) = 52 faces in both panels; manmade is in the
    # prediction only: 2 x 2 x 1, 2 (2 2 + 2 1 + 2 1) = 16 faces
    assert cells("gt/car") == cells("pred/car") == 52
    assert (cells("gt/manmade"), cells("pred/manmade")) == (0, 16)
    assert frame["gt/car"]["quads"]["grid"] == "occ3d"
    assert frame["gt/cameras"] == frame["supervision/cameras"] == {"x": [], "y": [], "z": []}
    assert len(base64.b64decode(frame["supervision/origins"]["x"]["bdata"])) == 4  # one float32
    assert "marker" not in frame["supervision/origins"]
    assert frame["supervision/positives"]["marker"]["cmin"] == -0.5
    assert len(base64.b64decode(frame["supervision/lidar_points"]["x"]["bdata"])) == 4


def test_a_trace_without_data_fails_the_build(monkeypatch: pytest.MonkeyPatch) -> None:
    def with_extra(panels: list[str]) -> dict:
        traces = figure_traces(panels)
        traces["gt/extra"] = {"type": "scatter3d", "uid": "gt/extra"}
        return traces

    monkeypatch.setattr(scene_page, "figure_traces", with_extra)
    with pytest.raises(RuntimeError, match=r"keyframe a: traces without data \['gt/extra'\]"):
        build_scene_page(_make_small_views(), "scene-x")
