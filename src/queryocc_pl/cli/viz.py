"""``queryocc-viz``: an interactive 3D page of a scene's occupancy, prediction and supervision.

Writes one self-contained HTML file (plotly.js inlined: it opens offline, e.g. copied from a
training server) with a keyframe slider and playback over one scene. Inputs, any combination:

* ``--gt-root GTS``: Occ3D ground truth ``GTS/<scene>/<token>/labels.npz``; ``--mask camera``
  (default), ``lidar`` or ``none`` chooses the voxels drawn (and compared);
* ``--pred-dir DIR``: the folder ``queryocc-cli predict`` writes (``<token>.npz``, key ``pred``);
* ``--config YAML [--ckpt CKPT]``: the config's data gives the scene's samples (camera frustums
  from their calibration); with a checkpoint the prediction is computed here, on the Occ3D grid
  or on a finer one (``--fine-factor F``: the continuous field at voxels F times smaller) and at
  t = 0 or another time (``--time-s T``);
* ``--supervision`` (with ``--config``): the sample's training supervision, built by the config's
  datamodule: positive and negative 4D queries coloured by t, pseudo and lidar points, ray
  origins.

``--scene NAME`` picks the scene (default: the first one, in natural order, that has a prediction
in ``--pred-dir``; without predictions the first one), ``--keyframes`` a part of it. With
prediction and ground truth, ``--layout side-by-side`` (default) shows two panels, ``overlay`` one
with the errors highlighted. Keyframe order comes from the config's dataset, else from the
nuScenes tables of ``--dataroot`` (default: the folder above ``--gt-root`` when it has them), else
from the token names (the page says so).

Exit status: 0 on success, 2 with a one-line error on stderr for a missing or malformed input
(the file is named) or an output that cannot be written.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from queryocc_pl.atomic_io import folder_write_problem
from queryocc_pl.cli.prediction_folder import (
    EvaluationInputError,
    index_predictions,
    load_prediction,
)
from queryocc_pl.cli.viz_inputs import (
    SceneDataset,
    VizInputError,
    checked_scene,
    fine_grid,
    first_scene_with_predictions,
    index_gt_scenes,
    keyframe_table,
    load_config_objects,
    natural_key,
    predict_sample,
    sample_cameras,
    scene_dataset,
    select_keyframes,
    tokens_with_predictions,
)
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.formats.occ3d import load_occ3d_labels
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID
from queryocc_pl.viz.scene_page import (
    DEFAULT_MAX_POINTS,
    KeyframeView,
    build_scene_page,
    write_scene_page,
)
from queryocc_pl.viz.supervision_view import capture_supervision

log = logging.getLogger(__name__)
MASK_KEYS = {"camera": "mask_camera", "lidar": "mask_lidar", "none": None}


def _check_arguments(args: argparse.Namespace) -> None:
    if not (args.gt_root or args.pred_dir or args.ckpt or args.supervision):
        raise VizInputError(
            "nothing to show: give --gt-root, --pred-dir, --config with --ckpt, "
            "or --config with --supervision"
        )
    if args.pred_dir and args.ckpt:
        raise VizInputError("give --pred-dir or --ckpt (prediction on the fly), not both")
    if (args.ckpt or args.supervision) and not args.config:
        raise VizInputError("--ckpt and --supervision need --config (the data and the model)")
    if (args.fine_factor != 1 or args.time_s != 0.0) and not args.ckpt:
        raise VizInputError("--fine-factor and --time-s query the model: they need --ckpt")
    if args.layout == "overlay" and args.fine_factor != 1:
        raise VizInputError("--layout overlay compares Occ3D voxels: use --fine-factor 1")
    problem = folder_write_problem(Path(args.out).parent)
    if problem:
        raise VizInputError(f"--out {args.out}: {Path(args.out).parent} {problem}")


def _gt_scene(
    args: argparse.Namespace,
    gt_scenes: dict[str, dict[str, Path]],
    predictions: dict[str, Path] | None,
) -> str:
    """``--scene``, checked against the ground truth's scenes; without it the first scene
    (natural order) that has a prediction in ``--pred-dir``, or the first scene."""
    if args.scene is None and predictions is not None:
        return first_scene_with_predictions(gt_scenes, predictions, f"--gt-root {args.gt_root}")
    return checked_scene(args.scene, sorted(gt_scenes, key=natural_key), f"{args.gt_root}")


def _scene_and_tokens(
    args: argparse.Namespace,
    gt_scenes: dict[str, dict[str, Any]] | None,
    predictions: dict[str, Path] | None,
    data: SceneDataset | None,
    notes: list[str],
) -> tuple[str, list[str]]:
    """The scene shown and its tokens in time order (see the module docstring)."""
    gt_root = Path(args.gt_root) if args.gt_root else None
    if data is not None:
        return data.scene, data.tokens
    table = keyframe_table(Path(args.dataroot) if args.dataroot else None, gt_root)
    if gt_scenes is not None:
        scene = _gt_scene(args, gt_scenes, predictions)
        tokens = list(gt_scenes[scene])
    else:
        assert predictions is not None
        tokens = list(predictions)
        scene = Path(args.pred_dir).resolve().name
        if table is not None:
            scenes = sorted({table.samples[t][0] for t in tokens if t in table.samples})
            if scenes:
                scene = checked_scene(args.scene, scenes, "the predictions' scenes")
                tokens = [t for t in tokens if table.samples.get(t, ("",))[0] == scene]
        elif args.scene is not None:
            raise VizInputError(
                "--scene needs --gt-root or --dataroot to know which predictions belong to it"
            )
    if table is not None:
        return scene, table.order(tokens)
    notes.append(
        "keyframe order unknown (no nuScenes tables beside --gt-root; give --dataroot): "
        "keyframes are in token-name order"
    )
    log.warning("queryocc-viz: %s", notes[-1])
    return scene, sorted(tokens)


def collect_keyframes(args: argparse.Namespace) -> tuple[str, list[KeyframeView], list[str]]:
    """The scene's name, its keyframes' views and the page's notes."""
    notes: list[str] = []
    gt_scenes = index_gt_scenes(Path(args.gt_root)) if args.gt_root else None
    predictions = index_predictions(Path(args.pred_dir)) if args.pred_dir else None
    data = model = None
    if args.config:
        datamodule, model = load_config_objects(args.config, args.set, args.ckpt, args.device)
        scene = args.scene
        if scene is None and gt_scenes is not None:
            scene = _gt_scene(args, gt_scenes, predictions)
        data = scene_dataset(datamodule, scene, args.split, predictions)
    else:
        notes.append("camera frustums: not drawn, the cameras are unknown without --config")
    scene, tokens = _scene_and_tokens(args, gt_scenes, predictions, data, notes)
    if predictions is not None:
        missing = len([t for t in tokens if t not in predictions])
        tokens = tokens_with_predictions(tokens, predictions)
        if missing:
            notes.append(f"{missing} keyframe(s) of {scene} have no prediction and are left out")
    tokens = [tokens[i] for i in select_keyframes(args.keyframes, len(tokens))]
    mask_key = MASK_KEYS[args.mask]
    grid = fine_grid(args.fine_factor) if model is not None else OCC3D_GRID
    caption = ""
    if model is not None and (args.fine_factor != 1 or args.time_s != 0.0):
        caption = f"prediction at t = {args.time_s:g} s, voxels {grid.voxel_size_m:g} m"
    views = []
    for token in tqdm(tokens, desc="queryocc-viz", unit="keyframe", disable=len(tokens) < 2):
        gt = mask = None
        if gt_scenes is not None:
            path = next((s[token] for s in gt_scenes.values() if token in s), None)
            if path is not None:
                labels = load_occ3d_labels(path)
                gt = labels["semantics"]
                mask = labels[mask_key] if mask_key else None
            else:
                notes.append(f"{token}: no ground truth under {args.gt_root}")
        pred = load_prediction(predictions[token]) if predictions is not None else None
        cameras = supervision = None
        if data is not None:
            position = data.tokens.index(token)
            if args.supervision:
                sample, supervision = capture_supervision(data.dataset, position)
            else:
                sample = data.dataset[position]
            if not hasattr(sample, "images"):  # a BadSample marker
                raise VizInputError(f"sample {token} is unreadable: {sample.error}")
            cameras = sample_cameras(sample)
            if model is not None:
                pred = predict_sample(model, sample, grid, args.time_s, args.device)
        views.append(
            KeyframeView(
                token=token,
                gt=gt,
                pred=pred,
                mask=mask,
                pred_grid=grid if model is not None else OCC3D_GRID,
                cameras=cameras,
                supervision=supervision,
                caption=caption,
            )
        )
    return scene, views, notes


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Build and write the page; returns its summary (also printed)."""
    _check_arguments(args)
    scene, views, notes = collect_keyframes(args)
    page, stats = build_scene_page(
        views,
        title=scene,
        layout=args.layout,
        cull=args.cull,
        max_points=args.max_points,
        notes=notes,
        progress=None,
    )
    path = write_scene_page(args.out, page)
    summary = {
        "out": str(path),
        "scene": scene,
        "keyframes": stats.keyframes,
        "panels": stats.panels,
        "max_voxels": max(stats.voxels),
        "max_triangles": max(stats.triangles),
        "page_mb": round(stats.page_bytes / 1e6, 2),
    }
    print(
        f"queryocc-viz: {path}: {scene}, {stats.keyframes} keyframe(s), panels "
        f"{'+'.join(stats.panels)}, up to {summary['max_voxels']} voxels / "
        f"{summary['max_triangles']} triangles per keyframe, {summary['page_mb']} MB"
    )
    return summary


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="queryocc-viz",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.splitlines()[2:]),
    )
    parser.add_argument("--out", required=True, help="the HTML file to write")
    source = parser.add_argument_group("inputs")
    source.add_argument("--gt-root", help="Occ3D gts/ folder: <scene>/<token>/labels.npz")
    source.add_argument("--pred-dir", help="predict's folder of <token>.npz (key pred)")
    source.add_argument(
        "--mask",
        choices=sorted(MASK_KEYS),
        default="camera",
        help="voxels drawn and compared: inside mask_camera (default), mask_lidar, or all",
    )
    source.add_argument("--dataroot", help="nuScenes-format root whose tables give the order")
    source.add_argument(
        "--scene", help="scene name (default: the first one with a prediction, else the first)"
    )
    source.add_argument("--keyframes", help="part of the scene: START:STOP[:STEP] or 0,3,5")
    model = parser.add_argument_group("config, checkpoint, supervision")
    model.add_argument("--config", action="append", help="queryocc-cli config (repeatable)")
    model.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override, e.g. data.init_args.dataroot=data/simtown (repeatable)",
    )
    model.add_argument("--ckpt", help="checkpoint: compute the prediction on the fly")
    model.add_argument("--split", help="the config's split holding the scene (default: search)")
    model.add_argument(
        "--fine-factor", type=int, default=1, help="query the field at voxels F times smaller"
    )
    model.add_argument("--time-s", type=float, default=0.0, help="query time t in seconds")
    model.add_argument(
        "--supervision", action="store_true", help="show the training queries, points, origins"
    )
    model.add_argument("--device", default="cpu", help="torch device for the model")
    page = parser.add_argument_group("page")
    page.add_argument("--layout", choices=("side-by-side", "overlay"), default="side-by-side")
    page.add_argument(
        "--cull",
        choices=("class", "solid"),
        default="class",
        help="hidden faces: between voxels of one class (default) or of any class",
    )
    page.add_argument(
        "--max-points",
        type=int,
        default=DEFAULT_MAX_POINTS,
        help="supervision points drawn per layer and keyframe",
    )
    add_common_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``queryocc-viz``; returns 0, or 2 with a one-line error on stderr."""
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    configure_console_logging(args, argv)
    try:
        run(args)
    except (VizInputError, EvaluationInputError, OSError, ValueError) as error:
        message = " ".join(str(error).split())  # one line, whatever the library wrote
        print(f"queryocc-viz: error: {message}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
