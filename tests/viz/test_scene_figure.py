"""The viewer figure's fixed part: the traces' ids, order and legend entries, and the panels'
layout."""

from __future__ import annotations

from queryocc_pl.classes import OCC3D_CLASS_NAMES
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.viz.scene_figure import (
    DRAWN_CLASSES,
    figure_traces,
    scene_keys,
    scene_layout,
    trace_id,
)


def test_every_trace_has_a_stable_id_in_drawing_order() -> None:
    traces = figure_traces(["overlay", "supervision"])
    classes = [f"overlay/{OCC3D_CLASS_NAMES[c]}" for c in DRAWN_CLASSES]
    assert list(traces) == [
        *classes,
        "overlay/wrong_class",
        "overlay/false_positive",
        "overlay/false_negative",
        "overlay/ego",
        "overlay/cameras",
        "supervision/positives",
        "supervision/negatives",
        "supervision/pseudo_points",
        "supervision/lidar_points",
        "supervision/origins",
        "supervision/ego",
        "supervision/cameras",
    ]
    assert len(classes) == 17
    assert all(trace["uid"] == uid for uid, trace in traces.items())
    assert trace_id("overlay", "car") == "overlay/car"
    assert traces["overlay/car"]["color"] == "rgb(0,150,245)"  # the Occ3D palette's car
    assert traces["overlay/false_negative"]["opacity"] == 0.45
    assert traces["supervision/positives"]["marker"]["colorscale"] == "Plasma"
    assert traces["supervision/positives"]["marker"]["colorbar"]["x"] == 0.99
    assert {t["scene"] for u, t in traces.items() if u.startswith("supervision/")} == {"scene2"}


def test_a_legend_group_is_listed_once_and_panels_keep_their_traces() -> None:
    one = figure_traces(["gt"])
    two = figure_traces(["gt", "pred"])
    # the ego box and the frustums of the second panel toggle with the first panel's entry
    assert [two[f"{p}/ego"]["showlegend"] for p in ("gt", "pred")] == [True, False]
    assert [two[f"{p}/car"]["showlegend"] for p in ("gt", "pred")] == [True, False]
    # a panel added to the right changes none of the first panel's traces
    assert {u: t for u, t in two.items() if u.startswith("gt/")} == one
    assert two["pred/car"]["scene"] == "scene2"


def test_the_panels_share_the_width() -> None:
    layout = scene_layout(["gt", "pred", "supervision"], OCC3D_GRID)
    assert scene_keys(["gt", "pred", "supervision"]) == ["scene", "scene2", "scene3"]
    domains = [layout[key]["domain"]["x"] for key in ("scene", "scene2", "scene3")]
    assert domains == [[0.0, 1 / 3], [1 / 3, 2 / 3], [2 / 3, 1.0]]
    assert [a["text"] for a in layout["annotations"]] == [
        "<b>ground truth</b>",
        "<b>prediction</b>",
        "<b>supervision: queries, points, ray origins</b>",
    ]
    assert layout["scene"]["xaxis"]["range"] == [-40.0, 40.0]
    assert layout["scene"]["aspectratio"] == {"x": 1.0, "y": 1.0, "z": 0.08}
