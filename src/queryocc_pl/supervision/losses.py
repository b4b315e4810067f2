"""The multi-task loss: occupancy BCE + weighted semantic CE + VFM L1 + depth-bin CE.

    L = l_occ * BCE(o_hat, o) + l_sem * CE_w(s_hat, s) + l_vfm * L1(v_hat, v) + l_depth * CE(d_hat, d)

with ``l = 1.0 / 0.5 / 0.5 / 0.5`` (supplement). Each term averages over the elements of the
whole batch that have a target (the usual ``ignore_index`` convention, with the class-weighted
mean ``sum w_i l_i / sum w_i`` for semantics), so a sample without semantic pseudo-labels (AV2,
nuPlan) neither contributes nor dilutes the others.

Masking, never faking: a term with no target anywhere in the batch is an exact 0 and is reported
in ``present``. It is the sum of an empty slice of its head's output, so the head still takes part
in the backward pass with an exactly zero gradient: under DDP every parameter must get a gradient
on every rank, or the gradient all-reduce of a rank whose batch has semantics waits forever for
one whose batch (AV2, nuPlan) has none. Elements without target are *selected away* before the
loss, not multiplied by 0, so a NaN in a masked target cannot leak. A non-finite term sets
``finite=False`` and replaces ``total`` by such a zero over every head (gradients all zero), so
the caller can skip the optimiser step cleanly.

Dimension names: ``b`` batch, ``q`` queries, ``c`` 15 classes, ``d`` VFM width, ``n`` cameras,
``k`` depth bins, ``h w`` feature cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import torch
import torch.nn.functional as F
from jaxtyping import Bool, Float, Int
from torch import Tensor, nn

from queryocc_pl.classes import NUM_TRAIN_CLASSES
from queryocc_pl.geometry import depth_to_bin
from queryocc_pl.supervision.class_weights import ClassWeighting
from queryocc_pl.supervision.class_weights import class_weights as make_class_weights
from queryocc_pl.supervision.model_outputs import QueryOutputs

TERMS: Final[tuple[str, ...]] = ("occ", "sem", "vfm", "depth")


@dataclass(frozen=True)
class LossOutput:
    """What :class:`QueryOccLoss` returns.

    Attributes:
        total: scalar to backpropagate (a grad-carrying zero when ``finite`` is false).
        terms: name -> weighted scalar term (``lambda * loss``; exactly 0 when absent), attached
            to the graph; detach before logging.
        present: name -> whether any target of that term existed in the batch.
        per_sample: ``(b,)`` detached weighted total of each sample over its own targets, for
            per-dataset logging (its mean differs from ``total`` when samples have different
            numbers of targets).
        finite: whether every term was finite.
    """

    total: Tensor
    terms: dict[str, Tensor]
    present: dict[str, bool]
    per_sample: Tensor
    finite: bool


def _per_sample_mean(values: Tensor, sample: Tensor, weights: Tensor, b: int) -> Tensor:
    """Weighted mean of ``values`` per sample id in ``sample``; 0 for samples without elements."""
    num = torch.zeros(b, dtype=values.dtype, device=values.device).index_add_(
        0, sample, values * weights
    )
    den = torch.zeros(b, dtype=values.dtype, device=values.device).index_add_(0, sample, weights)
    return torch.where(
        den > 0, num / den.clamp_min(torch.finfo(den.dtype).tiny), torch.zeros_like(num)
    )


class QueryOccLoss(nn.Module):
    """The paper's loss over query targets and depth-bin targets.

    Args:
        lambda_occ, lambda_sem, lambda_vfm, lambda_depth: term weights.
        class_weights: semantic class weighting, ``"pseudo"``, ``"lidar"`` (use for the union
            source) or ``"none"`` (see ``class_weights.py``).
    """

    class_weight: Tensor

    def __init__(
        self,
        lambda_occ: float = 1.0,
        lambda_sem: float = 0.5,
        lambda_vfm: float = 0.5,
        lambda_depth: float = 0.5,
        class_weights: ClassWeighting = "pseudo",
    ) -> None:
        super().__init__()
        self.lambdas: dict[str, float] = {
            "occ": lambda_occ,
            "sem": lambda_sem,
            "vfm": lambda_vfm,
            "depth": lambda_depth,
        }
        self.class_weighting = class_weights
        self.register_buffer("class_weight", make_class_weights(class_weights), persistent=False)

    def forward(
        self,
        outputs: QueryOutputs,
        occ: Float[Tensor, "b q"],
        sem: Int[Tensor, "b q"],
        vfm: Float[Tensor, "b q f"] | None = None,
        vfm_mask: Bool[Tensor, "b q"] | None = None,
        depth_logits: Float[Tensor, "b n_cams d h w"] | None = None,
        depth_target_m: Float[Tensor, "b n_cams h w"] | None = None,
        depth_bins_m: Float[Tensor, " d"] | None = None,
        camera_mask: Bool[Tensor, "b n_cams"] | None = None,
    ) -> LossOutput:
        """Compute the loss.

        Args:
            outputs: the decoder's ``occ_logit`` ``(b, q)``, ``sem_logits`` ``(b, q, 15)`` and
                (needed where the batch has VFM targets) ``vfm`` ``(b, q, d)``.
            occ: ``(b, q)`` 1 occupied / 0 free.
            sem: ``(b, q)`` trained ids, -1 = no target.
            vfm, vfm_mask: ``(b, q, d)`` targets and ``(b, q)`` where they are valid.
            depth_logits: ``(b, n, k, h, w)`` depth-bin logits per camera and feature cell.
            depth_target_m: ``(b, n, h, w)`` depth in metres, 0 = none.
            depth_bins_m: ``(k,)`` bin centres (targets use ``geometry.depth_to_bin``).
            camera_mask: ``(b, n)`` real cameras (padded ones give no depth target).

        Raises:
            ValueError: on a missing VFM head, shape mismatches, or partial depth/VFM arguments.
        """
        occ_logit = outputs.occ_logit
        sem_logits = outputs.sem_logits
        if occ_logit.ndim != 2:
            raise ValueError(
                f"QueryOccLoss: outputs.occ_logit must be (b, q), got {tuple(occ_logit.shape)}"
            )
        b, q = occ_logit.shape
        _expect("occ", occ, (b, q))
        _expect("sem", sem, (b, q))
        _expect("outputs.sem_logits", sem_logits, (b, q, NUM_TRAIN_CLASSES))
        zero = occ_logit.new_zeros(())  # for the detached per-sample values
        terms: dict[str, Tensor] = {}
        present: dict[str, bool] = {}
        per_sample: dict[str, Tensor] = {}
        sample_of_query = torch.arange(b, device=occ.device).unsqueeze(1).expand(b, q)

        # Occupancy: every query has a target.
        bce = F.binary_cross_entropy_with_logits(occ_logit, occ.to(occ_logit), reduction="none")
        present["occ"] = q > 0
        terms["occ"] = bce.mean() if q > 0 else zero_with_graph(occ_logit)
        per_sample["occ"] = bce.mean(dim=1) if q > 0 else zero.expand(b)

        # Semantics: only where a label exists, class-weighted mean.
        has_sem = sem >= 0
        present["sem"] = bool(has_sem.any())
        if present["sem"]:
            target = sem[has_sem]
            ce = F.cross_entropy(sem_logits[has_sem].float(), target, reduction="none")
            w = self.class_weight.to(ce)[target]
            terms["sem"] = (ce * w).sum() / w.sum()
            per_sample["sem"] = _per_sample_mean(ce.detach(), sample_of_query[has_sem], w, b)
        else:
            terms["sem"], per_sample["sem"] = zero_with_graph(sem_logits), zero.expand(b)

        # VFM distillation: L1 where a feature target exists and the model has a VFM head.
        if (vfm is None) != (vfm_mask is None):
            raise ValueError("QueryOccLoss: give 'vfm' and 'vfm_mask' together")
        has_vfm = None if vfm_mask is None else vfm_mask.bool()
        present["vfm"] = has_vfm is not None and bool(has_vfm.any())
        if present["vfm"]:
            pred = outputs.vfm
            if pred is None:
                raise ValueError(
                    "QueryOccLoss: outputs.vfm is missing (the batch has VFM targets): the "
                    "network has no VFM head (decoder.vfm_dim is 0)"
                )
            _expect("vfm_mask", has_vfm, (b, q))  # type: ignore[arg-type]
            _expect("vfm", vfm, (b, q, pred.shape[-1]))  # type: ignore[arg-type]
            _expect("outputs.vfm", pred, (b, q, vfm.shape[-1]))  # type: ignore[union-attr]
            l1 = (pred[has_vfm].float() - vfm[has_vfm].float()).abs().mean(dim=1)  # type: ignore[index]
            terms["vfm"] = l1.mean()
            per_sample["vfm"] = _per_sample_mean(
                l1.detach(), sample_of_query[has_vfm], torch.ones_like(l1), b
            )
        else:
            head = outputs.vfm
            terms["vfm"] = zero if head is None else zero_with_graph(head)
            per_sample["vfm"] = zero.expand(b)

        # Depth bins: CE per feature cell with a target, on real cameras only.
        depth_args = (depth_logits, depth_target_m, depth_bins_m)
        if any(a is not None for a in depth_args) and not all(a is not None for a in depth_args):
            raise ValueError(
                "QueryOccLoss: give depth_logits, depth_target_m and depth_bins_m together"
            )
        present["depth"] = False
        terms["depth"] = zero if depth_logits is None else zero_with_graph(depth_logits)
        per_sample["depth"] = zero.expand(b)
        if depth_logits is not None and depth_target_m is not None and depth_bins_m is not None:
            if depth_logits.ndim != 5:
                raise ValueError(
                    f"QueryOccLoss: depth_logits must be (b, n, k, h, w), got {tuple(depth_logits.shape)}"
                )
            n, _, h, w = depth_logits.shape[1:]
            _expect("depth_logits", depth_logits, (b, n, depth_bins_m.shape[0], h, w))
            if tuple(depth_target_m.shape[2:]) != (h, w):
                raise ValueError(
                    f"QueryOccLoss: depth targets are {tuple(depth_target_m.shape[2:])} cells per "
                    f"camera but the depth head predicts {(h, w)}: the data's "
                    "supervision.depth_stride must equal the network's encoder.feature_stride"
                )
            _expect("depth_target_m", depth_target_m, (b, n, h, w))
            valid = torch.isfinite(depth_target_m) & (depth_target_m > 0)
            if camera_mask is not None:
                _expect("camera_mask", camera_mask, (b, n))
                valid &= camera_mask.bool()[:, :, None, None]
            present["depth"] = bool(valid.any())
            if present["depth"]:
                target_bin = depth_to_bin(depth_target_m[valid], depth_bins_m.to(depth_target_m))
                logits = depth_logits.permute(0, 1, 3, 4, 2)[valid].float()
                ce_depth = F.cross_entropy(logits, target_bin, reduction="none")
                terms["depth"] = ce_depth.mean()
                sample_of_cell = torch.arange(b, device=valid.device)[
                    :, None, None, None
                ].expand_as(valid)
                per_sample["depth"] = _per_sample_mean(
                    ce_depth.detach(), sample_of_cell[valid], torch.ones_like(ce_depth), b
                )

        heads = [occ_logit, sem_logits, outputs.vfm, depth_logits]
        return weighted_loss(terms, present, per_sample, self.lambdas, heads, b)

    def extra_repr(self) -> str:
        lambdas = ", ".join(f"lambda_{k}={v}" for k, v in self.lambdas.items())
        return f"{lambdas}, class_weights={self.class_weighting!r}"


def weighted_loss(
    terms: dict[str, Tensor],
    present: dict[str, bool],
    per_sample: dict[str, Tensor],
    lambdas: dict[str, float],
    heads: list[Tensor | None],
    b: int,
) -> LossOutput:
    """The :class:`LossOutput` of unweighted ``terms`` (and their ``(b,)`` ``per_sample``
    values) weighted by ``lambdas``; when a term is not finite, ``total`` is an exact zero on
    every head of ``heads``."""
    weighted = {name: lambdas[name] * terms[name] for name in lambdas}
    stacked = torch.stack(list(weighted.values()))
    finite = bool(torch.isfinite(stacked).all())  # one host sync for all terms
    # Not finite: an empty slice's sum is an exact 0 with a grad_fn and zero gradients, even
    # when the logits themselves are NaN (0 * NaN would be NaN).
    total = stacked.sum() if finite else sum(zero_with_graph(h) for h in heads if h is not None)
    sample_total = sum(lambdas[name] * per_sample[name].detach().float() for name in lambdas)
    return LossOutput(
        total=total,
        terms=weighted,
        present=present,
        per_sample=torch.as_tensor(sample_total).expand(b).clone(),
        finite=finite,
    )


def _expect(name: str, value: Tensor, shape: tuple[int, ...]) -> None:
    if tuple(value.shape) != shape:
        raise ValueError(f"QueryOccLoss: {name} must have shape {shape}, got {tuple(value.shape)}")


def zero_with_graph(*heads: Tensor | None) -> Tensor:
    """An exact float32 0 connected to every given head (gradients all zero, never NaN)."""
    parts = [h.reshape(-1)[:0].float().sum() for h in heads if h is not None]
    if not parts:
        raise ValueError("zero_with_graph: no tensor given")
    return torch.stack(parts).sum()


def combine_losses(first: LossOutput, second: LossOutput) -> LossOutput:
    """The sum of two losses of one batch (their terms side by side). Not finite when either is:
    then ``total`` is an exact zero on both graphs (the finite one scaled by 0, the other is
    already such a zero)."""
    finite = first.finite and second.finite
    if finite:
        total = first.total + second.total
    else:
        total = sum(r.total if not r.finite else r.total * 0.0 for r in (first, second))
    return LossOutput(
        total=total,
        terms={**first.terms, **second.terms},
        present={**first.present, **second.present},
        per_sample=first.per_sample + second.per_sample,
        finite=finite,
    )
