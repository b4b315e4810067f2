"""Rendering supervision (supplement "Rendering Supervision Details"): the decoder rendered along
camera rays by alpha compositing, for the rendering-vs-query comparison.

For each ray (a camera pixel: origin = the camera centre at its capture time, a unit direction,
all in ego t0; :mod:`queryocc_pl.supervision.render_rays` draws them) the decoder is queried at
``S`` depths spaced exponentially (log-uniform) between ``near_m`` and ``far_m``, at the ray's
time. Its occupancy probability ``o_i`` is the opacity, and

    w_i = T_i o_i,   T_i = prod_{j<i} (1 - o_j),   f_rendered = sum_i w_i f_i

renders the decoder's last hidden feature (a 6-layer MLP, hidden 64, maps it to semantic
logits), its VFM head and the depth ``sum_i w_i d_i + T_{S+1} far_m`` (the light that passes every
sample ends at ``far_m``: no surface means far, not zero). One round of importance sampling
(NeRF's hierarchical sampling) concentrates further samples near the surfaces: the coarse weights,
without gradient, are a piecewise-constant density over the intervals between the coarse
samples, ``importance_samples`` depths are drawn from it by inverting its CDF (stratified), and
the decoder is queried again at the union of both sets, sorted, with gradients.

The paper gives no constants; ours: 48 coarse + 32 importance samples between 0.5 m and 100 m.

Dimension names (``queryocc_pl.dims``): ``b`` batch, ``rend`` rays per sample, ``samp`` samples
per ray, ``fine`` importance samples per ray.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from queryocc_pl.supervision.model_outputs import QueryOutputs, RenderedRays

#: ``rays`` columns: origin x, y, z [m], unit direction x, y, z, time [s], depth target [m].
RAY_FIELDS = ("ox", "oy", "oz", "dx", "dy", "dz", "t_s", "depth_m")


@dataclass(frozen=True)
class RenderingConfig:
    """The ray sampling and the semantic MLP of the rendering supervision.

    Attributes:
        coarse_samples: samples per ray, log-uniform in ``[near_m, far_m]``.
        importance_samples: further samples drawn from the coarse weights (0 = no importance
            sampling).
        near_m, far_m: the sampled range along each ray; ``far_m`` is also the depth of a ray that
            passes every sample.
        sem_mlp_layers, sem_mlp_hidden: the semantic MLP on rendered features (paper: 6, 64).
    """

    coarse_samples: int = 48
    importance_samples: int = 32
    near_m: float = 0.5
    far_m: float = 100.0
    sem_mlp_layers: int = 6
    sem_mlp_hidden: int = 64

    def __post_init__(self) -> None:
        if self.coarse_samples < 2:
            raise ValueError(f"rendering.coarse_samples must be >= 2, got {self.coarse_samples}")
        if self.importance_samples < 0:
            raise ValueError(
                f"rendering.importance_samples must be >= 0, got {self.importance_samples}"
            )
        if not 0 < self.near_m < self.far_m:
            raise ValueError(
                f"rendering: need 0 < near_m < far_m, got {self.near_m} and {self.far_m}"
            )
        if self.sem_mlp_layers < 1:
            raise ValueError(f"rendering.sem_mlp_layers must be >= 1, got {self.sem_mlp_layers}")


def log_spaced_depths(near_m: float, far_m: float, n: int) -> Float[Tensor, " samp"]:
    """``n`` depths from ``near_m`` to ``far_m`` with exponentially increasing spacing."""
    return torch.logspace(
        torch.log10(torch.tensor(near_m)), torch.log10(torch.tensor(far_m)), n, dtype=torch.float32
    )


def composite_weights(opacity: Float[Tensor, "*batch samp"]) -> Float[Tensor, "*batch samp"]:
    """``w_i = T_i o_i`` with ``T_i = prod_{j<i} (1 - o_j)`` along the last dimension."""
    transmittance = torch.cumprod(1.0 - opacity, dim=-1)
    before = torch.cat([torch.ones_like(opacity[..., :1]), transmittance[..., :-1]], dim=-1)
    return before * opacity


def importance_depths(
    depths_m: Float[Tensor, "*batch samp"],
    weights: Float[Tensor, "*batch samp"],
    n: int,
    generator: torch.Generator | None = None,
) -> Float[Tensor, "*batch fine"]:
    """``n`` depths per ray drawn from the piecewise-constant density that gives each interval
    between neighbouring samples the mean weight of its two ends (stratified inverse CDF)."""
    lead = depths_m.shape[:-1]
    density = 0.5 * (weights[..., 1:] + weights[..., :-1]) + 1e-5  # never an all-zero ray
    cdf = torch.cumsum(density, dim=-1)
    cdf = torch.cat([torch.zeros_like(cdf[..., :1]), cdf], dim=-1) / cdf[..., -1:]
    strata = torch.arange(n, device=depths_m.device, dtype=depths_m.dtype)
    jitter = torch.rand(
        (*lead, n), generator=generator, device=depths_m.device, dtype=depths_m.dtype
    )
    u = ((strata + jitter) / n).contiguous()
    upper = torch.searchsorted(cdf.contiguous(), u, right=True).clamp(1, cdf.shape[-1] - 1)
    lower = upper - 1
    cdf_lo, cdf_hi = cdf.gather(-1, lower), cdf.gather(-1, upper)
    d_lo, d_hi = depths_m.gather(-1, lower), depths_m.gather(-1, upper)
    fraction = ((u - cdf_lo) / (cdf_hi - cdf_lo).clamp(min=1e-12)).clamp(0, 1)
    return d_lo + fraction * (d_hi - d_lo)


def semantic_mlp(channels: int, hidden: int, layers: int) -> nn.Sequential:
    """``layers`` linear layers (SiLU between), ``channels -> hidden -> ... -> 15`` logits."""
    dims = [channels] + [hidden] * (layers - 1) + [NUM_TRAIN_CLASSES]
    modules: list[nn.Module] = []
    for i, (d_in, d_out) in enumerate(itertools.pairwise(dims)):
        modules.append(nn.Linear(d_in, d_out))
        if i < layers - 1:
            modules.append(nn.SiLU())
    return nn.Sequential(*modules)


#: the network's decoder on one scene: ``(b, q, 4)`` queries -> its answer at them
Decode = Callable[[Tensor], QueryOutputs]


@dataclass(frozen=True)
class _Samples:
    """The decoder's answers at the samples of each ray, ``(b, r, s, ...)``."""

    occ_logit: Float[Tensor, "b rend samp"]
    features: Float[Tensor, "b rend samp c"]
    vfm: Float[Tensor, "b rend samp f"] | None


class RayRenderer(nn.Module):
    """Renders a decoder along rays (see the module docstring); holds the semantic MLP.

    Args:
        config: ray sampling and MLP sizes.
        channels: width of the decoder's hidden feature.
    """

    def __init__(self, config: RenderingConfig, channels: int) -> None:
        super().__init__()
        self.config = config
        self.sem_mlp = semantic_mlp(channels, config.sem_mlp_hidden, config.sem_mlp_layers)
        coarse = log_spaced_depths(config.near_m, config.far_m, config.coarse_samples)
        self.register_buffer("coarse_depths_m", coarse, persistent=False)

    def _query(
        self,
        decode: Decode,
        rays: Float[Tensor, "b rend 8"],
        depths_m: Float[Tensor, "b rend samp"],
    ) -> _Samples:
        """The decoder at ``origin + depth * direction`` and the ray's time: its answers per
        sample, ``(b, r, s, ...)``."""
        b, r, s = depths_m.shape
        points = rays[..., None, 0:3] + depths_m[..., None] * rays[..., None, 3:6]
        times = rays[..., None, 6:7].expand(b, r, s, 1)
        queries = torch.cat([points, times], dim=-1).reshape(b, r * s, 4)
        out = decode(queries)
        if out.features is None:
            raise ValueError("RayRenderer: decode must answer the decoder's features")

        def per_sample(value: Tensor) -> Tensor:
            return value.reshape(b, r, s, *value.shape[2:])

        vfm = None if out.vfm is None else per_sample(out.vfm)
        return _Samples(per_sample(out.occ_logit), per_sample(out.features), vfm)

    def forward(self, decode: Decode, rays: Float[Tensor, "b rend 8"]) -> RenderedRays:
        """Render every ray.

        Args:
            decode: ``queries (b, q, 4) ->`` :class:`QueryOutputs` with ``features``
                (``with_features``) and optionally ``vfm``: the network's decoder on one scene.
            rays: ``(b, r, 8)`` as :data:`RAY_FIELDS` (the depth target is not used here).

        Returns:
            ``depth_m`` (b, r), ``opacity`` (b, r) (the summed weights), ``sem_logits``
            (b, r, 15), ``vfm`` (b, r, f) when the decoder has a VFM head, and ``weights``
            (b, r, s) with ``depths_m`` (b, r, s) of the samples used.
        """
        config = self.config
        b, r, _ = rays.shape
        depths = self.coarse_depths_m.to(rays).expand(b, r, -1)
        if config.importance_samples > 0:
            with torch.no_grad():
                coarse = self._query(decode, rays, depths)
                weights = composite_weights(torch.sigmoid(coarse.occ_logit.float()))
                fine = importance_depths(depths, weights, config.importance_samples)
            depths = torch.sort(torch.cat([depths, fine], dim=-1), dim=-1).values
        out = self._query(decode, rays, depths)
        weights = composite_weights(torch.sigmoid(out.occ_logit.float()))
        opacity = weights.sum(dim=-1)
        depth_m = (weights * depths).sum(dim=-1) + (1.0 - opacity) * config.far_m
        features = (weights[..., None] * out.features.float()).sum(dim=-2)
        sem_logits = self.sem_mlp(features.to(out.features.dtype))
        vfm = None if out.vfm is None else (weights[..., None] * out.vfm.float()).sum(dim=-2)
        return RenderedRays(depth_m, opacity, sem_logits, weights, depths, vfm)
