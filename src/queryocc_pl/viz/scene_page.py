"""The 3D viewer's page: one self-contained HTML file over the keyframes of a scene.

The page is plotly.js (inlined from the installed ``plotly`` package: no CDN, no network) and a
small script of its own: a keyframe slider (an ``<input type="range">``, arrow keys work) with a
play button, cameras kept in step between the panels, and legend toggles (per class, for the
ego box, the frustums and each supervision layer) kept while the keyframe changes. Each keyframe
is stored once, as base64 typed arrays (plotly.js's ``{dtype, bdata}`` form), and shown with
``Plotly.react``.

The page's HTML and its script are files of the package, ``viz/assets/scene_page.html`` (a
:class:`string.Template`) and ``viz/assets/viewer.js`` (plain JavaScript), read when a page is
built. The script takes everything it needs from the JSON block the page embeds
(``#queryocc-scene``): the traces, the frames, the layout, the grids, the playback interval and
the face directions of :data:`.volume_scene.FACE_DIRECTIONS` that ``meshFromQuads`` reads.

Panels, left to right, from what a :class:`KeyframeView` holds:

* ``gt`` and/or ``pred``: voxels as cubes in the Occ3D palette (one culled mesh per class,
  :mod:`.volume_scene`); with both, ``layout="side-by-side"`` shows them as two panels and
  ``layout="overlay"`` as one panel where agreeing voxels keep their class colour and the
  errors get the colours of :mod:`.occupancy_errors`;
* ``supervision``: positive and negative 4D queries coloured by t, the pseudo and lidar points
  coloured by class, the ray origins (:mod:`.supervision_view`).

Every panel shows the ego box, and the camera frustums when the sample's calibration is known.
The traces and their names are :mod:`.scene_figure`'s; each keyframe fills them by name.
The ``#queryocc-plot`` element carries ``data-rendered="<keyframe>"`` once a keyframe is drawn
(what the browser tests wait for).
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path
from string import Template
from typing import Any, Final, Literal

import numpy as np
from jaxtyping import Bool, UInt8
from plotly.io.json import to_json_plotly
from plotly.offline import get_plotlyjs

from queryocc_pl.atomic_io import atomic_write_text
from queryocc_pl.classes import OCC3D_CLASS_NAMES, TRAIN_TO_OCC3D
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid
from queryocc_pl.viz.occupancy_errors import ERROR_KINDS, compare_labels
from queryocc_pl.viz.rig_view import (
    BOX_TRIANGLES,
    CameraRigView,
    ego_box_corners,
    frustum_segments,
    segments_polyline,
)
from queryocc_pl.viz.scene_figure import (
    BACKGROUND,
    CAMERAS_GROUP,
    DRAWN_CLASSES,
    EGO_GROUP,
    SUPERVISION_LAYERS,
    VOLUME_PANELS,
    figure_traces,
    scene_keys,
    scene_layout,
    trace_id,
)
from queryocc_pl.viz.supervision_view import SupervisionView
from queryocc_pl.viz.volume_scene import (
    FACE_DIRECTIONS,
    CullMode,
    VoxelMesh,
    VoxelQuads,
    class_quads,
)

Layout = Literal["side-by-side", "overlay"]
#: points of each supervision layer kept per keyframe (a fixed random subset beyond that)
DEFAULT_MAX_POINTS: Final[int] = 20_000
#: time between keyframes in playback (nuScenes keyframes are 2 Hz)
DEFAULT_INTERVAL_MS: Final[int] = 500
#: the page's files, in the package (``[tool.setuptools.package-data]`` ships them)
ASSETS: Final[str] = "assets"
PAGE_TEMPLATE: Final[str] = "scene_page.html"
VIEWER_SCRIPT: Final[str] = "viewer.js"


@dataclass(frozen=True)
class KeyframeView:
    """Everything the page shows of one keyframe.

    Attributes:
        token: the sample token.
        gt: ``(200, 200, 16)`` Occ3D ground-truth ids, or None.
        pred: predicted Occ3D ids on ``pred_grid``, or None.
        mask: ``(200, 200, 16)`` voxels to draw (``mask_camera`` / ``mask_lidar``), or None for
            all; applied to the prediction too when it is on the Occ3D grid.
        pred_grid: the prediction's grid (finer for the continuous field).
        cameras: the sample's calibrated cameras, or None (no frustums).
        supervision: the sample's queries and points, or None.
        caption: extra text for the keyframe's title (e.g. the query time).
    """

    token: str
    gt: UInt8[np.ndarray, "x y z"] | None = None
    pred: UInt8[np.ndarray, "xf yf zf"] | None = None
    mask: Bool[np.ndarray, "x y z"] | None = None
    pred_grid: VoxelGrid = OCC3D_GRID
    cameras: CameraRigView | None = None
    supervision: SupervisionView | None = None
    caption: str = ""


@dataclass
class PageStats:
    """What the page holds, for the command's summary and the tests."""

    keyframes: int = 0
    voxels: list[int] = field(default_factory=list)
    triangles: list[int] = field(default_factory=list)
    panels: list[str] = field(default_factory=list)
    page_bytes: int = 0


def page_asset(name: str) -> str:
    """The text of the page's file ``name`` (:data:`PAGE_TEMPLATE`, :data:`VIEWER_SCRIPT`), read
    from the installed package."""
    return (files("queryocc_pl.viz") / ASSETS / name).read_text(encoding="utf-8")


def typed_array(values: np.ndarray) -> dict[str, str]:
    """plotly.js's ``{dtype, bdata}`` form of a 1-D array (float32, uint8/16, int32)."""
    values = np.ascontiguousarray(values).reshape(-1)
    codes = {
        np.dtype(np.float32): "f4",
        np.dtype(np.uint8): "u1",
        np.dtype(np.uint16): "u2",
        np.dtype(np.int32): "i4",
        np.dtype(np.uint32): "u4",
    }
    if values.dtype not in codes:
        raise ValueError(f"typed_array: unsupported dtype {values.dtype}")
    return {"dtype": codes[values.dtype], "bdata": base64.b64encode(values.tobytes()).decode()}


def quads_arrays(quads: VoxelQuads, grid: str) -> dict[str, Any]:
    """Faces as the page ships them: the script's ``meshFromQuads`` makes the mesh."""
    return {
        "quads": {
            "cells": typed_array(quads.cells.astype(np.uint32)),
            "dirs": typed_array(quads.directions),
            "grid": grid,
        }
    }


def mesh_arrays(mesh: VoxelMesh) -> dict[str, Any]:
    """A mesh as ``mesh3d`` data: x, y, z (float32) and i, j, k (uint16 when they fit)."""
    vertices = mesh.vertices_m
    index_dtype = np.uint16 if vertices.shape[0] <= np.iinfo(np.uint16).max else np.int32
    triangles = mesh.triangles.astype(index_dtype)
    return {
        "x": typed_array(vertices[:, 0]),
        "y": typed_array(vertices[:, 1]),
        "z": typed_array(vertices[:, 2]),
        "i": typed_array(triangles[:, 0]),
        "j": typed_array(triangles[:, 1]),
        "k": typed_array(triangles[:, 2]),
    }


def panels_of(keyframes: list[KeyframeView], layout: Layout) -> list[str]:
    """The panels the keyframes fill (see the module docstring); at least one."""
    has_gt = any(k.gt is not None for k in keyframes)
    has_pred = any(k.pred is not None for k in keyframes)
    panels: list[str] = []
    if has_gt and has_pred and layout == "overlay":
        if any(k.pred_grid != OCC3D_GRID for k in keyframes):
            raise ValueError("the overlay compares voxels on the Occ3D grid: use fine factor 1")
        panels.append("overlay")
    else:
        panels += ["gt"] * has_gt + ["pred"] * has_pred
    if any(k.supervision is not None for k in keyframes):
        panels.append("supervision")
    if not panels:
        raise ValueError("nothing to show: no ground truth, prediction or supervision")
    return panels


class _PageBuilder:
    """The figure's traces (:func:`.scene_figure.figure_traces`) and, per keyframe, their data."""

    def __init__(self, panels: list[str], cull: CullMode, max_points: int) -> None:
        self.panels = panels
        self.cull = cull
        self.max_points = max_points
        self.traces = figure_traces(panels)
        self._rng = np.random.default_rng(0)
        self.grids: dict[str, VoxelGrid] = {"occ3d": OCC3D_GRID}
        self._ego_box = mesh_arrays(VoxelMesh(ego_box_corners(), BOX_TRIANGLES, num_voxels=0))

    def keyframe(self, view: KeyframeView, stats: PageStats) -> list[dict[str, Any]]:
        """Data of every trace for one keyframe, filled by trace id, in :attr:`traces` order."""
        data: dict[str, dict[str, Any]] = {}
        voxels = triangles = 0
        segments = frustum_segments(view.cameras) if view.cameras is not None else None
        for panel in self.panels:
            if panel in VOLUME_PANELS:
                quads, errors, grid = self._volume(panel, view)
                for c in DRAWN_CLASSES:
                    faces = quads.get(c, VoxelQuads.empty())
                    data[trace_id(panel, OCC3D_CLASS_NAMES[c])] = quads_arrays(faces, grid)
                for kind, faces in errors.items():
                    data[trace_id(panel, kind)] = quads_arrays(faces, grid)
                for faces in [*quads.values(), *errors.values()]:
                    voxels += faces.num_voxels
                    triangles += 2 * faces.num_faces
            if panel == "supervision":
                for layer, points in self._supervision(view.supervision).items():
                    data[trace_id(panel, layer)] = points
            data[trace_id(panel, EGO_GROUP)] = self._ego_box
            if segments is None:
                frustums: dict[str, Any] = {"x": [], "y": [], "z": []}
            else:
                x, y, z = segments_polyline(segments)
                frustums = {"x": x, "y": y, "z": z}
            data[trace_id(panel, CAMERAS_GROUP)] = frustums
        if data.keys() != self.traces.keys():
            raise RuntimeError(
                f"keyframe {view.token}: traces without data {sorted(self.traces - data.keys())}, "
                f"data without trace {sorted(data.keys() - self.traces)}"
            )
        stats.voxels.append(voxels)
        stats.triangles.append(triangles)
        return [data[uid] for uid in self.traces]

    def _volume(
        self, panel: str, view: KeyframeView
    ) -> tuple[dict[int, VoxelQuads], dict[str, VoxelQuads], str]:
        """Faces per class, faces per error kind (overlay only) and the grid's name."""
        no_errors = {kind: VoxelQuads.empty() for kind in ERROR_KINDS} if panel == "overlay" else {}
        if panel == "gt" or (panel == "overlay" and view.pred is None):
            if view.gt is None:
                return {}, no_errors, "occ3d"
            return class_quads(view.gt, view.mask, OCC3D_GRID, self.cull), no_errors, "occ3d"
        if view.pred is None:
            return {}, no_errors, "occ3d"
        if panel == "pred" or view.gt is None:
            if view.pred_grid == OCC3D_GRID:
                return class_quads(view.pred, view.mask, OCC3D_GRID, self.cull), no_errors, "occ3d"
            self.grids["pred"] = view.pred_grid
            return class_quads(view.pred, None, view.pred_grid, self.cull), no_errors, "pred"
        correct, errors = compare_labels(view.pred, view.gt, view.mask)
        error_quads = class_quads(errors, None, OCC3D_GRID, self.cull)
        kinds = {kind: error_quads.get(i, VoxelQuads.empty()) for i, kind in enumerate(ERROR_KINDS)}
        return class_quads(correct, None, OCC3D_GRID, self.cull), kinds, "occ3d"

    def _subset(self, n: int) -> np.ndarray:
        if n <= self.max_points:
            return np.arange(n)
        return np.sort(self._rng.choice(n, size=self.max_points, replace=False))

    def _supervision(self, view: SupervisionView | None) -> dict[str, dict[str, Any]]:
        """Data of each of :data:`.scene_figure.SUPERVISION_LAYERS` (drawn in that order: the
        subsets of the page's one random generator follow it)."""
        if view is None:
            return {layer: {"x": [], "y": [], "z": []} for layer in SUPERVISION_LAYERS}
        lower = np.asarray(OCC3D_GRID.lower_m)
        upper = np.asarray(OCC3D_GRID.upper_m)

        def inside(xyz: np.ndarray) -> np.ndarray:
            return np.all((xyz >= lower) & (xyz <= upper), axis=1)

        def scatter(xyz: np.ndarray, colour: np.ndarray | None) -> dict[str, Any]:
            keep = self._subset(len(xyz))
            data: dict[str, Any] = {
                "x": typed_array(xyz[keep, 0].astype(np.float32)),
                "y": typed_array(xyz[keep, 1].astype(np.float32)),
                "z": typed_array(xyz[keep, 2].astype(np.float32)),
            }
            if colour is not None:
                data["marker"] = {"color": typed_array(colour[keep])}
            return data

        out = {}
        times = view.queries[:, 3].astype(np.float32)
        t_range = (float(times.min()), float(times.max())) if len(times) else (0.0, 0.0)
        for layer, positive in (("positives", True), ("negatives", False)):
            keep = ((view.occ > 0.5) == positive) & inside(view.queries[:, :3])
            out[layer] = scatter(view.queries[keep, :3], times[keep])
            out[layer]["marker"].update(cmin=t_range[0], cmax=t_range[1])
        train_to_occ3d = np.array([*TRAIN_TO_OCC3D, 0], dtype=np.uint8)  # -1 -> others
        classes = train_to_occ3d[view.points_sem]
        for layer, lidar in (("pseudo_points", False), ("lidar_points", True)):
            keep = (view.points_lidar == lidar) & inside(view.points_ego)
            out[layer] = scatter(view.points_ego[keep], classes[keep])
        out["origins"] = scatter(view.origins_ego, None)
        return out


def build_scene_page(
    keyframes: list[KeyframeView],
    title: str,
    layout: Layout = "side-by-side",
    cull: CullMode = "class",
    max_points: int = DEFAULT_MAX_POINTS,
    interval_ms: int = DEFAULT_INTERVAL_MS,
    notes: list[str] | None = None,
    progress: Any = None,
) -> tuple[str, PageStats]:
    """The viewer page of ``keyframes`` (in time order) as one HTML string.

    Args:
        keyframes: what to show per keyframe; the slider runs over them in this order.
        title: the page's title (e.g. the scene name).
        layout: prediction and ground truth side by side, or overlaid with errors highlighted.
        cull: face culling of the voxel meshes (:func:`.volume_scene.class_meshes`).
        max_points: per keyframe and supervision layer, at most this many points are drawn.
        interval_ms: playback speed.
        notes: lines shown under the controls (e.g. why no frustum is drawn).
        progress: wraps the keyframe iterator (e.g. ``tqdm``), or None.

    Returns:
        The HTML and its :class:`PageStats`.

    Raises:
        ValueError: no keyframe, or nothing to show.
    """
    if not keyframes:
        raise ValueError("build_scene_page: no keyframe to show")
    if layout not in ("side-by-side", "overlay"):
        raise ValueError(f"layout must be 'side-by-side' or 'overlay', got {layout!r}")
    panels = panels_of(keyframes, layout)
    builder = _PageBuilder(panels, cull, max_points)
    stats = PageStats(keyframes=len(keyframes), panels=panels)
    frames = []
    iterator = progress(keyframes) if progress is not None else keyframes
    for k, view in enumerate(iterator):
        caption = f"  ({view.caption})" if view.caption else ""
        frames.append(
            {
                "token": view.token,
                "title": f"{html.escape(title)}: keyframe {k + 1}/{len(keyframes)}, "
                f"{html.escape(view.token)}{html.escape(caption)}",
                "traces": builder.keyframe(view, stats),
            }
        )
    data = {
        "traces": list(builder.traces.values()),
        "frames": frames,
        "layout": scene_layout(panels, OCC3D_GRID),
        "scenes": scene_keys(panels),
        "config": {"responsive": True, "displaylogo": False},
        "grids": {
            name: {"lower": list(g.lower_m), "size": g.voxel_size_m, "shape": list(g.shape)}
            for name, g in builder.grids.items()
        },
        "interval_ms": int(interval_ms),
        "face_directions": [list(direction) for direction in FACE_DIRECTIONS],
    }
    page = Template(page_asset(PAGE_TEMPLATE)).substitute(
        title=html.escape(title),
        background=BACKGROUND,
        plotly_js=get_plotlyjs(),
        last=len(keyframes) - 1,
        notes="<br>".join(html.escape(line) for line in notes or []),
        data=to_json_plotly(data),  # escapes "</" so the JSON cannot close its <script>
        viewer_js=page_asset(VIEWER_SCRIPT),
    )
    stats.page_bytes = len(page.encode("utf-8"))
    return page, stats


def write_scene_page(path: str | Path, page: str) -> Path:
    """Write the page to ``path`` atomically (parents created)."""
    return atomic_write_text(path, page)
