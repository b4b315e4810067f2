"""The image-space loss of the rendering supervision (supplement "Rendering Supervision Details").

    L_render = l_occ * |d_hat - d| / d + l_sem * CE_w(s_hat, s) + l_vfm * L1(v_hat, v)

over the rendered rays (:mod:`queryocc_pl.model.rendering`) with a target: depth where the
pseudo depth is positive (clamped to the rendered range ``far_m``: a surface beyond it renders as
"passes every sample"), semantics where a label exists (the class weights of the query loss),
VFM where a feature exists. The paper names the three targets, not the loss forms; ours: a
relative L1 on depth (pseudo depth spans 1-180 m: an absolute L1 would be all far pixels), the
query loss's CE and L1 for the other two, weighted with the query loss's ``lambda_occ`` (depth is
the geometry signal), ``lambda_sem`` and ``lambda_vfm``. Masking follows
:mod:`queryocc_pl.supervision.losses`: a term without target is an exact 0 that still reaches its
head.

Dimension names: ``b`` batch, ``rend`` rendered rays, ``f`` VFM width.
"""

from __future__ import annotations

from typing import Final

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor, nn

from queryocc_pl.supervision.class_weights import ClassWeighting
from queryocc_pl.supervision.class_weights import class_weights as make_class_weights
from queryocc_pl.supervision.losses import LossOutput, weighted_loss, zero_with_graph
from queryocc_pl.supervision.model_outputs import RenderedRays

RENDER_TERMS: Final[tuple[str, ...]] = ("render_depth", "render_sem", "render_vfm")


def _masked_mean(values: Tensor, mask: Tensor, head: Tensor) -> tuple[Tensor, Tensor]:
    """Mean of ``values[mask]`` (an exact 0 on ``head``'s graph when empty) and per sample."""
    if not bool(mask.any()):
        return zero_with_graph(head), values.new_zeros(mask.shape[0])
    per_sample = (values * mask).sum(dim=1).detach() / mask.sum(dim=1).clamp(min=1)
    return values[mask].mean(), per_sample


class RenderingLoss(nn.Module):
    """Depth, semantic and VFM losses of rendered rays (see the module docstring).

    Args:
        lambda_depth, lambda_sem, lambda_vfm: term weights.
        class_weights: the semantic class weighting (as :class:`~.losses.QueryOccLoss`).
        far_m: the rendered range; depth targets are clamped to it.
    """

    def __init__(
        self,
        lambda_depth: float = 1.0,
        lambda_sem: float = 0.5,
        lambda_vfm: float = 0.5,
        class_weights: ClassWeighting = "pseudo",
        far_m: float = 100.0,
    ) -> None:
        super().__init__()
        self.lambdas = {
            "render_depth": lambda_depth,
            "render_sem": lambda_sem,
            "render_vfm": lambda_vfm,
        }
        self.far_m = far_m
        self.register_buffer("class_weight", make_class_weights(class_weights), persistent=False)

    def forward(
        self,
        rendered: RenderedRays,
        depth_m: Float[Tensor, "b rend"],
        sem: Int[Tensor, "b rend"],
        vfm: Float[Tensor, "b rend f"] | None = None,
        vfm_mask: Bool[Tensor, "b rend"] | None = None,
    ) -> LossOutput:
        """The loss of rendered ``depth_m``, ``sem_logits`` (and ``vfm``) against the targets
        (``depth_m`` 0 = none, ``sem`` -1 = none)."""
        pred_depth = rendered.depth_m
        logits = rendered.sem_logits
        b = pred_depth.shape[0]
        terms: dict[str, Tensor] = {}
        present: dict[str, bool] = {}
        per_sample: dict[str, Tensor] = {}

        valid = torch.isfinite(depth_m) & (depth_m > 0)
        target = depth_m.clamp(max=self.far_m).where(valid, torch.ones_like(depth_m))
        relative = (pred_depth.float() - target).abs() / target
        present["render_depth"] = bool(valid.any())
        terms["render_depth"], per_sample["render_depth"] = _masked_mean(
            relative, valid, pred_depth
        )

        has_sem = sem >= 0
        present["render_sem"] = bool(has_sem.any())
        if present["render_sem"]:
            labels = sem[has_sem]
            ce = F.cross_entropy(logits[has_sem].float(), labels, reduction="none")
            w = self.class_weight.to(ce)[labels]
            terms["render_sem"] = (ce * w).sum() / w.sum()
            ce_all = torch.zeros_like(sem, dtype=ce.dtype)
            ce_all[has_sem] = ce.detach()
            per_sample["render_sem"] = ce_all.sum(dim=1) / has_sem.sum(dim=1).clamp(min=1)
        else:
            terms["render_sem"] = zero_with_graph(logits)
            per_sample["render_sem"] = logits.new_zeros(b).float()

        head = rendered.vfm
        present["render_vfm"] = head is not None and vfm_mask is not None and bool(vfm_mask.any())
        if present["render_vfm"] and head is not None and vfm is not None and vfm_mask is not None:
            l1 = (head.float() - vfm.float()).abs().mean(dim=-1)
            terms["render_vfm"], per_sample["render_vfm"] = _masked_mean(l1, vfm_mask.bool(), head)
        else:
            zero = pred_depth.new_zeros(()).float()
            terms["render_vfm"] = zero if head is None else zero_with_graph(head)
            per_sample["render_vfm"] = pred_depth.new_zeros(b).float()

        return weighted_loss(
            terms, present, per_sample, self.lambdas, [pred_depth, logits, head], b
        )
