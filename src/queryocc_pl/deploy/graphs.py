"""The exported graphs: ``nn.Module`` wrappers of the trained network that take plain tensors.

Three graphs, each a thin view of :class:`~queryocc_pl.model.lightning_module.QueryOccModule`'s
own modules (no weight is copied, no training math is restated):

* :class:`SceneEncoderGraph`: images and the camera rig -> the processed BEV ``Z`` (stages E, G,
  H of :class:`~queryocc_pl.model.network.QueryOccNetwork`);
* :class:`QueryDecoderGraph`: ``Z`` and ``(x, y, z, t)`` queries -> occupancy logit, semantic
  logits and (if the network has the head) VFM features (stage D);
* :class:`VoxelGridGraph`: ``Z`` -> the Occ3D grid directly: occupancy probability and the uint8
  Occ3D labels that ``predict`` writes (:meth:`QueryOccModule.predict_voxels`).

Export-friendly choices, all inside these wrappers (the model files are untouched, so training
is bit-identical):

* Every camera slot of the encoder's input is a real camera: there is no ``camera_mask`` input.
  :class:`~queryocc_pl.model.encoder.ImageEncoder` runs its backbone on the real cameras only
  (``skip_padded_cameras``: a boolean-mask selection with a data-dependent shape, which
  ``torch.export`` refuses); with every camera real that selection is the identity, so the
  wrapper runs the backbone on all of them (tested equal to ``encode_scene``). A rig with fewer
  cameras is a smaller camera count (export with a dynamic camera count).
* In ``supervision_mode: rendering`` the semantics come from the rendering's semantic MLP on the
  decoder's hidden feature, as :meth:`QueryOccModule.field_outputs` does; the graphs' ``sem_logits``
  are always the logits whose arg-max is the model's semantic answer.

Dimension names: :mod:`queryocc_pl.dims`.
"""

from __future__ import annotations

from typing import Any, Final

import torch
from jaxtyping import Float, UInt8
from torch import Tensor, nn

from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.metrics.threshold_sweep import occupied_labels
from queryocc_pl.model.encoder import CalibrationFiLM
from queryocc_pl.model.field_queries import uses_rendering_semantics
from queryocc_pl.supervision.model_outputs import QueryOutputs

#: input and output names of the graphs, in order (the sidecar records them)
ENCODER_INPUTS: Final[tuple[str, ...]] = ("images", "intrinsics", "ego_SE3_cam", "cam_time_s")
ENCODER_OUTPUTS: Final[tuple[str, ...]] = ("bev",)
DECODER_INPUTS: Final[tuple[str, ...]] = ("bev", "queries")
VOXEL_INPUTS: Final[tuple[str, ...]] = ("bev",)
VOXEL_OUTPUTS: Final[tuple[str, ...]] = ("occ_prob", "labels")


def decoder_outputs(module: Any) -> tuple[str, ...]:
    """The decoder graph's outputs: ``occ_logit``, ``sem_logits`` and ``vfm`` with a VFM head
    (the fields of :class:`~queryocc_pl.supervision.model_outputs.QueryOutputs`, in order)."""
    names = ("occ_logit", "sem_logits")
    return (*names, "vfm") if module.network.decoder.vfm_head is not None else names


class SceneEncoderGraph(nn.Module):
    """E -> G -> H of a trained module: the BEV ``Z`` of a batch of camera rigs.

    Args:
        module: a :class:`~queryocc_pl.model.lightning_module.QueryOccModule` (eval mode).
    """

    def __init__(self, module: Any) -> None:
        super().__init__()
        self.network = module.network

    def forward(
        self,
        images: Float[Tensor, "b n_cams 3 H W"],
        intrinsics: Float[Tensor, "b n_cams 3 3"],
        ego_SE3_cam: Float[Tensor, "b n_cams 4 4"],
        cam_time_s: Float[Tensor, "b n_cams"],
    ) -> Float[Tensor, "b c x y"]:
        """The processed BEV.

        Args:
            images: ImageNet-normalised RGB of the network input size (every slot a real camera).
            intrinsics: of the input images, px.
            ego_SE3_cam: camera -> ego at t0, metres.
            cam_time_s: capture time minus t0, seconds.

        Returns:
            ``Z`` as ``(b, c, X, Y)`` (ego x along dim -2).
        """
        network = self.network
        encoder = network.encoder
        b, n = images.shape[:2]
        camera_mask = torch.ones((b, n), dtype=torch.bool, device=images.device)
        rig = CameraRig(images, camera_mask, intrinsics, ego_SE3_cam, cam_time_s)
        # ImageEncoder.forward without its padded-camera selection (module docstring)
        features = encoder._backbone_features(images.flatten(0, 1)).unflatten(0, (b, n))
        calibration = CalibrationFiLM.calibration_vector(
            intrinsics, ego_SE3_cam, (int(images.shape[-2]), int(images.shape[-1]))
        )
        features = encoder.calibration(features, calibration.to(features.dtype))
        lifted, _depth_logits = network.lift(features, rig)
        # the splat sums in float32 under any precision; a half export's BEV stage is half
        return network.process_bev(lifted.to(next(network.bev.parameters()).dtype))


def _semantic_logits(module: Any, out: QueryOutputs) -> Tensor:
    """The logits whose arg-max is the module's semantics (:func:`uses_rendering_semantics`)."""
    if uses_rendering_semantics(module):
        return module.renderer.sem_mlp(out.features)
    return out.sem_logits


class QueryDecoderGraph(nn.Module):
    """D of a trained module: occupancy, semantics and VFM features of 4D queries.

    Args:
        module: a :class:`~queryocc_pl.model.lightning_module.QueryOccModule` (eval mode).
    """

    def __init__(self, module: Any) -> None:
        super().__init__()
        self.module = module
        self.rendering = uses_rendering_semantics(module)

    def forward(
        self, bev: Float[Tensor, "b c x y"], queries: Float[Tensor, "b q 4"]
    ) -> tuple[Tensor, ...]:
        """``occ_logit`` (b, q), ``sem_logits`` (b, q, n_classes) and, with a VFM head, ``vfm``
        (b, q, f); queries are x, y, z metres in ego t0 and t seconds."""
        decoder = self.module.network.decoder
        out = decoder(bev, queries, with_features=self.rendering)
        outputs = [out.occ_logit, _semantic_logits(self.module, out)]
        if out.vfm is not None:
            outputs.append(out.vfm)
        return tuple(outputs)


class VoxelGridGraph(nn.Module):
    """The Occ3D grid of a trained module: what ``predict`` writes, from the BEV ``Z``.

    The queries are the module's own voxel centres at t = 0 (``voxel_queries``, the
    :data:`~queryocc_pl.geometry.OCC3D_GRID` raster), decoded ``chunk_size`` at a time as
    :meth:`QueryOccModule.voxel_outputs` does (the chunks unrolled in the graph: bounded memory,
    identical results), thresholded at the module's ``occ_threshold`` (baked into the graph).

    Args:
        module: a :class:`~queryocc_pl.model.lightning_module.QueryOccModule` (eval mode).
        chunk_size: queries decoded at a time (default: the module's ``eval_chunk_size``).
    """

    def __init__(self, module: Any, chunk_size: int | None = None) -> None:
        super().__init__()
        self.module = module
        self.rendering = uses_rendering_semantics(module)
        self.chunk_size = int(chunk_size or module.hparams.eval_chunk_size)
        if self.chunk_size < 1:
            raise ValueError(f"voxel chunk size must be positive, got {self.chunk_size}")
        self.threshold = float(module.hparams.occ_threshold)

    def forward(
        self, bev: Float[Tensor, "b c side side"]
    ) -> tuple[Float[Tensor, "b x y z"], UInt8[Tensor, "b x y z"]]:
        """From the BEV ``(b, c, X, Y)`` (``side`` cells along x and y): ``occ_prob`` (float32) and ``labels`` (uint8 Occ3D ids, 17 = free), ``(b, 200, 200,
        16)`` each, indexed ``[x, y, z]``."""
        module = self.module
        b = bev.shape[0]
        queries = module.voxel_queries.unsqueeze(0).expand(b, -1, -1)
        probs, ids = [], []
        for chunk in queries.split(self.chunk_size, dim=1):
            out = module.network.decoder(bev, chunk, with_features=self.rendering)
            probs.append(torch.sigmoid(out.occ_logit.float()))
            ids.append(_semantic_logits(module, out).argmax(dim=-1))
        prob = torch.cat(probs, dim=1).reshape(b, *OCC3D_GRID.shape)
        labels = module.train_to_occ3d[torch.cat(ids, dim=1)].reshape(b, *OCC3D_GRID.shape)
        return prob, occupied_labels(prob, labels, self.threshold)
