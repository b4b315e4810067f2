"""The ground-truth-free depth figures: the march's first crossings against exact depths of a
hand-made field and against a plain NumPy march, the figures against the NumPy formulas of
Eigen et al., and DDP-style merging."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest
import torch
from torch import Tensor

from queryocc_pl.metrics.depth_error import (
    DEPTH_MAX_M,
    DEPTH_STEP_M,
    DepthError,
    depth_error,
    evaluated_rays,
    first_crossing,
)
from queryocc_pl.model.depth_march import march_depths

#: The slab of :func:`_slab_occupancy`: occupied for x in [SLAB_NEAR_M, SLAB_FAR_M].
SLAB_NEAR_M, SLAB_FAR_M = 10.0, 14.0
#: Its probability ramps linearly over this width around each face (0.5 at the face).
RAMP_M = 2.0


def _slab_occupancy(queries: Tensor) -> Tensor:
    """A known field: probability ``0.5 + (distance inside the slab) / RAMP_M``, clipped to
    [0, 1]; linear across each face, so the interpolated crossing of 0.5 is exactly the face."""
    x = queries[..., 0].double()
    inside_m = torch.minimum(x - SLAB_NEAR_M, SLAB_FAR_M - x)
    return (0.5 + inside_m / RAMP_M).clamp(0, 1).float()


def _make_rays(origins: list[list[float]], directions: list[list[float]], depth_m: float) -> Tensor:
    """One sample's ``depth_rays`` rows: origins, unit directions, time 0, a measured depth."""
    o = torch.tensor(origins, dtype=torch.float32)
    u = torch.tensor(directions, dtype=torch.float32)
    u = u / u.norm(dim=1, keepdim=True)
    rays = torch.zeros(len(o), 8)
    rays[:, 0:3], rays[:, 3:6], rays[:, 7] = o, u, depth_m
    return rays


def _numpy_march(
    field: Callable[[np.ndarray], np.ndarray], rays: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray]:
    """The plain reference: every sample of every ray at once, origin free, first sample above
    the threshold, linear interpolation with the one before."""
    n = round(DEPTH_MAX_M / DEPTH_STEP_M)
    depths = (np.arange(0, n + 1, dtype=np.float64) * DEPTH_STEP_M).astype(np.float32)
    out_depth = np.full(rays.shape[:2], DEPTH_MAX_M, dtype=np.float64)
    out_crossed = np.zeros(rays.shape[:2], dtype=bool)
    for b in range(rays.shape[0]):
        for r in range(rays.shape[1]):
            o, u, t = rays[b, r, 0:3], rays[b, r, 3:6], rays[b, r, 6]
            points = o[None, :] + depths[1:, None] * u[None, :]
            queries = np.concatenate([points, np.full((n, 1), t)], axis=1)
            prob = np.concatenate([[0.0], field(queries)])
            above = np.nonzero(prob > threshold)[0]
            if len(above) == 0:
                continue
            i = above[0]
            fraction = (threshold - prob[i - 1]) / (prob[i] - prob[i - 1])
            out_depth[b, r] = depths[i - 1] + fraction * (depths[i] - depths[i - 1])
            out_crossed[b, r] = True
    return out_depth, out_crossed


def _blobs(queries: np.ndarray | Tensor) -> np.ndarray | Tensor:
    """A smooth field of three Gaussian blobs and a ground plane (numpy or torch alike)."""
    lib = torch if isinstance(queries, Tensor) else np
    centres = [(12.0, 3.0, 1.0, 4.0), (25.0, -6.0, 0.5, 6.0), (-8.0, 9.0, 2.0, 3.0)]
    total = 0.0
    for cx, cy, cz, scale in centres:
        d2 = (queries[..., 0] - cx) ** 2 + (queries[..., 1] - cy) ** 2 + (queries[..., 2] - cz) ** 2
        total = total + lib.exp(-d2 / scale**2)
    ground = 1.0 / (1.0 + lib.exp((queries[..., 2] + 1.5) * 4.0))  # occupied below z = -1.5 m
    return lib.clip(total + ground, 0.0, 1.0)


# ------------------------------------------------------------------ the march
def test_the_march_finds_the_faces_of_a_known_slab() -> None:
    rays = _make_rays(
        origins=[[0, 0, 1.8], [2, -3, 1.8], [0, 0, 1.8], [12, 0, 1.8], [0, 0, 1.8]],
        directions=[[1, 0, 0], [1, 0.5, 0.1], [-1, 0, 0], [1, 0, 0], [0, 1, 0]],
        depth_m=10.0,
    )[None]
    active = torch.tensor([[True, True, True, True, False]])
    depth, crossed = march_depths(_slab_occupancy, rays, active, threshold=0.5)
    u = rays[0, 1, 3:6].double()
    slanted = (SLAB_NEAR_M - 2.0) / float(u[0])  # the x = 10 m face along the slanted ray
    assert crossed.tolist() == [[True, True, False, True, False]]
    assert float(depth[0, 0]) == pytest.approx(SLAB_NEAR_M, abs=1e-4)
    assert float(depth[0, 1]) == pytest.approx(slanted, abs=1e-4)
    assert float(depth[0, 2]) == DEPTH_MAX_M  # away from the slab: the range, not crossed
    # starting inside the slab (probability 1 at the first sample): between origin and step 1
    assert 0.0 < float(depth[0, 3]) <= DEPTH_STEP_M
    assert float(depth[0, 4]) == DEPTH_MAX_M  # not active: not marched


def test_a_higher_threshold_crosses_deeper_inside_the_ramp() -> None:
    rays = _make_rays([[0, 0, 1.8]], [[1, 0, 0]], depth_m=10.0)[None]
    depth, _ = march_depths(_slab_occupancy, rays, torch.ones(1, 1, dtype=torch.bool), 0.7)
    # 0.5 + (x - 10) / 2 = 0.7 at x = 10.4 m
    assert float(depth[0, 0]) == pytest.approx(SLAB_NEAR_M + 0.2 * RAMP_M, abs=1e-4)


@pytest.mark.parametrize("steps_per_chunk", [1, 7, 25, 400])
def test_the_march_equals_a_plain_numpy_march(steps_per_chunk: int) -> None:
    generator = torch.Generator().manual_seed(0)
    b, r = 2, 40
    rays = torch.zeros(b, r, 8)
    rays[..., 0:2] = torch.rand(b, r, 2, generator=generator) * 10 - 5
    rays[..., 2] = 1.8
    direction = torch.randn(b, r, 3, generator=generator)
    direction[..., 2] = direction[..., 2].abs() * -0.2  # slightly downwards: many hit the ground
    rays[..., 3:6] = direction / direction.norm(dim=-1, keepdim=True)
    rays[..., 7] = 5.0
    active = torch.rand(b, r, generator=generator) > 0.2
    active[1, :] = True  # rows with different numbers of active rays
    depth, crossed = march_depths(_blobs, rays, active, 0.5, steps_per_chunk=steps_per_chunk)
    ref_depth, ref_crossed = _numpy_march(_blobs, rays.double().numpy(), 0.5)
    ref_depth[~active.numpy()] = DEPTH_MAX_M
    ref_crossed[~active.numpy()] = False
    assert 0 < ref_crossed.sum() < active.sum()  # both kinds of ray occur
    np.testing.assert_array_equal(crossed.numpy(), ref_crossed)
    np.testing.assert_allclose(depth.numpy(), ref_depth, rtol=0, atol=2e-4)


def test_first_crossing_interpolates_between_the_samples_around_it() -> None:
    prob = torch.tensor([[0.0, 0.2, 0.6, 0.9, 0.1], [0.0, 0.1, 0.2, 0.3, 0.4], [0.8, 0.9, 0, 0, 0]])
    depths = torch.tensor([0.0, 1.0, 2.0, 3.0, 4.0])
    depth, crossed = first_crossing(prob, depths, 0.5)
    assert crossed.tolist() == [True, False, True]
    assert float(depth[0]) == pytest.approx(1.75)  # 0.2 -> 0.6 crosses 0.5 at 3/4
    assert float(depth[1]) == 4.0  # none: the last depth
    assert float(depth[2]) == 0.0  # the first sample: its depth


# ------------------------------------------------------------------ the figures
def _numpy_figures(pred: np.ndarray, target: np.ndarray, crossed: np.ndarray) -> dict[str, float]:
    keep = (target > 0) & (target <= DEPTH_MAX_M)
    p, t = pred[keep].astype(np.float64), target[keep].astype(np.float64)
    return {
        "depth_abs_rel": float(np.mean(np.abs(p - t) / t)),
        "depth_delta1": float(np.mean(np.maximum(p / t, t / p) < 1.25)),
        "depth_no_crossing": float(np.mean(~crossed[keep])),
    }


def _make_depths(seed: int, b: int = 3, r: int = 64) -> tuple[Tensor, Tensor, Tensor]:
    generator = torch.Generator().manual_seed(seed)
    target = torch.rand(b, r, generator=generator) * 90.0  # some beyond the 80 m cap
    target[:, :5] = 0.0  # padding
    pred = target * torch.exp(torch.randn(b, r, generator=generator) * 0.3)
    crossed = torch.rand(b, r, generator=generator) > 0.1
    pred = torch.where(crossed, pred.clamp(min=0.1, max=DEPTH_MAX_M), DEPTH_MAX_M)
    return pred, target, crossed


def test_the_figures_equal_the_numpy_formulas() -> None:
    pred, target, crossed = _make_depths(1)
    result = depth_error(pred, target, crossed)
    expected = _numpy_figures(pred.numpy(), target.numpy(), crossed.numpy())
    for key, value in expected.items():
        assert float(result[key]) == pytest.approx(value, rel=1e-12), key
    assert int(result["num_rays"]) == int(evaluated_rays(target).sum())
    assert 0 < int(result["num_rays"]) < target.numel()  # padding and far rays left out
    assert 0.0 < float(result["depth_delta1"]) < 1.0


def test_a_perfect_prediction_scores_zero_error_and_full_delta1() -> None:
    target = torch.tensor([[2.0, 10.0, 50.0]])
    result = depth_error(target.clone(), target, torch.ones(1, 3, dtype=torch.bool))
    assert float(result["depth_abs_rel"]) == 0.0
    assert float(result["depth_delta1"]) == 1.0
    assert float(result["depth_no_crossing"]) == 0.0
    # d_pred = 1.25 d is outside delta1 (strict <), 1.2 d inside; abs rel their mean
    pred = torch.tensor([[2.5, 12.0, 50.0]])
    result = depth_error(pred, target, torch.ones(1, 3, dtype=torch.bool))
    assert float(result["depth_delta1"]) == pytest.approx(2 / 3)
    assert float(result["depth_abs_rel"]) == pytest.approx((0.25 + 0.2 + 0.0) / 3)


def test_no_evaluated_ray_is_undefined() -> None:
    result = depth_error(torch.ones(1, 2), torch.zeros(1, 2), torch.ones(1, 2, dtype=torch.bool))
    assert int(result["num_rays"]) == 0
    assert math.isnan(float(result["depth_abs_rel"]))


def test_merged_halves_equal_one_pass() -> None:
    pred, target, crossed = _make_depths(2, b=4)
    target[0, :30] = 0.0  # samples with different numbers of evaluated rays
    one_pass = DepthError()
    one_pass.update(pred, target, crossed)
    first, second = DepthError(), DepthError()
    first.update(pred[:1], target[:1], crossed[:1])
    second.update(pred[1:], target[1:], crossed[1:])
    # what DDP's sum reduction does: add the states
    for name in ("delta1", "no_crossing", "num_rays", "num_samples"):
        summed = getattr(first, name) + getattr(second, name)
        assert torch.equal(summed, getattr(one_pass, name)), name
        assert getattr(one_pass, name).dtype == torch.int64
    torch.testing.assert_close(first.abs_rel_sum + second.abs_rel_sum, one_pass.abs_rel_sum)
    first.merge_state(second)
    merged, full = first.compute(), one_pass.compute()
    for key in ("depth_abs_rel", "depth_delta1", "depth_no_crossing"):
        assert float(merged[key]) == pytest.approx(float(full[key]), rel=1e-12)
    assert int(full["num_samples"]) == 4
    # every ray counts once: not the mean of per-sample means
    per_sample = [
        float(depth_error(pred[i], target[i], crossed[i])["depth_abs_rel"]) for i in range(4)
    ]
    assert float(full["depth_abs_rel"]) != pytest.approx(np.mean(per_sample), rel=1e-9)


@pytest.mark.usefixtures("hand_checks")
def test_bad_inputs_raise_clear_errors() -> None:
    with pytest.raises(ValueError, match="must have one shape"):
        depth_error(torch.ones(1, 3), torch.ones(1, 2), torch.ones(1, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match="predicted depths must be > 0"):
        depth_error(torch.zeros(1, 2), torch.ones(1, 2), torch.ones(1, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"expected \(b, rays\)"):
        DepthError().update(torch.ones(3), torch.ones(3), torch.ones(3, dtype=torch.bool))
