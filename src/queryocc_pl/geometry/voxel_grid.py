"""The Occ3D-nuScenes voxel grid: 0.4 m voxels over [-40, 40]^2 x [-1, 5.4] m in the ego frame."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import torch
from jaxtyping import Float, Int
from torch import Tensor


@dataclass(frozen=True)
class VoxelGrid:
    """An axis-aligned voxel grid in the ego frame, indexed ``[ix, iy, iz]``.

    Attributes:
        lower_m: (x, y, z) of the grid's lower corner, metres.
        voxel_size_m: edge length of a voxel, metres.
        shape: number of voxels along x, y, z.
    """

    lower_m: tuple[float, float, float] = (-40.0, -40.0, -1.0)
    voxel_size_m: float = 0.4
    shape: tuple[int, int, int] = (200, 200, 16)

    def __post_init__(self) -> None:
        if len(self.lower_m) != 3 or len(self.shape) != 3:
            raise ValueError("VoxelGrid: lower_m and shape must have 3 entries")
        if not self.voxel_size_m > 0 or min(self.shape) <= 0:
            raise ValueError(
                f"VoxelGrid: invalid voxel size {self.voxel_size_m} or shape {self.shape}"
            )

    @cached_property
    def upper_m(self) -> tuple[float, float, float]:
        """(x, y, z) of the upper corner, metres."""
        return tuple(
            lo + n * self.voxel_size_m for lo, n in zip(self.lower_m, self.shape, strict=False)
        )  # type: ignore[return-value]

    @property
    def num_voxels(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    def centres(self, device: torch.device | str | None = None) -> Float[Tensor, "x y z 3"]:
        """Voxel centres in metres, ``centres[ix, iy, iz] = lower + (i + 0.5) * size``."""
        axes = [
            torch.arange(n, device=device, dtype=torch.float32) * self.voxel_size_m
            + lo
            + 0.5 * self.voxel_size_m
            for lo, n in zip(self.lower_m, self.shape, strict=False)
        ]
        return torch.stack(torch.meshgrid(*axes, indexing="ij"), dim=-1)

    def index_of(
        self, points_m: Float[Tensor, "*batch 3"]
    ) -> tuple[Int[Tensor, "*batch 3"], Tensor]:
        """Integer voxel index of each point and a mask of points inside the grid."""
        lower = torch.tensor(self.lower_m, dtype=points_m.dtype, device=points_m.device)
        index = torch.floor((points_m - lower) / self.voxel_size_m).long()
        shape = torch.tensor(self.shape, device=points_m.device)
        inside = ((index >= 0) & (index < shape)).all(dim=-1)
        return index, inside


#: The Occ3D-nuScenes grid used by every metric and by prediction export.
OCC3D_GRID = VoxelGrid()
