import math

import pytest
import torch

from queryocc_pl.geometry import depth_to_bin, log_linear_depth_bins, uniform_depth_bins


def _eq1(r: float, d_near: float = 40.0, d_far: float = 100.0, alpha: float = 0.3) -> float:
    return (1 - alpha) * d_near * (d_far / d_near) ** r + alpha * (d_near + r * (d_far - d_near))


@pytest.mark.parametrize("n_bins", [8, 32, 64, 118])
def test_log_linear_bins_end_at_d_far_and_infinity(n_bins: int) -> None:
    bins = log_linear_depth_bins(n_bins, d_min_m=1.0)
    assert bins.shape == (n_bins,)
    assert bins.dtype == torch.float32
    assert (bins.diff() > 0).all()
    assert bins[0].item() == pytest.approx(1.0)
    assert bins[-1].item() == 180.0
    assert bins[-2].item() == 100.0
    assert 40.0 in bins.tolist()


def test_log_linear_bins_are_continuous_at_d_near() -> None:
    bins = log_linear_depth_bins(64, d_min_m=1.0).double()
    i = bins.tolist().index(40.0)
    step_before = (bins[i] - bins[i - 1]).item()
    step_after = (bins[i + 1] - bins[i]).item()
    # the split is chosen so the uniform step matches the first eq. 1 step
    assert step_after / step_before == pytest.approx(1.0, abs=0.05)
    # uniform below d_near
    near_steps = bins[: i + 1].diff()
    assert torch.allclose(near_steps, torch.full_like(near_steps, step_before), atol=1e-4)


def test_far_segment_follows_equation_1() -> None:
    bins = log_linear_depth_bins(64, d_min_m=1.0)
    i = bins.tolist().index(40.0)
    far = bins[i:-1].double()
    r = torch.linspace(0, 1, far.numel(), dtype=torch.float64)
    expected = torch.tensor([_eq1(float(v)) for v in r], dtype=torch.float64)
    torch.testing.assert_close(far, expected, atol=1e-4, rtol=0)
    # alpha = 1 is linear spacing, alpha = 0 is geometric
    lin = log_linear_depth_bins(64, 1.0, alpha=1.0)
    j = lin.tolist().index(40.0)
    assert torch.allclose(
        lin[j:-1].diff(), lin[j:-1].diff()[0].expand(lin[j:-1].numel() - 1), atol=1e-4
    )
    geo = log_linear_depth_bins(64, 1.0, alpha=0.0).double()
    k = geo.tolist().index(40.0)
    ratios = geo[k + 1 : -1] / geo[k:-2]
    assert torch.allclose(ratios, ratios[0].expand_as(ratios), atol=1e-5)
    assert math.isclose(geo[-2].item(), 100.0)


def test_invalid_bins_raise() -> None:
    with pytest.raises(ValueError, match="n_bins"):
        log_linear_depth_bins(3, 1.0)
    with pytest.raises(ValueError, match="d_min_m"):
        log_linear_depth_bins(16, 50.0)


def test_uniform_bins_and_nearest_bin_lookup() -> None:
    bins = uniform_depth_bins(5, 1.0, 5.0)
    assert bins.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0]
    depth = torch.tensor([0.0, 1.2, 1.5, 2.49, 4.9, 300.0, -1.0])
    assert depth_to_bin(depth, bins).tolist() == [-1, 0, 1, 1, 4, 4, -1]
