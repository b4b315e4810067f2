import torch

from queryocc_pl.geometry import OCC3D_GRID, VoxelGrid


def test_occ3d_grid_spec() -> None:
    assert OCC3D_GRID.shape == (200, 200, 16)
    assert OCC3D_GRID.upper_m == (40.0, 40.0, 5.4)
    centres = OCC3D_GRID.centres()
    assert centres.shape == (200, 200, 16, 3)
    torch.testing.assert_close(centres[0, 0, 0], torch.tensor([-39.8, -39.8, -0.8]))
    torch.testing.assert_close(centres[199, 199, 15], torch.tensor([39.8, 39.8, 5.2]))
    assert OCC3D_GRID.num_voxels == 640_000


def test_index_of_round_trips_centres_and_masks_outside() -> None:
    centres = OCC3D_GRID.centres().reshape(-1, 3)
    index, inside = OCC3D_GRID.index_of(centres)
    assert inside.all()
    expected = torch.stack(
        torch.meshgrid(*(torch.arange(n) for n in (200, 200, 16)), indexing="ij"), -1
    )
    assert torch.equal(index, expected.reshape(-1, 3))
    _, inside = OCC3D_GRID.index_of(
        torch.tensor([[40.0, 0.0, 0.0], [0.0, 0.0, -1.01], [0.0, 0.0, 5.39]])
    )
    assert inside.tolist() == [False, False, True]


def test_custom_grid() -> None:
    grid = VoxelGrid(lower_m=(0.0, 0.0, 0.0), voxel_size_m=0.5, shape=(2, 3, 4))
    assert grid.upper_m == (1.0, 1.5, 2.0)
