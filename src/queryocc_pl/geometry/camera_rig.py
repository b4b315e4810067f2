"""``CameraRig``: the cameras of a batch as the network sees them, carried as one value.

The network's stages (encoder E, lift-contract-splat G) all need the same five per-camera tensors;
they travel together from the batch (:attr:`QueryOccBatch.cameras
<queryocc_pl.data.batch.QueryOccBatch.cameras>`) through :class:`~queryocc_pl.model.network.
QueryOccNetwork` to the encoder and the LCS, checked once here (av2's ``PinholeCamera`` is the
model: a frozen value of one camera's calibration; this is a batch of rigs of them).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from jaxtyping import Bool, Float
from torch import Tensor


@dataclass(frozen=True)
class CameraRig:
    """The network-input cameras of a batch (after resize/crop; padded cameras masked out).

    Attributes:
        images: ``(b, n_cams, 3, H, W)`` normalised input images.
        camera_mask: ``(b, n_cams)`` True for a real camera, False for padding (a batch mixing
            6-, 7- and 8-camera rigs).
        intrinsics: ``(b, n_cams, 3, 3)`` of the input images, px.
        ego_SE3_cam: ``(b, n_cams, 4, 4)`` camera -> ego at t0.
        cam_time_s: ``(b, n_cams)`` capture time minus t0.

    Raises:
        ValueError: naming the field, when a shape disagrees with ``images`` or the mask is not
            bool.
    """

    images: Float[Tensor, "b n_cams 3 H W"]
    camera_mask: Bool[Tensor, "b n_cams"]
    intrinsics: Float[Tensor, "b n_cams 3 3"]
    ego_SE3_cam: Float[Tensor, "b n_cams 4 4"]
    cam_time_s: Float[Tensor, "b n_cams"]

    def __post_init__(self) -> None:
        images = self.images
        if images.ndim != 5 or images.shape[2] != 3:
            raise ValueError(f"images: expected (b, n, 3, H, W), got {tuple(images.shape)}")
        b, n = images.shape[:2]
        expected = {
            "camera_mask": (b, n),
            "intrinsics": (b, n, 3, 3),
            "ego_SE3_cam": (b, n, 4, 4),
            "cam_time_s": (b, n),
        }
        for name, shape in expected.items():
            found = tuple(getattr(self, name).shape)
            if found != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {found}")
        if self.camera_mask.dtype != torch.bool:
            raise ValueError(
                f"camera_mask: expected dtype torch.bool, got {self.camera_mask.dtype}"
            )

    @property
    def batch_size(self) -> int:
        return int(self.images.shape[0])

    @property
    def num_cameras(self) -> int:
        """Camera slots per sample (padding included)."""
        return int(self.images.shape[1])

    @property
    def image_hw(self) -> tuple[int, int]:
        """Input ``(H, W)`` in pixels."""
        return int(self.images.shape[3]), int(self.images.shape[4])
