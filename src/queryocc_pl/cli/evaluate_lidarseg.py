"""``queryocc-eval lidarseg``: lidar-segmentation scores of saved per-point predictions.

The supplement's "Lidar segmentation" evaluation: the model queried at the keyframe's LIDAR_TOP
points (t = 0) and the pseudo-labels projected onto the same points, both against the
nuScenes-lidarseg labels mapped to the 15 trained classes (``noise``, ``others``, ``other_flat``
and the ego vehicle are not evaluated). Scores: mean IoU, support-weighted recall and F1,
accuracy, coverage (points with a prediction), per-class IoU and the confusion matrix
(:mod:`queryocc_pl.metrics.lidarseg`).

Inputs:

* ``--pred-dir DIR``: the folder of ``queryocc-cli predict`` run with
  ``--data.init_args.lidarseg=true``: one ``<sample_token>.npz`` per keyframe with the key
  ``lidarseg`` (and ``lidarseg_pseudo`` for the pseudo-label row), uint8 trained ids ``(p,)`` of
  every point of the keyframe's ``.pcd.bin`` in file order, 255 = no prediction; any other value
  (not a trained id 0..14) is refused. The folder is reconciled with its ``predict_report.json``
  as ``queryocc-eval`` does (:mod:`queryocc_pl.cli.prediction_folder`, ``--allow-report-mismatch``).
* ``--nuscenes-dataroot R --nuscenes-version V``: the dataset with nuScenes-lidarseg
  (``<R>/<V>/lidarseg.json``, the lidarseg ``category.json``, ``<R>/lidarseg/<V>/*.bin``); read
  through the devkit. Simtown worlds carry it.

Prints the table and, with ``--out FILE``, writes ``{"lidarseg": {"model": ..., "pseudo_labels":
...}, "num_samples": n, "source": {...}}`` (strict JSON, atomically, by the writer of
``test_metrics.json``); ``source`` holds the inputs and, as ``queryocc-eval``'s, the
``predict_report`` path, the ``reconciliation`` and the ``scored_tokens``. Exit status: 0 on success, 2 with a one-line error on stderr for a
missing or malformed input or an output that cannot be written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from queryocc_pl.cli.prediction_folder import (
    EvaluationInputError,
    add_reconcile_argument,
    open_prediction_folder,
)
from queryocc_pl.console import add_common_arguments, configure_console_logging
from queryocc_pl.data.nuscenes_dataset import read_lidarseg_sweep
from queryocc_pl.formats.lidarseg_labels import lidarseg_train_table
from queryocc_pl.metrics.lidarseg import (
    NO_PREDICTION_UINT8,
    LidarSegMetrics,
    format_lidarseg,
    ids_from_uint8,
)
from queryocc_pl.metrics.report import write_metrics_report

#: npz key -> report name of the scored sources
SOURCES: dict[str, str] = {"lidarseg": "model", "lidarseg_pseudo": "pseudo_labels"}


def require_lidarseg(dataroot: str, version: str) -> None:
    """Raise :class:`EvaluationInputError` unless the dataroot has nuScenes-lidarseg (a file
    check, before the folder is read and the devkit loaded)."""
    tables = Path(dataroot) / version
    if not (tables / "lidarseg.json").is_file():
        raise EvaluationInputError(
            f"--nuscenes-dataroot {dataroot}: no nuScenes-lidarseg ({tables / 'lidarseg.json'} "
            "is missing; extract nuScenes-lidarseg into the dataroot)"
        )


class LidarsegGroundTruth:
    """The nuScenes-lidarseg labels of a keyframe as trained ids, through the devkit."""

    def __init__(self, dataroot: str, version: str) -> None:
        from nuscenes.nuscenes import NuScenes

        require_lidarseg(dataroot, version)
        self.root = Path(dataroot)
        self.nusc = NuScenes(version=version, dataroot=dataroot, verbose=False)
        self.table = lidarseg_train_table(self.nusc.lidarseg_idx2name_mapping)
        self.files = {r["sample_data_token"]: r["filename"] for r in self.nusc.lidarseg}

    def labels(self, token: str) -> torch.Tensor:
        """``(p,)`` int64 trained ids (-1 = not evaluated) of sample ``token``'s LIDAR_TOP."""
        try:
            sample = self.nusc.get("sample", token)
        except KeyError:
            raise EvaluationInputError(
                f"sample {token} is not in {self.root} ({self.nusc.version})"
            ) from None
        sd_token = sample["data"]["LIDAR_TOP"]
        if sd_token not in self.files:
            raise EvaluationInputError(f"sample {token}: no lidarseg record for {sd_token}")
        sweep = self.root / self.nusc.get("sample_data", sd_token)["filename"]
        return read_lidarseg_sweep(sweep, self.root / self.files[sd_token], self.table)[1]


def load_point_predictions(path: Path) -> dict[str, np.ndarray]:
    """The ``lidarseg`` (required) and ``lidarseg_pseudo`` (optional) arrays of one file."""
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in SOURCES if key in data.files}
    except Exception as error:
        raise EvaluationInputError(f"{path}: not a readable .npz file ({error})") from error
    if "lidarseg" not in arrays:
        raise EvaluationInputError(
            f"{path}: no key 'lidarseg' (per-point predictions); run `queryocc-cli predict` with "
            "--data.init_args.lidarseg=true"
        )
    for key, array in arrays.items():
        if array.ndim != 1 or array.dtype != np.uint8:
            raise EvaluationInputError(
                f"{path}: key {key!r} is {array.dtype} {array.shape}, expected uint8 (p,)"
            )
        # any id but 0..14 and 255 would count as "no prediction": refused, as voxel ids are
        bad = array[(array >= NUM_TRAIN_CLASSES) & (array != NO_PREDICTION_UINT8)]
        if bad.size:
            raise EvaluationInputError(
                f"{path}: key {key!r} holds {bad.size} value(s) in [{bad.min()}, {bad.max()}], "
                f"expected trained ids 0..{NUM_TRAIN_CLASSES - 1} or {NO_PREDICTION_UINT8} "
                "(no prediction)"
            )
    return arrays


def evaluate_lidarseg(args: argparse.Namespace) -> dict[str, Any]:
    """Score every prediction file; returns the report (see the module docstring)."""
    require_lidarseg(args.nuscenes_dataroot, args.nuscenes_version)
    folder = open_prediction_folder(Path(args.pred_dir), args.allow_report_mismatch)
    pred_index = folder.files
    truth = LidarsegGroundTruth(args.nuscenes_dataroot, args.nuscenes_version)
    metrics: dict[str, LidarSegMetrics] = {}
    for token, path in tqdm(pred_index.items(), desc="queryocc-eval lidarseg", unit="sample"):
        arrays = load_point_predictions(path)
        labels = truth.labels(token)
        for key, array in arrays.items():
            if array.shape[0] != labels.shape[0]:
                raise EvaluationInputError(
                    f"{path}: key {key!r} has {array.shape[0]} points, the sweep of {token} has "
                    f"{labels.shape[0]}"
                )
            metric = metrics.setdefault(SOURCES[key], LidarSegMetrics())
            metric.update(ids_from_uint8(torch.from_numpy(array)), labels)
    scores = {source: metrics[source].compute() for source in SOURCES.values() if source in metrics}
    report = {
        "lidarseg": scores,
        "num_samples": len(pred_index),
        "source": {
            "command": "eval lidarseg",
            "pred_dir": str(args.pred_dir),
            "nuscenes_dataroot": str(args.nuscenes_dataroot),
            "nuscenes_version": args.nuscenes_version,
            **folder.source_fields(),
        },
    }
    print(format_lidarseg(scores))
    if args.out is not None:
        try:
            write_metrics_report(report, args.out)
        except OSError as error:
            raise EvaluationInputError(f"--out {args.out}: cannot write ({error})") from error
        print(f"metrics written to {args.out}")
    return report


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="queryocc-eval lidarseg",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.splitlines()[2:]),
    )
    parser.add_argument("--pred-dir", required=True, help="folder of <sample_token>.npz")
    parser.add_argument("--nuscenes-dataroot", required=True, help="nuScenes root with lidarseg")
    parser.add_argument("--nuscenes-version", default="v1.0-trainval")
    parser.add_argument("--out", help="write the report (JSON) here")
    add_reconcile_argument(parser)
    add_common_arguments(parser)
    return parser


def main(argv: list[str], console: bool = False) -> int:
    """``queryocc-eval lidarseg ARGS``; returns 0, or 2 with a one-line error on stderr.
    ``console``: run as the console command (logging configured from ``-v`` / ``-q``)."""
    args = build_parser().parse_args(argv)
    configure_console_logging(args, None if console else argv)
    try:
        evaluate_lidarseg(args)
    except (EvaluationInputError, OSError, ValueError) as error:
        print(f"queryocc-eval lidarseg: error: {error}", file=sys.stderr)
        return 2
    return 0
