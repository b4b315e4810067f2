"""The sample assembly shared by every dataset: one keyframe and its window -> one sample.

A dataset (nuScenes, AV2, nuPlan) provides four hooks — the reference pose of a keyframe, a
:class:`FrameObservation` of any frame of the window expressed in ego t0, the input image of a
camera with its intrinsics, and optional evaluation fields — and this base class does the rest
identically for all of them: per-sample seeding from ``(seed, epoch, keyframe)``, the temporal
window, :func:`build_supervision`, and the :class:`QueryOccSample`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from queryocc_pl.data.batch import QueryOccSample
from queryocc_pl.data.sampling import unpack_index
from queryocc_pl.pseudolabels.cache import PseudoLabelCache
from queryocc_pl.supervision.builder import (
    FrameObservation,
    SupervisionConfig,
    build_supervision,
)

log = logging.getLogger(__name__)


def sensor_to_ego_t0(
    t0_inv: np.ndarray, world_SE3_ego: np.ndarray, ego_SE3_sensor: np.ndarray
) -> Tensor:
    """sensor -> ego t0, composed in float64 (world coordinates are kilometres) then cast."""
    return torch.from_numpy(t0_inv @ world_SE3_ego @ ego_SE3_sensor).float()


def pseudo_maps(
    cache: PseudoLabelCache | None,
    products: set[str],
    sup: SupervisionConfig,
    cams: Sequence[Any],
    frame: FrameObservation,
    require_all: bool = False,
) -> None:
    """Attach the cache's maps of ``cams`` (objects with a ``filename``) to ``frame``.

    Depth is required when the source uses pseudo-labels (a missing entry raises, naming it).
    ``products`` are the cache's recorded products, read once when the dataset is built rather
    than from the manifest for every frame. With ``require_all`` a recorded product must exist
    for every image (a missing entry raises); otherwise semantics and VFM features are taken for
    the images that have them and left ``None`` for the others, so a dataset with partial
    pseudo-labels still trains (their loss terms are masked).
    """
    if cache is None or not (sup.uses_pseudo or sup.use_semantics or sup.use_vfm):
        return
    for c in cams:
        # each map's shape is checked against its image (a foreign or transposed entry raises)
        hw = (c.height_px, c.width_px)
        frame.depth_m.append(cache.read_depth(c.filename, hw) if sup.uses_pseudo else None)
        want_sem = sup.use_semantics and "semantics" in products
        want_sem = want_sem and (require_all or cache.has("semantics", c.filename))
        frame.semantics.append(cache.read_semantics(c.filename, hw) if want_sem else None)
        want_vfm = sup.use_vfm and "vfm" in products
        want_vfm = want_vfm and (require_all or cache.has("vfm", c.filename))
        frame.vfm.append(cache.read_vfm(c.filename, hw) if want_vfm else None)


def sample_seed(seed: int, epoch: int, keyframe: int) -> int:
    """The query-generation seed of one keyframe in one epoch (same in every worker and rank)."""
    return (seed * 1_000_003 + epoch * 7919 + keyframe) % (2**63)


class KeyframeDataset(Dataset[QueryOccSample]):
    """Base of the keyframe datasets.

    Subclasses set ``index`` (with ``keyframes`` and ``neighbour(i, offset)``), ``items`` (the
    keyframe indices served), ``config`` (with ``seed``, ``image_hw`` and
    ``supervision``) and ``dataset_name``, call :meth:`_open_cache`, and implement the hooks
    below.
    """

    index: Any
    items: list[int]
    config: Any
    dataset_name: str
    cache: PseudoLabelCache | None
    cache_products: set[str]

    def __len__(self) -> int:
        return len(self.items)

    def _open_cache(self, pseudolabel_root: str | None) -> None:
        """Set ``cache`` and ``cache_products`` (the manifest is read here, once, not per frame).

        Raises:
            ValueError: the pseudo source without a ``pseudolabel_root``.
            FileNotFoundError: a cache that the supervision reads (pseudo depth, semantics or
                VFM features) without its ``manifest.json``: the manifest decides which products
                are used, so without it semantics would silently be off (0 labelled queries).
        """
        sup = self.config.supervision
        self.cache = PseudoLabelCache(pseudolabel_root) if pseudolabel_root is not None else None
        if sup.uses_pseudo and self.cache is None:
            raise ValueError(
                f"{self.dataset_name}: supervision source needs pseudo-labels but no "
                "pseudolabel_root was given"
            )
        if self.cache is None:
            self.cache_products = set()
            return
        wanted = [
            name
            for name, on in (
                (f"supervision.source={sup.source!r}", sup.uses_pseudo),
                ("supervision.use_semantics=true", sup.use_semantics),
                ("supervision.use_vfm=true", sup.use_vfm),
            )
            if on
        ]
        if wanted and not self.cache.manifest_path.is_file():
            raise FileNotFoundError(
                f"{self.dataset_name}: pseudo-label manifest {self.cache.manifest_path} is missing "
                f"({'the folder exists' if self.cache.root.is_dir() else 'the folder does not exist'}); "
                f"{', '.join(wanted)} read the cache at pseudolabel_root={str(self.cache.root)!r}. "
                "Point data.init_args.pseudolabel_root at a cache made by `queryocc-prep`, or "
                "turn those supervision settings off"
            )
        self.cache_products = self.cache.products()
        for product, on in (("semantics", sup.use_semantics), ("vfm", sup.use_vfm)):
            if on and product not in self.cache_products:
                log.warning(
                    "%s: supervision.use_%s is on but %s records no %r product: those targets "
                    "stay empty",
                    self.dataset_name,
                    product,
                    self.cache.manifest_path,
                    product,
                )

    # ----------------------------------------------------------------------------- hooks
    def _reference_pose(self, info: Any) -> np.ndarray:
        """``(4, 4)`` float64 world_SE3_ego of the keyframe at t0 (global or city frame)."""
        raise NotImplementedError

    def _frame(self, info: Any, t0: Any, t0_inv: np.ndarray) -> FrameObservation:
        """Frame ``info`` of the window with its geometry in the ego frame of keyframe ``t0``."""
        raise NotImplementedError

    def _input_camera(self, cam: Any) -> tuple[Tensor, Tensor]:
        """Normalised, resized/cropped image ``(3, H, W)`` and its intrinsics ``(3, 3)``."""
        raise NotImplementedError

    def _eval_fields(self, keyframe: int) -> dict[str, Tensor]:
        """Evaluation keys of the sample (Occ3D GT, RayIoU origins); none by default."""
        return {}

    # ----------------------------------------------------------------------------- sample
    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample:
        position, epoch = unpack_index(item)
        return self._sample(position, epoch)

    def _sample(self, position: int, epoch: int) -> QueryOccSample:
        i = self.items[position]
        info = self.index.keyframes[i]
        t0_inv = np.linalg.inv(self._reference_pose(info))
        generator = torch.Generator().manual_seed(sample_seed(self.config.seed, epoch, i))
        images, intrinsics = zip(*(self._input_camera(c) for c in info.cameras), strict=True)
        current = self._frame(info, info, t0_inv)
        frames = [current]
        for offset in self.config.supervision.offsets:
            j = self.index.neighbour(i, offset)
            if offset != 0 and j is not None:
                frames.append(self._frame(self.index.keyframes[j], info, t0_inv))
        input_intrinsics = torch.stack(intrinsics)
        targets = build_supervision(
            frames,
            current=0,
            input_ego_SE3_cam=current.ego_SE3_cam,
            input_intrinsics=input_intrinsics,
            input_hw=self.config.image_hw,
            config=self.config.supervision,
            generator=generator,
            where=f"{self.dataset_name} sample {info.token}",
        )
        return QueryOccSample(
            images=torch.stack(images),
            intrinsics=input_intrinsics,
            ego_SE3_cam=current.ego_SE3_cam,
            cam_time_s=current.cam_time_s.float(),
            queries=targets.queries,
            occ=targets.occ,
            sem=targets.sem,
            depth=targets.depth,
            vfm=targets.vfm,
            vfm_mask=targets.vfm_mask,
            dataset=self.dataset_name,
            token=info.token,
            **self._eval_fields(i),
        )
