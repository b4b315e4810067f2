"""``QueryOccModule``: the network, its loss, the Occ3D metrics and the optimisation recipe.

Training: one forward of the unified batch, the multi-task loss (terms whose target is absent are
masked by the loss), per-term and per-dataset logging, non-finite steps skipped and counted.
Validation/test: the 640k Occ3D voxel centres are queried at t = 0 in chunks, thresholded
(occupancy) and arg-maxed (semantics) into Occ3D labels, and fed to ``OccupancyIoU`` and
``RayIoU``; ``test`` prints a per-class table and writes ``test_metrics.json`` into the log
directory. ``predict`` writes Occ3D submission files ``<token>.npz`` (key ``pred``) and, with
``predict_pictures``, ``<token>_top.png`` / ``<token>_cam.png`` (:mod:`queryocc_pl.viz`).
Samples that could not be read (``on_bad_sample: skip``) reach evaluation only as tokens in
``batch.bad_tokens`` (never as a substitute): ``test_metrics.json`` and the predict folder's
``predict_report.json`` give ``num_samples`` (evaluated or written, all ranks), ``bad_samples``
and ``bad_tokens``.

Checkpoints hold only tensors, containers and the network-config dataclasses (registered as
safe globals below), so ``fit/test --ckpt_path ... --weights_only true`` loads them.
"""

from __future__ import annotations

import json
import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from lightning.pytorch import LightningModule
from torch import Tensor
from torchmetrics import MeanMetric

from queryocc_pl.atomic_io import atomic_path, atomic_write_text
from queryocc_pl.classes import (
    NUM_OCC3D_CLASSES,
    OCC3D_CLASS_NAMES,
    OCC3D_FREE_ID,
    SELF_SUPERVISED_EVAL_IDS,
    TRAIN_TO_OCC3D,
)
from queryocc_pl.data.batch import QueryOccBatch, SkippedBatch
from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.metrics import OccupancyIoU, RayIoU
from queryocc_pl.metrics.report import format_class_table
from queryocc_pl.model import config as network_config_module
from queryocc_pl.model.config import NetworkConfig
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.supervision import QueryOccLoss
from queryocc_pl.supervision.losses import zero_with_graph

log = logging.getLogger(__name__)

# --- ops: weights_only checkpoint loading -------------------------------------------------------
# The hyper-parameters saved in a checkpoint include the NetworkConfig dataclass tree; allowing
# exactly these classes lets ``torch.load(weights_only=True)`` (Lightning's ``weights_only``) read
# our checkpoints without unpickling arbitrary code.
torch.serialization.add_safe_globals(
    [
        network_config_module.NetworkConfig,
        network_config_module.EncoderConfig,
        network_config_module.LCSConfig,
        network_config_module.BEVConfig,
        network_config_module.DecoderConfig,
    ]
)


class NonFiniteLossError(RuntimeError):
    """Too many consecutive training steps had a non-finite loss."""


@dataclass
class EvalTally:
    """One rank's count of one evaluation stage (``val``, ``test``, ``predict``) in this epoch.

    Attributes:
        num_samples: samples evaluated (fed to the metrics) or, in predict, written.
        bad_tokens: samples left out because their files could not be read
            (``on_bad_sample: skip``; the collate lists them in ``bad_tokens``).
    """

    num_samples: int = 0
    bad_tokens: list[str] = field(default_factory=list)


def gather_tallies(tally: EvalTally) -> EvalTally:
    """``tally`` summed over ranks (tokens sorted); a collective that every rank must call.

    One ``all_gather_object`` when ``torch.distributed`` runs more than one process, so a rank
    whose share was empty or all unreadable still takes part.
    """
    local = (tally.num_samples, list(tally.bad_tokens))
    parts: list[Any] = [local]
    dist = torch.distributed
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        parts = [None] * dist.get_world_size()
        dist.all_gather_object(parts, local)
    return EvalTally(
        num_samples=sum(int(n) for n, _ in parts),
        bad_tokens=sorted(t for _, tokens in parts for t in tokens),
    )


def run_report_dir(trainer: Any, log_dir: Path | None = None) -> Path:
    """The folder ``test_metrics.json`` is written to: the run's own log directory.

    That is ``trainer.log_dir`` (``log_dir`` if already known), except under a ``WandbLogger``,
    whose ``log_dir`` is the ``save_dir`` every run shares: there it is
    ``<save_dir>/<project>/<run id>``, the folder Lightning gives the run's checkpoints, so
    consecutive tests do not overwrite each other's report.
    """
    from lightning.pytorch.loggers import WandbLogger

    base = Path(log_dir or trainer.log_dir or trainer.default_root_dir)
    logger = trainer.logger
    if isinstance(logger, WandbLogger) and logger.save_dir and logger.version:
        return Path(logger.save_dir) / str(logger.name) / str(logger.version)
    return base


class QueryOccModule(LightningModule):
    """QueryOcc in Lightning.

    Args:
        network: the network configuration (``configs/model/*.yaml``).
        lambda_occ, lambda_sem, lambda_vfm, lambda_depth: loss weights (paper: 1, .5, .5, .5).
        class_weights: semantic class weighting table, ``pseudo`` / ``lidar`` / ``none``.
        lr: peak learning rate of everything but the image backbone (paper 1e-4).
        encoder_lr: peak learning rate of the image backbone (paper 1e-6).
        weight_decay: AdamW weight decay (paper 1e-4).
        warmup_steps: linear warm-up steps (paper 6k), then cosine decay to 0 at the last step.
        occ_threshold: occupancy probability above which a voxel is occupied.
        eval_protocol: ``self_supervised`` (the paper's 15 classes) or ``occ3d`` (classes 0-16).
        eval_chunk_size: queries decoded at a time at evaluation (bounded memory).
        max_nonfinite_steps: abort after this many consecutive non-finite losses.
        predict_dir: where ``predict`` writes ``<token>.npz`` (default ``<log dir>/predictions``).
        predict_pictures: also write ``<token>_top.png`` (semantic top view) and
            ``<token>_cam.png`` (occupancy over the first camera) beside the ``.npz`` files.
    """

    def __init__(
        self,
        network: NetworkConfig | None = None,
        lambda_occ: float = 1.0,
        lambda_sem: float = 0.5,
        lambda_vfm: float = 0.5,
        lambda_depth: float = 0.5,
        class_weights: Literal["pseudo", "lidar", "none"] = "pseudo",
        lr: float = 1e-4,
        encoder_lr: float = 1e-6,
        weight_decay: float = 1e-4,
        warmup_steps: int = 6000,
        occ_threshold: float = 0.5,
        eval_protocol: Literal["self_supervised", "occ3d"] = "self_supervised",
        eval_chunk_size: int = 160_000,
        max_nonfinite_steps: int = 50,
        predict_dir: str | None = None,
        predict_pictures: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        self.network_config = network if network is not None else NetworkConfig()
        self.network = QueryOccNetwork(self.network_config)
        self.loss = QueryOccLoss(lambda_occ, lambda_sem, lambda_vfm, lambda_depth, class_weights)
        eval_classes = (
            list(SELF_SUPERVISED_EVAL_IDS) if eval_protocol == "self_supervised" else None
        )
        self.val_iou = OccupancyIoU(protocol=eval_protocol)
        self.val_rayiou = RayIoU(eval_classes=eval_classes)
        self.test_iou = OccupancyIoU(protocol=eval_protocol)
        self.test_rayiou = RayIoU(eval_classes=eval_classes)
        # ops/DDP: the eval loss is a metric synced in the epoch-end hook every rank runs (a
        # sync_dist log would wait forever for a rank whose share of the set is empty)
        self.val_loss = MeanMetric()
        self.test_loss = MeanMetric()
        self.register_buffer("voxel_queries", self._voxel_queries(), persistent=False)
        self.register_buffer(
            "train_to_occ3d", torch.tensor(TRAIN_TO_OCC3D, dtype=torch.uint8), persistent=False
        )
        self._nonfinite_streak = 0
        self._skip_optimizer_step = False  # set by a non-finite training step
        self._eval_tallies: dict[str, EvalTally] = {}  # this rank's, per stage (val/test/predict)
        self._predict_dir: Path | None = None  # set in on_predict_start

    @staticmethod
    def _voxel_queries() -> Tensor:
        """``(640000, 4)`` Occ3D voxel centres at t = 0, in [x, y, z] raster order."""
        centres = OCC3D_GRID.centres().reshape(-1, 3)
        return torch.cat([centres, torch.zeros(centres.shape[0], 1)], dim=1)

    # ------------------------------------------------------------------------------- forward
    def encode(self, batch: QueryOccBatch) -> SceneEncoding:
        return self.network.encode_scene(
            batch.images, batch.camera_mask, batch.intrinsics, batch.ego_SE3_cam, batch.cam_time_s
        )

    def forward(self, batch: QueryOccBatch) -> tuple[SceneEncoding, dict[str, Tensor]]:
        scene = self.encode(batch)
        return scene, self.network.decode(scene, batch.queries)

    @torch.no_grad()
    def predict_voxels(self, scene: SceneEncoding) -> Tensor:
        """``(b, 200, 200, 16)`` uint8 Occ3D labels (17 = free) from the voxel-centre queries."""
        b = scene.bev.shape[0]
        queries = self.voxel_queries.unsqueeze(0).expand(b, -1, -1)
        out = self.network.decode(scene, queries, chunk_size=self.hparams.eval_chunk_size)
        occupied = torch.sigmoid(out["occ_logit"].float()) > self.hparams.occ_threshold
        labels = self.train_to_occ3d[out["sem_logits"].argmax(dim=-1)]
        labels = torch.where(occupied, labels, torch.full_like(labels, OCC3D_FREE_ID))
        return labels.reshape(b, *OCC3D_GRID.shape)

    # ------------------------------------------------------------------------------- training
    def _loss(self, batch: QueryOccBatch, scene: SceneEncoding, outputs: dict[str, Tensor]):
        return self.loss(
            outputs,
            batch.occ,
            batch.sem,
            vfm=batch.vfm,
            vfm_mask=batch.vfm_mask,
            depth_logits=scene.depth_logits,
            depth_target_m=batch.depth,
            depth_bins_m=self.network.depth_bins_m,
            camera_mask=batch.camera_mask,
        )

    def training_step(self, batch: QueryOccBatch, batch_idx: int) -> Tensor:
        scene, outputs = self(batch)
        result = self._loss(batch, scene, outputs)
        b = batch.batch_size
        finite = result.finite
        if self._trainer is not None and self.trainer.world_size > 1:
            # ops/DDP: a rank that skipped its backward would leave the others waiting in the
            # gradient all-reduce forever, so every rank skips when one loss is non-finite
            bad = torch.tensor(0.0 if finite else 1.0, device=self.device)
            finite = float(self.trainer.strategy.reduce(bad, reduce_op="sum")) == 0.0
        if not finite:
            self._nonfinite_streak += 1
            self.log("train/nonfinite_steps", float(self._nonfinite_streak), batch_size=b)
            log.warning(
                "non-finite loss at step %d (this rank's tokens %s, finite here: %s); the step "
                "is skipped on every rank",
                self.global_step,
                batch.token,
                result.finite,
            )
            if self._nonfinite_streak >= self.hparams.max_nonfinite_steps:
                raise NonFiniteLossError(
                    f"{self._nonfinite_streak} consecutive non-finite losses (last tokens {batch.token}); "
                    "aborting. Check the data or lower the learning rate."
                )
            # Lightning refuses a None step under DDP; an exact zero over every head gives
            # every parameter a zero gradient (the all-reduce runs), and
            # on_before_optimizer_step drops the gradients so that the optimiser skips the step
            # (no momentum, no weight decay)
            self._skip_optimizer_step = True
            return zero_with_graph(
                outputs.get("occ_logit"),
                outputs.get("sem_logits"),
                outputs.get("vfm"),
                scene.depth_logits,
            )
        self._nonfinite_streak = 0
        self.log("train/loss", result.total.detach(), prog_bar=True, batch_size=b)
        for name, term in result.terms.items():
            if result.present[name]:
                self.log(f"train/loss_{name}", term.detach(), batch_size=b)
        for dataset in sorted(set(batch.dataset)):
            mask = torch.tensor(
                [d == dataset for d in batch.dataset], device=result.per_sample.device
            )
            self.log(
                f"train/loss_{dataset}", result.per_sample[mask].mean(), batch_size=int(mask.sum())
            )
            self.log(f"train/samples_{dataset}", float(mask.sum()), reduce_fx="sum", batch_size=1)
        return result.total

    # ------------------------------------------------------------------------------- evaluation
    def _tally(self, stage: str) -> EvalTally:
        """This rank's :class:`EvalTally` of ``stage`` (made on first use)."""
        return self._eval_tallies.setdefault(stage, EvalTally())

    def _reset_tally(self, stage: str) -> None:
        self._eval_tallies[stage] = EvalTally()

    def _take_tally(self, stage: str) -> EvalTally:
        """``stage``'s tally summed over ranks (collective), and reset for the next epoch."""
        total = gather_tallies(self._tally(stage))
        self._reset_tally(stage)
        return total

    def _evaluate(
        self, batch: QueryOccBatch | SkippedBatch, iou: OccupancyIoU, rayiou: RayIoU, stage: str
    ) -> None:
        """Update the stage's metrics with one batch; unreadable samples are only recorded.

        The finite losses go into ``{stage}_loss`` (a ``MeanMetric``, weighted by batch size),
        which the epoch end syncs and logs as ``{stage}/loss``.
        """
        tally = self._tally(stage)
        tally.bad_tokens.extend(batch.bad_tokens)
        if isinstance(batch, SkippedBatch):
            return
        scene, outputs = self(batch)
        result = self._loss(batch, scene, outputs)
        if result.finite:
            getattr(self, f"{stage}_loss").update(result.total.detach(), batch.batch_size)
        if not batch.has_eval_targets:
            return
        pred = self.predict_voxels(scene)
        gt = batch.occ3d_semantics
        iou.update(pred, gt, batch.mask_camera)
        rayiou.update(pred, gt, batch.ray_origins)
        tally.num_samples += batch.batch_size

    def on_validation_epoch_start(self) -> None:
        self._reset_tally("val")  # an interrupted epoch may have left counts

    def on_test_epoch_start(self) -> None:
        self._reset_tally("test")

    def validation_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> None:
        self._evaluate(batch, self.val_iou, self.val_rayiou, "val")

    def test_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> None:
        self._evaluate(batch, self.test_iou, self.test_rayiou, "test")

    def _metrics(self, iou: OccupancyIoU, rayiou: RayIoU) -> dict[str, Any]:
        voxel = iou.compute()
        ray = rayiou.compute()
        iou.reset()
        rayiou.reset()
        scalars = {k: float(v) for k, v in {**voxel, **ray}.items() if k != "per_class"}
        return {
            "scalars": scalars,
            "per_class_iou": voxel["per_class"].tolist(),
            "per_class_rayiou": ray["per_class"].tolist(),
        }

    def _log_metrics(self, metrics: dict[str, Any], stage: str) -> None:
        for name, value in metrics["scalars"].items():
            self.log(
                f"{stage}/{name}",
                value if math.isfinite(value) else 0.0,
                prog_bar=name in ("mIoU", "RayIoU"),
            )

    def _end_evaluation(
        self, stage: str, iou: OccupancyIoU, rayiou: RayIoU
    ) -> tuple[EvalTally, dict[str, Any] | None]:
        """The stage's tally over ranks and its metrics (None when no sample was evaluated).

        Every rank takes the same branch: the tally is gathered first, and ``compute`` is
        collective. Unreadable samples were left out, not substituted, so each evaluated
        sample counts once.
        """
        tally = self._take_tally(stage)
        loss_metric = getattr(self, f"{stage}_loss")
        with warnings.catch_warnings():  # no finite loss anywhere: nan, not logged
            warnings.simplefilter("ignore")
            loss = float(loss_metric.compute())  # collective: every rank is here
        loss_metric.reset()
        if math.isfinite(loss):
            self.log(f"{stage}/loss", loss)
        if tally.bad_tokens and self.trainer.is_global_zero:
            log.warning(
                "%s: %d unreadable sample(s) left out of the metrics (%d evaluated): %s",
                stage,
                len(tally.bad_tokens),
                tally.num_samples,
                tally.bad_tokens,
            )
        if tally.num_samples == 0 and not tally.bad_tokens:
            return tally, None
        # the same value on every rank (gathered above): no sync needed
        self.log(f"{stage}/bad_samples", float(len(tally.bad_tokens)))
        if tally.num_samples == 0:
            return tally, None
        metrics = self._metrics(iou, rayiou)
        self._log_metrics(metrics, stage)
        return tally, metrics

    def on_validation_epoch_end(self) -> None:
        self._end_evaluation("val", self.val_iou, self.val_rayiou)

    def on_test_epoch_end(self) -> None:
        tally, metrics = self._end_evaluation("test", self.test_iou, self.test_rayiou)
        if metrics is None and not tally.bad_tokens:
            return
        # ops/DDP: trainer.log_dir broadcasts from rank 0, so every rank must ask for it
        log_dir = Path(self.trainer.log_dir or self.trainer.default_root_dir)
        if self.trainer.is_global_zero:
            self._write_test_report(metrics, run_report_dir(self.trainer, log_dir), tally)

    def _write_test_report(
        self, metrics: dict[str, Any] | None, log_dir: Path, tally: EvalTally
    ) -> None:
        """``test_metrics.json``: the scalars, ``num_samples`` (evaluated, all ranks),
        ``bad_samples`` / ``bad_tokens`` (left out as unreadable) and the per-class table;
        without ``metrics`` (every sample unreadable) only the counts."""
        log_dir.mkdir(parents=True, exist_ok=True)
        report: dict[str, Any] = {
            **(metrics["scalars"] if metrics is not None else {}),
            "protocol": self.hparams.eval_protocol,
            "occ_threshold": self.hparams.occ_threshold,
            "num_samples": tally.num_samples,
            "bad_samples": len(tally.bad_tokens),
            "bad_tokens": tally.bad_tokens,
        }
        if metrics is not None:
            report["per_class"] = {
                name: {
                    "IoU": metrics["per_class_iou"][c],
                    "RayIoU": [row[c] for row in metrics["per_class_rayiou"]] if c < 17 else None,
                }
                for c, name in enumerate(OCC3D_CLASS_NAMES)
            }
        path = log_dir / "test_metrics.json"
        atomic_write_text(path, json.dumps(_nan_to_none(report), indent=2))
        if metrics is not None:
            print(format_metric_table(metrics))
        else:
            print("no test sample could be read: no metrics")
        if tally.bad_tokens:
            print(f"{len(tally.bad_tokens)} unreadable test sample(s) left out: {tally.bad_tokens}")
        print(f"test metrics written to {path}")

    # ------------------------------------------------------------------------------- predict
    def on_predict_start(self) -> None:
        # ops/DDP: trainer.log_dir is a broadcast from rank 0, so it is asked once here, where
        # every rank runs, and not per step: with uneven shards ranks run different step counts
        self._predict_dir = Path(
            self.hparams.predict_dir or Path(self.trainer.log_dir or ".") / "predictions"
        )
        self._reset_tally("predict")

    def predict_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> list[str]:
        """Write ``<token>.npz`` per sample; returns the paths written. Unreadable samples
        (``batch.bad_tokens``) are recorded for ``predict_report.json``."""
        tally = self._tally("predict")
        tally.bad_tokens.extend(batch.bad_tokens)
        if isinstance(batch, SkippedBatch):
            return []
        out_dir = self._predict_output_dir()
        scene = self.encode(batch)
        pred = self.predict_voxels(scene).cpu().numpy()
        out_dir.mkdir(parents=True, exist_ok=True)
        written = []
        for token, labels in zip(batch.token, pred, strict=True):
            path = out_dir / f"{token}.npz"
            with atomic_path(path, suffix=".tmp.npz") as tmp:  # savez appends .npz otherwise
                np.savez_compressed(tmp, pred=labels.astype(np.uint8))
            written.append(str(path))
        tally.num_samples += batch.batch_size
        if self.hparams.get("predict_pictures", False):
            written += self._write_predict_pictures(batch, pred, out_dir)
        return written

    def _predict_output_dir(self) -> Path:
        """The folder of :meth:`on_predict_start`; outside ``trainer.predict`` (a direct call),
        ``predict_dir`` or ``./predictions``."""
        if self._predict_dir is not None:
            return self._predict_dir
        return Path(self.hparams.predict_dir or "predictions")

    def on_predict_end(self) -> None:
        """Write ``<predict dir>/predict_report.json`` (rank 0): ``num_samples`` written,
        ``bad_samples`` and ``bad_tokens`` (unreadable, no ``.npz``), summed over ranks; warn
        when some could not be written."""
        tally = self._take_tally("predict")
        out_dir = self._predict_output_dir()
        if self.trainer.is_global_zero:
            if tally.bad_tokens:
                log.warning(
                    "predict: %d unreadable sample(s) have no prediction (listed in %s): %s",
                    len(tally.bad_tokens),
                    out_dir / "predict_report.json",
                    tally.bad_tokens,
                )
            report = {
                "num_samples": tally.num_samples,
                "bad_samples": len(tally.bad_tokens),
                "bad_tokens": tally.bad_tokens,
            }
            atomic_write_text(out_dir / "predict_report.json", json.dumps(report, indent=2))

    def _write_predict_pictures(
        self, batch: QueryOccBatch, pred: np.ndarray, out_dir: Path
    ) -> list[str]:
        """``<token>_top.png`` and ``<token>_cam.png`` per sample (ops: predict pictures)."""
        from queryocc_pl.viz import camera_overlay, denormalise_image, semantic_top_view, write_png

        written = []
        for i, token in enumerate(batch.token):
            top = out_dir / f"{token}_top.png"
            write_png(top, semantic_top_view(pred[i]))
            cam = out_dir / f"{token}_cam.png"
            overlay = camera_overlay(
                denormalise_image(batch.images[i, 0]),
                pred[i],
                batch.intrinsics[i, 0].cpu().numpy(),
                batch.ego_SE3_cam[i, 0].cpu().numpy(),
            )
            write_png(cam, overlay)
            written += [str(top), str(cam)]
        return written

    # ------------------------------------------------------------------------------- checkpoints
    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        """A skipped (non-finite) step: no gradient at all, so the optimiser leaves every
        parameter and its state untouched."""
        if self._skip_optimizer_step:
            optimizer.zero_grad(set_to_none=True)
            self._skip_optimizer_step = False

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # ops: exact resume also continues the non-finite streak towards max_nonfinite_steps
        checkpoint["nonfinite_streak"] = int(self._nonfinite_streak)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self._nonfinite_streak = int(checkpoint.get("nonfinite_streak", 0))

    # ------------------------------------------------------------------------------- optimiser
    def configure_optimizers(self) -> dict[str, Any]:
        backbone = [p for p in self.network.encoder.backbone.parameters() if p.requires_grad]
        backbone_ids = {id(p) for p in backbone}
        rest = [p for p in self.parameters() if p.requires_grad and id(p) not in backbone_ids]
        optimizer = torch.optim.AdamW(
            [
                {"params": backbone, "lr": self.hparams.encoder_lr, "name": "encoder"},
                {"params": rest, "lr": self.hparams.lr, "name": "rest"},
            ],
            weight_decay=self.hparams.weight_decay,
        )
        total = max(int(self.trainer.estimated_stepping_batches), 1)
        warmup = min(self.hparams.warmup_steps, max(total - 1, 0))

        def schedule(step: int) -> float:
            if step < warmup:
                return (step + 1) / (warmup + 1)
            progress = (step - warmup) / max(total - warmup, 1)
            return 0.5 * (1.0 + math.cos(math.pi * min(progress, 1.0)))

        scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, schedule)
        return {
            "optimizer": optimizer,
            "lr_scheduler": {"scheduler": scheduler, "interval": "step"},
        }


def _nan_to_none(value: Any) -> Any:
    """Strict JSON: NaN (a class that never occurs) becomes null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_nan_to_none(v) for v in value]
    return value


def format_metric_table(metrics: dict[str, Any]) -> str:
    """Per-class IoU / RayIoU table (percent) followed by the summary scalars."""
    rays = metrics["per_class_rayiou"]
    columns = {
        "IoU": metrics["per_class_iou"][: NUM_OCC3D_CLASSES - 1],
        "RayIoU@1": rays[0],
        "RayIoU@2": rays[1],
        "RayIoU@4": rays[2],
    }
    table = format_class_table(columns)
    summary = "\n".join(
        f"{name:<16}{100.0 * value:8.2f}" for name, value in metrics["scalars"].items()
    )
    return f"{table}\n\n{summary}"
