"""``QueryOccModule``: the network in Lightning: forward, loss, training step, optimiser, predict.

Training: one forward of the unified batch, the multi-task loss (terms whose target is absent are
masked), per-term and per-dataset logging, non-finite steps skipped (:mod:`.nonfinite`).
Validation/test query the 640k Occ3D voxel centres at t = 0 (:mod:`.field_queries`) and march
the input frame's sensor rays (``depth_rays``, :mod:`.depth_march`) and hand the outputs to the
stage's :class:`~queryocc_pl.evaluation.stage_evaluator.StageEvaluator`,
which owns the metrics, the tally of unreadable samples and the report. ``predict_step``
returns an :class:`~queryocc_pl.evaluation.prediction.OccupancyPrediction` and writes nothing
(:class:`queryocc_pl.callbacks.OccupancyPredictionWriter` does). Checkpoints hold the network's
tensors and config dataclasses only (safe globals below): ``--weights_only true`` loads them.
"""

from __future__ import annotations

from typing import Any, Final, Literal

import torch
from lightning.pytorch import LightningModule
from lightning.pytorch.callbacks import BasePredictionWriter
from lightning.pytorch.utilities import rank_zero_warn
from torch import Tensor

from queryocc_pl.classes import TRAIN_TO_OCC3D
from queryocc_pl.data.batch import QueryOccBatch, SkippedBatch
from queryocc_pl.evaluation.prediction import OccupancyPrediction
from queryocc_pl.evaluation.stage_evaluator import StageEvaluator
from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.metrics.depth_error import evaluated_rays
from queryocc_pl.metrics.lidarseg import ids_to_uint8
from queryocc_pl.metrics.threshold_sweep import occupied_labels
from queryocc_pl.model import field_queries as fields
from queryocc_pl.model.config import (
    BEVConfig,
    DecoderConfig,
    EncoderConfig,
    LCSConfig,
    NetworkConfig,
)
from queryocc_pl.model.depth_march import march_depths
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.model.nonfinite import NonFiniteSteps
from queryocc_pl.model.optimization import configure_adamw
from queryocc_pl.model.rendering import RayRenderer, RenderingConfig
from queryocc_pl.model.rendering_objective import rendering_loss
from queryocc_pl.supervision import QueryOccLoss, QueryOutputs
from queryocc_pl.supervision.losses import LossOutput, combine_losses, zero_with_graph
from queryocc_pl.supervision.rendering_loss import RenderingLoss

#: ``QueryOccModule(supervision_mode=...)``: the losses a training step takes.
SUPERVISION_MODES: Final[tuple[str, ...]] = ("query", "rendering", "query+rendering")

# ops: a checkpoint's hyper-parameters hold the NetworkConfig dataclass tree; allowing exactly
# these classes lets ``torch.load(weights_only=True)`` read it without unpickling arbitrary code
torch.serialization.add_safe_globals(
    [NetworkConfig, EncoderConfig, LCSConfig, BEVConfig, DecoderConfig]
)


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
            supplement's baseline: the decoder alpha-composited along the batch's
            ``render_rays``, :mod:`.rendering`, :mod:`queryocc_pl.supervision.rendering_loss`;
            needs ``data.init_args.supervision.render_rays > 0``) or ``query+rendering`` (both
            summed). The depth-bin loss of the lift stays on in every mode.
        rendering: ray sampling and the semantic MLP of the rendering modes.
        threshold_sweep: also score these thresholds at validation and test, in the same pass
            (:class:`~queryocc_pl.evaluation.stage_evaluator.StageEvaluator`); the main
            metrics stay at ``occ_threshold``. None = off.
        eval_protocol: ``self_supervised`` (the paper's 15 classes) or ``occ3d`` (classes 0-16).
        eval_chunk_size: queries decoded at a time at evaluation (bounded memory).
        max_nonfinite_steps: abort after this many consecutive non-finite losses.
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
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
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
        # nn.Module children: Lightning moves their metrics to the device and DDP syncs them
        self.val_evaluator = StageEvaluator("val", eval_protocol, occ_threshold, threshold_sweep)
        self.test_evaluator = StageEvaluator("test", eval_protocol, occ_threshold, threshold_sweep)
        self.register_buffer("voxel_queries", fields.voxel_centre_queries(), persistent=False)
        self.register_buffer(
            "train_to_occ3d", torch.tensor(TRAIN_TO_OCC3D, dtype=torch.uint8), persistent=False
        )
        self.nonfinite = NonFiniteSteps(max_nonfinite_steps)

    # ------------------------------------------------------------------------------- forward
    def encode(self, batch: QueryOccBatch) -> SceneEncoding:
        return self.network.encode_scene(batch.cameras)

    def forward(self, batch: QueryOccBatch) -> tuple[SceneEncoding, QueryOutputs]:
        scene = self.encode(batch)
        return scene, self.network.decode(scene, batch.queries)

    @torch.no_grad()
    def field_outputs(self, scene: SceneEncoding, queries: Tensor) -> tuple[Tensor, Tensor]:
        """Occupancy probability (float32) and semantic argmax (trained ids, int64) at
        ``(b, q, 4)`` queries, ``(b, q)`` each; in ``supervision_mode: rendering`` (no semantic
        head) the semantics of the rendering's MLP at the decoder's feature."""
        sem_mlp = self.renderer.sem_mlp if fields.uses_rendering_semantics(self) else None
        chunk_size = self.hparams.eval_chunk_size
        return fields.decode_fields(self.network, scene, queries, chunk_size, sem_mlp)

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
        ids = self.field_outputs(scene, fields.point_queries(points, scene.bev.device))[1]
        return [ids[i, : p.shape[0]] for i, p in enumerate(points)]

    @torch.no_grad()
    def ray_depths(self, scene: SceneEncoding, rays: Tensor) -> tuple[Tensor, Tensor]:
        """The predicted depth (first crossing of ``occ_threshold``) and whether it crossed,
        ``(b, drays)`` each, along a batch's ``depth_rays`` (:func:`.depth_march.march_depths`;
        rays outside the evaluated range are not marched)."""

        def occupancy(queries: Tensor) -> Tensor:
            out = self.network.decode(scene, queries, chunk_size=self.hparams.eval_chunk_size)
            return torch.sigmoid(out.occ_logit.float())

        active = evaluated_rays(rays[..., 7])
        return march_depths(occupancy, rays, active, self.hparams.occ_threshold)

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
        mode = self.hparams.supervision_mode
        rendered = rendering_loss(self.network, self.renderer, self.render_loss, scene, batch, mode)
        return combine_losses(result, rendered)

    def training_step(self, batch: QueryOccBatch, batch_idx: int) -> Tensor:
        scene = self.encode(batch)
        result = self._loss(batch, scene)
        b = batch.batch_size
        if not self.nonfinite.finite_everywhere(result.finite, self._trainer, self.device):
            streak = self.nonfinite.count()
            self.log("train/nonfinite_steps", float(streak), batch_size=b)
            self.nonfinite.skip(self.global_step, batch.token, result.finite)
            # an exact zero on every trainable parameter, whatever the mode's heads are
            return zero_with_graph(*(p for p in self.parameters() if p.requires_grad))
        self.nonfinite.streak = 0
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
    def _evaluate(self, batch: QueryOccBatch | SkippedBatch, evaluator: StageEvaluator) -> None:
        """Feed one batch to the stage's evaluator; unreadable samples are only recorded."""
        evaluator.add_bad_tokens(batch.bad_tokens)
        if isinstance(batch, SkippedBatch):
            return
        scene = self.encode(batch)
        evaluator.update_loss(self._loss(batch, scene), batch.batch_size)
        if batch.lidarseg_points is not None:
            points = self.point_semantics(scene, batch.lidarseg_points)
            evaluator.update_lidarseg(points, batch.lidarseg_labels)
        if batch.depth_rays is not None:
            evaluator.update_depth(*self.ray_depths(scene, batch.depth_rays), batch.depth_rays)
        if batch.has_eval_targets:
            evaluator.update_voxels(*self.voxel_outputs(scene), batch)

    def on_validation_epoch_start(self) -> None:
        self.val_evaluator.start_epoch()

    def on_test_epoch_start(self) -> None:
        self.test_evaluator.start_epoch()

    def validation_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> None:
        self._evaluate(batch, self.val_evaluator)

    def test_step(self, batch: QueryOccBatch | SkippedBatch, batch_idx: int) -> None:
        self._evaluate(batch, self.test_evaluator)

    def on_validation_epoch_end(self) -> None:
        self.val_evaluator.end_epoch(self)

    def on_test_epoch_end(self) -> None:
        self.test_evaluator.end_epoch(self)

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
        if isinstance(batch, SkippedBatch):  # every sample unreadable
            empty = torch.zeros(0, *OCC3D_GRID.shape, dtype=torch.uint8)
            return OccupancyPrediction(tokens=[], labels=empty, bad_tokens=bad_tokens)
        scene = self.encode(batch)
        labels = self.predict_voxels(scene).cpu()
        lidarseg = lidarseg_pseudo = None
        if batch.lidarseg_points is not None and batch.lidarseg_labels is not None:
            lidarseg = [ids_to_uint8(p) for p in self.point_semantics(scene, batch.lidarseg_points)]
            lidarseg_pseudo = [ids_to_uint8(labels[:, 1]) for labels in batch.lidarseg_labels]
        return OccupancyPrediction(list(batch.token), labels, bad_tokens, lidarseg, lidarseg_pseudo)

    # ------------------------------------------------------------------------------- checkpoints
    def on_before_optimizer_step(self, optimizer: torch.optim.Optimizer) -> None:
        """A skipped (non-finite) step reaches the optimiser without gradients."""
        self.nonfinite.drop_gradients(optimizer)

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # ops: exact resume also continues the non-finite streak towards max_nonfinite_steps
        checkpoint["nonfinite_streak"] = int(self.nonfinite.streak)

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        self.nonfinite.streak = int(checkpoint.get("nonfinite_streak", 0))

    # ------------------------------------------------------------------------------- optimiser
    def configure_optimizers(self) -> dict[str, Any]:
        return configure_adamw(
            self.network.encoder.backbone,
            self.parameters(),
            lr=self.hparams.lr,
            encoder_lr=self.hparams.encoder_lr,
            weight_decay=self.hparams.weight_decay,
            warmup_steps=self.hparams.warmup_steps,
            total_steps=int(self.trainer.estimated_stepping_batches),
        )
