"""The decoder queried for evaluation and prediction: occupancy and semantics at arbitrary
queries in chunks, at the Occ3D voxel centres (t = 0) and at lidar points."""

from __future__ import annotations

from typing import Any

import torch
from jaxtyping import Float, Int64
from torch import Tensor, nn

from queryocc_pl.geometry import OCC3D_GRID
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding


def uses_rendering_semantics(module: Any) -> bool:
    """Whether a :class:`~queryocc_pl.model.lightning_module.QueryOccModule`'s semantics come
    from the rendering's semantic MLP at the decoder's feature (``supervision_mode: rendering``
    trains no semantic head), not from the decoder's semantic head."""
    return module.hparams.supervision_mode == "rendering" and module.renderer is not None


def voxel_centre_queries() -> Float[Tensor, "q 4"]:
    """The ``(640000, 4)`` Occ3D voxel centres at t = 0 (metres in ego t0, seconds), in
    ``[x, y, z]`` raster order."""
    centres = OCC3D_GRID.centres().reshape(-1, 3)
    return torch.cat([centres, torch.zeros(centres.shape[0], 1)], dim=1)


def decode_fields(
    network: QueryOccNetwork,
    scene: SceneEncoding,
    queries: Float[Tensor, "b q 4"],
    chunk_size: int,
    sem_mlp: nn.Module | None = None,
) -> tuple[Float[Tensor, "b q"], Int64[Tensor, "b q"]]:
    """Occupancy probability (float32) and semantic argmax (trained ids) at ``queries``,
    decoded ``chunk_size`` at a time.

    Args:
        network: the network whose decoder is asked.
        scene: its scene encoding.
        queries: x, y, z metres in ego t0 and t seconds.
        chunk_size: queries decoded at a time (bounded memory).
        sem_mlp: the semantics from this map of the decoder's feature at each point (the
            rendering modes, which train no semantic head) instead of the decoder's head.
    """
    if sem_mlp is None:
        out = network.decode(scene, queries, chunk_size=chunk_size)
        return torch.sigmoid(out.occ_logit.float()), out.sem_logits.argmax(dim=-1)
    probs, ids = [], []
    for chunk in queries.split(chunk_size, dim=1):
        out = network.decode(scene, chunk, with_features=True)
        probs.append(torch.sigmoid(out.occ_logit.float()))
        ids.append(sem_mlp(out.features).argmax(dim=-1))
    return torch.cat(probs, dim=1), torch.cat(ids, dim=1)


def point_queries(points: list[Tensor], device: torch.device) -> Float[Tensor, "b q 4"]:
    """Each sample's ``(p_i, 3)`` points in ego t0 as queries at t = 0, zero-padded to the
    largest ``p_i`` (sample ``i``'s answers are the first ``p_i``)."""
    p_max = max(p.shape[0] for p in points)
    queries = torch.zeros(len(points), p_max, 4, device=device)
    for i, p in enumerate(points):
        queries[i, : p.shape[0], :3] = p.to(queries)
    return queries
