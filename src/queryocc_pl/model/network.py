"""``QueryOccNetwork``: E (image encoder) -> G (lift-contract-splat) -> H (BEV) -> D (decoder).

The plain ``nn.Module`` the Lightning module wraps. Its input is the batch's cameras, one
:class:`~queryocc_pl.geometry.camera_rig.CameraRig` (``QueryOccBatch.cameras``, shapes checked
there), and the queries; padded cameras (``camera_mask`` False) contribute nothing. The stages are exposed separately (:meth:`encode_images`, :meth:`lift`,
:meth:`process_bev`, :meth:`decode`) for the benchmark and for visualisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.geometry.camera_rig import CameraRig
from queryocc_pl.model.bev import BEVProcessor
from queryocc_pl.model.config import NetworkConfig
from queryocc_pl.model.decoder import QueryDecoder
from queryocc_pl.model.encoder import ImageEncoder
from queryocc_pl.model.lift_contract_splat import LiftContractSplat
from queryocc_pl.supervision.model_outputs import QueryOutputs, cat_queries


@dataclass
class SceneEncoding:
    """What :meth:`QueryOccNetwork.encode_scene` returns.

    Attributes:
        bev: ``(b, c, X, Y)`` processed BEV Z (ego x along dim -2, y along dim -1).
        lifted_bev: ``(b, c, X, Y)`` splatted G, before BEV processing (for PCA pictures).
        depth_logits: ``(b, n, n_bins, H/16, W/16)`` categorical depth logits.
    """

    bev: Tensor
    lifted_bev: Tensor
    depth_logits: Tensor


class QueryOccNetwork(nn.Module):
    """The QueryOcc network; see the module docstring and ``docs/architecture.md`` ("The network")."""

    def __init__(self, config: NetworkConfig) -> None:
        super().__init__()
        self.config = config
        c = config.hidden_dim
        self.encoder = ImageEncoder(config.encoder, c)
        self.lcs = LiftContractSplat(config.lcs, c, config.encoder.feature_stride)
        self.bev = BEVProcessor(config.bev, c, self.lcs.grid)
        self.decoder = QueryDecoder(config.decoder, c, self.lcs.grid, config.lcs.z_range_m)

    @property
    def feature_stride(self) -> int:
        """Image pixels per depth-logit / feature pixel (``encoder.feature_stride``, 16 or 8)."""
        return self.config.encoder.feature_stride

    @property
    def depth_bins_m(self) -> Float[Tensor, " d"]:
        """Depth bin centres in metres (a buffer of the LCS module)."""
        return self.lcs.depth_bins_m

    def encode_images(self, rig: CameraRig) -> Float[Tensor, "b n_cams c h w"]:
        """Stage E."""
        return self.encoder(rig)

    def lift(
        self, features: Float[Tensor, "b n_cams c h w"], rig: CameraRig
    ) -> tuple[Float[Tensor, "b c x y"], Float[Tensor, "b n_cams d h w"]]:
        """Stage G: (lifted BEV, depth logits)."""
        lifted = self.lcs(features, rig)
        return lifted.bev, lifted.depth_logits

    def process_bev(self, lifted_bev: Float[Tensor, "b c x y"]) -> Float[Tensor, "b c x y"]:
        """Stage H (the splat output is already channels-last in memory; kept that way)."""
        return self.bev(lifted_bev.contiguous(memory_format=torch.channels_last))

    def encode_scene(self, rig: CameraRig) -> SceneEncoding:
        """Stages E, G, H for a batch of camera rigs."""
        features = self.encode_images(rig)
        lifted_bev, depth_logits = self.lift(features, rig)
        return SceneEncoding(
            bev=self.process_bev(lifted_bev), lifted_bev=lifted_bev, depth_logits=depth_logits
        )

    def decode(
        self,
        scene: SceneEncoding,
        queries: Float[Tensor, "b q 4"],
        chunk_size: int | None = None,
        with_features: bool = False,
    ) -> QueryOutputs:
        """Stage D: ``occ_logit`` (b, q), ``sem_logits`` (b, q, 15), ``vfm`` (b, q, f) if enabled,
        and with ``with_features`` the decoder's hidden ``features`` (b, q, c).

        Args:
            scene: output of :meth:`encode_scene`.
            queries: x, y, z metres in ego t0 and t seconds.
            chunk_size: decode at most this many queries per sample at a time (bounded memory,
                identical results); ``None`` decodes all at once.
        """
        if queries.ndim != 3 or queries.shape[-1] != 4 or queries.shape[0] != scene.bev.shape[0]:
            raise ValueError(
                f"queries: expected (b={scene.bev.shape[0]}, q, 4), got {tuple(queries.shape)}"
            )
        if chunk_size is None or queries.shape[1] <= chunk_size:
            return self.decoder(scene.bev, queries, with_features)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        parts = [
            self.decoder(scene.bev, chunk, with_features)
            for chunk in queries.split(chunk_size, dim=1)
        ]
        return cat_queries(parts)

    def forward(
        self, rig: CameraRig, queries: Float[Tensor, "b q 4"]
    ) -> tuple[SceneEncoding, QueryOutputs]:
        """Encode the scene and decode the queries."""
        scene = self.encode_scene(rig)
        return scene, self.decode(scene, queries)
