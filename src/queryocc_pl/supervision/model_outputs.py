"""What the losses are computed on: the network's answers, named fields instead of string keys.

:class:`QueryOutputs` is the query decoder D's answer at a set of 4D queries
(:meth:`queryocc_pl.model.network.QueryOccNetwork.decode`); :class:`RenderedRays` is that
decoder alpha-composited along camera rays (:class:`queryocc_pl.model.rendering.RayRenderer`).
The model produces them and :mod:`.losses` / :mod:`.rendering_loss` read them; the types live
here, in ``supervision/``, because the import direction lets the model import the supervision
and never the reverse (``docs/architecture.md``, "Packages and layers"), so both sides can name
them. The ONNX decoder graph (:mod:`queryocc_pl.deploy.graphs`) turns a :class:`QueryOutputs`
into its tuple of outputs ``occ_logit``, ``sem_logits`` (and ``vfm``), named after these fields.

Dimension names (:mod:`queryocc_pl.dims`): ``b`` batch, ``q`` queries, ``n_classes`` the 15
trained classes, ``f`` VFM width, ``c`` the decoder's hidden channels, ``rend`` rendered rays,
``samp`` samples per ray.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
from jaxtyping import Float
from torch import Tensor


@dataclass(frozen=True)
class QueryOutputs:
    """The query decoder's answer at ``q`` queries per sample.

    Attributes:
        occ_logit: ``(b, q)`` occupancy logit (sigmoid = probability of occupied).
        sem_logits: ``(b, q, n_classes)`` semantic logits over the trained ids.
        vfm: ``(b, q, f)`` the distilled VFM feature; ``None`` without a VFM head.
        features: ``(b, q, c)`` the hidden feature the heads read (the rendering modes render it
            and map it to semantics); ``None`` unless asked for (``with_features``).
    """

    occ_logit: Float[Tensor, "b q"]
    sem_logits: Float[Tensor, "b q n_classes"]
    vfm: Float[Tensor, "b q f"] | None = None
    features: Float[Tensor, "b q c"] | None = None


def cat_queries(parts: Sequence[QueryOutputs]) -> QueryOutputs:
    """The answers of consecutive chunks of queries as one, concatenated along ``q``.

    Args:
        parts: at least one answer; all with the same optional fields present.
    """
    if not parts:
        raise ValueError("cat_queries: no part given")

    def cat(values: list[Tensor | None]) -> Tensor | None:
        if values[0] is None:
            return None
        return torch.cat(values, dim=1)  # type: ignore[arg-type]

    occ_logit = torch.cat([part.occ_logit for part in parts], dim=1)
    sem_logits = torch.cat([part.sem_logits for part in parts], dim=1)
    vfm = cat([part.vfm for part in parts])
    features = cat([part.features for part in parts])
    return QueryOutputs(occ_logit, sem_logits, vfm, features)


@dataclass(frozen=True)
class RenderedRays:
    """The decoder rendered along ``rend`` camera rays per sample, ``samp`` samples each.

    Attributes:
        depth_m: ``(b, rend)`` rendered depth in metres (a ray that passes every sample ends at
            the renderer's ``far_m``).
        opacity: ``(b, rend)`` the summed compositing weights.
        sem_logits: ``(b, rend, n_classes)`` the semantic MLP on the rendered feature.
        weights: ``(b, rend, samp)`` the compositing weights ``w_i`` of the samples.
        depths_m: ``(b, rend, samp)`` the samples' depths along the ray, metres.
        vfm: ``(b, rend, f)`` the rendered VFM feature; ``None`` without a VFM head.
    """

    depth_m: Float[Tensor, "b rend"]
    opacity: Float[Tensor, "b rend"]
    sem_logits: Float[Tensor, "b rend n_classes"]
    weights: Float[Tensor, "b rend samp"]
    depths_m: Float[Tensor, "b rend samp"]
    vfm: Float[Tensor, "b rend f"] | None = None
