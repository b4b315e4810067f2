"""Where ``queryocc-viz`` finds its keyframes: Occ3D folders, nuScenes tables, a config's data.

* Occ3D ground truth ``GTS/<scene>/<token>/labels.npz`` names the scenes and their tokens, but
  not the tokens' order. The order comes from the nuScenes-format tables ``sample.json`` and
  ``scene.json`` of ``--dataroot`` (or of the folder above ``GTS`` when it holds exactly one
  ``v1.0-*`` version, as simtown's does); without them the tokens are taken in name order and
  the page says so.
* A config (``--config``) gives the datamodule; its dataset's index knows each scene's
  keyframes in time order, and its samples carry the calibration (frustums), the network input
  (prediction on the fly) and the supervision. Only datasets indexed by scene (nuScenes format,
  simtown) are supported.
* A checkpoint (``--ckpt``) with the config gives the model (its class from the config, its
  hyper-parameters and weights from the checkpoint, as ``queryocc-cli test --ckpt_path`` does).
"""

from __future__ import annotations

import json
import re
import sys
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import torch

from queryocc_pl.cli.prediction_folder import index_ground_truth
from queryocc_pl.data.batch import QueryOccSample, collate_samples
from queryocc_pl.geometry.voxel_grid import OCC3D_GRID, VoxelGrid
from queryocc_pl.viz.rig_view import CameraRigView

#: dataset roles searched for a scene, in this order, when no ``--split`` is given
SPLIT_ORDER: Final[tuple[str, ...]] = ("val", "train", "test")
_SHOWN: Final[int] = 5


class VizInputError(ValueError):
    """An input of ``queryocc-viz`` is missing, malformed or inconsistent."""


def _listing(names: Sequence[str]) -> str:
    return ", ".join(names[:_SHOWN]) + (", ..." if len(names) > _SHOWN else "")


def index_gt_scenes(gt_root: Path) -> dict[str, dict[str, Path]]:
    """scene -> {token -> labels.npz}: ``queryocc-eval``'s index of ``gt_root/<scene>/<token>/
    labels.npz`` grouped by scene.

    Raises:
        EvaluationInputError: not a folder, no labels file in it, or a token under two scenes.
    """
    scenes: dict[str, dict[str, Path]] = {}
    for token, path in index_ground_truth(gt_root).items():
        scenes.setdefault(path.parent.parent.name, {})[token] = path
    return scenes


@dataclass(frozen=True)
class KeyframeTable:
    """Keyframe order from nuScenes-format tables: token -> (scene name, timestamp in us)."""

    source: Path
    samples: dict[str, tuple[str, int]]

    def scene_tokens(self, scene: str) -> list[str]:
        """The scene's tokens in time order."""
        tokens = [t for t, (s, _) in self.samples.items() if s == scene]
        return sorted(tokens, key=lambda t: self.samples[t][1])

    def order(self, tokens: Sequence[str]) -> list[str]:
        """``tokens`` in time order (unknown tokens last, by name)."""
        known = sorted((t for t in tokens if t in self.samples), key=lambda t: self.samples[t][1])
        return known + sorted(t for t in tokens if t not in self.samples)


def find_version_folder(dataroot: Path) -> Path | None:
    """The single ``v1.0-*`` folder of ``dataroot`` holding ``sample.json``, else None."""
    found = [p.parent for p in sorted(dataroot.glob("v1.0-*/sample.json"))]
    return found[0] if len(found) == 1 else None


def read_keyframe_table(version_folder: Path) -> KeyframeTable:
    """Read ``sample.json`` and ``scene.json`` of a nuScenes-format version folder.

    Raises:
        VizInputError: a table is missing, not JSON, or lacks a key.
    """
    tables = {}
    for name in ("sample", "scene"):
        path = version_folder / f"{name}.json"
        if not path.is_file():
            raise VizInputError(f"{path}: nuScenes table not found")
        try:
            tables[name] = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise VizInputError(f"{path}: not a JSON table ({err})") from err
    try:
        scene_names = {row["token"]: row["name"] for row in tables["scene"]}
        samples = {
            row["token"]: (scene_names.get(row["scene_token"], "?"), int(row["timestamp"]))
            for row in tables["sample"]
        }
    except (KeyError, TypeError, ValueError) as err:
        raise VizInputError(f"{version_folder}: sample/scene tables lack {err}") from err
    return KeyframeTable(version_folder, samples)


def keyframe_table(dataroot: Path | None, gt_root: Path | None) -> KeyframeTable | None:
    """The tables of ``--dataroot`` (required to exist when given), else of the folder above
    ``--gt-root`` when it holds exactly one version folder; None when there are none."""
    if dataroot is not None:
        folder = find_version_folder(dataroot)
        if folder is None:
            raise VizInputError(
                f"--dataroot {dataroot}: expected exactly one v1.0-*/sample.json in it"
            )
        return read_keyframe_table(folder)
    if gt_root is not None:
        folder = find_version_folder(gt_root.parent)
        if folder is not None:
            return read_keyframe_table(folder)
    return None


def select_keyframes(spec: str | None, count: int) -> list[int]:
    """Positions chosen by ``--keyframes``: a slice ``START:STOP[:STEP]`` or a list ``0,3,5``.

    Raises:
        VizInputError: a malformed spec, or one that selects nothing.
    """
    positions = list(range(count))
    if spec is None:
        return positions
    try:
        if ":" in spec:
            parts = [int(p) if p.strip() else None for p in spec.split(":")]
            if len(parts) > 3:
                raise ValueError(spec)
            chosen = positions[slice(*parts)]
        else:
            chosen = [positions[int(p)] for p in spec.split(",")]
    except (ValueError, IndexError) as err:
        raise VizInputError(
            f"--keyframes {spec!r}: expected START:STOP[:STEP] or a list like 0,3,5 of "
            f"positions in 0..{count - 1}"
        ) from err
    if not chosen:
        raise VizInputError(f"--keyframes {spec!r} selects none of the {count} keyframes")
    return chosen


# ----------------------------------------------------------------------------- config, model
def load_config_objects(
    configs: list[str], overrides: list[str], ckpt: str | None, device: str
) -> tuple[Any, Any | None]:
    """The config's datamodule and, with ``ckpt``, its model with the checkpoint's weights.

    The config is parsed by ``queryocc-cli``'s own parser (``cli_main(run=False)``), so every
    config that ``queryocc-cli`` takes works here; the trainer's logger is turned off (nothing
    is logged or written). Backbones are built without pretrained weights: the checkpoint
    replaces them, and without one only the data is used.
    """
    from queryocc_pl.cli.main import cli_main
    from queryocc_pl.model.pretrained import skip_pretrained_weights

    for path in configs:
        if not Path(path).is_file():
            raise VizInputError(f"--config {path}: file not found")
    if ckpt is not None and not Path(ckpt).is_file():
        raise VizInputError(f"--ckpt {ckpt}: file not found")
    args = [f"--config={c}" for c in configs]
    args += [f"--{o.removeprefix('--')}" for o in overrides]
    args += ["--trainer.logger=false", "--trainer.enable_progress_bar=false"]
    with skip_pretrained_weights():
        # LightningCLI warns when it is given args while sys.argv holds this command's own
        argv, sys.argv = sys.argv, sys.argv[:1]
        try:
            cli = cli_main(args, run=False)
        finally:
            sys.argv = argv
        model = None
        if ckpt is not None:
            try:
                model = type(cli.model).load_from_checkpoint(ckpt, map_location=device)
            except Exception as err:  # a torch/Lightning load error: name the file
                raise VizInputError(f"--ckpt {ckpt}: cannot be loaded ({err})") from err
            model.eval()
    return cli.datamodule, model


@dataclass
class SceneDataset:
    """A dataset of the config whose items are one scene's keyframes, in time order."""

    dataset: Any
    role: str
    tokens: list[str]
    scene: str  # the scene's (or log's) name


def scene_table(dataset: Any) -> dict[str, list[int]]:
    """The dataset's scenes, each a list of keyframe indices in time order: a nuScenes index's
    ``scenes``, or the logs of a log dataset (Argoverse 2, nuPlan, rig logs: ``index.logs``)."""
    index = getattr(dataset, "index", None)
    for name in ("scenes", "logs"):
        table = getattr(index, name, None)
        if isinstance(table, dict):
            return table
    raise VizInputError(
        f"{type(dataset).__name__}: the viewer needs a dataset indexed by scene or log "
        "(index.scenes or index.logs)"
    )


def scene_names_of(dataset: Any) -> list[str]:
    return list(scene_table(dataset))


def scene_dataset(
    datamodule: Any,
    scene: str | None,
    split: str | None,
    predictions: Collection[str] | None = None,
) -> SceneDataset:
    """The config's dataset holding ``scene``, with its items set to that scene's keyframes (the
    dataset is this command's own). Without ``scene``: the first scene of the first role
    searched, or with ``predictions`` (tokens) the first scene (natural order) that has one.

    Raises:
        VizInputError: no searched split holds the scene (or a scene with a prediction).
    """
    roles = [split] if split else list(SPLIT_ORDER)
    seen: list[str] = []
    for role in roles:
        try:
            dataset = datamodule.build_dataset(role)
        except (ValueError, OSError, RuntimeError) as err:
            if split:
                raise VizInputError(f"--split {split}: the config's data fails: {err}") from err
            continue
        names = scene_names_of(dataset)
        seen += names
        chosen = scene if scene is not None else (names[0] if names else None)
        if scene is None and predictions is not None:
            tokens_of = {
                name: [dataset.index.keyframes[i].token for i in scene_table(dataset)[name]]
                for name in names
            }
            try:
                chosen = first_scene_with_predictions(tokens_of, predictions, role)
            except VizInputError:
                continue
        if chosen in names:
            keyframes = scene_table(dataset)[chosen]
            dataset.items = list(keyframes)
            tokens = [dataset.index.keyframes[i].token for i in keyframes]
            return SceneDataset(dataset, role, tokens, chosen)
    if scene is None and predictions is not None:
        raise VizInputError(
            f"--pred-dir: no scene of the config's splits {roles} has a prediction (scenes "
            f"there: {_listing(sorted(set(seen), key=natural_key))}; predicted tokens, e.g. "
            f"{_listing(sorted(predictions))})"
        )
    raise VizInputError(
        f"scene {scene!r} is in none of the config's splits {roles} "
        f"(scenes there: {_listing(sorted(set(seen)))})"
    )


def sample_cameras(sample: QueryOccSample) -> CameraRigView:
    """The calibrated cameras of a sample (input image size, intrinsics, ego_SE3_cam)."""
    return CameraRigView(
        intrinsics=sample.intrinsics.numpy().astype(np.float64),
        ego_SE3_cam=sample.ego_SE3_cam.numpy().astype(np.float64),
        image_hw=(int(sample.images.shape[2]), int(sample.images.shape[3])),
    )


def fine_grid(factor: int) -> VoxelGrid:
    """The Occ3D volume with voxels ``factor`` times smaller along each axis."""
    if factor < 1:
        raise VizInputError(f"--fine-factor must be >= 1, got {factor}")
    return VoxelGrid(
        lower_m=OCC3D_GRID.lower_m,
        voxel_size_m=OCC3D_GRID.voxel_size_m / factor,
        shape=tuple(n * factor for n in OCC3D_GRID.shape),  # type: ignore[arg-type]
    )


@torch.no_grad()
def predict_sample(
    model: Any, sample: QueryOccSample, grid: VoxelGrid, time_s: float, device: str
) -> np.ndarray:
    """Occ3D labels the model predicts for ``sample`` at the centres of ``grid`` at ``time_s``.

    On the Occ3D grid at t = 0 this is the model's own ``predict_voxels`` (what ``predict``
    writes); otherwise the continuous field is queried at the finer centres and/or the other
    time, with the same threshold and class mapping.
    """
    # imported here: the metrics import torchmetrics (seconds), needed only with a model
    from queryocc_pl.metrics.threshold_sweep import occupied_labels

    batch = collate_samples([sample]).to(device)
    scene = model.encode(batch)
    if grid == OCC3D_GRID and time_s == 0.0:
        return model.predict_voxels(scene)[0].cpu().numpy().astype(np.uint8)
    centres = grid.centres(device=device).reshape(-1, 3)
    queries = torch.cat([centres, torch.full_like(centres[:, :1], time_s)], dim=1)
    prob, ids = model.field_outputs(scene, queries[None])
    prob = prob.reshape(1, *grid.shape)
    labels = model.train_to_occ3d[ids].reshape(1, *grid.shape)
    occupied = occupied_labels(prob, labels, float(model.hparams.occ_threshold))
    return occupied[0].cpu().numpy().astype(np.uint8)


def tokens_with_predictions(tokens: list[str], predictions: dict[str, Path]) -> list[str]:
    """The ``tokens`` that have a prediction file; an error when none has."""
    kept = [t for t in tokens if t in predictions]
    if not kept:
        raise VizInputError(
            f"--pred-dir: none of the scene's {len(tokens)} keyframes has a prediction "
            f"(<token>.npz), e.g. {_listing(tokens)}"
        )
    return kept


def first_scene_with_predictions(
    scenes: Mapping[str, Collection[str]], predictions: Collection[str], where: str
) -> str:
    """The first scene (natural order) of ``scenes`` (name -> tokens) with a prediction.

    Raises:
        VizInputError: no scene has one.
    """
    names = sorted(scenes, key=natural_key)
    for name in names:
        if any(token in predictions for token in scenes[name]):
            return name
    raise VizInputError(
        f"--pred-dir: no scene of {where} has a prediction: none of its {len(names)} scene(s) "
        f"({_listing(names)}) holds one of the {len(predictions)} predicted tokens (e.g. "
        f"{_listing(sorted(predictions))}); are they predictions of another dataset?"
    )


def checked_scene(scene: str | None, scenes: Sequence[str], where: str) -> str:
    """``scene`` if it is one of ``scenes`` (the first of them when None)."""
    if scene is None:
        return scenes[0]
    if scene not in scenes:
        raise VizInputError(f"--scene {scene}: not in {where} (scenes: {_listing(scenes)})")
    return scene


def natural_key(name: str) -> list[Any]:
    """``scene-2`` before ``scene-10``."""
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]
