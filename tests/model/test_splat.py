"""BEV grid convention and the fast splat against the dense reference."""

from __future__ import annotations

import math

import pytest
import torch

from queryocc_pl.model.splat import (
    BEVGridSpec,
    splat_fast,
    splat_ranks,
    splat_reference,
    splat_to_grid,
)


def _make_points(n: int, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    xy_m = (torch.rand(2, n, 2, generator=generator) - 0.5) * 300.0  # well beyond ±40 m
    valid = torch.rand(2, n, generator=generator) > 0.3
    return xy_m, valid


def test_paper_grid_has_016m_cells_and_known_cell_indices() -> None:
    grid = BEVGridSpec(grid_size=625)
    assert grid.inner_cell_size_m == pytest.approx(0.16)
    xy_m = torch.tensor([0.0, 0.05, 39.99, -39.99, 1e4, -1e4, float("inf")])
    index = grid.cell_index(grid.to_unit(xy_m))
    # u = 0.8 * x / 40; cell = floor((u + 1) * 312.5)
    assert index.tolist() == [312, 312, 562, 62, 624, 0, 624]
    assert grid.cell_centres_unit()[312].item() == pytest.approx(0.0, abs=1e-6)


def test_log_cell_size_constant_inside_and_growing_outside() -> None:
    grid = BEVGridSpec(grid_size=625)
    log_size = grid.log_cell_size_m()
    assert log_size[312].item() == pytest.approx(math.log(0.16), abs=1e-5)
    assert log_size[63:562].max().item() == pytest.approx(math.log(0.16), abs=1e-5)
    assert bool((log_size[562:].diff() > 0).all())
    assert log_size[-1].item() > math.log(100.0)  # the border cell spans kilometres
    linear = BEVGridSpec(grid_size=100, contraction=False, range_m=40.0)
    assert torch.allclose(linear.log_cell_size_m(), torch.full((100,), math.log(0.8)))


def test_linear_grid_clamps_far_points_to_border() -> None:
    grid = BEVGridSpec(grid_size=100, contraction=False, range_m=40.0)
    index = grid.cell_index(grid.to_unit(torch.tensor([-500.0, -40.0, 0.0, 39.9, 500.0])))
    assert index.tolist() == [0, 0, 50, 99, 99]


def test_ranks_send_invalid_points_to_trash() -> None:
    grid = BEVGridSpec(grid_size=4, contraction=False, range_m=2.0)
    xy_m = torch.tensor(
        [[[-1.5, -1.5], [1.5, -0.5], [0.5, 1.5]], [[-1.5, 1.5], [0.0, 0.0], [9, 9]]]
    )
    valid = torch.tensor([[True, True, False], [True, True, True]])
    ranks = splat_ranks(xy_m, valid, grid)
    # cell = ix * 4 + iy, batch offset 16, trash = 32
    assert ranks.tolist() == [[0, 13, 32], [16 + 3, 16 + 10, 16 + 15]]


def test_fast_splat_equals_reference_values_and_gradients() -> None:
    grid = BEVGridSpec(grid_size=12)
    xy_m, valid = _make_points(500)
    ranks = splat_ranks(xy_m, valid, grid)
    features = torch.randn(2, 500, 5, dtype=torch.float64, requires_grad=True)
    fast = splat_to_grid(features, ranks, grid.grid_size)
    ref = splat_to_grid(features, ranks, grid.grid_size, reference=True)
    assert fast.shape == (2, 5, 12, 12)
    assert torch.allclose(fast, ref, atol=1e-5)
    weight = torch.randn_like(fast)
    (grad_fast,) = torch.autograd.grad((fast * weight).sum(), features)
    (grad_ref,) = torch.autograd.grad((ref * weight).sum(), features)
    assert torch.allclose(grad_fast, grad_ref, atol=1e-5)
    # Masked points get exactly zero gradient; the sum over cells is the sum over valid points.
    assert grad_fast[~valid].abs().max().item() == 0.0
    assert torch.allclose(fast.sum((2, 3)), (features * valid[..., None]).sum(1).float(), atol=1e-4)


def test_splat_of_known_points() -> None:
    features = torch.tensor([[1.0, 2.0], [10.0, 20.0], [100.0, 200.0]])
    ranks = torch.tensor([2, 2, 4])  # n_cells = 4: the last point is trash
    out = splat_fast(features, ranks, 4)
    assert out.tolist() == [[0.0, 0.0], [0.0, 0.0], [11.0, 22.0], [0.0, 0.0]]
    assert torch.equal(out, splat_reference(features, ranks, 4))
    assert splat_fast(features.bfloat16(), ranks, 4).dtype == torch.float32


def _loop_splat(
    xy_m: torch.Tensor, valid: torch.Tensor, features: torch.Tensor, n: int, range_m: float
) -> torch.Tensor:
    """Plain per-point loop of a linear ``n``-cell grid over ``[-range_m, range_m)`` that drops
    every point outside it (the original LSS): cell ``floor((x + range_m) / cell)``."""
    cell_m = 2.0 * range_m / n
    out = torch.zeros(xy_m.shape[0], features.shape[-1], n, n, dtype=torch.float64)
    for b in range(xy_m.shape[0]):
        for p in range(xy_m.shape[1]):
            x, y = (float(v) for v in xy_m[b, p])
            if not valid[b, p] or not (-range_m <= x < range_m and -range_m <= y < range_m):
                continue
            ix, iy = math.floor((x + range_m) / cell_m), math.floor((y + range_m) / cell_m)
            out[b, :, ix, iy] += features[b, p].double()
    return out


def test_linear_grid_drops_far_points_as_a_plain_loop() -> None:
    grid = BEVGridSpec(grid_size=10, contraction=False, range_m=40.0, out_of_range="drop")
    xy_m, valid = _make_points(400, seed=3)  # ±150 m: most points lie beyond ±40 m
    edges = torch.tensor([[[-40.0, 0.0], [40.0, 0.0], [39.99, -40.0], [0.0, 40.0]]]).expand(2, 4, 2)
    xy_m = torch.cat([xy_m, edges], dim=1)
    valid = torch.cat([valid, torch.ones(2, 4, dtype=torch.bool)], dim=1)
    features = torch.randn(2, xy_m.shape[1], 3)
    ranks = splat_ranks(xy_m, valid, grid)
    out = splat_to_grid(features, ranks, grid.grid_size)
    reference = _loop_splat(xy_m, valid, features, 10, 40.0)
    assert torch.allclose(out.double(), reference, atol=1e-5)
    inside = valid & ((xy_m >= -40.0) & (xy_m < 40.0)).all(-1)
    assert 0 < int(inside.sum()) < int(valid.sum())  # the test has points on both sides
    assert bool((ranks[~inside] == 2 * 100).all())  # far points go to the trash row
    # a far point changes no cell at all, not even the border
    moved = xy_m.clone()
    moved[0, 0] = torch.tensor([500.0, 3.0])
    far = splat_to_grid(features, splat_ranks(moved, valid, grid), 10)
    near = splat_to_grid(features[:, 1:], splat_ranks(moved[:, 1:], valid[:, 1:], grid), 10)
    assert torch.equal(far[0], near[0])
    # clamping (the default) keeps them, in the border cells
    clamped = BEVGridSpec(grid_size=10, contraction=False, range_m=40.0)
    kept = splat_to_grid(features, splat_ranks(xy_m, valid, clamped), 10)
    assert torch.allclose(kept.sum((2, 3)), (features * valid[..., None]).sum(1), atol=1e-4)


def test_contracted_grid_is_unchanged_by_drop() -> None:
    xy_m, valid = _make_points(500, seed=4)
    xy_m[0, :3] = torch.tensor([[1e4, -1e4], [179.0, 0.0], [-1e6, 5.0]])
    ranks = splat_ranks(xy_m, valid, BEVGridSpec(grid_size=12))
    assert torch.equal(ranks, splat_ranks(xy_m, valid, BEVGridSpec(12, out_of_range="drop")))
    with pytest.raises(ValueError, match="out_of_range"):
        BEVGridSpec(grid_size=12, out_of_range="wrap")
