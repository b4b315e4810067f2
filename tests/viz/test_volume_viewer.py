"""``queryocc-viz`` as a person sees it: the page it writes for a tiny simtown world, opened in
headless Chromium (Debian's ``chromium``; without it the browser test is skipped with one line in
the summary, and ``make test-all`` / ``.ci/run`` make that a failure), with assertions on the
screenshot, plus the command's exit status and messages."""

from __future__ import annotations

import contextlib
import io
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from chromium import browser_page, open_viewer, palette_classes_seen, screenshot, wait_for_keyframe

from queryocc_pl.callbacks.prediction_writer import write_prediction_file
from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.cli.viz import main
from queryocc_pl.formats.occ3d import load_occ3d_labels
from queryocc_pl.viz.palette import OCC3D_PALETTE
from queryocc_pl.viz.volume_scene import class_quads, quads_mesh

sys.path.insert(0, str(Path(__file__).parents[1] / "ops"))
from shipped_runs import run_cli, tail

CAR = OCC3D_CLASS_NAMES.index("car")
#: classes of distinct hues for the slab that the prediction adds: the one the scene's GT holds
#: fewest voxels of is used (simtown's GT holds every saturated class somewhere)
SLAB_CANDIDATES = tuple(
    OCC3D_CLASS_NAMES.index(name)
    for name in ("construction_vehicle", "bus", "pedestrian", "truck", "trailer")
)


def _make_predictions(gt_root: Path, out: Path) -> tuple[Path, int]:
    """A prediction folder for the first scene: its GT with a 80 x 20 voxel slab added at z index
    5, of the class that the scene's GT holds least of, so that the prediction panel can be told
    from the GT panel (and from a copy of it) in the picture; the folder and the slab's class."""
    scene = sorted(p for p in gt_root.iterdir() if p.is_dir())[0]
    paths = sorted(scene.glob("*/labels.npz"))
    gts = [load_occ3d_labels(path)["semantics"] for path in paths]
    voxels = {c: sum(int((gt == c).sum()) for gt in gts) for c in SLAB_CANDIDATES}
    slab = min(SLAB_CANDIDATES, key=lambda c: voxels[c])
    assert voxels[slab] < 400, {OCC3D_CLASS_NAMES[c]: n for c, n in voxels.items()}
    for labels_path, gt in zip(paths, gts, strict=True):
        pred = gt.copy()
        pred[60:140, 90:110, 5] = slab
        write_prediction_file(out / f"{labels_path.parent.name}.npz", pred)
    return out, slab


@pytest.fixture(scope="module")
def viewer_page(simtown_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """``queryocc-viz`` of GT and predictions of the tiny world's first scene, side by side (its
    ``main``, in-process); the page and the class only the prediction holds."""
    tmp = tmp_path_factory.mktemp("viewer")
    pred_dir, slab = _make_predictions(simtown_root / "gts", tmp / "pred")
    out = tmp / "scene.html"
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):  # in-process: the subprocess is the test below's
        code = main(["--gt-root", str(simtown_root / "gts"), "--pred-dir", str(pred_dir),
                     "--out", str(out)])  # fmt: skip
    assert code == 0
    assert re.search(r"scene-0000, 4 keyframe\(s\), panels gt\+pred", printed.getvalue())
    return out, slab


def test_the_page_needs_no_network(viewer_page: tuple[Path, int]) -> None:
    html = viewer_page[0].read_text()
    tags = re.findall(r"<(?:script|link|img|iframe)\b[^>]*>", html, flags=re.IGNORECASE)
    remote = [t for t in tags if re.search(r"\b(?:src|href)\s*=\s*[\"']?\s*(?:https?:)?//", t)]
    assert tags
    assert not remote
    assert "plotly.js v" in html  # the library itself is inlined


def _names(seen: dict[int, int]) -> dict[str, int]:
    return {OCC3D_CLASS_NAMES[c]: n for c, n in seen.items()}


@pytest.mark.usefixtures("needs_chromium")
def test_chromium_shows_voxels_in_the_palette_and_the_slider_moves_them(
    viewer_page: tuple[Path, int], tmp_path: Path
) -> None:
    page_path, slab = viewer_page
    with browser_page(900, 480) as page:
        open_viewer(page, page_path)
        first = screenshot(page, tmp_path / "keyframe0.png")
        # not blank: a large part of the picture differs from the page's background
        background = first[-2, -2].astype(np.int64)
        assert (np.abs(first.astype(np.int64) - background).sum(axis=2) > 60).mean() > 0.15
        seen = palette_classes_seen(first, OCC3D_PALETTE)
        assert len(seen) >= 3, _names(seen)
        # side by side, GT left and prediction right: each panel draws its own volume (a blank
        # or GT-copy prediction panel fails), the prediction's slab on the right only
        half = first.shape[1] // 2
        gt_seen = palette_classes_seen(first[:, :half], OCC3D_PALETTE)
        pred_seen = palette_classes_seen(first[:, half:], OCC3D_PALETTE)
        assert len(gt_seen) >= 3, _names(gt_seen)
        assert len(pred_seen) >= 3, _names(pred_seen)
        assert CAR in gt_seen, _names(gt_seen)
        assert CAR in pred_seen, _names(pred_seen)
        assert pred_seen.get(slab, 0) > 3 * gt_seen.get(slab, 0), (
            OCC3D_CLASS_NAMES[slab],
            _names(gt_seen),
            _names(pred_seen),
        )

        # a person moves the slider with the keyboard: the next keyframe is drawn
        page.focus("#queryocc-keyframe")
        page.keyboard.press("ArrowRight")
        wait_for_keyframe(page, 1)
        second = screenshot(page, tmp_path / "keyframe1.png")
        changed = np.abs(first.astype(np.int64) - second.astype(np.int64)).sum(axis=2) > 30
        assert changed.mean() > 0.01
        assert "keyframe 2 / 4" in page.inner_text("#queryocc-label")

        # the page's mesher (what the browser draws) makes the same triangles as the Python one
        labels = np.full((200, 200, 16), 17, dtype=np.uint8)
        rng = np.random.default_rng(0)
        labels[95:105, 95:105, 0:4] = rng.choice([CAR, 11, 17], size=(10, 10, 4))
        (quads, *_) = class_quads(labels).values()
        mesh = page.evaluate(
            """([cells, dirs]) => {
                const grid = {lower: [-40, -40, -1], size: 0.4, shape: [200, 200, 16]};
                const m = window.queryoccViewer.meshFromQuads(cells, dirs, grid);
                return [m.x, m.y, m.z, m.i, m.j, m.k].map((a) => Array.from(a));
            }""",
            [quads.cells.tolist(), quads.directions.tolist()],
        )
        js_vertices = np.stack(mesh[:3], axis=1)
        reference = quads_mesh(quads)
        assert _triangle_set(js_vertices, np.stack(mesh[3:], axis=1)) == _triangle_set(
            reference.vertices_m, reference.triangles
        )
        assert page.network_requests == []
        assert page.page_errors == []


def _triangle_set(vertices: np.ndarray, triangles: np.ndarray) -> set[tuple[float, ...]]:
    """Triangles as corner coordinates (rounded to mm), each rotated to start at its smallest
    corner so that the winding, not the numbering, is compared."""
    out = set()
    for tri in triangles:
        corners = [tuple(np.round(vertices[v].astype(np.float64), 3)) for v in tri]
        start = corners.index(min(corners))
        out.add(tuple(c for corner in corners[start:] + corners[:start] for c in corner))
    return out


def test_bad_inputs_exit_2_with_one_line_naming_the_file(
    simtown_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = tmp_path / "gts"
    scene = sorted((simtown_root / "gts").iterdir())[0]
    token = sorted(scene.iterdir())[0].name
    (broken / scene.name / token).mkdir(parents=True)
    bad = broken / scene.name / token / "labels.npz"
    bad.write_bytes(b"not a zip file")
    result = run_cli(
        ["--gt-root", str(broken), "--out", str(tmp_path / "x.html")], script="queryocc-viz"
    )
    assert result.returncode == 2, tail(result)
    errors = [line for line in result.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, result.stderr
    assert errors[0].startswith("queryocc-viz: error: ")
    assert result.stderr.rstrip().endswith(errors[0])  # the last line, the only error
    assert f"{bad}: not a readable .npz file" in errors[0]
    (tmp_path / "empty").mkdir()
    assert main(["--gt-root", str(tmp_path / "empty"), "--out", str(tmp_path / "x.html")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line == (
        f"queryocc-viz: error: --gt-root {tmp_path / 'empty'}: no <scene>/<sample_token>/"
        "labels.npz files found"
    )
    assert not (tmp_path / "x.html").exists()
