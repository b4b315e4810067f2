"""Dynamic convolution conditioned on the local contraction scale of the BEV grid.

A contracted BEV cell covers 0.16 m inside ±40 m and up to kilometres at the border, so one fixed
kernel cannot suit every cell. Each cell's log metric side length along x and y (relative to the
high-resolution cell, :meth:`BEVGridSpec.log_cell_size_m`) feeds a small MLP that outputs softmax
mixing weights over ``K`` depthwise 3x3 kernels (CondConv-style kernel mixing, but per cell rather
than per sample). Because convolution is linear in its kernel, mixing the ``K`` *outputs* with the
per-cell weights equals convolving with the per-cell mixed kernel; we compute it as one grouped
convolution with ``K * c`` outputs and a weighted sum. A 1x1 convolution mixes channels after.
The mixing weights depend only on the grid, not the batch, so they cost ``X * Y`` tiny MLP rows.
"""

from __future__ import annotations

import torch
from jaxtyping import Float
from torch import Tensor, nn

from queryocc_pl.model.splat import BEVGridSpec


def contraction_condition(grid: BEVGridSpec) -> Float[Tensor, "2 x y"]:
    """Per-cell (log size along x, log size along y) minus the high-resolution cell's log size."""
    log_size = grid.log_cell_size_m()
    inner = torch.log(torch.tensor(grid.inner_cell_size_m))
    relative = log_size - inner  # (n,): 0 inside the high-resolution region
    n = grid.grid_size
    return torch.stack([relative[:, None].expand(n, n), relative[None, :].expand(n, n)], dim=0)


class DynamicConv(nn.Module):
    """Depthwise 3x3 kernel mixing per cell by contraction scale, then a pointwise 1x1."""

    condition: Tensor

    def __init__(self, channels: int, grid: BEVGridSpec, n_kernels: int = 4, hidden: int = 16):
        super().__init__()
        self.channels = channels
        self.n_kernels = max(n_kernels, 1)
        self.register_buffer("condition", contraction_condition(grid), persistent=False)
        self.depthwise = nn.Conv2d(
            channels, channels * self.n_kernels, 3, padding=1, groups=channels, bias=False
        )
        self.mixer: nn.Module | None = None
        if self.n_kernels > 1:
            self.mixer = nn.Sequential(
                nn.Linear(2, hidden), nn.SiLU(), nn.Linear(hidden, self.n_kernels)
            )
        self.pointwise = nn.Conv2d(channels, channels, 1)

    def mixing_weights(self) -> Float[Tensor, "kernels x y"]:
        """Softmax weights over the ``K`` kernels for every cell."""
        if self.mixer is None:
            return self.condition.new_ones((1, *self.condition.shape[1:]))
        logits = self.mixer(self.condition.permute(1, 2, 0))  # (x, y, k)
        return logits.softmax(-1).permute(2, 0, 1)

    def forward(self, x: Float[Tensor, "b c x y"]) -> Float[Tensor, "b c x y"]:
        b, c, nx, ny = x.shape
        if (nx, ny) != tuple(self.condition.shape[1:]):
            raise ValueError(
                f"DynamicConv: BEV is {nx}x{ny} but the grid is {tuple(self.condition.shape[1:])}"
            )
        responses = self.depthwise(x).view(b, c, self.n_kernels, nx, ny)
        weights = self.mixing_weights().to(responses.dtype)
        return self.pointwise((responses * weights).sum(2))


def dynamic_conv_reference(module: DynamicConv, x: Float[Tensor, "b c x y"]) -> Tensor:
    """Plain per-cell evaluation: build each cell's mixed 3x3 kernel and apply it. Tiny inputs."""
    _b, c, nx, ny = x.shape
    k = module.n_kernels
    kernels = module.depthwise.weight.view(c, k, 3, 3)  # output channel j*k + i -> (j, i)
    weights = module.mixing_weights()  # (k, x, y)
    padded = nn.functional.pad(x, (1, 1, 1, 1))
    out = torch.zeros_like(x)
    for i in range(nx):
        for j in range(ny):
            kernel = (kernels * weights[:, i, j][None, :, None, None]).sum(1)  # (c, 3, 3)
            patch = padded[:, :, i : i + 3, j : j + 3]  # (b, c, 3, 3)
            out[:, :, i, j] = (patch * kernel).sum((-1, -2))
    return module.pointwise(out)
