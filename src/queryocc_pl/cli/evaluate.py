"""``queryocc-eval``: Occ3D-nuScenes mIoU and RayIoU of a folder of saved predictions.

``queryocc-eval [occ3d] ARGS`` scores Occ3D grids (below); ``queryocc-eval lidarseg ARGS`` scores
per-point lidar-segmentation predictions (``queryocc-eval lidarseg --help``,
:mod:`queryocc_pl.cli.evaluate_lidarseg`).

Inputs:

* ``--pred-dir DIR``: one ``<sample_token>.npz`` per keyframe, key ``pred`` (or ``arr_0``, or
  ``semantics``; several of them only if equal), integer Occ3D ids 0..17 of shape
  (200, 200, 16), indexed ``[x, y, z]``. Any other shape is refused, not reshaped: a flat or
  z-first array would be scored as garbage. The folder is reconciled with its
  ``predict_report.json`` (:mod:`queryocc_pl.cli.prediction_folder`): a listed sample without a
  file or a file it does not list is an error, or with ``--allow-report-mismatch`` a warning
  (the listed files that exist are scored); a second file of a sample (``<token>.npy`` beside
  ``<token>.npz``) is an error.
* ``--gt-root GTS``: Occ3D ground truth, ``GTS/<scene>/<sample_token>/labels.npz``; a token
  under two scenes is an error.
* RayIoU origins, either from nuScenes metadata through the devkit
  (``--nuscenes-dataroot R --nuscenes-version V``) or from ``--origins FILE``:
  a ``.npz`` whose keys are sample tokens and values float arrays (k, 3), or a ``.json`` object
  ``{"<sample_token>": [[x, y, z], ...], ...}``; metres in the keyframe's ego frame, k <= 8
  (see :func:`queryocc_pl.metrics.ray_origins.rayiou_origins`). Without origins only the voxel
  metrics are computed.

Every prediction must have ground truth (extra ground truth is fine: a subset can be scored).
Prints the per-class table and, with ``--out FILE``, writes the metrics report of
:mod:`queryocc_pl.metrics.report` -- the schema of ``queryocc-cli test``'s ``test_metrics.json``
(same keys, null for an undefined value), ``source`` = ``{"command": "eval", "pred_dir",
"gt_root", "num_ground_truth", "predict_report", "reconciliation", "scored_tokens"}``
(the report's path or null; ``{"missing": [...], "extra": [...]}`` or null when the folder has no
report listing its tokens; the sorted tokens scored). ``bad_samples`` / ``bad_tokens`` are those
of the prediction folder's ``predict_report.json`` (samples ``queryocc-cli predict`` could not
read), none without one.
Exit status: 0 on success, 2 with a one-line error on stderr for a missing or malformed input or
an output that cannot be written.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from queryocc_pl.classes import SELF_SUPERVISED_EVAL_IDS
from queryocc_pl.cli.prediction_folder import (
    EvaluationInputError,
    add_reconcile_argument,
    examples,
    index_ground_truth,
    load_prediction,
    open_prediction_folder,
)
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.formats.occ3d import load_occ3d_labels
from queryocc_pl.metrics.protocols import PROTOCOLS
from queryocc_pl.metrics.report import build_metrics_report, format_report, write_metrics_report


def load_origins_file(path: Path) -> dict[str, np.ndarray]:
    """token -> (k, 3) float64 origins from a ``.npz`` or ``.json`` file (see module doc)."""
    if not path.is_file():
        raise EvaluationInputError(f"--origins {path}: file not found")
    raw: dict[str, Any]
    if path.suffix == ".json":
        try:
            raw = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise EvaluationInputError(f"--origins {path}: invalid JSON ({error})") from error
        if not isinstance(raw, dict):
            raise EvaluationInputError(f"--origins {path}: expected an object token -> (k, 3)")
    elif path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as data:
            raw = {k: data[k] for k in data.files}
    else:
        raise EvaluationInputError(f"--origins {path}: expected a .npz or .json file")
    origins = {}
    for token, value in raw.items():
        array = np.asarray(value, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != 3 or len(array) == 0:
            raise EvaluationInputError(
                f"--origins {path}: entry {token!r} has shape {array.shape}, expected (k, 3), k>=1"
            )
        origins[token] = array
    return origins


def _origins_source(args: argparse.Namespace) -> Callable[[str], torch.Tensor] | None:
    if args.origins is not None:
        table = load_origins_file(Path(args.origins))

        def from_file(token: str) -> torch.Tensor:
            if token not in table:
                raise EvaluationInputError(f"--origins {args.origins}: no entry for {token}")
            return torch.from_numpy(table[token])

        return from_file
    if args.nuscenes_dataroot is not None:
        from nuscenes.nuscenes import NuScenes

        from queryocc_pl.metrics.ray_origins import rayiou_origins

        nusc = NuScenes(
            version=args.nuscenes_version, dataroot=args.nuscenes_dataroot, verbose=False
        )
        return lambda token: rayiou_origins(nusc, token)
    return None


def _unmatched_error(tokens: list[str], gt_root: Path) -> EvaluationInputError:
    return EvaluationInputError(
        f"{len(tokens)} prediction(s) have no ground truth under {gt_root} "
        f"(<scene>/<token>/labels.npz), e.g. {examples(tokens)}"
    )


def evaluate(args: argparse.Namespace) -> dict[str, Any]:
    """Run the evaluation and return the metrics report (:func:`build_metrics_report`)."""
    gt_index = index_ground_truth(Path(args.gt_root))
    folder = open_prediction_folder(Path(args.pred_dir), args.allow_report_mismatch)
    pred_index = folder.files
    unmatched = [t for t in pred_index if t not in gt_index]
    if unmatched:
        raise _unmatched_error(unmatched, Path(args.gt_root))
    origins_of = _origins_source(args)
    # the metrics import torchmetrics (seconds): only once the inputs are known to be usable
    from queryocc_pl.metrics.occupancy_iou import OccupancyIoU
    from queryocc_pl.metrics.rayiou import RayIoU

    device = torch.device(args.device)
    occupancy = OccupancyIoU(protocol=args.protocol).to(device)
    ray_classes = SELF_SUPERVISED_EVAL_IDS if args.protocol == "self_supervised" else None
    ray_metric = RayIoU(eval_classes=ray_classes).to(device) if origins_of else None
    for token, pred_path in tqdm(pred_index.items(), desc="queryocc-eval", unit="sample"):
        labels = load_occ3d_labels(gt_index[token])
        pred = torch.from_numpy(load_prediction(pred_path))[None].to(device)
        gt = torch.from_numpy(labels["semantics"])[None].to(device)
        mask = torch.from_numpy(labels["mask_camera"])[None].to(device)
        occupancy.update(pred, gt, mask)
        if ray_metric is not None and origins_of is not None:
            ray_metric.update(pred, gt, [origins_of(token).to(device)])
    report = build_metrics_report(
        occupancy.compute(),
        ray_metric.compute() if ray_metric is not None else None,
        protocol=args.protocol,
        num_samples=len(pred_index),
        bad_tokens=folder.bad_tokens,
        source={
            "command": "eval",
            "pred_dir": str(args.pred_dir),
            "gt_root": str(args.gt_root),
            "num_ground_truth": len(gt_index),
            **folder.source_fields(),
        },
    )
    print(format_report(report))
    if args.out is not None:
        path = write_metrics_report(report, args.out)
        print(f"metrics written to {path}")
    return report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="queryocc-eval",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.splitlines()[2:]),
    )
    parser.add_argument("--pred-dir", required=True, help="folder of <sample_token>.npz")
    parser.add_argument("--gt-root", required=True, help="Occ3D gts/ folder")
    origins = parser.add_mutually_exclusive_group()
    origins.add_argument("--nuscenes-dataroot", help="nuScenes root for RayIoU origins")
    origins.add_argument("--origins", help=".npz/.json mapping token -> (k, 3) origins, metres")
    parser.add_argument("--nuscenes-version", default="v1.0-trainval")
    parser.add_argument("--protocol", choices=PROTOCOLS, default="occ3d")
    parser.add_argument("--device", default="cpu", help="torch device for RayIoU (cpu, cuda)")
    parser.add_argument("--out", help="write the metrics report (JSON) here")
    add_reconcile_argument(parser)
    add_common_arguments(parser)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``queryocc-eval``; returns 0, or 2 with a one-line error on stderr."""
    console = argv is None  # run as the console command (logging configured from the flags)
    words = sys.argv[1:] if argv is None else list(argv)
    if words[:1] == ["lidarseg"]:
        from queryocc_pl.cli.evaluate_lidarseg import main as lidarseg_main

        return lidarseg_main(words[1:], console=console)
    if words[:1] == ["occ3d"]:
        words = words[1:]
    args = build_parser().parse_args(words)
    configure_console_logging(args, None if console else words)
    try:
        evaluate(args)
    except (EvaluationInputError, OSError, ValueError) as error:
        print(f"queryocc-eval: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
