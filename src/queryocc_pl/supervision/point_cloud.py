"""The labelled point cloud every supervision source produces and query generation consumes.

A :class:`PointCloud` is a set of surface observations: where a point was seen (``points_ego``),
from where (``origins_ego``, the sensor centre, so the free ray ``o -> p`` is known), when
(``time_s``), with which semantic label (``sem``, trained ids 0..14, -1 unknown) and, optionally,
which VFM feature (``vfm`` with its validity ``vfm_mask``). All geometry is in one ego frame; which
one is the caller's contract: the datasets hand the builder (:mod:`.builder`) every frame's
cameras and lidar already in ego t0, so the sources return ego-t0 clouds.

Dimension names: ``p`` points, ``d`` VFM feature width.

``time_s`` is relative (to the frame's capture or to t0), never an epoch: float32 cannot resolve
seconds at 1.7e9.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from queryocc_pl.classes import NUM_TRAIN_CLASSES, UNKNOWN_TRAIN_ID
from queryocc_pl.geometry import se3_apply


def _check_tensor(
    name: str, value: object, dtype: torch.dtype, shape: tuple[int | None, ...]
) -> None:
    """Raise a ``ValueError`` naming ``name`` unless ``value`` is a tensor of this dtype and shape."""
    if not isinstance(value, Tensor):
        raise ValueError(f"PointCloud.{name}: expected a torch.Tensor, got {type(value).__name__}")
    if value.dtype != dtype:
        raise ValueError(f"PointCloud.{name}: expected dtype {dtype}, got {value.dtype}")
    ok = value.ndim == len(shape) and all(
        s is None or s == v for s, v in zip(shape, value.shape, strict=True)
    )
    if not ok:
        wanted = ", ".join("?" if s is None else str(s) for s in shape)
        raise ValueError(f"PointCloud.{name}: expected shape ({wanted}), got {tuple(value.shape)}")


def gather_rows(values: Tensor, index: Tensor, out: Tensor | None = None) -> Tensor:
    """``values[index]`` along dim 0 for an int64 ``index``, optionally written into ``out``.

    On the CPU this goes through ``numpy.take``, several times faster than ``index_select`` for
    narrow float rows (measured 10 vs 50 ms for 800k rows of 8 floats, one thread, 2-core box);
    elsewhere (and for dtypes numpy lacks) ``index_select``. With ``out`` (a contiguous tensor of
    the result's shape) the rows are written in place, saving an allocation and a copy; the
    index must then be in range (it is clipped, not checked).
    """
    cpu_numpy = (
        values.device.type == "cpu" and values.dtype != torch.bfloat16 and not values.requires_grad
    )
    if not cpu_numpy:
        if out is None:
            return values.index_select(0, index.to(values.device))
        return torch.index_select(values, 0, index.to(values.device), out=out)
    if out is None:
        return torch.from_numpy(values.numpy().take(index.numpy(), axis=0))
    # mode="clip" lets numpy write straight into ``out`` (mode="raise" buffers it).
    np.take(values.numpy(), index.numpy(), axis=0, out=out.numpy(), mode="clip")
    return out


@dataclass(frozen=True)
class PointCloud:
    """Labelled 3D points with their sensor origins and capture times, in one ego frame.

    Attributes:
        points_ego: ``(p, 3)`` float32 observed surface points, metres.
        origins_ego: ``(p, 3)`` float32 sensor centre each point was observed from, metres.
        time_s: ``(p,)`` float32 capture time, seconds, relative (see module docstring).
        sem: ``(p,)`` int64 trained class id 0..14, -1 (``UNKNOWN_TRAIN_ID``) where unknown.
        vfm: ``(p, d)`` float32 VFM feature per point, or ``None`` when the source has none.
        vfm_mask: ``(p,)`` bool, where ``vfm`` is valid (e.g. lidar points seen by no camera have
            no feature); ``None`` when ``vfm`` is ``None``; defaults to all-true when ``vfm`` is
            given without it.
    """

    points_ego: Float[Tensor, "p 3"]
    origins_ego: Float[Tensor, "p 3"]
    time_s: Float[Tensor, " p"]
    sem: Int[Tensor, " p"]
    vfm: Float[Tensor, "p f"] | None = None
    vfm_mask: Bool[Tensor, " p"] | None = None

    def __post_init__(self) -> None:
        _check_tensor("points_ego", self.points_ego, torch.float32, (None, 3))
        p = self.points_ego.shape[0]
        _check_tensor("origins_ego", self.origins_ego, torch.float32, (p, 3))
        _check_tensor("time_s", self.time_s, torch.float32, (p,))
        _check_tensor("sem", self.sem, torch.int64, (p,))
        if p and bool(((self.sem < UNKNOWN_TRAIN_ID) | (self.sem >= NUM_TRAIN_CLASSES)).any()):
            bad = self.sem[(self.sem < UNKNOWN_TRAIN_ID) | (self.sem >= NUM_TRAIN_CLASSES)][
                0
            ].item()
            raise ValueError(
                f"PointCloud.sem: expected trained ids 0..{NUM_TRAIN_CLASSES - 1} or "
                f"{UNKNOWN_TRAIN_ID}, got {bad}"
            )
        if self.vfm is None:
            if self.vfm_mask is not None:
                raise ValueError("PointCloud.vfm_mask: given without PointCloud.vfm")
            return
        _check_tensor("vfm", self.vfm, torch.float32, (p, None))
        if self.vfm_mask is None:
            # Frozen dataclass: the default mask is filled in once, here.
            object.__setattr__(
                self, "vfm_mask", torch.ones(p, dtype=torch.bool, device=self.vfm.device)
            )
        _check_tensor("vfm_mask", self.vfm_mask, torch.bool, (p,))

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(
        cls, vfm_dim: int | None = None, device: torch.device | str | None = None
    ) -> PointCloud:
        """A cloud with no points (with a ``(0, vfm_dim)`` feature when ``vfm_dim`` is given)."""
        zeros3 = torch.zeros(0, 3, device=device)
        return cls(
            points_ego=zeros3,
            origins_ego=zeros3.clone(),
            time_s=torch.zeros(0, device=device),
            sem=torch.zeros(0, dtype=torch.int64, device=device),
            vfm=None if vfm_dim is None else torch.zeros(0, vfm_dim, device=device),
        )

    @staticmethod
    def concat(clouds: Sequence[PointCloud]) -> PointCloud:
        """Concatenate clouds expressed in the same frame (e.g. the pseudo and lidar union).

        If some clouds carry VFM features and others do not, the latter get zero features with
        ``vfm_mask`` false, so their points still supervise occupancy and semantics.

        Raises:
            ValueError: on an empty sequence or VFM features of different widths.
        """
        if not clouds:
            raise ValueError("PointCloud.concat: empty sequence of clouds")
        if len(clouds) == 1:
            return clouds[0]
        widths = {c.vfm.shape[1] for c in clouds if c.vfm is not None}
        if len(widths) > 1:
            raise ValueError(
                f"PointCloud.concat: VFM features of different widths {sorted(widths)}"
            )
        vfm = vfm_mask = None
        if widths:
            (width,) = widths
            vfm = torch.cat(
                [
                    c.vfm if c.vfm is not None else c.points_ego.new_zeros(len(c), width)
                    for c in clouds
                ]
            )
            vfm_mask = torch.cat(
                [
                    c.vfm_mask
                    if c.vfm_mask is not None
                    else torch.zeros(len(c), dtype=torch.bool, device=c.points_ego.device)
                    for c in clouds
                ]
            )
        return PointCloud(
            points_ego=torch.cat([c.points_ego for c in clouds]),
            origins_ego=torch.cat([c.origins_ego for c in clouds]),
            time_s=torch.cat([c.time_s for c in clouds]),
            sem=torch.cat([c.sem for c in clouds]),
            vfm=vfm,
            vfm_mask=vfm_mask,
        )

    # ------------------------------------------------------------------ operations
    def __len__(self) -> int:
        return self.points_ego.shape[0]

    @property
    def num_points(self) -> int:
        return len(self)

    @property
    def vfm_dim(self) -> int | None:
        return None if self.vfm is None else self.vfm.shape[1]

    def transform(self, dst_SE3_src: Float[Tensor, "4 4"]) -> PointCloud:
        """The same cloud in frame ``dst``: points AND origins move, times and labels do not."""
        if not isinstance(dst_SE3_src, Tensor) or tuple(dst_SE3_src.shape) != (4, 4):
            shape = (
                tuple(dst_SE3_src.shape) if isinstance(dst_SE3_src, Tensor) else type(dst_SE3_src)
            )
            raise ValueError(f"PointCloud.transform: expected dst_SE3_src (4, 4), got {shape}")
        transform = dst_SE3_src.to(self.points_ego)
        return replace(
            self,
            points_ego=se3_apply(transform, self.points_ego),
            origins_ego=se3_apply(transform, self.origins_ego),
        )

    def shift_time(self, time_shift_s: float) -> PointCloud:
        """The same cloud with ``time_s + time_shift_s`` (e.g. re-referenced from a frame to t0)."""
        return replace(self, time_s=self.time_s + time_shift_s)

    def select(self, mask_or_index: Tensor) -> PointCloud:
        """A sub-cloud: a ``(p,)`` bool mask or an int64 index (repeats allowed).

        Raises:
            ValueError: on a mask of the wrong length or a tensor of another dtype.
        """
        if not isinstance(mask_or_index, Tensor):
            raise ValueError(
                f"PointCloud.select: expected a bool mask or int64 index tensor, got "
                f"{type(mask_or_index).__name__}"
            )
        if mask_or_index.dtype == torch.bool:
            if tuple(mask_or_index.shape) != (len(self),):
                raise ValueError(
                    f"PointCloud.select: mask has shape {tuple(mask_or_index.shape)}, expected "
                    f"({len(self)},)"
                )
        elif mask_or_index.dtype not in (torch.int64, torch.int32) or mask_or_index.ndim != 1:
            raise ValueError(
                "PointCloud.select: expected a (p,) bool mask or a 1-D int64 index, got "
                f"{mask_or_index.dtype} {tuple(mask_or_index.shape)}"
            )
        key = mask_or_index
        if key.dtype == torch.bool:
            key = key.nonzero().squeeze(1)
        key = key.long()
        if key.numel() and (int(key.min()) < -len(self) or int(key.max()) >= len(self)):
            raise ValueError(f"PointCloud.select: index out of range for {len(self)} points")
        key = torch.where(key < 0, key + len(self), key)
        return PointCloud(
            points_ego=gather_rows(self.points_ego, key),
            origins_ego=gather_rows(self.origins_ego, key),
            time_s=gather_rows(self.time_s, key),
            sem=gather_rows(self.sem, key),
            vfm=None if self.vfm is None else gather_rows(self.vfm, key),
            vfm_mask=None if self.vfm_mask is None else gather_rows(self.vfm_mask, key),
        )

    def to(self, device: torch.device | str) -> PointCloud:
        """Move every tensor to ``device``."""
        return PointCloud(
            points_ego=self.points_ego.to(device),
            origins_ego=self.origins_ego.to(device),
            time_s=self.time_s.to(device),
            sem=self.sem.to(device),
            vfm=None if self.vfm is None else self.vfm.to(device),
            vfm_mask=None if self.vfm_mask is None else self.vfm_mask.to(device),
        )
