"""``QueryOccModule``: the network, its loss, the Occ3D metrics and the optimisation recipe.

Training: one forward of the unified batch, the multi-task loss (terms whose target is absent are
masked by the loss), per-term and per-dataset logging, non-finite steps skipped and counted.
Validation/test: the 640k Occ3D voxel centres are queried at t = 0 in chunks, thresholded
(occupancy) and arg-maxed (semantics) into Occ3D labels, and fed to ``OccupancyIoU`` and
``RayIoU``; their defined scalars are logged (``val/mIoU``, ...; undefined ones are not logged,
see the NaN policy of :mod:`queryocc_pl.metrics.report`), and ``test`` prints the per-class table
and writes the metrics report ``test_metrics.json`` into the run's log directory
(:func:`run_report_dir`). ``predict_step`` returns an :class:`OccupancyPrediction` (Occ3D labels
per token) and writes nothing: :class:`queryocc_pl.callbacks.OccupancyPredictionWriter` writes the
submission files. Samples that could not be read (``on_bad_sample: skip``) reach evaluation only
as tokens in ``batch.bad_tokens`` (never as a substitute): ``test_metrics.json`` gives
``num_samples`` (evaluated, all ranks), ``bad_samples`` and ``bad_tokens``; predict passes them on
in ``OccupancyPrediction.bad_tokens``.

Checkpoints hold only tensors, containers and the network-config dataclasses (registered as
safe globals below), so ``fit/test --ckpt_path ... --weights_only true`` loads them.
"""

from __future__ import annotations

import logging
import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import torch
from jaxtyping import UInt8
from lightning.pytorch import LightningModule
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor
from torchmetrics import MeanMetric

from queryocc_pl.classes import (
    SELF_SUPERVISED_EVAL_IDS,
    TRAIN_TO_OCC3D,
)
from queryocc_pl.data.batch import QueryOccBatch, SkippedBatch
from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.metrics.lidarseg import (
    LIDARSEG_KEYS,
    LidarSegMetrics,
    format_lidarseg,
    ids_to_uint8,
)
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
from queryocc_pl.model import config as network_config_module
from queryocc_pl.model.config import NetworkConfig
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.model.rendering import RayRenderer, RenderingConfig
from queryocc_pl.supervision import QueryOccLoss
from queryocc_pl.supervision.losses import LossOutput, combine_losses, zero_with_graph
from queryocc_pl.supervision.rendering_loss import RenderingLoss

log = logging.getLogger(__name__)

#: ``QueryOccModule(supervision_mode=...)``: the losses a training step takes.
SUPERVISION_MODES: Final[tuple[str, ...]] = ("query", "rendering", "query+rendering")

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
class OccupancyPrediction:
    """What :meth:`QueryOccModule.predict_step` returns for one batch (it writes nothing).

    Attributes:
        tokens: the sample tokens of the readable samples, in batch order.
        labels: ``(b, 200, 200, 16)`` uint8 Occ3D labels (17 = free) of those samples, on the
            CPU, indexed ``[x, y, z]`` (:data:`queryocc_pl.geometry.OCC3D_GRID`).
        bad_tokens: samples of the batch that could not be read (no labels).
        lidarseg, lidarseg_pseudo: with the lidar-segmentation keys in the batch, per sample the
            ``(lp,)`` uint8 trained ids of the model and of the pseudo-labels at the keyframe
            sweep's points, in file order (255 = none); else None.
    """

    tokens: list[str]
    labels: UInt8[Tensor, "b x y z"]
    bad_tokens: list[str] = field(default_factory=list)
    lidarseg: list[Tensor] | None = None
    lidarseg_pseudo: list[Tensor] | None = None


@dataclass
class EvalTally:
    """One rank's count of one evaluation stage (``val``, ``test``, ``predict``) in this epoch.

    Attributes:
        num_samples: samples evaluated (fed to the metrics) or, in predict, written.
        bad_tokens: samples left out because their files could not be read
            (``on_bad_sample: skip``; the collate lists them in ``bad_tokens``).
        lidarseg_samples: samples scored by the lidar-segmentation metrics.
        tokens: in predict, the samples a file was written for (``predict_report.json``'s
            ``tokens``); unused in val/test.
    """

    num_samples: int = 0
    bad_tokens: list[str] = field(default_factory=list)
    lidarseg_samples: int = 0
    tokens: list[str] = field(default_factory=list)


def gather_tallies(tally: EvalTally) -> EvalTally:
    """``tally`` summed over ranks (token lists concatenated and sorted); a collective that
    every rank must call.

    One ``all_gather_object`` when ``torch.distributed`` runs more than one process, so a rank
    whose share was empty or all unreadable still takes part.
    """
    local = (tally.num_samples, list(tally.bad_tokens), tally.lidarseg_samples, list(tally.tokens))
    parts: list[Any] = [local]
    dist = torch.distributed
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        parts = [None] * dist.get_world_size()
        dist.all_gather_object(parts, local)
    return EvalTally(
        num_samples=sum(int(n) for n, _, _, _ in parts),
        bad_tokens=sorted(t for _, bad, _, _ in parts for t in bad),
        lidarseg_samples=sum(int(n) for _, _, n, _ in parts),
        tokens=sorted(t for _, _, _, written in parts for t in written),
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
        supervision_mode: ``query`` (the paper's 4D query losses), ``rendering`` (the
            supplement's image-space baseline: the decoder alpha-composited along the batch's
            ``render_rays``, :mod:`queryocc_pl.model.rendering`, losses
            :mod:`queryocc_pl.supervision.rendering_loss`) or ``query+rendering`` (both summed).
            The depth-bin loss of the lift stays on in every mode. Rendering needs
            ``data.init_args.supervision.render_rays > 0``.
        rendering: ray sampling and the semantic MLP of the rendering modes (default
            :class:`~queryocc_pl.model.rendering.RenderingConfig`).
        threshold_sweep: also score these thresholds at validation and test, in the same pass
            (``metrics.threshold_sweep``): logged as ``{stage}/threshold_<t>/<metric>`` and
            ``{stage}/best_threshold`` (highest RayIoU), printed as a table, and written into
            ``test_metrics.json`` (``threshold_sweep``); the main metrics stay at
            ``occ_threshold``. None = off.
        eval_protocol: ``self_supervised`` (the paper's 15 classes) or ``occ3d`` (classes 0-16).
        eval_chunk_size: queries decoded at a time at evaluation (bounded memory).
        max_nonfinite_steps: abort after this many consecutive non-finite losses.
        predict_dir: deprecated and ignored (a warning when set): the prediction folder is
            ``OccupancyPredictionWriter(output_dir=...)``'s. Accepted so that checkpoints whose
            hyper-parameters include it still load; not saved in new ones.
        predict_pictures: deprecated and ignored (a warning when true), as ``predict_dir``:
            now ``OccupancyPredictionWriter(pictures=...)``.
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
        supervision_mode: Literal["query", "rendering", "query+rendering"] = "query",
        rendering: RenderingConfig | None = None,
        threshold_sweep: list[float] | None = None,
        eval_protocol: Literal["self_supervised", "occ3d"] = "self_supervised",
        eval_chunk_size: int = 160_000,
        max_nonfinite_steps: int = 50,
        predict_dir: str | None = None,
        predict_pictures: bool = False,
    ) -> None:
        super().__init__()
        self.save_hyperparameters(ignore=list(_MOVED_TO_PREDICTION_WRITER))
        _warn_moved_arguments(predict_dir=predict_dir, predict_pictures=predict_pictures)
        self.network_config = network if network is not None else NetworkConfig()
        self.network = QueryOccNetwork(self.network_config)
        self.loss = QueryOccLoss(lambda_occ, lambda_sem, lambda_vfm, lambda_depth, class_weights)
        if supervision_mode not in SUPERVISION_MODES:
            raise ValueError(
                f"supervision_mode: expected one of {SUPERVISION_MODES}, got {supervision_mode!r}"
            )
        self.renderer = self.render_loss = None
        if supervision_mode != "query":
            render_config = rendering if rendering is not None else RenderingConfig()
            self.renderer = RayRenderer(render_config, self.network_config.hidden_dim)
            self.render_loss = RenderingLoss(
                lambda_occ, lambda_sem, lambda_vfm, class_weights, render_config.far_m
            )
        eval_classes = (
            list(SELF_SUPERVISED_EVAL_IDS) if eval_protocol == "self_supervised" else None
        )
        self.val_iou = OccupancyIoU(protocol=eval_protocol)
        self.val_rayiou = RayIoU(eval_classes=eval_classes)
        self.test_iou = OccupancyIoU(protocol=eval_protocol)
        self.test_rayiou = RayIoU(eval_classes=eval_classes)
        self.val_sweep = self.test_sweep = None
        # lidar segmentation (scored when the batch carries lidarseg_* keys): the model's and the
        # pseudo-labels' ids at the keyframe's lidar points
        self.val_lidarseg, self.val_lidarseg_pseudo = LidarSegMetrics(), LidarSegMetrics()
        self.test_lidarseg, self.test_lidarseg_pseudo = LidarSegMetrics(), LidarSegMetrics()
        if threshold_sweep:
            self.val_sweep = ThresholdSweep(threshold_sweep, eval_protocol, eval_classes)
            self.test_sweep = ThresholdSweep(threshold_sweep, eval_protocol, eval_classes)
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
        self._eval_tallies: dict[str, EvalTally] = {}  # this rank's, per stage (val/test)

    @staticmethod
    def _voxel_queries() -> Tensor:
        """``(640000, 4)`` Occ3D voxel centres at t = 0, in [x, y, z] raster order."""
        centres = OCC3D_GRID.centres().reshape(-1, 3)
        return torch.cat([centres, torch.zeros(centres.shape[0], 1)], dim=1)

    # ------------------------------------------------------------------------------- forward
    def encode(self, batch: QueryOccBatch) -> SceneEncoding:
        return self.network.encode_scene(batch.cameras)

    def forward(self, batch: QueryOccBatch) -> tuple[SceneEncoding, dict[str, Tensor]]:
        scene = self.encode(batch)
        return scene, self.network.decode(scene, batch.queries)

    @torch.no_grad()
    def field_outputs(self, scene: SceneEncoding, queries: Tensor) -> tuple[Tensor, Tensor]:
        """Occupancy probability (float32) and semantic argmax (trained ids, int64) at
        ``(b, q, 4)`` queries, ``(b, q)`` each, decoded ``eval_chunk_size`` at a time.

        Semantics come from the decoder's head, or in ``supervision_mode: rendering`` (which
        trains no semantic head) from the rendering's semantic MLP applied to the decoder's
        feature at each point, the same map it learns on rendered features."""
        if self.hparams.supervision_mode != "rendering" or self.renderer is None:
            out = self.network.decode(scene, queries, chunk_size=self.hparams.eval_chunk_size)
            return torch.sigmoid(out["occ_logit"].float()), out["sem_logits"].argmax(dim=-1)
        probs, ids = [], []
        for chunk in queries.split(self.hparams.eval_chunk_size, dim=1):
            out = self.network.decode(scene, chunk, with_features=True)
            probs.append(torch.sigmoid(out["occ_logit"].float()))
            ids.append(self.renderer.sem_mlp(out["features"]).argmax(dim=-1))
        return torch.cat(probs, dim=1), torch.cat(ids, dim=1)

    @torch.no_grad()
    def voxel_outputs(self, scene: SceneEncoding) -> tuple[Tensor, Tensor]:
        """Occupancy probability (float32) and the semantic argmax as Occ3D ids (uint8) at the
        voxel centres, both ``(b, 200, 200, 16)``."""
        b = scene.bev.shape[0]
        queries = self.voxel_queries.unsqueeze(0).expand(b, -1, -1)
        prob, ids = self.field_outputs(scene, queries)
        labels = self.train_to_occ3d[ids]
        return prob.reshape(b, *OCC3D_GRID.shape), labels.reshape(b, *OCC3D_GRID.shape)

    @torch.no_grad()
    def predict_voxels(self, scene: SceneEncoding) -> Tensor:
        """``(b, 200, 200, 16)`` uint8 Occ3D labels (17 = free) from the voxel-centre queries."""
        return occupied_labels(*self.voxel_outputs(scene), self.hparams.occ_threshold)

    @torch.no_grad()
    def point_semantics(self, scene: SceneEncoding, points: list[Tensor]) -> list[Tensor]:
        """The semantic argmax (trained ids, int64) of the decoder at each sample's ``(p_i, 3)``
        points in ego t0, at t = 0 (occupancy is not asked: lidar points are surfaces)."""
        p_max = max(p.shape[0] for p in points)
        queries = torch.zeros(len(points), p_max, 4, device=scene.bev.device)
        for i, p in enumerate(points):
            queries[i, : p.shape[0], :3] = p.to(queries)
        ids = self.field_outputs(scene, queries)[1]
        return [ids[i, : p.shape[0]] for i, p in enumerate(points)]

    # ------------------------------------------------------------------------------- training
    def _loss(self, batch: QueryOccBatch, scene: SceneEncoding) -> LossOutput:
        """The supervision loss of ``supervision_mode``: the query losses on the batch's queries
        (none in ``rendering``: an empty query set keeps every head on the graph) with the
        depth-bin loss, plus the rendering losses of its rays."""
        with_queries = self.hparams.supervision_mode != "rendering"
        q = batch.queries.shape[1] if with_queries else 0
        outputs = self.network.decode(scene, batch.queries[:, :q])
        result = self.loss(
            outputs,
            batch.occ[:, :q],
            batch.sem[:, :q],
            vfm=None if batch.vfm is None else batch.vfm[:, :q],
            vfm_mask=None if batch.vfm_mask is None else batch.vfm_mask[:, :q],
            depth_logits=scene.depth_logits,
            depth_target_m=batch.depth,
            depth_bins_m=self.network.depth_bins_m,
            camera_mask=batch.camera_mask,
        )
        if self.renderer is None or self.render_loss is None:
            return result
        if batch.render_rays is None:
            raise ValueError(
                f"supervision_mode={self.hparams.supervision_mode!r} renders the batch's rays, but "
                "it has none: set data.init_args.supervision.render_rays to a positive count"
            )
        rendered = self.renderer(
            lambda queries: self.network.decode(scene, queries, with_features=True),
            batch.render_rays,
        )
        rendering = self.render_loss(
            rendered,
            batch.render_rays[..., 7],
            batch.render_sem,
            vfm=batch.render_vfm,
            vfm_mask=batch.render_vfm_mask,
        )
        return combine_losses(result, rendering)

    def training_step(self, batch: QueryOccBatch, batch_idx: int) -> Tensor:
        scene = self.encode(batch)
        result = self._loss(batch, scene)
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
            # an exact zero on every trainable parameter, whatever the mode's heads are
            return zero_with_graph(*(p for p in self.parameters() if p.requires_grad))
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
        scene = self.encode(batch)
        result = self._loss(batch, scene)
        if result.finite:
            getattr(self, f"{stage}_loss").update(result.total.detach(), batch.batch_size)
        if batch.lidarseg_points is not None:
            self._evaluate_lidarseg(batch, scene, stage)
        if not batch.has_eval_targets:
            return
        prob, labels = self.voxel_outputs(scene)
        pred = occupied_labels(prob, labels, self.hparams.occ_threshold)
        gt = batch.occ3d_semantics
        iou.update(pred, gt, batch.mask_camera)
        rayiou.update(pred, gt, batch.ray_origins)
        sweep = getattr(self, f"{stage}_sweep")
        if sweep is not None:
            sweep.update(prob, labels, gt, batch.mask_camera, batch.ray_origins)
        tally.num_samples += batch.batch_size

    def _evaluate_lidarseg(self, batch: QueryOccBatch, scene: SceneEncoding, stage: str) -> None:
        """Score the model and the pseudo-labels at the batch's lidar points."""
        model_metric = getattr(self, f"{stage}_lidarseg")
        pseudo_metric = getattr(self, f"{stage}_lidarseg_pseudo")
        predictions = self.point_semantics(scene, batch.lidarseg_points)
        for pred, labels in zip(predictions, batch.lidarseg_labels, strict=True):
            model_metric.update(pred, labels[:, 0])
            pseudo_metric.update(labels[:, 1], labels[:, 0])
        self._tally(stage).lidarseg_samples += batch.batch_size

    def _end_lidarseg(self, stage: str) -> dict[str, Any]:
        """Compute, log (``{stage}/lidarseg/<key>``, ``{stage}/lidarseg_pseudo/<key>``), print
        (rank 0, not in the sanity check) and reset the lidar-segmentation metrics; the report
        entry ``{"model": scores, "pseudo_labels": scores}``."""
        entry = {}
        for source, suffix in (("model", ""), ("pseudo_labels", "_pseudo")):
            metric = getattr(self, f"{stage}_lidarseg{suffix}")
            scores = metric.compute()  # collective: every rank is here
            metric.reset()
            for key in LIDARSEG_KEYS:
                if scores[key] is not None:
                    self.log(f"{stage}/lidarseg{suffix}/{key}", scores[key])
            entry[source] = scores
        if self.trainer.is_global_zero and not self.trainer.sanity_checking:
            print(f"{stage}: lidar segmentation (percent)\n{format_lidarseg(entry)}")
        return entry

    def on_validation_epoch_start(self) -> None:
        self._reset_tally("val")  # an interrupted epoch may have left counts

    def on_test_epoch_start(self) -> None:
        self._reset_tally("test")

    def validation_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> None:
        self._evaluate(batch, self.val_iou, self.val_rayiou, "val")

    def test_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> None:
        self._evaluate(batch, self.test_iou, self.test_rayiou, "test")

    def _report(
        self, tally: EvalTally, iou: OccupancyIoU | None = None, rayiou: RayIoU | None = None
    ) -> dict[str, Any]:
        """The metrics report of the epoch (:func:`build_metrics_report`), the metrics reset;
        without metrics (no sample was scored) the counts only."""
        voxel = ray = None
        if iou is not None and rayiou is not None:
            voxel = iou.compute()  # collective: every rank is here
            ray = rayiou.compute()
            iou.reset()
            rayiou.reset()
        return build_metrics_report(
            voxel,
            ray,
            protocol=self.hparams.eval_protocol,
            num_samples=tally.num_samples,
            bad_tokens=tally.bad_tokens,
            source={"command": "test", "occ_threshold": self.hparams.occ_threshold},
        )

    def _log_metrics(self, report: dict[str, Any], stage: str) -> None:
        """Log the report's defined scalars as ``{stage}/<key>``; undefined ones (NaN, e.g.
        ``mIoU_dynamic`` without any dynamic object) are not logged (the NaN policy)."""
        for name, value in loggable_scalars(report).items():
            self.log(f"{stage}/{name}", value, prog_bar=name in ("mIoU", "RayIoU"))

    def _end_evaluation(
        self, stage: str, iou: OccupancyIoU, rayiou: RayIoU
    ) -> tuple[EvalTally, dict[str, Any] | None]:
        """The stage's tally over ranks and its metrics report (None when no sample was
        evaluated).

        Every rank takes the same branch: the tally is gathered first, and ``compute`` is
        collective. Unreadable samples were left out, not substituted, so each evaluated
        sample counts once.
        """
        tally = self._take_tally(stage)
        lidarseg = self._end_lidarseg(stage) if tally.lidarseg_samples else None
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
        report = self._report(tally, iou, rayiou)
        self._log_metrics(report, stage)
        sweep = getattr(self, f"{stage}_sweep")
        if sweep is not None:
            report["threshold_sweep"] = self._end_sweep(sweep, stage)
        if lidarseg is not None:
            report["lidarseg"] = lidarseg
        return tally, report

    def _end_sweep(self, sweep: ThresholdSweep, stage: str) -> dict[str, Any]:
        """Log and print the sweep (rank 0, not in the sanity check); its report entry."""
        rows = sweep.compute()  # collective: every rank is here
        best = best_threshold(rows)
        for row in rows:
            for key in SWEEP_KEYS:
                if row[key] is not None:
                    self.log(f"{stage}/threshold_{row['threshold']:g}/{key}", row[key])
        if best is not None:
            self.log(f"{stage}/best_threshold", best)
        if self.trainer.is_global_zero and not self.trainer.sanity_checking:
            print(f"{stage}: occupancy threshold sweep (percent)\n{format_sweep(rows)}")
        return {"by": SWEEP_CRITERION, "best_threshold": best, "rows": rows}

    def on_validation_epoch_end(self) -> None:
        self._end_evaluation("val", self.val_iou, self.val_rayiou)

    def on_test_epoch_end(self) -> None:
        tally, report = self._end_evaluation("test", self.test_iou, self.test_rayiou)
        if report is None and not tally.bad_tokens:
            return
        # ops/DDP: trainer.log_dir broadcasts from rank 0, so every rank must ask for it
        log_dir = Path(self.trainer.log_dir or self.trainer.default_root_dir)
        if self.trainer.is_global_zero:
            if report is None:  # every sample unreadable: the counts only
                report = self._report(tally)
            self._write_test_report(report, run_report_dir(self.trainer, log_dir))

    def _write_test_report(self, report: dict[str, Any], log_dir: Path) -> None:
        """Write ``<log_dir>/test_metrics.json`` (:func:`write_metrics_report`) and print the
        per-class table, the unreadable samples and the file's path."""
        path = write_metrics_report(report, log_dir / "test_metrics.json")
        if "per_class" in report:
            print(format_report(report))
        else:
            print("no test sample could be read: no metrics")
        if report["bad_tokens"]:
            print(
                f"{report['bad_samples']} unreadable test sample(s) left out: {report['bad_tokens']}"
            )
        print(f"test metrics written to {path}")

    # ------------------------------------------------------------------------------- predict
    def on_predict_start(self) -> None:
        if not any(isinstance(c, BasePredictionWriter) for c in self.trainer.callbacks):
            rank_zero_warn(
                "predict without a prediction writer: no file is written. Add "
                "queryocc_pl.callbacks.OccupancyPredictionWriter to trainer.callbacks "
                "(the shipped configs have it)."
            )

    def predict_step(
        self, batch: QueryOccBatch | SkippedBatch, batch_idx: int
    ) -> OccupancyPrediction:
        """The Occ3D labels of the batch's readable samples, on the CPU; writes nothing (see
        :class:`queryocc_pl.callbacks.OccupancyPredictionWriter`). Unreadable samples
        (``batch.bad_tokens``) are passed on in ``bad_tokens``."""
        bad_tokens = list(batch.bad_tokens)
        if isinstance(batch, SkippedBatch):
            empty = torch.zeros(0, *OCC3D_GRID.shape, dtype=torch.uint8)
            return OccupancyPrediction(tokens=[], labels=empty, bad_tokens=bad_tokens)
        scene = self.encode(batch)
        labels = self.predict_voxels(scene).cpu()
        lidarseg = lidarseg_pseudo = None
        if batch.lidarseg_points is not None and batch.lidarseg_labels is not None:
            lidarseg = [ids_to_uint8(p) for p in self.point_semantics(scene, batch.lidarseg_points)]
            lidarseg_pseudo = [ids_to_uint8(labels[:, 1]) for labels in batch.lidarseg_labels]
        return OccupancyPrediction(
            tokens=list(batch.token),
            labels=labels,
            bad_tokens=bad_tokens,
            lidarseg=lidarseg,
            lidarseg_pseudo=lidarseg_pseudo,
        )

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


#: Init arguments that moved to :class:`queryocc_pl.callbacks.OccupancyPredictionWriter`, with
#: their old defaults: still accepted (checkpoints saved before the move list them), ignored.
_MOVED_TO_PREDICTION_WRITER: Final[dict[str, tuple[Any, str]]] = {
    "predict_dir": (None, "output_dir"),
    "predict_pictures": (False, "pictures"),
}


def _warn_moved_arguments(**given: Any) -> None:
    """Warn about each moved init argument set to something else than its old default."""
    for name, value in given.items():
        default, new_name = _MOVED_TO_PREDICTION_WRITER[name]
        if value != default:
            warnings.warn(
                f"QueryOccModule({name}={value!r}) is ignored: predictions are written by "
                f"queryocc_pl.callbacks.OccupancyPredictionWriter; set its {new_name} instead "
                f"(e.g. --trainer.callbacks.{new_name}=... with the shipped configs, whose "
                "last callback it is)",
                UserWarning,
                stacklevel=3,
            )
