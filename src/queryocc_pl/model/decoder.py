"""Query decoder D (paper sec. 3.1, "Unified decoder for spatio-temporal queries").

For a 4D query ``(x, y, z, t)`` (metres in ego t0, seconds):

1. x, y go through the same grid map as the splat (contraction or the clamped linear map) to
   ``u`` in [-1, 1]; z is contracted around the middle of the splat's height range and t with
   ``time_scale_s``, so every input is bounded and queries at ±1e4 m stay finite.
2. A small MLP encodes Fourier features of ``(u_x, u_y, z', t')`` into a query code.
3. Z is sampled bilinearly at ``u`` (``grid_sample``, ``align_corners=False``: the splat's cell
   convention, :mod:`queryocc_pl.model.splat`) and added to the code.
4. ``K`` offsets ``Δq_xy`` (``tanh``-bounded, in BEV cells) and ``K`` weights are predicted; Z is
   sampled again at ``u + Δ`` and the softmax-weighted sum is added back.
5. Shallow pre-norm residual MLP blocks refine, then linear heads give the occupancy logit, the
   semantic logits and, if enabled, the VFM feature.
"""

from __future__ import annotations

from typing import Final

import torch
import torch.nn.functional as F
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.geometry import contract
from queryocc_pl.model.config import DecoderConfig
from queryocc_pl.model.point_encoding import FourierFeatures
from queryocc_pl.model.splat import BEVGridSpec
from queryocc_pl.supervision.model_outputs import QueryOutputs

#: Contraction share used to bound the query's z and t codes (same shape as eq. 2).
_CODE_BETA: Final = 0.8


def sample_bev(
    bev: Float[Tensor, "b c x y"], u: Float[Tensor, "b q s 2"]
) -> Float[Tensor, "b q s c"]:
    """Bilinear BEV features at unit coordinates ``u = (u_x, u_y)``; the border cells extend
    beyond [-1, 1] (``padding_mode="border"``), as the splat clamps far points into them."""
    grid = u.flip(-1).to(bev.dtype)  # grid_sample wants (horizontal = ego y, vertical = ego x)
    sampled = F.grid_sample(bev, grid, mode="bilinear", padding_mode="border", align_corners=False)
    return sampled.permute(0, 2, 3, 1)  # (b, q, k, c)


class RefineBlock(nn.Module):
    """Pre-norm residual MLP block."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, dim), nn.SiLU(), nn.Linear(dim, dim))

    def forward(self, x: Tensor) -> Tensor:
        return x + self.mlp(self.norm(x))


class QueryDecoder(nn.Module):
    """D: occupancy, semantics and optional VFM features of arbitrary 4D queries."""

    def __init__(
        self,
        config: DecoderConfig,
        channels: int,
        grid: BEVGridSpec,
        z_range_m: tuple[float, float],
    ) -> None:
        super().__init__()
        self.config = config
        self.grid = grid
        self.z_mid_m = 0.5 * (z_range_m[0] + z_range_m[1])
        self.z_half_m = 0.5 * (z_range_m[1] - z_range_m[0])
        self.fourier = FourierFeatures(
            config.fourier_bands, config.fourier_min_freq, config.fourier_max_freq
        )
        self.query_mlp = nn.Sequential(
            nn.Linear(self.fourier.out_dim(4), channels),
            nn.SiLU(),
            nn.Linear(channels, channels),
        )
        k = config.n_offsets
        self.offsets = nn.Linear(channels, 2 * k)
        self.offset_weights = nn.Linear(channels, k)
        self.offset_proj = nn.Linear(channels, channels)
        self.refine = nn.Sequential(*(RefineBlock(channels) for _ in range(config.n_refine_blocks)))
        self.norm_out = nn.LayerNorm(channels)
        self.occ_head = nn.Linear(channels, 1)
        self.sem_head = nn.Linear(channels, config.n_classes)
        self.vfm_head = nn.Linear(channels, config.vfm_dim) if config.vfm_dim > 0 else None

    def query_code_inputs(self, queries: Float[Tensor, "b q 4"]) -> Float[Tensor, "b q 4"]:
        """Bounded query coordinates: (u_x, u_y) of the grid, contracted z and t."""
        u = self.grid.to_unit(queries[..., :2])
        z = contract(queries[..., 2:3] - self.z_mid_m, self.z_half_m, _CODE_BETA)
        t = contract(queries[..., 3:4], self.config.time_scale_s, _CODE_BETA)
        return torch.cat([u, z, t], dim=-1)

    def forward(
        self,
        bev: Float[Tensor, "b c x y"],
        queries: Float[Tensor, "b q 4"],
        with_features: bool = False,
    ) -> QueryOutputs:
        """Decode all queries at once (see :meth:`QueryOccNetwork.decode` for chunking).

        Returns:
            ``occ_logit`` (b, q), ``sem_logits`` (b, q, n_classes), if enabled ``vfm``
            (b, q, vfm_dim) and, with ``with_features``, ``features`` (b, q, channels): the
            hidden feature the heads read (rendered by :mod:`queryocc_pl.model.rendering`).
        """
        coords = self.query_code_inputs(queries.float())
        # Beyond the outermost cell centres the splat put everything into the border cell.
        limit = 1.0 - 1.0 / self.grid.grid_size
        u = coords[..., :2].clamp(-limit, limit)
        # the weights' dtype: float32 in training (autocast casts per op), half in a half export
        code = self.query_mlp(self.fourier(coords).to(self.offsets.weight))  # (b, q, c)
        h = sample_bev(bev, u.unsqueeze(2)).squeeze(2).to(code.dtype) + code
        b, q, _ = h.shape
        k = self.config.n_offsets
        offsets_cells = self.config.max_offset_cells * torch.tanh(self.offsets(h).view(b, q, k, 2))
        cell_unit = 2.0 / self.grid.grid_size
        samples = sample_bev(bev, u.unsqueeze(2) + offsets_cells.float() * cell_unit)  # (b,q,k,c)
        weights = self.offset_weights(h).float().softmax(-1).unsqueeze(-1)  # (b, q, k, 1)
        aggregated = (samples.float() * weights).sum(2).to(h.dtype)
        h = h + self.offset_proj(aggregated)
        h = self.norm_out(self.refine(h))
        occ_logit = self.occ_head(h).squeeze(-1)
        sem_logits = self.sem_head(h)
        vfm = self.vfm_head(h) if self.vfm_head is not None else None
        return QueryOutputs(occ_logit, sem_logits, vfm, h if with_features else None)
