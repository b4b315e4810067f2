"""The nuScenes-format ``Dataset``: one keyframe -> one :class:`QueryOccSample`.

Reads real nuScenes (trainval, mini) and simtown alike, from a :class:`NuScenesIndex`: the six
camera images of the keyframe (resized/cropped, intrinsics updated), every camera pose expressed
in the ego frame at t0 (the keyframe's LIDAR_TOP timestamp), the window's pseudo-labels from the
cache and/or its lidar sweeps for supervision, and for evaluation the Occ3D GT and the RayIoU
origins of the scene.
"""

from __future__ import annotations

import logging
import multiprocessing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final, Literal

import numpy as np
import torch
from torch import Tensor

from queryocc_pl.data.batch import BadSample, QueryOccSample
from queryocc_pl.data.image_transform import ResizeCrop, normalise, read_rgb
from queryocc_pl.data.keyframe_dataset import KeyframeDataset, pseudo_maps, sensor_to_ego_t0
from queryocc_pl.data.nuscenes_index import CameraInfo, KeyframeInfo, NuScenesIndex
from queryocc_pl.data.sampling import unpack_index
from queryocc_pl.occ3d import load_occ3d_labels, rayiou_origins_from_poses
from queryocc_pl.supervision.builder import (
    FrameObservation,
    SupervisionConfig,
)

log = logging.getLogger(__name__)

#: Errors of one sample's files (missing/corrupt image, lidar or pseudo-label entry, a size
#: mismatch) that ``on_bad_sample="skip"`` replaces; anything else is a bug and always raises.
BAD_SAMPLE_ERRORS: Final[tuple[type[Exception], ...]] = (OSError, ValueError)
#: Further items tried, in order, before a skip gives up (a whole run of bad files is a setup
#: problem, not a bad sample).
MAX_SUBSTITUTE_TRIES: Final[int] = 8


def read_nuscenes_lidar(path: Path) -> np.ndarray:
    """``(p, 3)`` float32 points of a ``.pcd.bin`` (5 float32 per point) in the sensor frame.

    Raises:
        FileNotFoundError: the file is missing.
        ValueError: naming the file, when it is empty or truncated (its size is not a positive
            multiple of 20 bytes = 5 float32 x, y, z, intensity, ring).
    """
    if not path.is_file():
        raise FileNotFoundError(f"lidar file is missing: {path}")
    size_bytes = path.stat().st_size
    if size_bytes == 0 or size_bytes % (5 * 4):
        raise ValueError(
            f"{path}: lidar file is {size_bytes} bytes; expected a positive multiple of 20 "
            "(5 float32 per point: x, y, z, intensity, ring) — empty or truncated"
        )
    raw = np.fromfile(path, dtype=np.float32)
    points = raw.reshape(-1, 5)[:, :3]
    return points[np.isfinite(points).all(axis=1)]


@dataclass(frozen=True)
class NuScenesSampleConfig:
    """Per-sample options of the dataset (the datamodule builds it from its arguments)."""

    image_hw: tuple[int, int] = (224, 704)
    supervision: SupervisionConfig = field(default_factory=SupervisionConfig)
    with_eval_targets: bool = False
    occ3d_root: str | None = None
    pseudolabel_root: str | None = None
    seed: int = 0
    min_lidar_range_m: float = 1.0  # drop returns from the ego vehicle's own body
    on_bad_sample: Literal["raise", "skip"] = "raise"
    max_bad_samples: int = 100
    #: with ``skip``: replace an unreadable item by the next readable one (training), or return a
    #: :class:`BadSample` marker that the collate drops (evaluation and prediction: a substitute
    #: would be evaluated twice)
    substitute_bad_samples: bool = True


class NuScenesDataset(KeyframeDataset):
    """Keyframes of a :class:`NuScenesIndex` as unified samples.

    Args:
        index: the split's keyframes.
        config: sample options.
        dataset_name: written to each sample's ``dataset`` key.
        items: keyframe indices served as items (default all); the rest of the index still
            provides temporal neighbours and RayIoU origins.
    """

    def __init__(
        self,
        index: NuScenesIndex,
        config: NuScenesSampleConfig,
        dataset_name: str = "nuscenes",
        items: list[int] | None = None,
    ) -> None:
        self.index = index
        self.items = list(range(len(index.keyframes))) if items is None else list(items)
        self.config = config
        self.dataset_name = dataset_name
        self.root = Path(index.dataroot)
        self._open_cache(config.pseudolabel_root)
        if config.on_bad_sample not in ("raise", "skip"):
            raise ValueError(
                f"on_bad_sample must be 'raise' or 'skip', got {config.on_bad_sample!r}"
            )
        # shared with DataLoader workers, so the main process (and the Throughput callback)
        # sees the count of every worker
        self._bad_samples = multiprocessing.Value("q", 0)

    def bad_sample_count(self) -> int:
        """Samples replaced so far because their files could not be read (all workers)."""
        return int(self._bad_samples.value)

    # ----------------------------------------------------------------------------- geometry
    def _frame(self, info: KeyframeInfo, t0: KeyframeInfo, t0_inv: np.ndarray) -> FrameObservation:
        sup = self.config.supervision
        cams = info.cameras
        frame = FrameObservation(
            time_s=(info.timestamp_us - t0.timestamp_us) * 1e-6,
            ego_SE3_cam=torch.stack(
                [sensor_to_ego_t0(t0_inv, c.global_SE3_ego, c.ego_SE3_cam) for c in cams]
            ),
            intrinsics=torch.from_numpy(np.stack([c.intrinsics for c in cams])).float(),
            image_hw=[(c.height_px, c.width_px) for c in cams],
            cam_time_s=torch.tensor([(c.timestamp_us - t0.timestamp_us) * 1e-6 for c in cams]),
        )
        # nuScenes-format caches are complete by construction: a recorded product must cover
        # every image
        pseudo_maps(self.cache, self.cache_products, sup, cams, frame, require_all=True)
        if sup.uses_lidar:
            points = read_nuscenes_lidar(self.root / info.lidar_filename)
            points = points[np.linalg.norm(points[:, :2], axis=1) > self.config.min_lidar_range_m]
            ego_t0_SE3_lidar = sensor_to_ego_t0(t0_inv, info.global_SE3_ego, info.ego_SE3_lidar)
            pts = torch.from_numpy(points).float()
            frame.lidar_points = pts @ ego_t0_SE3_lidar[:3, :3].T + ego_t0_SE3_lidar[:3, 3]
            frame.lidar_origin = ego_t0_SE3_lidar[:3, 3].clone()
            frame.lidar_time_s = frame.time_s
        return frame

    def _input_camera(self, cam: CameraInfo) -> tuple[Tensor, Tensor]:
        """Normalised, resized/cropped image and its intrinsics."""
        image = read_rgb(self.root / cam.filename)
        if image.shape[:2] != (cam.height_px, cam.width_px) and cam.height_px > 0:
            raise ValueError(
                f"{self.root / cam.filename}: image is {image.shape[1]}x{image.shape[0]} but the "
                f"tables say {cam.width_px}x{cam.height_px}"
            )
        h_out, w_out = self.config.image_hw
        transform = ResizeCrop.fit(image.shape[1], image.shape[0], w_out, h_out)
        intrinsics = transform.intrinsics(torch.from_numpy(cam.intrinsics).float())
        return normalise(transform.apply(image)), intrinsics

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
        raise RuntimeError(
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
            raise RuntimeError(
                f"{self.dataset_name}: {count} bad samples exceed max_bad_samples="
                f"{self.config.max_bad_samples}; last: {token}: {err}"
            ) from err
        return token

    def _reference_pose(self, info: KeyframeInfo) -> np.ndarray:
        return info.global_SE3_ego

    def _eval_fields(self, keyframe: int) -> dict[str, Tensor]:
        return self._eval_targets(keyframe) if self.config.with_eval_targets else {}

    def _eval_targets(self, i: int) -> dict[str, Tensor]:
        info = self.index.keyframes[i]
        occ3d_root = Path(self.config.occ3d_root) if self.config.occ3d_root else self.root / "gts"
        labels = load_occ3d_labels(occ3d_root / info.scene_name / info.token / "labels.npz")
        scene = [self.index.keyframes[j] for j in self.index.scene_keyframes(i)]
        origins = rayiou_origins_from_poses(
            info.index_in_scene,
            np.stack([k.global_SE3_ego for k in scene]),
            np.stack([k.ego_SE3_lidar for k in scene]),
        )
        return {
            "occ3d_semantics": torch.as_tensor(labels["semantics"], dtype=torch.uint8),
            "mask_camera": torch.as_tensor(labels["mask_camera"]).bool(),
            "ray_origins": torch.as_tensor(origins, dtype=torch.float64),
        }
