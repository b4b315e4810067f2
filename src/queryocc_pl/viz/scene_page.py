"""The 3D viewer's page: one self-contained HTML file over the keyframes of a scene.

The page is plotly.js (inlined from the installed ``plotly`` package: no CDN, no network) and a
small script of its own: a keyframe slider (an ``<input type="range">``, arrow keys work) with a
play button, cameras kept in step between the panels, and legend toggles (per class, for the
ego box, the frustums and each supervision layer) kept while the keyframe changes. Each keyframe
is stored once, as base64 typed arrays (plotly.js's ``{dtype, bdata}`` form), and shown with
``Plotly.react``.

Panels, left to right, from what a :class:`KeyframeView` holds:

* ``gt`` and/or ``pred``: voxels as cubes in the Occ3D palette (one culled mesh per class,
  :mod:`.volume_scene`); with both, ``layout="side-by-side"`` shows them as two panels and
  ``layout="overlay"`` as one panel where agreeing voxels keep their class colour and the
  errors get the colours of :mod:`.occupancy_errors`;
* ``supervision``: positive and negative 4D queries coloured by t, the pseudo and lidar points
  coloured by class, the ray origins (:mod:`.supervision_view`).

Every panel shows the ego box, and the camera frustums when the sample's calibration is known.
The ``#queryocc-plot`` element carries ``data-rendered="<keyframe>"`` once a keyframe is drawn
(what the browser tests wait for).
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from jaxtyping import Bool, UInt8
from plotly.io.json import to_json_plotly
from plotly.offline import get_plotlyjs

from queryocc_pl.atomic_io import atomic_write_text
from queryocc_pl.classes import OCC3D_CLASS_NAMES, OCC3D_FREE_ID, TRAIN_TO_OCC3D
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid
from queryocc_pl.viz.occupancy_errors import ERROR_KINDS, ERROR_STYLES, compare_labels
from queryocc_pl.viz.palette import OCC3D_PALETTE
from queryocc_pl.viz.rig_view import (
    BOX_TRIANGLES,
    CameraRigView,
    ego_box_corners,
    frustum_segments,
    segments_polyline,
)
from queryocc_pl.viz.supervision_view import SupervisionView
from queryocc_pl.viz.volume_scene import CullMode, VoxelMesh, VoxelQuads, class_quads

Layout = Literal["side-by-side", "overlay"]
#: Occ3D classes drawn as meshes (free is never drawn)
DRAWN_CLASSES: Final[tuple[int, ...]] = tuple(range(OCC3D_FREE_ID))
#: points of each supervision layer kept per keyframe (a fixed random subset beyond that)
DEFAULT_MAX_POINTS: Final[int] = 20_000
#: time between keyframes in playback (nuScenes keyframes are 2 Hz)
DEFAULT_INTERVAL_MS: Final[int] = 500
PANEL_TITLES: Final[dict[str, str]] = {
    "gt": "ground truth",
    "pred": "prediction",
    "overlay": "prediction over ground truth, errors highlighted",
    "supervision": "supervision: queries, points, ray origins",
}
_LIGHTING: Final[dict[str, float]] = {"ambient": 0.55, "diffuse": 0.7, "specular": 0.05}
_LIGHT_POSITION: Final[dict[str, float]] = {"x": -1e5, "y": -4e4, "z": 1e5}
_BACKGROUND: Final[str] = "rgb(250,250,250)"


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


def _rgb(colour: tuple[int, int, int] | np.ndarray) -> str:
    r, g, b = (int(c) for c in colour)
    return f"rgb({r},{g},{b})"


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


def _mesh_trace(name: str, group: str, colour: str, opacity: float, scene: str, legend: bool):
    return {
        "type": "mesh3d",
        "name": name,
        "legendgroup": group,
        "showlegend": legend,
        "color": colour,
        "opacity": opacity,
        "flatshading": True,
        "lighting": _LIGHTING,
        "lightposition": _LIGHT_POSITION,
        "hoverinfo": "name",
        "scene": scene,
    }


def _class_palette_scale() -> list[list[Any]]:
    """A stepwise colour scale: value c in 0..17 (cmin -0.5, cmax 17.5) -> palette colour c."""
    scale = []
    n = len(OCC3D_PALETTE)
    for c, colour in enumerate(OCC3D_PALETTE):
        scale += [[c / n, _rgb(colour)], [(c + 1) / n, _rgb(colour)]]
    return scale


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
    """The fixed list of traces (their styles) and, per keyframe, their data."""

    def __init__(self, panels: list[str], cull: CullMode, max_points: int) -> None:
        self.panels = panels
        self.cull = cull
        self.max_points = max_points
        self.traces: list[dict[str, Any]] = []
        self._legend_shown: set[str] = set()
        self._rng = np.random.default_rng(0)
        self.grids: dict[str, VoxelGrid] = {"occ3d": OCC3D_GRID}
        self._ego_box = mesh_arrays(VoxelMesh(ego_box_corners(), BOX_TRIANGLES, num_voxels=0))
        for p, panel in enumerate(panels):
            scene = "scene" if p == 0 else f"scene{p + 1}"
            if panel in ("gt", "pred", "overlay"):
                for c in DRAWN_CLASSES:
                    name = OCC3D_CLASS_NAMES[c]
                    self._add(_mesh_trace(name, name, _rgb(OCC3D_PALETTE[c]), 1.0, scene, True))
            if panel == "overlay":
                for kind in ERROR_KINDS:
                    label, colour, opacity = ERROR_STYLES[kind]
                    self._add(_mesh_trace(label, kind, _rgb(colour), opacity, scene, True))
            if panel == "supervision":
                self._add_supervision_traces(scene, right_edge=(p + 1) / len(panels))
            self._add(_mesh_trace("ego vehicle", "ego", "rgb(90,90,90)", 0.85, scene, True))
            self._add(
                {
                    "type": "scatter3d",
                    "mode": "lines",
                    "name": "camera frustums",
                    "legendgroup": "cameras",
                    "line": {"color": "rgb(20,20,20)", "width": 3},
                    "hoverinfo": "name",
                    "scene": scene,
                }
            )

    def _add(self, trace: dict[str, Any]) -> None:
        group = trace["legendgroup"]
        trace["showlegend"] = trace.get("showlegend", True) and group not in self._legend_shown
        self._legend_shown.add(group)
        self.traces.append(trace)

    def _add_supervision_traces(self, scene: str, right_edge: float) -> None:
        def points(name: str, group: str, marker: dict[str, Any]) -> dict[str, Any]:
            return {
                "type": "scatter3d",
                "mode": "markers",
                "name": name,
                "legendgroup": group,
                "marker": {"size": 2, **marker},
                "hoverinfo": "name",
                "scene": scene,
            }

        time_bar = {
            "title": {"text": "query t [s]"},
            "len": 0.35,
            "y": 0.25,
            "x": right_edge - 0.01,
            "xanchor": "right",
            "thickness": 12,
        }
        self._add(
            points(
                "positive queries (by t)",
                "positives",
                {"colorscale": "Plasma", "colorbar": time_bar},
            )
        )
        self._add(
            points(
                "negative queries (by t)",
                "negatives",
                {"colorscale": "Blues", "opacity": 0.35},
            )
        )
        palette = {"colorscale": _class_palette_scale(), "cmin": -0.5, "cmax": 17.5}
        self._add(points("pseudo points (by class)", "pseudo_points", {**palette}))
        self._add(points("lidar points (by class)", "lidar_points", {**palette, "symbol": "x"}))
        self._add(
            points(
                "ray origins",
                "origins",
                {"size": 6, "symbol": "diamond", "color": "rgb(255,120,0)"},
            )
        )

    # --------------------------------------------------------------------------- per keyframe
    def keyframe(self, view: KeyframeView, stats: PageStats) -> list[dict[str, Any]]:
        """Data of every trace (in :attr:`traces` order) for one keyframe."""
        out: list[dict[str, Any]] = []
        voxels = triangles = 0
        segments = frustum_segments(view.cameras) if view.cameras is not None else None
        for panel in self.panels:
            if panel in ("gt", "pred", "overlay"):
                quads, errors, grid = self._volume(panel, view)
                for c in DRAWN_CLASSES:
                    out.append(quads_arrays(quads.get(c, VoxelQuads.empty()), grid))
                for faces in errors:
                    out.append(quads_arrays(faces, grid))
                for faces in [*quads.values(), *errors]:
                    voxels += faces.num_voxels
                    triangles += 2 * faces.num_faces
            if panel == "supervision":
                out += self._supervision(view.supervision)
            out.append(self._ego_box)
            if segments is None:
                out.append({"x": [], "y": [], "z": []})
            else:
                x, y, z = segments_polyline(segments)
                out.append({"x": x, "y": y, "z": z})
        stats.voxels.append(voxels)
        stats.triangles.append(triangles)
        return out

    def _volume(
        self, panel: str, view: KeyframeView
    ) -> tuple[dict[int, VoxelQuads], list[VoxelQuads], str]:
        """Faces per class, faces per error kind (overlay only) and the grid's name."""
        no_errors = [VoxelQuads.empty() for _ in ERROR_KINDS] if panel == "overlay" else []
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
        kinds = [error_quads.get(i, VoxelQuads.empty()) for i in range(len(ERROR_KINDS))]
        return class_quads(correct, None, OCC3D_GRID, self.cull), kinds, "occ3d"

    def _subset(self, n: int) -> np.ndarray:
        if n <= self.max_points:
            return np.arange(n)
        return np.sort(self._rng.choice(n, size=self.max_points, replace=False))

    def _supervision(self, view: SupervisionView | None) -> list[dict[str, Any]]:
        empty = {"x": [], "y": [], "z": []}
        if view is None:
            return [empty, empty, empty, empty, empty]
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

        out = []
        times = view.queries[:, 3].astype(np.float32)
        t_range = (float(times.min()), float(times.max())) if len(times) else (0.0, 0.0)
        for positive in (True, False):
            keep = ((view.occ > 0.5) == positive) & inside(view.queries[:, :3])
            data = scatter(view.queries[keep, :3], times[keep])
            data["marker"].update(cmin=t_range[0], cmax=t_range[1])
            out.append(data)
        train_to_occ3d = np.array([*TRAIN_TO_OCC3D, 0], dtype=np.uint8)  # -1 -> others
        classes = train_to_occ3d[view.points_sem]
        for lidar in (False, True):
            keep = (view.points_lidar == lidar) & inside(view.points_ego)
            out.append(scatter(view.points_ego[keep], classes[keep]))
        out.append(scatter(view.origins_ego, None))
        return out


def _scene_layout(panels: list[str], grid: VoxelGrid) -> dict[str, Any]:
    layout: dict[str, Any] = {
        "uirevision": "queryocc-viz",
        "paper_bgcolor": _BACKGROUND,
        "margin": {"l": 0, "r": 0, "t": 40, "b": 0},
        "legend": {
            "itemsizing": "constant",
            "groupclick": "togglegroup",
            "font": {"size": 11},
            "tracegroupgap": 0,
        },
        "annotations": [],
    }
    lower, upper = grid.lower_m, grid.upper_m
    width = 1.0 / len(panels)
    for p, panel in enumerate(panels):
        key = "scene" if p == 0 else f"scene{p + 1}"
        axis = [
            {
                "range": [lower[a], upper[a]],
                "title": {"text": f"{name} [m]"},
                "backgroundcolor": "rgb(235,235,240)",
                "showbackground": True,
            }
            for a, name in enumerate("xyz")
        ]
        extent = [upper[a] - lower[a] for a in range(3)]
        layout[key] = {
            "domain": {"x": [p * width, (p + 1) * width], "y": [0.0, 0.94]},
            "xaxis": axis[0],
            "yaxis": axis[1],
            "zaxis": axis[2],
            "aspectmode": "manual",
            "aspectratio": {"x": 1.0, "y": extent[1] / extent[0], "z": extent[2] / extent[0]},
            # from behind and above the car, looking forward (+x)
            "camera": {"eye": {"x": -0.9, "y": -0.65, "z": 0.65}, "up": {"z": 1}},
            "uirevision": "queryocc-viz",
        }
        layout["annotations"].append(
            {
                "text": f"<b>{PANEL_TITLES[panel]}</b>",
                "showarrow": False,
                "xref": "paper",
                "yref": "paper",
                "x": (p + 0.5) * width,
                "y": 0.985,
                "xanchor": "center",
                "font": {"size": 14},
            }
        )
    return layout


_PAGE: Final[str] = """<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
html, body {{ margin: 0; height: 100%; font-family: sans-serif; background: {background}; }}
#queryocc-controls {{ display: flex; gap: 12px; align-items: center; padding: 6px 12px; }}
#queryocc-keyframe {{ flex: 1; }}
#queryocc-plot {{ width: 100%; height: calc(100% - 64px); }}
#queryocc-notes {{ font-size: 12px; color: #555; padding: 0 12px; }}
</style>
<script type="text/javascript">{plotly_js}</script>
</head>
<body>
<div id="queryocc-controls">
<button id="queryocc-play" type="button">&#9654; play</button>
<input id="queryocc-keyframe" type="range" min="0" max="{last}" value="0" step="1"
 aria-label="keyframe">
<span id="queryocc-label"></span>
</div>
<div id="queryocc-notes">{notes}</div>
<div id="queryocc-plot"></div>
<script type="application/json" id="queryocc-scene">{data}</script>
<script type="text/javascript">{viewer_js}</script>
</body>
</html>
"""

_VIEWER_JS: Final[str] = """
(function () {
  const DATA = JSON.parse(document.getElementById('queryocc-scene').textContent);
  const gd = document.getElementById('queryocc-plot');
  const slider = document.getElementById('queryocc-keyframe');
  const label = document.getElementById('queryocc-label');
  const play = document.getElementById('queryocc-play');
  const n = DATA.frames.length;
  let current = 0, timer = null, syncing = false, pending = Promise.resolve();
  const TYPES = {f4: Float32Array, u1: Uint8Array, u2: Uint16Array, i4: Int32Array,
                 u4: Uint32Array};
  // face directions (axis, sign) in the order of volume_scene.FACE_DIRECTIONS
  const DIRS = [[0, 1], [0, -1], [1, 1], [1, -1], [2, 1], [2, -1]];

  function decode(value) {
    const text = atob(value.bdata);
    const bytes = new Uint8Array(text.length);
    for (let i = 0; i < text.length; i++) { bytes[i] = text.charCodeAt(i); }
    return new TYPES[value.dtype](bytes.buffer);
  }
  function decodeAll(value) {
    if (Array.isArray(value)) { return value.map(decodeAll); }
    if (value === null || typeof value !== 'object') { return value; }
    if (typeof value.bdata === 'string' && typeof value.dtype === 'string') {
      return decode(value);
    }
    const out = {};
    Object.keys(value).forEach(function (key) { out[key] = decodeAll(value[key]); });
    return out;
  }
  // the mesh of visible voxel faces: corners 0, u, u+v, v of each face (volume_scene.face_corners),
  // triangles (0, 1, 2) and (0, 2, 3), corners shared
  function meshFromQuads(cells, dirs, grid) {
    const ny = grid.shape[1], nz = grid.shape[2], NY = ny + 1, NZ = nz + 1;
    const f = cells.length, ids = new Map(), xs = [], ys = [], zs = [];
    const I = new Uint32Array(2 * f), J = new Uint32Array(2 * f), K = new Uint32Array(2 * f);
    const corner = [0, 0, 0, 0], p = [0, 0, 0];
    for (let q = 0; q < f; q++) {
      const cell = cells[q];
      const iz = cell % nz, iy = Math.floor(cell / nz) % ny, ix = Math.floor(cell / (ny * nz));
      const axis = DIRS[dirs[q]][0], sign = DIRS[dirs[q]][1];
      let u = (axis + 1) % 3, v = (axis + 2) % 3;
      if (sign < 0) { const t = u; u = v; v = t; }
      for (let m = 0; m < 4; m++) {
        p[0] = ix; p[1] = iy; p[2] = iz;
        if (sign > 0) { p[axis] += 1; }
        if (m === 1 || m === 2) { p[u] += 1; }
        if (m === 2 || m === 3) { p[v] += 1; }
        const key = (p[0] * NY + p[1]) * NZ + p[2];
        let id = ids.get(key);
        if (id === undefined) {
          id = xs.length;
          ids.set(key, id);
          xs.push(grid.lower[0] + p[0] * grid.size);
          ys.push(grid.lower[1] + p[1] * grid.size);
          zs.push(grid.lower[2] + p[2] * grid.size);
        }
        corner[m] = id;
      }
      I[q] = corner[0]; J[q] = corner[1]; K[q] = corner[2];
      I[f + q] = corner[0]; J[f + q] = corner[2]; K[f + q] = corner[3];
    }
    return {x: Float32Array.from(xs), y: Float32Array.from(ys), z: Float32Array.from(zs),
            i: I, j: J, k: K};
  }
  function traceData(update) {
    const out = decodeAll(update);
    if (out.quads) {
      Object.assign(out, meshFromQuads(out.quads.cells, out.quads.dirs,
                                       DATA.grids[out.quads.grid]));
      delete out.quads;
    }
    return out;
  }

  function traces(k) {
    const frame = DATA.frames[k].traces;
    return DATA.traces.map(function (base, i) {
      const update = traceData(frame[i]);
      const out = Object.assign({}, base, update);
      if (base.marker || update.marker) {
        out.marker = Object.assign({}, base.marker || {}, update.marker || {});
      }
      if (gd.data && gd.data[i] && gd.data[i].visible !== undefined) {
        out.visible = gd.data[i].visible;  // keep the legend's toggles
      }
      return out;
    });
  }
  function layout(k) {
    const out = JSON.parse(JSON.stringify(DATA.layout));
    out.title = {text: DATA.frames[k].title, x: 0.01, font: {size: 13}};
    DATA.scenes.forEach(function (s) {
      if (gd.layout && gd.layout[s] && gd.layout[s].camera) {
        out[s].camera = JSON.parse(JSON.stringify(gd.layout[s].camera));
      }
    });
    return out;
  }
  function show(k) {
    k = Math.max(0, Math.min(n - 1, Math.round(k)));
    current = k;
    slider.value = String(k);
    label.textContent = 'keyframe ' + (k + 1) + ' / ' + n + '  ' + DATA.frames[k].token;
    gd.dataset.rendered = '';
    pending = pending.then(function () {
      return Plotly.react(gd, traces(k), layout(k), DATA.config);
    }).then(function () {
      if (current === k) { gd.dataset.rendered = String(k); }
    });
    return pending;
  }
  function stop() {
    if (timer !== null) { clearInterval(timer); timer = null; }
    play.innerHTML = '&#9654; play';
  }
  slider.addEventListener('input', function () { stop(); show(Number(slider.value)); });
  play.addEventListener('click', function () {
    if (timer !== null) { stop(); return; }
    if (current >= n - 1) { show(0); }
    play.innerHTML = '&#10074;&#10074; pause';
    timer = setInterval(function () {
      if (current >= n - 1) { stop(); } else { show(current + 1); }
    }, DATA.interval_ms);
  });
  show(0).then(function () {
    gd.on('plotly_relayout', function (event) {
      if (syncing || DATA.scenes.length < 2) { return; }
      const moved = DATA.scenes.find(function (s) { return event[s + '.camera']; });
      if (!moved) { return; }
      const update = {};
      DATA.scenes.forEach(function (s) {
        if (s !== moved) { update[s + '.camera'] = event[moved + '.camera']; }
      });
      syncing = true;
      Plotly.relayout(gd, update).then(function () { syncing = false; });
    });
  });
  window.queryoccViewer = {show: show, count: n, meshFromQuads: meshFromQuads,
                           current: function () { return current; }};
})();
"""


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
        "traces": builder.traces,
        "frames": frames,
        "layout": _scene_layout(panels, OCC3D_GRID),
        "scenes": ["scene" if p == 0 else f"scene{p + 1}" for p in range(len(panels))],
        "config": {"responsive": True, "displaylogo": False},
        "grids": {
            name: {"lower": list(g.lower_m), "size": g.voxel_size_m, "shape": list(g.shape)}
            for name, g in builder.grids.items()
        },
        "interval_ms": int(interval_ms),
    }
    page = _PAGE.format(
        title=html.escape(title),
        background=_BACKGROUND,
        plotly_js=get_plotlyjs(),
        last=len(keyframes) - 1,
        notes="<br>".join(html.escape(line) for line in notes or []),
        data=to_json_plotly(data),  # escapes "</" so the JSON cannot close its <script>
        viewer_js=_VIEWER_JS,
    )
    stats.page_bytes = len(page.encode("utf-8"))
    return page, stats


def write_scene_page(path: str | Path, page: str) -> Path:
    """Write the page to ``path`` atomically (parents created)."""
    return atomic_write_text(path, page)
