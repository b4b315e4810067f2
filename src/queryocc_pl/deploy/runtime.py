"""The exported model without PyTorch: onnxruntime + NumPy (+ OpenCV for JPEGs, pyquaternion).

This module imports no torch, directly or through the package: besides the standard library,
NumPy, OpenCV, pyquaternion and onnxruntime, it imports only torch-free modules of
``queryocc_pl`` (``atomic_io``, ``errors``, ``deploy.sidecar``); ``tests/deploy`` runs it with
torch blocked.

What ``--data`` is (the decision): a **nuScenes-format dataroot** (``<dataroot>/<version>/*.json``
tables, the images under ``samples/``), as the demo's simtown world at ``data/simtown`` and real
nuScenes are. The nuScenes devkit and the datamodule import torch, so the tables are read here
with :mod:`json` and the same calibration maths: per keyframe the key-frame image of each camera
of the sidecar's camera order, its ``calibrated_sensor`` (intrinsics, ``ego_SE3_cam``) and
``ego_pose`` at the image time, expressed in the ego frame at the keyframe's ``LIDAR_TOP`` time
(float64, then float32), capture times relative to the sample's timestamp; images resized and
cropped as :class:`queryocc_pl.data.image_transform.ResizeCrop` does (JPEG DCT-scaled decode,
area resize, horizontally centred crop keeping the bottom) and normalised with the sidecar's
mean and std. ``tests/deploy/test_runtime.py`` checks these inputs equal, bit for bit, the
dataset's (:class:`~queryocc_pl.data.nuscenes_dataset.NuScenesDataset`). A split is a scene list
as the datamodule reads it (:func:`queryocc_pl.formats.nuscenes_splits.split_scenes`);
``--scenes`` names scenes directly.

Output: what ``queryocc-cli predict`` writes (:mod:`queryocc_pl.callbacks.prediction_writer`):
``<token>.npz`` with key ``pred`` (uint8 ``(200, 200, 16)`` Occ3D ids, 17 = free, ``[x, y, z]``)
and ``predict_report.json`` (``num_samples``, ``bad_samples``, ``bad_tokens``, ``tokens``), every
file written atomically, so ``queryocc-eval --pred-dir`` and ``queryocc-viz --pred-dir`` read
them unchanged.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import cv2
import numpy as np
import onnxruntime as ort

from queryocc_pl.atomic_io import atomic_path, atomic_write_text
from queryocc_pl.calibration import se3_from_translation_quaternion
from queryocc_pl.deploy.sidecar import DeploySidecar
from queryocc_pl.errors import (
    InputFileError,
    InputFileMissingError,
    InputRecordMissingError,
    QueryOccInputError,
)

log = logging.getLogger(__name__)

#: the prediction folder's report (``queryocc_pl.metrics.report.PREDICT_REPORT_NAME``; a test
#: keeps the two equal: that module imports torch)
PREDICT_REPORT_NAME: Final[str] = "predict_report.json"
#: the keyframe's reference sensor: t0 and the ego frame at t0 are its
LIDAR_CHANNEL: Final[str] = "LIDAR_TOP"
#: JPEG decode reductions (DCT scaling) as ``ResizeCrop.decode_reduction`` chooses them
_DECODE_FLAGS: Final[dict[int, int]] = {
    1: cv2.IMREAD_COLOR,
    2: cv2.IMREAD_REDUCED_COLOR_2,
    4: cv2.IMREAD_REDUCED_COLOR_4,
}


# ----------------------------------------------------------------------------- the tables
@dataclass(frozen=True)
class CameraRecord:
    """One key-frame camera image of a sample, as the tables give it.

    Attributes:
        filename: relative to the dataroot.
        width_px, height_px: the stored size (0 = not recorded).
        intrinsics: ``(3, 3)`` of the stored image, px.
        ego_SE3_cam: ``(4, 4)`` float64 camera -> ego.
        world_SE3_ego: ``(4, 4)`` float64 ego -> world at the image time.
        timestamp_us: capture time.
    """

    filename: str
    width_px: int
    height_px: int
    intrinsics: np.ndarray
    ego_SE3_cam: np.ndarray
    world_SE3_ego: np.ndarray
    timestamp_us: int


@dataclass(frozen=True)
class KeyframeRecord:
    """One keyframe: its token, scene, time, ego pose at t0 and its cameras in rig order."""

    token: str
    scene: str
    timestamp_us: int
    world_SE3_ego: np.ndarray
    cameras: tuple[CameraRecord, ...]


def _table(tables: Path, name: str) -> list[dict[str, Any]]:
    path = tables / f"{name}.json"
    if not path.is_file():
        raise InputFileMissingError(f"nuScenes table is missing: {path}")
    try:
        records = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise InputFileError(f"{path}: not a readable JSON table ({err})") from None
    if not isinstance(records, list):
        raise InputFileError(f"{path}: expected a JSON list of records")
    return records


def read_keyframes(
    dataroot: Path, version: str, scenes: Sequence[str], cameras: Sequence[str]
) -> list[KeyframeRecord]:
    """The keyframes of ``scenes`` (in scene order, then time order) with ``cameras``.

    Raises:
        InputFileMissingError: the tables folder or a table is missing.
        InputRecordMissingError: a scene, record or camera is missing (named).
    """
    tables = Path(dataroot) / version
    if not tables.is_dir():
        raise InputFileMissingError(f"nuScenes tables not found: {tables} does not exist")
    by_token = {
        name: {r["token"]: r for r in _table(tables, name)}
        for name in ("sample", "calibrated_sensor", "ego_pose", "sensor")
    }
    channel_of = {
        token: by_token["sensor"][calib["sensor_token"]]["channel"]
        for token, calib in by_token["calibrated_sensor"].items()
    }
    keyframe_data: dict[str, dict[str, dict[str, Any]]] = {}
    for record in _table(tables, "sample_data"):
        if record.get("is_key_frame"):
            channel = channel_of[record["calibrated_sensor_token"]]
            keyframe_data.setdefault(record["sample_token"], {})[channel] = record
    scene_table = {s["name"]: s for s in _table(tables, "scene")}
    out = []
    for name in scenes:
        if name not in scene_table:
            raise InputRecordMissingError(f"scene {name!r} is not in {tables / 'scene.json'}")
        token = scene_table[name]["first_sample_token"]
        while token:
            sample = by_token["sample"].get(token)
            if sample is None:
                raise InputRecordMissingError(f"sample {token} is not in {tables / 'sample.json'}")
            out.append(_keyframe(sample, name, keyframe_data.get(token, {}), by_token, cameras))
            token = sample["next"]
    return out


def _keyframe(
    sample: dict[str, Any],
    scene: str,
    data: dict[str, dict[str, Any]],
    by_token: dict[str, dict[str, dict[str, Any]]],
    cameras: Sequence[str],
) -> KeyframeRecord:
    token = sample["token"]
    missing = [c for c in (LIDAR_CHANNEL, *cameras) if c not in data]
    if missing:
        raise InputRecordMissingError(f"sample {token}: no key-frame sample_data for {missing}")

    def ego_pose(record: dict[str, Any]) -> np.ndarray:
        pose = by_token["ego_pose"][record["ego_pose_token"]]
        return se3_from_translation_quaternion(
            pose["translation"], pose["rotation"], f"ego_pose {pose['token']}"
        )

    records = []
    for channel in cameras:
        sd = data[channel]
        calib = by_token["calibrated_sensor"][sd["calibrated_sensor_token"]]
        what = f"sample {token} {channel} calibrated_sensor {calib['token']}"
        intrinsics = np.asarray(calib["camera_intrinsic"], dtype=np.float64)
        if intrinsics.shape != (3, 3) or not np.isfinite(intrinsics).all():
            raise QueryOccInputError(f"{what}: invalid camera_intrinsic {intrinsics.tolist()}")
        records.append(
            CameraRecord(
                filename=sd["filename"],
                width_px=int(sd.get("width") or 0),
                height_px=int(sd.get("height") or 0),
                intrinsics=intrinsics,
                ego_SE3_cam=se3_from_translation_quaternion(
                    calib["translation"], calib["rotation"], what
                ),
                world_SE3_ego=ego_pose(sd),
                timestamp_us=int(sd["timestamp"]),
            )
        )
    return KeyframeRecord(
        token=token,
        scene=scene,
        timestamp_us=int(sample["timestamp"]),
        world_SE3_ego=ego_pose(data[LIDAR_CHANNEL]),
        cameras=tuple(records),
    )


# ----------------------------------------------------------------------------- the inputs
def _fit(width_in: int, height_in: int, width_out: int, height_out: int) -> tuple[float, int, int]:
    """``ResizeCrop.fit``'s scale and crop (left, top) for one image."""
    scale = max(width_out / width_in, height_out / height_in)
    resized_w, resized_h = round(width_in * scale), round(height_in * scale)
    return scale, (resized_w - width_out) // 2, resized_h - height_out


def read_input_image(
    path: Path, camera: CameraRecord, image_hw: tuple[int, int]
) -> tuple[np.ndarray, float, int, int]:
    """The camera's image resized and cropped to ``image_hw``: ``(H, W, 3)`` uint8 RGB, and the
    scale and crop (left, top) px applied.

    Raises:
        InputFileError: the file is missing, cannot be decoded, or is not the recorded size.
    """
    height_out, width_out = image_hw
    if not path.is_file():
        raise InputFileMissingError(f"image file is missing: {path}")
    data = np.fromfile(path, dtype=np.uint8)
    known = camera.width_px > 0 and camera.height_px > 0
    reduction = 1
    if known:
        scale, _, _ = _fit(camera.width_px, camera.height_px, width_out, height_out)
        reduction = next((f for f in (4, 2) if scale * f <= 1.0), 1)
    decoded = cv2.imdecode(data, _DECODE_FLAGS[reduction]) if data.size else None
    if decoded is None:
        raise InputFileError(f"image file cannot be decoded (corrupt or not an image): {path}")
    if known:
        expected = (-(-camera.height_px // reduction), -(-camera.width_px // reduction))
        if decoded.shape[:2] != expected:
            raise InputFileError(
                f"{path}: image is {decoded.shape[1] * reduction}x{decoded.shape[0] * reduction} "
                f"but the tables say {camera.width_px}x{camera.height_px}"
            )
        width_in, height_in = camera.width_px, camera.height_px
    else:
        height_in, width_in = decoded.shape[:2]
    scale, left, top = _fit(width_in, height_in, width_out, height_out)
    rgb = cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)
    size = (round(width_in * scale), round(height_in * scale))
    resized = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    return resized[top : top + height_out, left : left + width_out], scale, left, top


def rig_inputs(
    keyframe: KeyframeRecord, dataroot: Path, sidecar: DeploySidecar
) -> dict[str, np.ndarray]:
    """The encoder graph's inputs for one keyframe, float32 and without the batch axis:
    ``images`` ``(n_cams, 3, H, W)``, ``intrinsics`` ``(n_cams, 3, 3)`` px, ``ego_SE3_cam``
    ``(n_cams, 4, 4)`` (camera -> ego at t0, metres) and ``cam_time_s`` ``(n_cams,)``."""
    image = sidecar.image
    image_hw = (int(image["height_px"]), int(image["width_px"]))
    mean = np.asarray(image["mean"], dtype=np.float32).reshape(3, 1, 1)
    std = np.asarray(image["std"], dtype=np.float32).reshape(3, 1, 1)
    t0_inv = np.linalg.inv(keyframe.world_SE3_ego)
    images, intrinsics, poses, times = [], [], [], []
    for camera in keyframe.cameras:
        rgb, scale, left, top = read_input_image(dataroot / camera.filename, camera, image_hw)
        chw = np.ascontiguousarray(rgb).transpose(2, 0, 1).astype(np.float32) / np.float32(255.0)
        images.append((chw - mean) / std)
        k = camera.intrinsics.astype(np.float32)
        k[0, :] = k[0, :] * np.float32(scale)
        k[1, :] = k[1, :] * np.float32(scale)
        k[0, 2] = k[0, 2] - np.float32(left)
        k[1, 2] = k[1, 2] - np.float32(top)
        intrinsics.append(k)
        poses.append((t0_inv @ camera.world_SE3_ego @ camera.ego_SE3_cam).astype(np.float32))
        times.append((camera.timestamp_us - keyframe.timestamp_us) * 1e-6)
    return {
        "images": np.stack(images),
        "intrinsics": np.stack(intrinsics),
        "ego_SE3_cam": np.stack(poses),
        "cam_time_s": np.asarray(times, dtype=np.float64).astype(np.float32),
    }


# ----------------------------------------------------------------------------- the model
def default_providers() -> list[str]:
    """CUDA where onnxruntime has it, then the CPU."""
    available = ort.get_available_providers()
    return [p for p in ("CUDAExecutionProvider", "CPUExecutionProvider") if p in available]


class DeployedModel:
    """The graphs of an export folder in onnxruntime sessions.

    Args:
        folder: the folder ``queryocc-export`` wrote (``deploy.json`` and the ``.onnx`` files).
        providers: onnxruntime execution providers (default :func:`default_providers`).
        threads: intra-op threads of each session (0 = onnxruntime's default).
        roles: the graphs to load (default all).
    """

    def __init__(
        self,
        folder: Path,
        providers: Sequence[str] | None = None,
        threads: int = 0,
        roles: Sequence[str] = ("encoder", "decoder", "voxels"),
    ) -> None:
        self.folder = Path(folder)
        self.sidecar = DeploySidecar.read(self.folder)
        self.providers = list(providers or default_providers())
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads
        self.sessions: dict[str, ort.InferenceSession] = {}
        for role in roles:
            path = self.folder / self.sidecar.graphs[role].file
            if not path.is_file():
                raise InputFileMissingError(f"--model {self.folder}: graph file missing: {path}")
            self.sessions[role] = ort.InferenceSession(
                str(path), sess_options=options, providers=self.providers
            )

    def _run(self, role: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        session = self.sessions[role]
        names = [o.name for o in session.get_outputs()]
        return dict(zip(names, session.run(names, feeds), strict=True))

    def encode(self, rig: dict[str, np.ndarray]) -> np.ndarray:
        """The BEV ``(b, c, X, Y)`` of batched encoder inputs (:func:`rig_inputs` stacked)."""
        self._check_rig(rig)
        dtypes = self.input_dtypes("encoder")
        feeds = {k: np.ascontiguousarray(v, dtype=dtypes[k]) for k, v in rig.items()}
        return self._run("encoder", feeds)["bev"]

    def decode(self, bev: np.ndarray, queries: np.ndarray) -> dict[str, np.ndarray]:
        """``occ_logit``, ``sem_logits`` (and ``vfm``) of ``(b, q, 4)`` queries."""
        dtype = self.input_dtypes("decoder")["queries"]
        return self._run("decoder", {"bev": bev, "queries": queries.astype(dtype)})

    def input_dtypes(self, role: str) -> dict[str, np.dtype]:
        """Each input of graph ``role`` and the dtype the sidecar records for it (a float16
        export takes float32 calibration and queries)."""
        return {spec.name: np.dtype(spec.dtype) for spec in self.sidecar.graphs[role].inputs}

    def voxels(self, bev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``occ_prob`` and uint8 Occ3D ``labels``, ``(b, 200, 200, 16)`` each."""
        out = self._run("voxels", {"bev": bev})
        return out["occ_prob"], out["labels"]

    def _check_rig(self, rig: dict[str, np.ndarray]) -> None:
        """Refuse inputs the graph was not exported for, naming the input and its axis."""
        for spec in self.sidecar.graphs["encoder"].inputs:
            if spec.name not in rig:
                raise QueryOccInputError(f"encoder input {spec.name!r} is missing")
            shape = rig[spec.name].shape
            if len(shape) != len(spec.shape) or any(
                isinstance(d, int) and d != s for d, s in zip(spec.shape, shape, strict=True)
            ):
                raise QueryOccInputError(
                    f"encoder input {spec.name!r}: shape {tuple(shape)} does not fit the "
                    f"exported {list(spec.shape)} (deploy.json)"
                )


# ----------------------------------------------------------------------------- predict
def spread(n: int, limit: int | None) -> list[int]:
    """``limit`` indices spread evenly over ``range(n)`` (as the datamodules' ``max_*_samples``)."""
    if limit is None or limit >= n:
        return list(range(n))
    if limit < 1:
        raise QueryOccInputError(f"--max-samples must be >= 1, got {limit}")
    return [i * n // limit for i in range(limit)]


def _batches(items: Sequence[Any], size: int) -> Iterator[Sequence[Any]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def write_prediction(path: Path, labels: np.ndarray) -> Path:
    """One Occ3D submission file (key ``pred``, uint8 ``[x, y, z]``), written atomically."""
    with atomic_path(path, suffix=".tmp.npz") as tmp:  # savez appends .npz to any other name
        np.savez_compressed(tmp, pred=np.asarray(labels, dtype=np.uint8))
    return path


def predict_folder(
    model: DeployedModel,
    dataroot: Path,
    version: str,
    scenes: Sequence[str],
    out_dir: Path,
    max_samples: int | None = None,
    batch_size: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Write ``<token>.npz`` for the keyframes of ``scenes`` and ``predict_report.json``; the
    report.

    The batch is ``batch_size`` keyframes (or the export's fixed batch). A keyframe whose image
    cannot be read raises (as ``predict`` with ``on_bad_sample: raise``).
    """
    from tqdm import tqdm

    sidecar = model.sidecar
    keyframes = read_keyframes(Path(dataroot), version, scenes, sidecar.cameras)
    if not keyframes:
        raise QueryOccInputError(f"scenes {list(scenes)} of {dataroot} have no keyframes")
    keyframes = [keyframes[i] for i in spread(len(keyframes), max_samples)]
    if sidecar.batch is not None:
        batch_size = sidecar.batch
    tokens: list[str] = []
    bar = tqdm(total=len(keyframes), desc="queryocc-export run", disable=not progress)
    for chunk in _batches(keyframes, batch_size):
        rigs = [rig_inputs(k, Path(dataroot), sidecar) for k in chunk]
        batch = {key: np.stack([r[key] for r in rigs]) for key in rigs[0]}
        if sidecar.batch is not None and len(chunk) < sidecar.batch:  # pad the last batch
            pad = sidecar.batch - len(chunk)
            batch = {k: np.concatenate([v, np.repeat(v[-1:], pad, 0)]) for k, v in batch.items()}
        _prob, labels = model.voxels(model.encode(batch))
        for keyframe, grid in zip(chunk, labels, strict=False):
            write_prediction(Path(out_dir) / f"{keyframe.token}.npz", grid)
            tokens.append(keyframe.token)
        bar.update(len(chunk))
    bar.close()
    report = {
        "num_samples": len(tokens),
        "bad_samples": 0,
        "bad_tokens": [],
        "tokens": sorted(set(tokens)),
    }
    atomic_write_text(Path(out_dir) / PREDICT_REPORT_NAME, json.dumps(report, indent=2))
    log.info("run: %d prediction(s) written to %s", len(tokens), out_dir)
    return report
