import pytest
import torch

from queryocc_pl.geometry import contract, contraction_scale, uncontract

K_HR_M = 40.0
BETA = 0.8


def _hand_contract(x_m: float) -> float:
    """Eq. 2 evaluated by hand for one coordinate."""
    k = x_m / K_HR_M
    if abs(k) <= 1.0:
        return BETA * k
    return (1.0 if k > 0 else -1.0) * (1.0 - (1.0 - BETA) / abs(k))


@pytest.mark.parametrize(
    ("x_m", "expected"),
    [
        (0.0, 0.0),
        (20.0, 0.4),
        (40.0, 0.8),
        (-40.0, -0.8),
        (80.0, 0.9),
        (400.0, 0.98),
        (-400.0, -0.98),
        (1e6, 1.0 - 0.2 / 25000.0),
        (-1e6, -(1.0 - 0.2 / 25000.0)),
    ],
)
def test_contract_matches_equation_at_hand_computed_points(x_m: float, expected: float) -> None:
    got = contract(torch.tensor([x_m], dtype=torch.float64), K_HR_M, BETA).item()
    assert got == pytest.approx(expected, abs=1e-12)
    assert got == pytest.approx(_hand_contract(x_m), abs=1e-12)


def test_contract_is_continuous_and_monotone_at_the_border() -> None:
    eps = 1e-9
    x = torch.tensor([K_HR_M - eps, K_HR_M, K_HR_M + eps], dtype=torch.float64)
    u = contract(x)
    assert (u.diff() > 0).all()
    assert (u - BETA).abs().max() < 1e-9


def test_the_slope_jumps_from_beta_to_one_minus_beta_at_the_border() -> None:
    """What the module docstring says: continuous in value, not in slope (0.8 inside, 0.2 out)."""
    h = 1e-6
    x = torch.tensor([K_HR_M - 2 * h, K_HR_M - h, K_HR_M + h, K_HR_M + 2 * h], dtype=torch.float64)
    u = contract(x, K_HR_M, BETA)
    inside = (u[1] - u[0]).item() / h * K_HR_M
    outside = (u[3] - u[2]).item() / h * K_HR_M
    assert inside == pytest.approx(BETA, rel=1e-6)
    assert outside == pytest.approx(1.0 - BETA, rel=1e-5)


def test_round_trip_to_1e6() -> None:
    x = torch.cat(
        [
            torch.linspace(-400.0, 400.0, 2001, dtype=torch.float64),
            torch.tensor(
                [0.0, K_HR_M, -K_HR_M, 10 * K_HR_M, -10 * K_HR_M, 1e6, -1e6], dtype=torch.float64
            ),
        ]
    )
    back = uncontract(contract(x))
    rel = ((back - x).abs() / x.abs().clamp_min(1.0)).max().item()
    assert rel < 1e-6
    u = torch.linspace(-0.999, 0.999, 999, dtype=torch.float64)
    assert (contract(uncontract(u)) - u).abs().max().item() < 1e-12


def test_round_trip_float32_is_within_1e6_inside_100m() -> None:
    xy = torch.rand(1000, 2) * 200.0 - 100.0
    assert (uncontract(contract(xy)) - xy).abs().max().item() < 1e-4  # 1e-6 relative at 100 m


def test_infinity_and_range() -> None:
    u = contract(torch.tensor([float("inf"), -float("inf")]))
    assert u.tolist() == [1.0, -1.0]
    assert uncontract(torch.tensor([1.0, -1.0])).tolist() == [float("inf"), -float("inf")]
    with pytest.raises(ValueError, match="outside"):
        uncontract(torch.tensor([1.5]))


def test_gradients_are_finite_everywhere() -> None:
    x = torch.tensor([0.0, 10.0, 40.0, 41.0, -1e4], requires_grad=True)
    contract(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    assert x.grad[0].item() == pytest.approx(BETA / K_HR_M)
    # outside: d/dx [1 - (1-b) K / x] = (1-b) K / x^2
    assert x.grad[3].item() == pytest.approx((1 - BETA) * K_HR_M / 41.0**2, rel=1e-5)


def test_contraction_scale_is_inverse_slope() -> None:
    x = torch.tensor([0.0, 30.0, 80.0, 400.0], dtype=torch.float64)
    scale = contraction_scale(x)
    assert scale[0].item() == pytest.approx(K_HR_M / BETA)
    h = 1e-6
    numeric = 2 * h / (contract(x + h) - contract(x - h))
    torch.testing.assert_close(scale, numeric, rtol=1e-5, atol=0)


def test_invalid_parameters_raise() -> None:
    with pytest.raises(ValueError, match="beta"):
        contract(torch.zeros(1), beta=1.0)
    with pytest.raises(ValueError, match="k_hr_m"):
        contract(torch.zeros(1), k_hr_m=0.0)
