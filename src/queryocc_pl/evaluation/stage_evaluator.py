"""``StageEvaluator``: the evaluation of one stage (``val`` or ``test``) of ``QueryOccModule``.

One per stage, an ``nn.Module`` child of the LightningModule, so that Lightning moves its
torchmetrics to the device and DDP syncs them; their states are not persistent, so checkpoints
hold none of it. It owns:

* the metric collection: :class:`OccupancyIoU` and :class:`RayIoU` at ``occ_threshold``, the
  optional :class:`ThresholdSweep`, :class:`LidarSegMetrics` of the model and of the
  pseudo-labels, :class:`DepthError` (the ground-truth-free depth figures along the input
  frame's sensor rays, every dataset, Occ3D labels or not) and the loss (a ``MeanMetric``);
* this rank's :class:`EvalTally` (evaluated and unreadable samples), summed over ranks at the
  epoch's end;
* the report (:func:`build_metrics_report`): its defined scalars logged as ``{stage}/<key>``
  (undefined ones are not logged, the NaN policy of :mod:`queryocc_pl.metrics.report`), the
  sweep and lidar-segmentation tables printed, and at ``test`` the per-class table printed and
  ``test_metrics.json`` written into the run's folder (:func:`run_report_dir`). The depth
  figures are logged as ``{stage}/depth_abs_rel``, ``{stage}/depth_delta1`` and
  ``{stage}/depth_no_crossing`` and are the report's ``depth`` entry (a test without Occ3D labels
  writes a report of the counts and that entry).

The module decodes; the evaluator scores what it is given. Samples that could not be read
(``on_bad_sample: skip``) reach it only as tokens (never as a substitute): the report gives
``num_samples`` (evaluated, all ranks), ``bad_samples`` and ``bad_tokens``.
"""

from __future__ import annotations

import logging
import math
import warnings
from pathlib import Path
from typing import Any, Literal

from jaxtyping import Bool, Float, UInt8
from lightning.pytorch import LightningModule
from torch import Tensor, nn
from torchmetrics import MeanMetric

from queryocc_pl.classes import SELF_SUPERVISED_EVAL_IDS
from queryocc_pl.data.batch import QueryOccBatch
from queryocc_pl.evaluation.run_dir import run_report_dir
from queryocc_pl.evaluation.tally import EvalTally, gather_tallies
from queryocc_pl.metrics.depth_error import (
    DEPTH_KEYS,
    DEPTH_MAX_M,
    DEPTH_STEP_M,
    DepthError,
    format_depth,
)
from queryocc_pl.metrics.lidarseg import LIDARSEG_KEYS, LidarSegMetrics, format_lidarseg
from queryocc_pl.metrics.occupancy_iou import OccupancyIoU
from queryocc_pl.metrics.rayiou import RayIoU
from queryocc_pl.metrics.report import (
    build_metrics_report,
    format_report,
    loggable_scalars,
    write_metrics_report,
)
from queryocc_pl.metrics.threshold_sweep import (
    SWEEP_CRITERION,
    SWEEP_KEYS,
    ThresholdSweep,
    best_threshold,
    format_sweep,
    occupied_labels,
)
from queryocc_pl.supervision.losses import LossOutput

log = logging.getLogger(__name__)


class StageEvaluator(nn.Module):
    """The metrics, tally and report of one evaluation stage (module docstring).

    Args:
        stage: ``val`` or ``test``: the prefix of the logged names; ``test`` also prints the
            per-class table and writes ``test_metrics.json``.
        protocol: ``self_supervised`` (the paper's 15 classes) or ``occ3d`` (classes 0-16).
        occ_threshold: occupancy probability above which a voxel is occupied.
        thresholds: also score these thresholds in the same pass (``{stage}/threshold_<t>/...``,
            ``{stage}/best_threshold``, the report's ``threshold_sweep``); None = off.
    """

    def __init__(
        self,
        stage: Literal["val", "test"],
        protocol: Literal["self_supervised", "occ3d"],
        occ_threshold: float,
        thresholds: list[float] | None = None,
    ) -> None:
        super().__init__()
        self.stage = stage
        self.protocol = protocol
        self.occ_threshold = occ_threshold
        eval_classes = list(SELF_SUPERVISED_EVAL_IDS) if protocol == "self_supervised" else None
        self.iou = OccupancyIoU(protocol=protocol)
        self.rayiou = RayIoU(eval_classes=eval_classes)
        # lidar segmentation (scored when the batch carries lidarseg_* keys): the model's and the
        # pseudo-labels' ids at the keyframe's lidar points
        self.lidarseg, self.lidarseg_pseudo = LidarSegMetrics(), LidarSegMetrics()
        self.sweep = ThresholdSweep(thresholds, protocol, eval_classes) if thresholds else None
        self.depth = DepthError()
        # ops/DDP: the eval loss is a metric synced in the epoch-end hook every rank runs (a
        # sync_dist log would wait forever for a rank whose share of the set is empty)
        self.loss = MeanMetric()
        self.tally = EvalTally()  # this rank's

    # ------------------------------------------------------------------------------- per batch
    def start_epoch(self) -> None:
        """Forget this rank's counts (an interrupted epoch may have left some)."""
        self.tally = EvalTally()

    def add_bad_tokens(self, tokens: list[str]) -> None:
        """Record samples of a batch that could not be read: counted, never scored."""
        self.tally.bad_tokens.extend(tokens)

    def update_loss(self, result: LossOutput, batch_size: int) -> None:
        """Add a batch's supervision loss, weighted by ``batch_size``, when it is finite."""
        if result.finite:
            self.loss.update(result.total.detach(), batch_size)

    def update_lidarseg(self, predictions: list[Tensor], labels: list[Tensor]) -> None:
        """Score the model and the pseudo-labels at each sample's lidar points.

        Args:
            predictions: per sample the model's ``(p,)`` trained ids (int64) at the points.
            labels: per sample ``(p, 2)`` int64 trained ids, the lidarseg ground truth and the
                pseudo-labels, ``-1`` for none.
        """
        for pred, target in zip(predictions, labels, strict=True):
            self.lidarseg.update(pred, target[:, 0])
            self.lidarseg_pseudo.update(target[:, 1], target[:, 0])
        self.tally.lidarseg_samples += len(predictions)

    def update_depth(
        self,
        pred_depth_m: Float[Tensor, "b drays"],
        crossed: Bool[Tensor, "b drays"],
        rays: Float[Tensor, "b drays 8"],
    ) -> None:
        """Score the predicted depths along a batch's ``depth_rays`` against their measured
        depth (column 7).

        Args:
            pred_depth_m: the first crossing of ``occ_threshold`` along each ray, metres.
            crossed: False where the march crossed nowhere (``pred_depth_m`` is its range).
            rays: the batch's ``depth_rays``.
        """
        self.depth.update(pred_depth_m, rays[..., 7], crossed)

    def update_voxels(
        self,
        occ_prob: Float[Tensor, "b x y z"],
        labels: UInt8[Tensor, "b x y z"],
        batch: QueryOccBatch,
    ) -> None:
        """Score a batch's voxel-centre outputs against its Occ3D ground truth.

        Args:
            occ_prob: occupancy probability at the Occ3D voxel centres (t = 0).
            labels: the semantic argmax as Occ3D ids at the same voxels.
            batch: the batch, with its ``occ3d_semantics``, ``mask_camera`` and ``ray_origins``.
        """
        pred = occupied_labels(occ_prob, labels, self.occ_threshold)
        gt = batch.occ3d_semantics
        self.iou.update(pred, gt, batch.mask_camera)
        self.rayiou.update(pred, gt, batch.ray_origins)
        if self.sweep is not None:
            self.sweep.update(occ_prob, labels, gt, batch.mask_camera, batch.ray_origins)
        self.tally.num_samples += batch.batch_size

    # ------------------------------------------------------------------------------- epoch end
    def end_epoch(self, module: LightningModule) -> dict[str, Any] | None:
        """Compute, log (through ``module.log``), print and reset everything of the epoch; at
        ``test`` also write ``test_metrics.json``. Every rank must call it (collectives).

        Returns:
            The epoch's metrics report, None when no sample was evaluated.
        """
        tally, report, depth = self._end_metrics(module)
        if self.stage == "test" and (report is not None or tally.bad_tokens or depth is not None):
            # ops/DDP: trainer.log_dir broadcasts from rank 0, so every rank must ask for it
            trainer = module.trainer
            log_dir = Path(trainer.log_dir or trainer.default_root_dir)
            if trainer.is_global_zero:
                written = report if report is not None else self._report(tally)  # counts only
                if depth is not None:
                    written["depth"] = depth
                self._write_report(written, run_report_dir(trainer, log_dir))
        return report

    def _end_depth(self, module: LightningModule) -> dict[str, Any] | None:
        """Compute, log (``{stage}/depth_*``) and reset the depth figures; the report entry,
        None when no ray was evaluated. Every rank calls it (``compute`` is collective)."""
        with warnings.catch_warnings():  # a stage without depth rays: compute before update
            warnings.simplefilter("ignore")
            scores = self.depth.compute()
        self.depth.reset()
        if int(scores["num_rays"]) == 0:
            return None
        for key in DEPTH_KEYS:
            module.log(f"{self.stage}/{key}", float(scores[key]))
        entry: dict[str, Any] = {key: float(scores[key]) for key in DEPTH_KEYS}
        entry["num_rays"] = int(scores["num_rays"])
        entry["num_samples"] = int(scores["num_samples"])
        entry["step_m"], entry["max_depth_m"] = DEPTH_STEP_M, DEPTH_MAX_M
        return entry

    def _end_metrics(
        self, module: LightningModule
    ) -> tuple[EvalTally, dict[str, Any] | None, dict[str, Any] | None]:
        """The tally over ranks, the metrics report (None when no sample was evaluated against
        Occ3D labels) and the depth figures' entry (None without an evaluated ray), logged.

        Every rank takes the same branch: the tally is gathered first, and ``compute`` is
        collective. Unreadable samples were left out, not substituted, so each evaluated
        sample counts once.
        """
        tally = gather_tallies(self.tally)
        self.tally = EvalTally()
        trainer = module.trainer
        lidarseg = self._end_lidarseg(module) if tally.lidarseg_samples else None
        with warnings.catch_warnings():  # no finite loss anywhere: nan, not logged
            warnings.simplefilter("ignore")
            loss = float(self.loss.compute())  # collective: every rank is here
        self.loss.reset()
        if math.isfinite(loss):
            module.log(f"{self.stage}/loss", loss)
        depth = self._end_depth(module)
        if tally.bad_tokens and trainer.is_global_zero:
            log.warning(
                "%s: %d unreadable sample(s) left out of the metrics (%d evaluated): %s",
                self.stage,
                len(tally.bad_tokens),
                tally.num_samples,
                tally.bad_tokens,
            )
        if tally.num_samples == 0 and not tally.bad_tokens:
            return tally, None, depth
        # the same value on every rank (gathered above): no sync needed
        module.log(f"{self.stage}/bad_samples", float(len(tally.bad_tokens)))
        if tally.num_samples == 0:
            return tally, None, depth
        report = self._report(tally, with_metrics=True)
        for name, value in loggable_scalars(report).items():
            # undefined scalars (NaN, e.g. mIoU_dynamic without any dynamic object) are absent
            module.log(f"{self.stage}/{name}", value, prog_bar=name in ("mIoU", "RayIoU"))
        if self.sweep is not None:
            report["threshold_sweep"] = self._end_sweep(module, self.sweep)
        if lidarseg is not None:
            report["lidarseg"] = lidarseg
        if depth is not None:
            report["depth"] = depth
        return tally, report, depth

    def _report(self, tally: EvalTally, with_metrics: bool = False) -> dict[str, Any]:
        """The metrics report of the epoch (:func:`build_metrics_report`), the metrics reset;
        without metrics (no sample was scored) the counts only."""
        voxel = ray = None
        if with_metrics:
            voxel = self.iou.compute()  # collective: every rank is here
            ray = self.rayiou.compute()
            self.iou.reset()
            self.rayiou.reset()
        return build_metrics_report(
            voxel,
            ray,
            protocol=self.protocol,
            num_samples=tally.num_samples,
            bad_tokens=tally.bad_tokens,
            source={"command": "test", "occ_threshold": self.occ_threshold},
        )

    def _end_lidarseg(self, module: LightningModule) -> dict[str, Any]:
        """Compute, log (``{stage}/lidarseg/<key>``, ``{stage}/lidarseg_pseudo/<key>``), print
        (rank 0, not in the sanity check) and reset the lidar-segmentation metrics; the report
        entry ``{"model": scores, "pseudo_labels": scores}``."""
        entry = {}
        for source, suffix, metric in (
            ("model", "", self.lidarseg),
            ("pseudo_labels", "_pseudo", self.lidarseg_pseudo),
        ):
            scores = metric.compute()  # collective: every rank is here
            metric.reset()
            for key in LIDARSEG_KEYS:
                if scores[key] is not None:
                    module.log(f"{self.stage}/lidarseg{suffix}/{key}", scores[key])
            entry[source] = scores
        if module.trainer.is_global_zero and not module.trainer.sanity_checking:
            print(f"{self.stage}: lidar segmentation (percent)\n{format_lidarseg(entry)}")
        return entry

    def _end_sweep(self, module: LightningModule, sweep: ThresholdSweep) -> dict[str, Any]:
        """Log and print the sweep (rank 0, not in the sanity check); its report entry."""
        rows = sweep.compute()  # collective: every rank is here
        best = best_threshold(rows)
        for row in rows:
            for key in SWEEP_KEYS:
                if row[key] is not None:
                    module.log(f"{self.stage}/threshold_{row['threshold']:g}/{key}", row[key])
        if best is not None:
            module.log(f"{self.stage}/best_threshold", best)
        if module.trainer.is_global_zero and not module.trainer.sanity_checking:
            print(f"{self.stage}: occupancy threshold sweep (percent)\n{format_sweep(rows)}")
        return {"by": SWEEP_CRITERION, "best_threshold": best, "rows": rows}

    def _write_report(self, report: dict[str, Any], log_dir: Path) -> None:
        """Write ``<log_dir>/test_metrics.json`` (:func:`write_metrics_report`) and print the
        per-class table, the unreadable samples and the file's path."""
        path = write_metrics_report(report, log_dir / "test_metrics.json")
        if "per_class" in report:
            print(format_report(report))
        elif "depth" not in report:
            print("no test sample could be read: no metrics")
        if "depth" in report:
            print(format_depth(report["depth"]))
        if report["bad_tokens"]:
            print(
                f"{report['bad_samples']} unreadable test sample(s) left out: {report['bad_tokens']}"
            )
        print(f"test metrics written to {path}")
