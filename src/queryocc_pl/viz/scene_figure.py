"""The fixed part of the viewer page's figure: its traces, named and styled, and its panels' layout.

Every trace has a stable id, ``"<panel>/<legend group>"`` (:func:`trace_id`: ``"gt/car"``,
``"overlay/false_positive"``, ``"supervision/positives"``, ``"pred/ego"``), shipped as plotly's
``uid``; the per-keyframe data (:mod:`.scene_page`) is filled by these ids, so a trace added to a
panel shifts no other. Per panel, in drawing and legend order:

* a volume panel (``gt``, ``pred``, ``overlay``): one ``mesh3d`` per drawn Occ3D class, in the
  Occ3D palette; the overlay adds one per error kind of :mod:`.occupancy_errors`;
* ``supervision``: the :data:`SUPERVISION_LAYERS` as ``scatter3d`` markers: queries coloured by t,
  points by class, the ray origins;
* every panel: the ego box (:data:`EGO_GROUP`) and the camera frustums (:data:`CAMERAS_GROUP`).

A legend group is listed once, at its first trace; clicking it toggles the group in every panel.
"""

from __future__ import annotations

from typing import Any, Final

import numpy as np

from queryocc_pl.classes import OCC3D_CLASS_NAMES, OCC3D_FREE_ID
from queryocc_pl.geometry.voxel_grid import VoxelGrid
from queryocc_pl.viz.occupancy_errors import ERROR_KINDS, ERROR_STYLES
from queryocc_pl.viz.palette import OCC3D_PALETTE

#: Occ3D classes drawn as meshes (free is never drawn)
DRAWN_CLASSES: Final[tuple[int, ...]] = tuple(range(OCC3D_FREE_ID))
#: panels that draw voxels
VOLUME_PANELS: Final[tuple[str, ...]] = ("gt", "pred", "overlay")
#: the supervision panel's point layers (legend groups), in drawing order
SUPERVISION_LAYERS: Final[tuple[str, ...]] = (
    "positives",
    "negatives",
    "pseudo_points",
    "lidar_points",
    "origins",
)
EGO_GROUP: Final[str] = "ego"
CAMERAS_GROUP: Final[str] = "cameras"
PANEL_TITLES: Final[dict[str, str]] = {
    "gt": "ground truth",
    "pred": "prediction",
    "overlay": "prediction over ground truth, errors highlighted",
    "supervision": "supervision: queries, points, ray origins",
}
BACKGROUND: Final[str] = "rgb(250,250,250)"
_LIGHTING: Final[dict[str, float]] = {"ambient": 0.55, "diffuse": 0.7, "specular": 0.05}
_LIGHT_POSITION: Final[dict[str, float]] = {"x": -1e5, "y": -4e4, "z": 1e5}


def trace_id(panel: str, group: str) -> str:
    """The stable id of the trace of legend group ``group`` in ``panel``."""
    return f"{panel}/{group}"


def scene_keys(panels: list[str]) -> list[str]:
    """plotly's scene of each panel: ``scene``, ``scene2``, ..."""
    return ["scene" if p == 0 else f"scene{p + 1}" for p in range(len(panels))]


def _rgb(colour: tuple[int, int, int] | np.ndarray) -> str:
    r, g, b = (int(c) for c in colour)
    return f"rgb({r},{g},{b})"


def _mesh_trace(name: str, group: str, colour: str, opacity: float, scene: str) -> dict[str, Any]:
    return {
        "type": "mesh3d",
        "name": name,
        "legendgroup": group,
        "showlegend": True,
        "color": colour,
        "opacity": opacity,
        "flatshading": True,
        "lighting": _LIGHTING,
        "lightposition": _LIGHT_POSITION,
        "hoverinfo": "name",
        "scene": scene,
    }


def _points_trace(name: str, group: str, marker: dict[str, Any], scene: str) -> dict[str, Any]:
    return {
        "type": "scatter3d",
        "mode": "markers",
        "name": name,
        "legendgroup": group,
        "marker": {"size": 2, **marker},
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


def _supervision_traces(scene: str, right_edge: float) -> list[dict[str, Any]]:
    """The traces of :data:`SUPERVISION_LAYERS`; the t colour bar at the panel's right edge."""
    time_bar = {
        "title": {"text": "query t [s]"},
        "len": 0.35,
        "y": 0.25,
        "x": right_edge - 0.01,
        "xanchor": "right",
        "thickness": 12,
    }
    palette = {"colorscale": _class_palette_scale(), "cmin": -0.5, "cmax": 17.5}
    styles: dict[str, tuple[str, dict[str, Any]]] = {
        "positives": (
            "positive queries (by t)",
            {"colorscale": "Plasma", "colorbar": time_bar},
        ),
        "negatives": ("negative queries (by t)", {"colorscale": "Blues", "opacity": 0.35}),
        "pseudo_points": ("pseudo points (by class)", {**palette}),
        "lidar_points": ("lidar points (by class)", {**palette, "symbol": "x"}),
        "origins": (
            "ray origins",
            {"size": 6, "symbol": "diamond", "color": "rgb(255,120,0)"},
        ),
    }
    traces = []
    for layer in SUPERVISION_LAYERS:
        name, marker = styles[layer]
        traces.append(_points_trace(name, layer, marker, scene))
    return traces


def figure_traces(panels: list[str]) -> dict[str, dict[str, Any]]:
    """The figure's traces (plotly trace dicts without data) by :func:`trace_id`, in drawing order.

    Args:
        panels: the page's panels, left to right (:func:`.scene_page.panels_of`).

    Returns:
        Each trace's style, its ``uid`` (its id) and ``showlegend`` (True at the first trace of
        its legend group only).
    """
    traces: dict[str, dict[str, Any]] = {}
    for p, (panel, scene) in enumerate(zip(panels, scene_keys(panels), strict=True)):
        styled: list[dict[str, Any]] = []
        if panel in VOLUME_PANELS:
            for c in DRAWN_CLASSES:
                name = OCC3D_CLASS_NAMES[c]
                styled.append(_mesh_trace(name, name, _rgb(OCC3D_PALETTE[c]), 1.0, scene))
        if panel == "overlay":
            for kind in ERROR_KINDS:
                label, colour, opacity = ERROR_STYLES[kind]
                styled.append(_mesh_trace(label, kind, _rgb(colour), opacity, scene))
        if panel == "supervision":
            styled += _supervision_traces(scene, right_edge=(p + 1) / len(panels))
        styled.append(_mesh_trace("ego vehicle", EGO_GROUP, "rgb(90,90,90)", 0.85, scene))
        styled.append(
            {
                "type": "scatter3d",
                "mode": "lines",
                "name": "camera frustums",
                "legendgroup": CAMERAS_GROUP,
                "line": {"color": "rgb(20,20,20)", "width": 3},
                "hoverinfo": "name",
                "scene": scene,
            }
        )
        for trace in styled:
            uid = trace_id(panel, trace["legendgroup"])
            if uid in traces:
                raise ValueError(f"figure_traces: two traces named {uid!r}")
            traces[uid] = trace
    shown: set[str] = set()
    for uid, trace in traces.items():
        group = trace["legendgroup"]
        trace["showlegend"] = trace.get("showlegend", True) and group not in shown
        trace["uid"] = uid
        shown.add(group)
    return traces


def scene_layout(panels: list[str], grid: VoxelGrid) -> dict[str, Any]:
    """plotly's layout of the panels side by side: one 3D scene each over ``grid``'s extent (true
    aspect), seen from behind and above the car, with the panel's title above it."""
    layout: dict[str, Any] = {
        "uirevision": "queryocc-viz",
        "paper_bgcolor": BACKGROUND,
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
    for p, (panel, key) in enumerate(zip(panels, scene_keys(panels), strict=True)):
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
