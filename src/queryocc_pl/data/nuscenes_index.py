"""A compact, picklable index of nuScenes-format keyframes, built once from the devkit.

The devkit object of trainval holds gigabytes of tables; loader workers need only paths, poses
and calibration per keyframe. ``build_nuscenes_index`` extracts exactly that (as numpy arrays),
validating every pose and calibration on the way, so bad metadata fails at set-up with the token
named rather than as NaNs inside a training step.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from queryocc_pl.data.camera_info import (
    CameraInfo,
    nuscenes_record_name,
    se3_from_translation_quaternion,
)
from queryocc_pl.data.sequences import step_in_sequence
from queryocc_pl.errors import (
    InputFileError,
    InputFileMissingError,
    InputRecordMissingError,
    QueryOccInputError,
)
from queryocc_pl.formats.lidarseg_labels import lidarseg_train_table

NUSCENES_CAMERAS: Final[tuple[str, ...]] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)
LIDAR_CHANNEL: Final[str] = "LIDAR_TOP"


@dataclass(frozen=True)
class KeyframeInfo:
    """Everything a loader needs about one keyframe."""

    token: str
    scene_name: str
    index_in_scene: int
    timestamp_us: int
    lidar_filename: str
    ego_SE3_lidar: np.ndarray
    global_SE3_ego: np.ndarray  # ego pose at the lidar timestamp = the reference t0 pose
    cameras: tuple[CameraInfo, ...]
    lidarseg_filename: str | None = None


@dataclass
class NuScenesIndex:
    """Keyframes grouped by scene, in time order."""

    dataroot: str
    version: str
    keyframes: list[KeyframeInfo] = field(default_factory=list)
    scenes: dict[str, list[int]] = field(default_factory=dict)  # scene name -> keyframe indices
    #: ``(256,)`` lidarseg index -> trained id (-1 none) when the dataroot has nuScenes-lidarseg
    lidarseg_train_ids: np.ndarray | None = None

    def neighbour(self, index: int, offset: int) -> int | None:
        """Index of the keyframe ``offset`` steps away in the same scene, or None."""
        info = self.keyframes[index]
        return step_in_sequence(self.scenes[info.scene_name], info.index_in_scene, offset)

    def scene_keyframes(self, index: int) -> list[int]:
        return self.scenes[self.keyframes[index].scene_name]


def _record(nusc: Any, table: str, token: str, what: str) -> dict[str, Any]:
    """``nusc.get(table, token)``; a missing record raises naming ``what`` and the table file."""
    try:
        return nusc.get(table, token)
    except KeyError:
        raise QueryOccInputError(
            f"{what}: {table} record {token!r} is missing (expected in "
            f"{Path(nusc.dataroot) / nusc.version / f'{table}.json'})"
        ) from None


def _camera_info(nusc: Any, sd_token: str, sample_token: str) -> CameraInfo:
    sd = _record(nusc, "sample_data", sd_token, f"sample {sample_token} camera")
    what = f"sample {sample_token} sample_data {sd_token} ({sd['channel']})"
    calib = _record(nusc, "calibrated_sensor", sd["calibrated_sensor_token"], what)
    pose = _record(nusc, "ego_pose", sd["ego_pose_token"], what)
    return CameraInfo.from_nuscenes(sd, calib, pose, what, _tables(nusc))


def _tables(nusc: Any) -> Path:
    """The folder of the loaded version's tables, ``<dataroot>/<version>``."""
    return Path(nusc.dataroot) / nusc.version


def build_nuscenes_index(
    nusc: Any, scene_names: list[str] | None = None, cameras: tuple[str, ...] = NUSCENES_CAMERAS
) -> NuScenesIndex:
    """Index the keyframes of ``scene_names`` (all scenes if None) of a loaded ``NuScenes``.

    Raises:
        ValueError: a requested scene does not exist, a record (sample, LIDAR_TOP or camera
            sample_data, calibrated_sensor, ego_pose) is missing, or a pose/calibration is
            invalid; the message names the sample token and the missing record.
    """
    by_name = {scene["name"]: scene for scene in nusc.scene}
    if scene_names is None:
        scene_names = sorted(by_name)
    missing = [name for name in scene_names if name not in by_name]
    if missing:
        raise QueryOccInputError(
            f"{len(missing)} scene(s) of the split are not in {nusc.dataroot} ({nusc.version}): "
            f"{missing[:5]}{' ...' if len(missing) > 5 else ''}"
        )
    lidarseg = {rec["sample_data_token"]: rec["filename"] for rec in getattr(nusc, "lidarseg", [])}
    index = NuScenesIndex(dataroot=str(nusc.dataroot), version=str(nusc.version))
    tables = _tables(nusc)
    if lidarseg:
        index.lidarseg_train_ids = lidarseg_train_table(nusc.lidarseg_idx2name_mapping)
    for name in scene_names:
        scene = by_name[name]
        token = scene["first_sample_token"]
        indices: list[int] = []
        while token:
            sample = _record(nusc, "sample", token, f"scene {name}")
            what = f"sample {token} {LIDAR_CHANNEL}"
            # the devkit fills sample["data"] from the key-frame sample_data records
            if LIDAR_CHANNEL not in sample["data"]:
                raise QueryOccInputError(
                    f"sample {token}: no {LIDAR_CHANNEL} key-frame sample_data record (in "
                    f"{Path(nusc.dataroot) / nusc.version / 'sample_data.json'}); channels "
                    f"found: {sorted(sample['data'])}"
                )
            lidar_token = sample["data"][LIDAR_CHANNEL]
            lidar_sd = _record(nusc, "sample_data", lidar_token, what)
            calib = _record(nusc, "calibrated_sensor", lidar_sd["calibrated_sensor_token"], what)
            pose = _record(nusc, "ego_pose", lidar_sd["ego_pose_token"], what)
            missing_cams = [c for c in cameras if c not in sample["data"]]
            if missing_cams:
                raise QueryOccInputError(
                    f"sample {token}: no key-frame sample_data record for cameras {missing_cams}"
                )
            calib_of = nuscenes_record_name("calibrated_sensor", calib, tables)
            pose_of = nuscenes_record_name("ego_pose", pose, tables)
            indices.append(len(index.keyframes))
            index.keyframes.append(
                KeyframeInfo(
                    token=token,
                    scene_name=name,
                    index_in_scene=len(indices) - 1,
                    timestamp_us=int(sample["timestamp"]),
                    lidar_filename=lidar_sd["filename"],
                    ego_SE3_lidar=se3_from_translation_quaternion(
                        calib["translation"], calib["rotation"], f"{what} calibration ({calib_of})"
                    ),
                    global_SE3_ego=se3_from_translation_quaternion(
                        pose["translation"], pose["rotation"], f"{what} ego pose ({pose_of})"
                    ),
                    cameras=tuple(_camera_info(nusc, sample["data"][c], token) for c in cameras),
                    lidarseg_filename=lidarseg.get(lidar_token),
                )
            )
            token = sample["next"]
        index.scenes[name] = indices
    return index


def load_nuscenes(dataroot: str | Path, version: str) -> Any:
    """Load the devkit with a clear error for a wrong dataroot or version."""
    from nuscenes.nuscenes import NuScenes

    root = Path(dataroot)
    if not (root / version).is_dir():
        found = sorted(p.name for p in root.glob("v1.0-*")) if root.is_dir() else []
        raise InputFileMissingError(
            f"nuScenes tables not found: {root / version} does not exist "
            f"(dataroot {'exists' if root.is_dir() else 'does not exist'}; versions found: {found or 'none'})"
        )
    try:
        return NuScenes(version=version, dataroot=str(root), verbose=False)
    except KeyError as err:  # the devkit's reverse index meets a token no table holds
        token = str(err.args[0]) if err.args else "?"
        raise InputRecordMissingError(_dangling_token(root / version, token)) from None
    except json.JSONDecodeError as err:  # the devkit's json.load names no file
        raise InputFileError(_broken_table(root / version, err)) from None


def _broken_table(tables: Path, error: json.JSONDecodeError) -> str:
    """Which table of ``tables`` is not valid JSON, for the devkit's ``JSONDecodeError``."""
    for path in sorted(tables.glob("*.json")):
        try:
            json.loads(path.read_text())
        except json.JSONDecodeError as found:
            return (
                f"{path}: not valid JSON ({found.msg} at line {found.lineno} column {found.colno})"
            )
        except OSError:
            continue
    return f"{tables}: a table is not valid JSON ({error})"


def _dangling_token(tables: Path, token: str) -> str:
    """Which table record refers to ``token`` (missing from its table), for the devkit's bare
    ``KeyError``: ``"<tables>/sample_data.json: record R refers to sample_token 'T', which is
    not in <tables>/sample.json"``."""
    for path in sorted(tables.glob("*.json")):
        try:
            records = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        for record in records if isinstance(records, list) else []:
            if not isinstance(record, dict):
                continue
            key = next((k for k, v in record.items() if v == token and k.endswith("_token")), None)
            if key is not None:
                table = tables / f"{key.removesuffix('_token')}.json"
                return (
                    f"{path}: record {record.get('token')} refers to {key} {token!r}, "
                    f"which is not in {table}"
                )
    return f"{tables}: token {token!r} is referred to but in no table"
