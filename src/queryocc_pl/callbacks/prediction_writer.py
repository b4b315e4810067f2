"""``OccupancyPredictionWriter``: the files of ``predict``, written from what ``predict_step``
returns (:class:`~queryocc_pl.evaluation.prediction.OccupancyPrediction`).

Into its folder (``output_dir``; default ``<trainer.log_dir>/predictions``) it writes, per sample:

* ``<token>.npz``: the Occ3D submission file, key ``pred``, uint8 (200, 200, 16) Occ3D labels
  (17 = free) indexed ``[x, y, z]``, as ``queryocc-eval --pred-dir`` reads it; with the
  lidar-segmentation keys in the batch (``data.init_args.lidarseg=true``) also ``lidarseg`` and
  ``lidarseg_pseudo``, uint8 ``(p,)`` trained ids of the model and of the pseudo-labels at every
  point of the keyframe's LIDAR_TOP sweep in file order (255 = none), as
  ``queryocc-eval lidarseg`` reads them;
* with ``pictures``: ``<token>_top.png`` (semantic top view) and ``<token>_cam.png`` (occupancy
  over the first camera), see :mod:`queryocc_pl.viz`;

and at the end, from global rank 0, ``predict_report.json``: ``num_samples`` (files written),
``bad_samples`` and ``bad_tokens`` (samples that could not be read, which have no file) and
``tokens`` (the sorted tokens of the files written, by which ``queryocc-eval`` tells this run's
files from missing or stale ones: :mod:`queryocc_pl.cli.prediction_folder`), gathered over
ranks. Every file is written atomically (:mod:`queryocc_pl.atomic_io`): a killed run leaves no
truncated file under a final name.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import numpy as np
from jaxtyping import UInt8
from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import BasePredictionWriter

from queryocc_pl.atomic_io import atomic_path, atomic_write_text
from queryocc_pl.data.batch import QueryOccBatch
from queryocc_pl.evaluation.prediction import OccupancyPrediction
from queryocc_pl.evaluation.tally import EvalTally, gather_tallies
from queryocc_pl.metrics.report import PREDICT_REPORT_NAME

log = logging.getLogger(__name__)

#: Sub-folder of the log directory used when no ``output_dir`` is given.
DEFAULT_SUBDIR: Final[str] = "predictions"


def write_prediction_file(
    path: Path, labels: UInt8[np.ndarray, "x y z"], **per_point: np.ndarray
) -> Path:
    """Write one Occ3D submission file ``path`` (key ``pred``, uint8; ``per_point`` arrays, e.g.
    ``lidarseg``, as further uint8 keys), atomically."""
    arrays = {key: np.asarray(value, dtype=np.uint8) for key, value in per_point.items()}
    with atomic_path(path, suffix=".tmp.npz") as tmp:  # savez appends .npz to any other name
        np.savez_compressed(tmp, pred=np.asarray(labels, dtype=np.uint8), **arrays)
    return path


class OccupancyPredictionWriter(BasePredictionWriter):
    """Writes ``<token>.npz`` (and optionally pictures) per batch and ``predict_report.json``.

    Args:
        output_dir: the folder of the files; None = ``<trainer.log_dir>/predictions``
            (``./predictions`` when the trainer has no log directory).
        pictures: also write ``<token>_top.png`` and ``<token>_cam.png`` beside each ``.npz``.
    """

    def __init__(self, output_dir: str | None = None, pictures: bool = False) -> None:
        super().__init__(write_interval="batch")
        self.output_dir = output_dir
        self.pictures = pictures
        self._folder: Path | None = None  # resolved in on_predict_start
        self._tally = EvalTally()  # this rank's

    @property
    def folder(self) -> Path:
        """The folder of this predict run (``output_dir`` before the run starts)."""
        if self._folder is not None:
            return self._folder
        return Path(self.output_dir or DEFAULT_SUBDIR)

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        # ops/DDP: trainer.log_dir is a broadcast from rank 0, so it is asked once here, where
        # every rank runs, and not per batch: with uneven shards ranks run different step counts
        if self.output_dir:
            self._folder = Path(self.output_dir)
        else:
            self._folder = Path(trainer.log_dir or ".") / DEFAULT_SUBDIR
        self._tally = EvalTally()

    def write_on_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        prediction: OccupancyPrediction,
        batch_indices: Sequence[Any] | None,  # (index, epoch) pairs from our samplers
        batch: Any,
        batch_idx: int,
        dataloader_idx: int,
    ) -> None:
        """``<token>.npz`` (and pictures) for each readable sample; unreadable ones counted."""
        self._tally.bad_tokens.extend(prediction.bad_tokens)
        if not prediction.tokens:
            return
        labels = prediction.labels.cpu().numpy()
        for i, (token, grid) in enumerate(zip(prediction.tokens, labels, strict=True)):
            per_point = {}
            if prediction.lidarseg is not None and prediction.lidarseg_pseudo is not None:
                per_point = {
                    "lidarseg": prediction.lidarseg[i].numpy(),
                    "lidarseg_pseudo": prediction.lidarseg_pseudo[i].numpy(),
                }
            write_prediction_file(self.folder / f"{token}.npz", grid, **per_point)
        self._tally.num_samples += len(prediction.tokens)
        self._tally.tokens.extend(prediction.tokens)
        if self.pictures:
            self._write_pictures(batch, prediction.tokens, labels)

    def _write_pictures(
        self, batch: QueryOccBatch, tokens: list[str], labels: UInt8[np.ndarray, "b x y z"]
    ) -> None:
        """``<token>_top.png`` and ``<token>_cam.png``; the first camera comes from ``batch``
        (not from the prediction, which the trainer may keep for every batch)."""
        from queryocc_pl.viz import camera_overlay, denormalise_image, semantic_top_view, write_png

        for i, token in enumerate(tokens):
            write_png(self.folder / f"{token}_top.png", semantic_top_view(labels[i]))
            overlay = camera_overlay(
                denormalise_image(batch.images[i, 0]),
                labels[i],
                batch.intrinsics[i, 0].cpu().numpy(),
                batch.ego_SE3_cam[i, 0].cpu().numpy(),
            )
            write_png(self.folder / f"{token}_cam.png", overlay)

    def on_predict_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Write ``predict_report.json`` (rank 0) with the counts and tokens gathered over ranks
        (a collective: every rank is here); warn when some samples have no prediction."""
        tally = gather_tallies(self._tally)
        self._tally = EvalTally()
        if not trainer.is_global_zero:
            return
        path = self.folder / PREDICT_REPORT_NAME
        if tally.bad_tokens:
            log.warning(
                "predict: %d unreadable sample(s) have no prediction (listed in %s): %s",
                len(tally.bad_tokens),
                path,
                tally.bad_tokens,
            )
        report = {
            "num_samples": tally.num_samples,
            "bad_samples": len(tally.bad_tokens),
            "bad_tokens": tally.bad_tokens,
            "tokens": sorted(set(tally.tokens)),
        }
        atomic_write_text(path, json.dumps(report, indent=2))
        log.info("predict: %d prediction(s) written to %s", tally.num_samples, self.folder)
