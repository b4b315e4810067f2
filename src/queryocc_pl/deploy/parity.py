"""Parity of an export with PyTorch, measured on samples of the config's validation set.

For each sample, PyTorch (the module, eval mode, as ``validate``/``predict`` run it:
``encode_scene`` then ``voxel_outputs``) and onnxruntime (the export's encoder and voxel graphs,
and its decoder graph on the sample's own supervision queries) answer the same inputs. The report
gives, per output, the largest absolute and relative difference; the share of voxels whose
predicted Occ3D label differs; and the Occ3D metrics (the project's own
:class:`~queryocc_pl.metrics.OccupancyIoU` and :class:`~queryocc_pl.metrics.RayIoU`, as
``validate`` builds them) of both predictions with their differences.

Relative difference: ``max |onnx - torch| / max(max |torch|, 1e-6)`` (relative to the output's
range, so that values near zero do not dominate).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any, Final

import numpy as np
import torch
from tqdm import tqdm

from queryocc_pl.classes import SELF_SUPERVISED_EVAL_IDS
from queryocc_pl.data.batch import QueryOccBatch, collate_samples
from queryocc_pl.deploy.runtime import DeployedModel
from queryocc_pl.errors import QueryOccInputError
from queryocc_pl.metrics.occupancy_iou import OccupancyIoU
from queryocc_pl.metrics.rayiou import RayIoU
from queryocc_pl.metrics.report import build_metrics_report, loggable_scalars
from queryocc_pl.metrics.threshold_sweep import occupied_labels
from queryocc_pl.model.network import SceneEncoding

log = logging.getLogger(__name__)

#: what the demo checkpoint must reach (issue #27): label agreement and metric differences
REQUIRED_AGREEMENT: Final[float] = 0.9999
REQUIRED_METRIC_DIFF: Final[float] = 1e-4
#: supervision queries of each sample fed to the decoder graph
DECODER_QUERIES: Final[int] = 4096


class OutputDiff:
    """Running max absolute difference and max magnitude of one output."""

    def __init__(self) -> None:
        self.max_abs = 0.0
        self.max_ref = 0.0

    def update(self, onnx_value: np.ndarray, torch_value: np.ndarray) -> None:
        a = np.asarray(onnx_value, dtype=np.float64)
        b = np.asarray(torch_value, dtype=np.float64)
        if a.shape != b.shape:
            raise ValueError(f"shapes differ: onnx {a.shape}, torch {b.shape}")
        self.max_abs = max(self.max_abs, float(np.abs(a - b).max(initial=0.0)))
        self.max_ref = max(self.max_ref, float(np.abs(b).max(initial=0.0)))

    def as_dict(self) -> dict[str, float]:
        return {"max_abs": self.max_abs, "max_rel": self.max_abs / max(self.max_ref, 1e-6)}


def _metrics(module: Any) -> tuple[OccupancyIoU, RayIoU]:
    """Fresh metric objects as the module builds its validation ones."""
    protocol = module.hparams.eval_protocol
    eval_classes = list(SELF_SUPERVISED_EVAL_IDS) if protocol == "self_supervised" else None
    return OccupancyIoU(protocol=protocol), RayIoU(eval_classes=eval_classes)


def _rig_feeds(batch: QueryOccBatch) -> dict[str, np.ndarray]:
    if not bool(batch.camera_mask.all()):
        raise QueryOccInputError(
            "check: a validation sample has padded cameras; the export takes real cameras only "
            "(export with --cameras dynamic and pass each rig's real cameras)"
        )
    return {
        "images": batch.images.numpy(),
        "intrinsics": batch.intrinsics.numpy(),
        "ego_SE3_cam": batch.ego_SE3_cam.numpy(),
        "cam_time_s": batch.cam_time_s.numpy(),
    }


@torch.no_grad()
def check_parity(
    module: Any,
    model: DeployedModel,
    dataset: Any,
    samples: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """The parity report of ``model`` (an export of ``module``) on ``dataset``'s first
    ``samples`` items (all by default), one sample at a time.

    Returns:
        ``samples``, ``providers``, ``dtype``, ``outputs`` (per output ``max_abs``, ``max_rel``),
        ``label_disagreement`` (share of voxels), ``label_agreement``, ``metrics`` (``torch``,
        ``onnx``: the defined scalars of the metrics report; ``abs_diff`` per key), and
        ``passed`` with the thresholds of the issue (fp32 only; None for fp16).
    """
    module = module.eval()
    count = len(dataset) if samples is None else min(int(samples), len(dataset))
    if count < 1:
        raise QueryOccInputError("check: the validation set has no sample")
    diffs: dict[str, OutputDiff] = {}
    differing = total = 0
    torch_iou, torch_rays = _metrics(module)
    onnx_iou, onnx_rays = _metrics(module)
    scored = 0
    for i in tqdm(range(count), desc="queryocc-export check", disable=not progress):
        batch = collate_samples([dataset[i]])
        if not isinstance(batch, QueryOccBatch):
            raise QueryOccInputError(f"check: validation item {i} could not be read")
        scene = module.encode(batch)
        prob, labels = module.voxel_outputs(scene)
        pred = occupied_labels(prob, labels, module.hparams.occ_threshold)  # = predict_voxels
        bev = model.encode(_rig_feeds(batch))
        onnx_prob, onnx_pred = model.voxels(bev)
        queries = batch.queries[:, :DECODER_QUERIES].float()
        onnx_out = model.decode(bev, queries.numpy())
        torch_out = _torch_decoder(module, scene, queries)
        for name, reference in (("bev", scene.bev), ("occ_prob", prob), *torch_out.items()):
            value = onnx_prob if name == "occ_prob" else bev if name == "bev" else onnx_out[name]
            diffs.setdefault(name, OutputDiff()).update(value, reference.float().numpy())
        differing += int((onnx_pred != pred.numpy()).sum())
        total += int(pred.numel())
        if batch.has_eval_targets:
            gt, mask = batch.occ3d_semantics, batch.mask_camera
            torch_iou.update(pred, gt, mask)
            torch_rays.update(pred, gt, batch.ray_origins)
            onnx_iou.update(torch.from_numpy(onnx_pred), gt, mask)
            onnx_rays.update(torch.from_numpy(onnx_pred), gt, batch.ray_origins)
            scored += 1
    report: dict[str, Any] = {
        "samples": count,
        "providers": model.providers,
        "dtype": model.sidecar.dtype,
        "outputs": {name: diff.as_dict() for name, diff in diffs.items()},
        "label_disagreement": differing / total,
        "label_agreement": 1.0 - differing / total,
        "voxels_differing": differing,
        "voxels": total,
    }
    if scored:
        report["metrics"] = _compare_metrics(
            module, scored, (torch_iou, torch_rays), (onnx_iou, onnx_rays)
        )
    report["passed"] = _passed(report) if model.sidecar.dtype == "float32" else None
    report["required"] = {
        "label_agreement": REQUIRED_AGREEMENT,
        "metric_abs_diff": REQUIRED_METRIC_DIFF,
    }
    return report


def _torch_decoder(module: Any, scene: SceneEncoding, queries: torch.Tensor) -> dict[str, Any]:
    """PyTorch's answers to the decoder graph's outputs (same semantics source)."""
    from queryocc_pl.deploy.graphs import QueryDecoderGraph, decoder_outputs

    values = QueryDecoderGraph(module)(scene.bev, queries)
    return dict(zip(decoder_outputs(module), values, strict=True))


def _compare_metrics(
    module: Any, scored: int, torch_metrics: Sequence[Any], onnx_metrics: Sequence[Any]
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, (iou, rays) in (("torch", torch_metrics), ("onnx", onnx_metrics)):
        report = build_metrics_report(
            iou.compute(),
            rays.compute(),
            protocol=module.hparams.eval_protocol,
            num_samples=scored,
            source={"command": "export check"},
        )
        out[name] = loggable_scalars(report)
    keys = sorted(set(out["torch"]) | set(out["onnx"]))
    out["abs_diff"] = {
        key: abs(out["torch"].get(key, math.nan) - out["onnx"].get(key, math.nan)) for key in keys
    }
    return out


def _passed(report: dict[str, Any]) -> bool:
    if report["label_agreement"] < REQUIRED_AGREEMENT:
        return False
    diffs = report.get("metrics", {}).get("abs_diff", {})
    return all(not math.isnan(d) and d <= REQUIRED_METRIC_DIFF for d in diffs.values())
