"""The sample assembly shared by every dataset: one keyframe and its window -> one sample.

A dataset (nuScenes, AV2, nuPlan) provides four hooks — the reference pose of a keyframe, a
:class:`FrameObservation` of any frame of the window expressed in ego t0, the input image of a
camera with its intrinsics, and optional evaluation fields — and this base class does the rest
identically for all of them: per-sample seeding from ``(seed, epoch, keyframe)``, the temporal
window, :func:`build_supervision`, the :class:`QueryOccSample`, and the handling of samples whose
files cannot be read (``on_bad_sample``).
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from queryocc_pl.data.batch import BadSample, QueryOccSample
from queryocc_pl.data.batch_fields import FIELDS
from queryocc_pl.data.image_transform import ResizeCrop, normalise, read_rgb, reduced_size
from queryocc_pl.data.sampling import unpack_index
from queryocc_pl.errors import InputFileMissingError, QueryOccInputError
from queryocc_pl.formats.pseudolabel_cache import PseudoLabelCache
from queryocc_pl.supervision.builder import SupervisionTargets, build_supervision
from queryocc_pl.supervision.config import SupervisionConfig
from queryocc_pl.supervision.frame import FrameObservation

log = logging.getLogger(__name__)


class BadSamplesError(QueryOccInputError, RuntimeError):
    """``on_bad_sample: skip`` gave up: more bad samples than ``max_bad_samples``, or a whole run
    of unreadable items (a ``RuntimeError``, as before, and an input error)."""


#: Errors of one sample's files (missing/corrupt image, lidar or pseudo-label entry, a size
#: mismatch) that ``on_bad_sample="skip"`` replaces; anything else is a bug and always raises.
BAD_SAMPLE_ERRORS: Final[tuple[type[Exception], ...]] = (OSError, ValueError)
#: Further items tried, in order, before a skip gives up (a whole run of bad files is a setup
#: problem, not a bad sample).
MAX_SUBSTITUTE_TRIES: Final[int] = 8


@dataclass(frozen=True)
class SampleConfig:
    """Per-sample options every keyframe dataset has (the datamodule builds them).

    Attributes:
        image_hw: network input ``(H, W)``.
        supervision: how queries are made.
        pseudolabel_root: the pseudo-label cache, or None.
        seed: seeds the per-sample query draws.
        min_lidar_range_m: drop returns nearer than this to their lidar (the ego's own body).
        on_bad_sample: ``raise`` stops at an unreadable sample; ``skip`` counts and logs it.
        max_bad_samples: with ``skip``, raise once more samples than this were unreadable.
        substitute_bad_samples: with ``skip``: replace an unreadable item by the next readable
            one (training), or return a :class:`BadSample` marker that the collate drops
            (evaluation and prediction: a substitute would be evaluated twice).
        depth_rays: rays of the input frame's lidar (else pseudo) points per sample for the
            depth figures (``depth_rays``; validation and test); 0 = none.
    """

    image_hw: tuple[int, int] = (224, 704)
    supervision: SupervisionConfig = field(default_factory=SupervisionConfig)
    pseudolabel_root: str | None = None
    seed: int = 0
    min_lidar_range_m: float = 1.0
    on_bad_sample: Literal["raise", "skip"] = "raise"
    max_bad_samples: int = 100
    substitute_bad_samples: bool = True
    depth_rays: int = 0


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
    """Attach the cache's maps of ``cams`` (objects with a ``filename``) to ``frame``, opened
    as :class:`~queryocc_pl.formats.pixel_maps.PixelMap` s (a shuffled cache reads only the drawn pixels).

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
        # opened, not read: the builder reads the pixels it draws (queryocc_pl.formats.pixel_maps)
        frame.depth_m.append(cache.open_depth(c.filename, hw) if sup.uses_pseudo else None)
        want_sem = sup.use_semantics and "semantics" in products
        want_sem = want_sem and (require_all or cache.has("semantics", c.filename))
        frame.semantics.append(cache.open_semantics(c.filename, hw) if want_sem else None)
        want_vfm = sup.use_vfm and "vfm" in products
        want_vfm = want_vfm and (require_all or cache.has("vfm", c.filename))
        frame.vfm.append(cache.read_vfm(c.filename, hw) if want_vfm else None)


def camera_frame(
    cams: Sequence[Any], t0_inv: np.ndarray, time_s: float, t0_us: int
) -> FrameObservation:
    """The camera part of a frame: ``cams`` (:class:`CameraInfo`: ``world_SE3_ego``, ``ego_SE3_cam``,
    ``intrinsics``, sizes and ``timestamp_us``) in the ego frame at t0, times relative to
    ``t0_us``."""
    return FrameObservation(
        time_s=time_s,
        ego_SE3_cam=torch.stack(
            [sensor_to_ego_t0(t0_inv, c.world_SE3_ego, c.ego_SE3_cam) for c in cams]
        ),
        intrinsics=torch.from_numpy(np.stack([c.intrinsics for c in cams])).float(),
        image_hw=[(c.height_px, c.width_px) for c in cams],
        cam_time_s=torch.tensor([(c.timestamp_us - t0_us) * 1e-6 for c in cams]),
    )


def read_camera_image(path: Path, cam: Any, recorded: str, reduction: int = 1) -> np.ndarray:
    """The ``(h, w, 3)`` RGB image of ``cam`` at ``path`` (decoded at ``1 / reduction``), checked
    against the size the dataset's metadata gives (``recorded`` says where: "the tables say
    1600x900"; a size of 0 there means unrecorded, not checked)."""
    image = read_rgb(path, reduction)
    if cam.height_px > 0:
        w, h = reduced_size(cam.width_px, cam.height_px, reduction)
        if image.shape[:2] != (h, w):
            stored_w, stored_h = image.shape[1] * reduction, image.shape[0] * reduction
            size = f"{image.shape[1]}x{image.shape[0]}"
            if reduction > 1:
                size = f"about {stored_w}x{stored_h} ({size} at 1/{reduction})"
            raise QueryOccInputError(f"{path}: image is {size} but {recorded}")
    return image


def supervision_fields(targets: SupervisionTargets) -> dict[str, Tensor | None]:
    """The sample keys the supervision makes: each row of the batch's field table with a
    ``source`` read from ``targets`` along that attribute path (``None`` where a step of it is,
    e.g. the ``render_*`` keys without render rays)."""
    out: dict[str, Tensor | None] = {}
    for row in FIELDS:
        if row.source is not None:
            value: Any = targets
            for attribute in row.source.split("."):
                value = None if value is None else getattr(value, attribute)
            out[row.name] = value
    return out


def sample_seed(seed: int, epoch: int, keyframe: int) -> int:
    """The query-generation seed of one keyframe in one epoch (same in every worker and rank)."""
    return (seed * 1_000_003 + epoch * 7919 + keyframe) % (2**63)


class KeyframeDataset(Dataset[QueryOccSample]):
    """Base of the keyframe datasets.

    Args:
        index: the split's keyframes (with ``keyframes`` and ``neighbour(i, offset)``).
        config: a :class:`SampleConfig` (or a subclass of it).
        dataset_name: written to each sample's ``dataset`` key (default the class's
            ``default_name``).
        items: keyframe indices served as items (default all); the rest of the index still
            provides temporal neighbours (and, for nuScenes, RayIoU origins).

    Subclasses set ``default_name`` and ``complete_cache`` and implement the hooks below.

    Raises:
        ValueError: an unknown ``on_bad_sample``, or the pseudo source without a cache.
    """

    #: provenance when none is given
    default_name: str = "keyframes"
    #: the index's attribute naming the folder its image and lidar file names are relative to
    root_field: str = "root"
    #: a recorded pseudo-label product must cover every image (nuScenes-format caches are
    #: complete by construction); otherwise images without one get no semantics / VFM
    complete_cache: bool = False

    def __init__(
        self,
        index: Any,
        config: SampleConfig,
        dataset_name: str | None = None,
        items: list[int] | None = None,
    ) -> None:
        self.index = index
        self.items = list(range(len(index.keyframes))) if items is None else list(items)
        self.config = config
        self.dataset_name = self.default_name if dataset_name is None else dataset_name
        self.root = Path(getattr(index, self.root_field))
        self._open_cache(config.pseudolabel_root)
        if config.on_bad_sample not in ("raise", "skip"):
            raise ValueError(
                f"on_bad_sample must be 'raise' or 'skip', got {config.on_bad_sample!r}"
            )
        # shared with DataLoader workers, so the main process (and the Throughput callback)
        # sees the count of every worker
        self._bad_samples = multiprocessing.Value("q", 0)

    def __len__(self) -> int:
        return len(self.items)

    def bad_sample_count(self) -> int:
        """Samples found unreadable so far (all workers)."""
        return int(self._bad_samples.value)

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
            raise QueryOccInputError(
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
            raise InputFileMissingError(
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

    def _frame_time(self, info: Any, t0: Any) -> tuple[float, int]:
        """Frame ``info``'s reference time minus t0's, in seconds, and t0 in microseconds (from
        the keyframes' ``timestamp_us``; AV2 times its keyframes by the lidar's nanoseconds)."""
        return (info.timestamp_us - t0.timestamp_us) * 1e-6, t0.timestamp_us

    def _add_lidar(self, frame: FrameObservation, info: Any, t0_inv: np.ndarray) -> None:
        """Set ``frame``'s lidar points, origin(s) and time (in ego t0) from ``info``'s sweep."""
        raise NotImplementedError

    def _read_image(self, cam: Any, recorded: str, reduction: int = 1) -> np.ndarray:
        """``cam``'s image under the dataset root, checked against the size ``recorded`` names
        (:func:`read_camera_image`)."""
        return read_camera_image(self.root / cam.filename, cam, recorded, reduction)

    def _resized_input(
        self, cam: Any, recorded: str, transform: ResizeCrop
    ) -> tuple[Tensor, Tensor]:
        """``cam``'s image through ``transform`` (decoded at its ``decode_reduction`` when the
        stored size is recorded), normalised, and the intrinsics that go with it."""
        image = self._read_image(cam, recorded, transform.decode_reduction)
        intrinsics = transform.intrinsics(torch.from_numpy(cam.intrinsics).float())
        return normalise(transform.apply(image)), intrinsics

    def _input_camera(self, cam: Any) -> tuple[Tensor, Tensor]:
        """Normalised, resized/cropped image ``(3, H, W)`` and its intrinsics ``(3, 3)``."""
        raise NotImplementedError

    def _eval_fields(self, keyframe: int, current: FrameObservation) -> dict[str, Tensor]:
        """Evaluation keys of the sample (Occ3D GT, RayIoU origins, lidar segmentation) from its
        keyframe index and its frame (cameras and maps in ego t0); none by default."""
        return {}

    # ----------------------------------------------------------------------------- sample
    def __getitem__(self, item: int | tuple[int, int]) -> QueryOccSample | BadSample:
        """The sample at ``item``.

        With ``on_bad_sample="skip"`` a sample whose files cannot be read is counted and, with
        ``substitute_bad_samples`` (training), replaced by the next readable item
        (deterministic: positions ``p+1, p+2, ...`` modulo the length, same epoch); without it
        (evaluation, prediction) a :class:`BadSample` marker is returned. Past
        ``max_bad_samples`` it raises.
        """
        position, epoch = unpack_index(item)
        if self.config.on_bad_sample == "raise":
            return self._sample(position, epoch)
        if not self.config.substitute_bad_samples:
            try:
                return self._sample(position, epoch)
            except BAD_SAMPLE_ERRORS as err:
                token = self._count_bad_sample(position, err)
                return BadSample(
                    dataset=self.dataset_name, token=token, error=f"{type(err).__name__}: {err}"
                )
        tries = min(MAX_SUBSTITUTE_TRIES, len(self.items) - 1)
        for attempt in range(tries + 1):
            candidate = (position + attempt) % len(self.items)
            try:
                return self._sample(candidate, epoch)
            except BAD_SAMPLE_ERRORS as err:
                self._count_bad_sample(candidate, err)
        raise BadSamplesError(
            f"{self.dataset_name}: items {position}..{position + tries} (mod {len(self.items)}) "
            "are all unreadable; check the dataroot and the pseudo-label cache"
        )

    def _count_bad_sample(self, position: int, err: Exception) -> str:
        """Count and log the unreadable item ``position``; its token. Raises past the limit."""
        with self._bad_samples.get_lock():
            self._bad_samples.value += 1
            count = self._bad_samples.value
        token = self.index.keyframes[self.items[position]].token
        action = "replaced" if self.config.substitute_bad_samples else "left out"
        log.warning(
            "%s: bad sample %s (item %d) %s, %d so far: %s",
            self.dataset_name,
            token,
            position,
            action,
            count,
            err,
        )
        if count > self.config.max_bad_samples:
            raise BadSamplesError(
                f"{self.dataset_name}: {count} bad samples exceed max_bad_samples="
                f"{self.config.max_bad_samples}; last: {token}: {err}"
            ) from err
        return token

    def _frame(self, info: Any, t0: Any, t0_inv: np.ndarray) -> FrameObservation:
        """Frame ``info`` of the window with its geometry in the ego frame of keyframe ``t0``:
        cameras, pseudo-label maps, and the lidar sweep when the supervision uses it."""
        sup = self.config.supervision
        time_s, t0_us = self._frame_time(info, t0)
        frame = camera_frame(info.cameras, t0_inv, time_s, t0_us)
        pseudo_maps(self.cache, self.cache_products, sup, info.cameras, frame, self.complete_cache)
        if sup.uses_lidar:
            self._add_lidar(frame, info, t0_inv)
            frame.lidar_time_s = frame.time_s
        return frame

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
            depth_rays=self.config.depth_rays,
        )
        return QueryOccSample(
            images=torch.stack(images),
            intrinsics=input_intrinsics,
            ego_SE3_cam=current.ego_SE3_cam,
            cam_time_s=current.cam_time_s.float(),
            **supervision_fields(targets),
            dataset=self.dataset_name,
            token=info.token,
            **self._eval_fields(i, current),
        )
