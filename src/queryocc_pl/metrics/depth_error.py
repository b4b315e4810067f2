"""Depth error of the predicted occupancy along the input frame's sensor rays: figures that need
no ground truth, as a torchmetrics ``Metric`` and its functional twin.

A dataset without Occ3D labels (Argoverse 2, nuPlan, a rig log) still has the input frame's
lidar, or its pseudo depth: each of those points ``p`` seen from sensor centre ``o`` is a ray
with a measured depth ``d = |p - o|``. The model's field is marched along the ray from ``o``
(``queryocc_pl.model.depth_march``) and its predicted depth is the first crossing of the
occupancy threshold (:func:`first_crossing`); a ray that crosses nowhere before
:data:`DEPTH_MAX_M` gets that range and is counted (``depth_no_crossing``). Then, over every
evaluated ray of the set (the standard monocular-depth figures of Eigen et al. 2014, "Depth Map
Prediction from a Single Image using a Multi-Scale Deep Network", NeurIPS):

* ``depth_abs_rel`` = mean of ``|d_pred - d| / d`` (lower is better);
* ``depth_delta1`` = share of rays with ``max(d_pred / d, d / d_pred) < 1.25``;
* ``depth_no_crossing`` = share of rays whose march found no crossing.

A ray is evaluated when its measured depth lies in ``(0, DEPTH_MAX_M]`` (0 marks padding; the
range cap is the KITTI convention of Eigen et al., 80 m). The state is three sums and two counts,
summed over the whole set and across processes (``dist_reduce_fx="sum"``), divided once at the
end: a ray counts once, wherever it was evaluated, never a mean of per-sample means.

Why march the decoder and not the Occ3D voxel grid that validation also predicts: the grid exists
only where Occ3D ground truth does (the datasets these figures are for have none), ends at
+-40 m and 5.4 m height (lidar and pseudo points reach further) and quantises depth to 0.4 m
voxels; the decoder is the model itself, continuous and unbounded. The march samples the field
every :data:`DEPTH_STEP_M` (0.2 m, the supervision's positive buffer ``delta_m``: an occupied
interval as long as the buffer the model is trained to fill always holds a sample) and places the
crossing by linear interpolation between the two samples around it.
"""

from __future__ import annotations

from typing import Any, Final

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor
from torchmetrics import Metric

#: Distance between the samples of the march along a ray, metres.
DEPTH_STEP_M: Final[float] = 0.2
#: The march's range and the largest evaluated depth, metres (Eigen et al.'s cap).
DEPTH_MAX_M: Final[float] = 80.0
#: The threshold of ``depth_delta1``: ``max(d_pred / d, d / d_pred) < 1.25``.
DELTA1_RATIO: Final[float] = 1.25
#: The figures of :func:`depth_error` / :meth:`DepthError.compute` that are logged, in order.
DEPTH_KEYS: Final[tuple[str, ...]] = ("depth_abs_rel", "depth_delta1", "depth_no_crossing")


def evaluated_rays(target_depth_m: Float[Tensor, "*batch"]) -> Bool[Tensor, "*batch"]:
    """Rays whose measured depth is evaluated: in ``(0, DEPTH_MAX_M]`` (0 = padding)."""
    return (target_depth_m > 0) & (target_depth_m <= DEPTH_MAX_M)


def first_crossing(
    prob: Float[Tensor, "*batch samp"], depths_m: Float[Tensor, " samp"], threshold: float
) -> tuple[Float[Tensor, "*batch"], Bool[Tensor, "*batch"]]:
    """Where each ray's occupancy first exceeds ``threshold``, from samples along it.

    The first sample ``i`` with ``prob[i] > threshold`` (the evaluator's occupied test) is the
    crossing; for ``i > 0`` the depth is interpolated linearly between samples ``i - 1`` and
    ``i`` to where the probability equals ``threshold``, for ``i = 0`` it is ``depths_m[0]``.

    Args:
        prob: occupancy probabilities at increasing depths along each ray.
        depths_m: the samples' depths, increasing, the same for every ray.
        threshold: the occupancy threshold.

    Returns:
        ``depth_m`` (the crossing's depth, ``depths_m[-1]`` where there is none) and ``crossed``.
    """
    depths_m = depths_m.to(prob.dtype).expand_as(prob)
    above = prob > threshold
    crossed = above.any(dim=-1)
    i = above.to(torch.int8).argmax(dim=-1, keepdim=True)  # the first True (0 when none)
    before = (i - 1).clamp(min=0)
    p_hi, p_lo = prob.gather(-1, i), prob.gather(-1, before)
    d_hi, d_lo = depths_m.gather(-1, i), depths_m.gather(-1, before)
    # p_lo <= threshold < p_hi wherever i > 0, so the fraction lies in [0, 1)
    fraction = ((threshold - p_lo) / (p_hi - p_lo).clamp(min=1e-12)).clamp(0, 1)
    depth = torch.where(i > 0, d_lo + fraction * (d_hi - d_lo), d_hi).squeeze(-1)
    return torch.where(crossed, depth, depths_m[..., -1]), crossed


def _depth_update(
    pred_depth_m: Float[Tensor, "*batch"],
    target_depth_m: Float[Tensor, "*batch"],
    crossed: Bool[Tensor, "*batch"],
) -> tuple[Float[Tensor, ""], Int[Tensor, ""], Int[Tensor, ""], Int[Tensor, ""]]:
    """The sums of one batch: ``(abs_rel_sum float64, delta1 int64, no_crossing int64, rays
    int64)`` over its evaluated rays."""
    if pred_depth_m.shape != target_depth_m.shape or crossed.shape != target_depth_m.shape:
        raise ValueError(
            "depth error: pred_depth_m, target_depth_m and crossed must have one shape, got "
            f"{tuple(pred_depth_m.shape)}, {tuple(target_depth_m.shape)}, {tuple(crossed.shape)}"
        )
    keep = evaluated_rays(target_depth_m)
    pred = pred_depth_m[keep].double()
    target = target_depth_m[keep].double()
    if bool((pred <= 0).any()):
        raise ValueError("depth error: predicted depths must be > 0 (the march starts past 0)")
    abs_rel = ((pred - target).abs() / target).sum()
    ratio = torch.maximum(pred / target, target / pred)
    delta1 = (ratio < DELTA1_RATIO).sum()
    no_crossing = (~crossed[keep]).sum()
    return abs_rel, delta1, no_crossing, keep.sum()


def _depth_compute(
    abs_rel_sum: Tensor, delta1: Tensor, no_crossing: Tensor, rays: Tensor
) -> dict[str, Tensor]:
    """The figures from the sums; NaN (undefined) when no ray was evaluated."""
    n = rays.double()
    return {
        "depth_abs_rel": abs_rel_sum.double() / n,
        "depth_delta1": delta1.double() / n,
        "depth_no_crossing": no_crossing.double() / n,
        "num_rays": rays,
    }


def depth_error(
    pred_depth_m: Float[Tensor, "*batch"],
    target_depth_m: Float[Tensor, "*batch"],
    crossed: Bool[Tensor, "*batch"],
) -> dict[str, Tensor]:
    """The depth figures of a set of rays in one call (the functional twin of
    :class:`DepthError`).

    Args:
        pred_depth_m: the predicted depth of each ray (:func:`first_crossing`), metres, > 0.
        target_depth_m: its measured depth, metres; rays outside ``(0, DEPTH_MAX_M]`` are left
            out (0 = padding).
        crossed: whether the march crossed the threshold (else ``pred_depth_m`` is the range).

    Returns:
        ``depth_abs_rel``, ``depth_delta1``, ``depth_no_crossing`` (float64 scalars, NaN
        without an evaluated ray) and ``num_rays`` (int64).
    """
    return _depth_compute(*_depth_update(pred_depth_m, target_depth_m, crossed))


class DepthError(Metric):
    """The depth figures accumulated over a dataset (module docstring); summed under DDP.

    Args:
        kwargs: passed to :class:`torchmetrics.Metric`.
    """

    is_differentiable = False
    higher_is_better = False  # of the first figure, abs rel
    full_state_update = False

    abs_rel_sum: Tensor
    delta1: Tensor
    no_crossing: Tensor
    num_rays: Tensor
    num_samples: Tensor

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.add_state("abs_rel_sum", torch.zeros((), dtype=torch.float64), dist_reduce_fx="sum")
        for name in ("delta1", "no_crossing", "num_rays", "num_samples"):
            self.add_state(name, torch.zeros((), dtype=torch.int64), dist_reduce_fx="sum")

    def update(self, pred_depth_m: Tensor, target_depth_m: Tensor, crossed: Tensor) -> None:
        """Add a batch: ``(b, rays)`` predicted and measured depths [m] and the crossings."""
        if target_depth_m.ndim != 2:
            raise ValueError(
                f"DepthError.update: expected (b, rays) depths, got {tuple(target_depth_m.shape)}"
            )
        abs_rel, delta1, no_crossing, rays = _depth_update(pred_depth_m, target_depth_m, crossed)
        self.abs_rel_sum += abs_rel.to(self.abs_rel_sum.device)
        self.delta1 += delta1.to(self.delta1.device)
        self.no_crossing += no_crossing.to(self.no_crossing.device)
        self.num_rays += rays.to(self.num_rays.device)
        self.num_samples += target_depth_m.shape[0]

    def compute(self) -> dict[str, Tensor]:
        """``depth_abs_rel``, ``depth_delta1``, ``depth_no_crossing``, ``num_rays`` and
        ``num_samples``."""
        result = _depth_compute(self.abs_rel_sum, self.delta1, self.no_crossing, self.num_rays)
        result["num_samples"] = self.num_samples
        return result


def format_depth(entry: dict[str, Any]) -> str:
    """The report's ``depth`` entry as one printed line (abs rel as a ratio, shares in
    percent)."""
    return (
        f"depth along the input frames' sensor rays ({entry['num_rays']} rays of "
        f"{entry['num_samples']} samples, {entry['step_m']:g} m steps to {entry['max_depth_m']:g} m): "
        f"abs rel {entry['depth_abs_rel']:.4f}, delta1 {100 * entry['depth_delta1']:.2f} %, "
        f"no crossing {100 * entry['depth_no_crossing']:.2f} %"
    )
