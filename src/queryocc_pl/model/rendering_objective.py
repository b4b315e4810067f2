"""The loss of the rendering modes (``supervision_mode: rendering`` / ``query+rendering``): the
decoder rendered along the batch's camera rays (:mod:`.rendering`) and scored against their
depth, class and VFM targets (:mod:`queryocc_pl.supervision.rendering_loss`)."""

from __future__ import annotations

from queryocc_pl.data.batch import QueryOccBatch
from queryocc_pl.model.network import QueryOccNetwork, SceneEncoding
from queryocc_pl.model.rendering import RayRenderer
from queryocc_pl.supervision.losses import LossOutput
from queryocc_pl.supervision.rendering_loss import RenderingLoss


def rendering_loss(
    network: QueryOccNetwork,
    renderer: RayRenderer,
    loss: RenderingLoss,
    scene: SceneEncoding,
    batch: QueryOccBatch,
    supervision_mode: str,
) -> LossOutput:
    """Render ``network``'s decoder on ``scene`` along ``batch.render_rays`` and score it.

    Args:
        network: the network whose decoder is rendered.
        renderer: the ray sampling and semantic MLP of the rendering modes.
        loss: the rendering losses.
        scene: the batch's scene encoding.
        batch: the batch, with its ``render_rays`` ``(b, r, 8)`` and their targets.
        supervision_mode: the module's mode, named in the error.

    Raises:
        ValueError: the batch has no rays (``data.init_args.supervision.render_rays`` is 0).
    """
    if batch.render_rays is None:
        raise ValueError(
            f"supervision_mode={supervision_mode!r} renders the batch's rays, but "
            "it has none: set data.init_args.supervision.render_rays to a positive count"
        )
    rendered = renderer(
        lambda queries: network.decode(scene, queries, with_features=True),
        batch.render_rays,
    )
    return loss(
        rendered,
        batch.render_rays[..., 7],
        batch.render_sem,
        vfm=batch.render_vfm,
        vfm_mask=batch.render_vfm_mask,
    )
