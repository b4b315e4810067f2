"""Import GaussianFlowOcc's published pseudo-labels (``queryocc-prep import gaussianflowocc``).

GaussianFlowOcc (Boeder et al., ICCV 2025; https://github.com/boschresearch/GaussianFlowOcc)
ships Metric3D depth (~550 GB) and GroundedSAM semantics (~276 GB) for nuScenes. Converting them
is a copy with three changes: one file per *sample* becomes one entry per *image*, the camera
axis is reordered, and the class ids are mapped to ours. Facts and where they come from:

* **Layout**: ``<root>/<scene_name>/<sample_token>.npy``, one file per keyframe, for both
  products. Source: ``tools/generate_m3d_nusc.py`` (``np.save(os.path.join(scene_path,
  sample_token + '.npy'), ...)`` with ``scene_path = target_path/scene['name']``),
  ``groundedsam/generate_grounded_sam.py`` (``os.path.join(save_path, scene, f'{token}.npy')``)
  and the reader ``GaussianFlowOcc_GeneratePseudoLabels`` in
  ``mmdet3d/datasets/pipelines/loading.py`` (``os.path.join(root, results['scene_name'],
  f"{frame['token']}.npy")``). Default folders ``data/metric_3d_nusc`` and
  ``data/grounded_sam_nusc`` (``configs/gaussianflowocc.py``).
* **Depth**: float16 ``(6, 900, 1600)`` metric z-depth in metres, clamped to ``[0, 300]``
  (``generate_m3d_nusc.py``: Metric3D ``metric3d_vit_large``, canonical depth times
  ``fx * s / 1000``, ``astype(np.float16)``). Camera order ``DEPTH_CAMERA_ORDER`` =
  ``cams = ['CAM_FRONT_LEFT', 'CAM_FRONT', 'CAM_FRONT_RIGHT', 'CAM_BACK_LEFT', 'CAM_BACK',
  'CAM_BACK_RIGHT']`` of that script (the same as the training config's ``data_config['cams']``,
  which is why the loader does not reorder depth).
* **Semantics**: int8 ``(6, 900, 1600)`` (``generate_grounded_sam.py``:
  ``mask.numpy().astype(np.int8)``, ``np.stack``). Camera order ``SEMANTICS_CAMERA_ORDER`` =
  ``camera_names = ['CAM_FRONT', 'CAM_FRONT_LEFT', 'CAM_BACK_LEFT', 'CAM_BACK', 'CAM_BACK_RIGHT',
  'CAM_FRONT_RIGHT']`` of that script (the loader's ``save_order``, which it reorders to the
  config's camera order). Values: the vocabulary index is mapped by ``nusc_v2_to_v1 =
  [0, 4, 10, 9, 3, 5, 2, 6, 7, 8, 1, 11, 12, 13, 14, 15, 16]``, so the stored ids are **Occ3D
  ids**: 1 barrier ... 16 vegetation, 12 other_flat (their "traffic-island"/"delimiter"
  prompts), and 0 = background ("sky" prompt, or a pixel no mask covers); a whole image is
  ``-1`` when GroundingDINO found no box (``np.ones((H, W)) * (-1)``).
  ``GFO_SEMANTIC_TO_TRAIN`` maps 1..16 through ``classes.OCC3D_TO_TRAIN`` and 0, 12 and -1 to
  255 = unknown.

Entries are written under each image's own relative path, exactly as our providers write them,
optionally resized (``--scale``, nearest neighbour for both products: no depth mixing at edges).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
from jaxtyping import UInt8

from queryocc_pl.classes import OCC3D_TO_TRAIN
from queryocc_pl.data.nuscenes_index import KeyframeInfo
from queryocc_pl.formats.pseudolabel_cache import UNKNOWN_SEMANTIC, PseudoLabelCache
from queryocc_pl.pseudolabels.images import PrepError, scaled_size
from queryocc_pl.pseudolabels.runner import ProductSpec, RunStats, run_resumable

GAUSSIANFLOWOCC_IMPORT_VERSION: Final[str] = "1"
DEPTH_CAMERA_ORDER: Final[tuple[str, ...]] = (
    "CAM_FRONT_LEFT",
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
)
SEMANTICS_CAMERA_ORDER: Final[tuple[str, ...]] = (
    "CAM_FRONT",
    "CAM_FRONT_LEFT",
    "CAM_BACK_LEFT",
    "CAM_BACK",
    "CAM_BACK_RIGHT",
    "CAM_FRONT_RIGHT",
)
#: Stored value -> our trained id; keys are GaussianFlowOcc's values -1..16 (Occ3D ids, -1 = none).
GFO_SEMANTIC_TO_TRAIN: Final[dict[int, int]] = {
    -1: UNKNOWN_SEMANTIC,
    **{
        occ3d: (OCC3D_TO_TRAIN[occ3d] if OCC3D_TO_TRAIN[occ3d] >= 0 else UNKNOWN_SEMANTIC)
        for occ3d in range(17)
    },
}


def semantic_lookup() -> UInt8[np.ndarray, " 256"]:
    """``(256,)`` table indexed by the stored int8 value viewed as uint8 (-1 -> 255)."""
    table = np.full(256, UNKNOWN_SEMANTIC, dtype=np.uint8)
    for value, train in GFO_SEMANTIC_TO_TRAIN.items():
        table[value & 0xFF] = train
    return table


def sample_file(root: Path, keyframe: KeyframeInfo) -> Path:
    """``<root>/<scene_name>/<sample_token>.npy``."""
    return root / keyframe.scene_name / f"{keyframe.token}.npy"


def _load(path: Path, what: str, num_cams: int, image_hw: tuple[int, int]) -> np.ndarray:
    try:
        array = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as err:
        raise PrepError(f"{path}: unreadable GaussianFlowOcc {what} file ({err})") from err
    if array.shape != (num_cams, *image_hw):
        raise PrepError(
            f"{path}: GaussianFlowOcc {what} has shape {array.shape}, expected ({num_cams}, {image_hw[0]}, {image_hw[1]})"
        )
    return array


class GaussianFlowOccImporter:
    """Converts one keyframe's GaussianFlowOcc files into per-image cache entries.

    Args:
        cache: destination.
        depth_dir: their ``metric_3d_nusc`` folder, or ``None`` to skip depth.
        semantics_dir: their ``grounded_sam_nusc`` folder, or ``None`` to skip semantics.
        scale: stored resolution relative to the image, in (0, 1].
        skip_missing: count a keyframe without files instead of failing.
    """

    def __init__(
        self,
        cache: PseudoLabelCache,
        depth_dir: str | Path | None,
        semantics_dir: str | Path | None,
        scale: float = 1.0,
        skip_missing: bool = False,
    ) -> None:
        if depth_dir is None and semantics_dir is None:
            raise PrepError("import gaussianflowocc: give --depth-dir and/or --semantics-dir")
        for flag, folder in (("--depth-dir", depth_dir), ("--semantics-dir", semantics_dir)):
            if folder is not None and not Path(folder).is_dir():
                raise PrepError(
                    f"{flag} {folder} is not a folder (GaussianFlowOcc's <root>/<scene>/<token>.npy)"
                )
        self.cache = cache
        self.depth_dir = Path(depth_dir) if depth_dir is not None else None
        self.semantics_dir = Path(semantics_dir) if semantics_dir is not None else None
        self.scale = scale
        self.skip_missing = skip_missing
        self.missing: list[str] = []
        self.table = semantic_lookup()

    @property
    def products(self) -> list[str]:
        return [
            p
            for p, d in (("depth", self.depth_dir), ("semantics", self.semantics_dir))
            if d is not None
        ]

    def specs(self) -> list[ProductSpec]:
        upstream = {"depth": "metric3d_vit_large", "semantics": "grounded_sam"}
        return [
            ProductSpec(
                product,
                "gaussianflowocc",
                GAUSSIANFLOWOCC_IMPORT_VERSION,
                {"upstream": upstream[product], "scale": self.scale},
            )
            for product in self.products
        ]

    def is_done(self, keyframe: KeyframeInfo) -> bool:
        return all(
            self.cache.has(p, cam.filename) for p in self.products for cam in keyframe.cameras
        )

    def _files(self, keyframe: KeyframeInfo) -> dict[str, Path] | None:
        files = {}
        for product, root in (("depth", self.depth_dir), ("semantics", self.semantics_dir)):
            if root is None:
                continue
            path = sample_file(root, keyframe)
            if not path.is_file():
                if self.skip_missing:
                    self.missing.append(str(path))
                    return None
                raise PrepError(
                    f"GaussianFlowOcc {product} file missing for sample {keyframe.token}: {path} "
                    "(pass --skip-missing to import what exists)"
                )
            files[product] = path
        return files

    def __call__(self, keyframe: KeyframeInfo) -> None:
        files = self._files(keyframe)
        if files is None:
            return
        cams = keyframe.cameras
        image_hw = (cams[0].height_px, cams[0].width_px)
        out_hw = scaled_size(*image_hw, self.scale)
        if "depth" in files:
            depth = _load(files["depth"], "depth", len(DEPTH_CAMERA_ORDER), image_hw)
            if not np.issubdtype(depth.dtype, np.floating):
                raise PrepError(
                    f"{files['depth']}: depth must be floating point, got {depth.dtype}"
                )
            for cam in cams:
                plane = depth[DEPTH_CAMERA_ORDER.index(cam.channel)].astype(np.float32)
                self.cache.write_depth(cam.filename, self._resize(plane, out_hw))
        if "semantics" in files:
            sem = _load(files["semantics"], "semantics", len(SEMANTICS_CAMERA_ORDER), image_hw)
            if not np.issubdtype(sem.dtype, np.integer):
                raise PrepError(f"{files['semantics']}: semantics must be integer, got {sem.dtype}")
            if sem.min() < -1 or sem.max() > 16:
                raise PrepError(
                    f"{files['semantics']}: values {int(sem.min())}..{int(sem.max())} outside "
                    "GaussianFlowOcc's -1..16 (Occ3D ids, -1 = no detection)"
                )
            for cam in cams:
                plane = self.table[
                    sem[SEMANTICS_CAMERA_ORDER.index(cam.channel)].astype(np.int64) & 0xFF
                ]
                self.cache.write_semantics(cam.filename, self._resize(plane, out_hw))

    @staticmethod
    def _resize(plane: np.ndarray, out_hw: tuple[int, int]) -> np.ndarray:
        if plane.shape == out_hw:
            return plane
        return cv2.resize(plane, (out_hw[1], out_hw[0]), interpolation=cv2.INTER_NEAREST)


def import_gaussianflowocc(
    cache: PseudoLabelCache,
    keyframes: list[KeyframeInfo],
    depth_dir: str | Path | None,
    semantics_dir: str | Path | None,
    scale: float = 1.0,
    skip_missing: bool = False,
    overwrite: bool = False,
    progress: bool = True,
) -> dict[str, Any]:
    """Import every keyframe's files; returns the run's counts plus the missing files."""
    for keyframe in keyframes:
        channels = sorted(c.channel for c in keyframe.cameras)
        if channels != sorted(DEPTH_CAMERA_ORDER):
            raise PrepError(f"sample {keyframe.token}: cameras {channels} are not nuScenes' six")
    importer = GaussianFlowOccImporter(cache, depth_dir, semantics_dir, scale, skip_missing)
    stats: RunStats = run_resumable(
        cache,
        importer.specs(),
        keyframes,
        importer.is_done,
        importer,
        overwrite=overwrite,
        desc="import gaussianflowocc",
        progress=progress,
    )
    return {
        **stats.as_dict(),
        "missing": len(importer.missing),
        "missing_files": importer.missing[:20],
    }
