"""Generate simtown in several formats when missing: the "fresh clone" path of mixed configs.

:func:`ensure_simtown` writes the same scenes as nuScenes (``queryocc-sim``), AV2 and nuPlan
(the exporters) under one root::

    <root>/nuscenes/   the NuScenesDataModule dataroot (version v1.0-simtown)
    <root>/av2/        the AV2DataModule root
    <root>/nuplan/     the NuPlanDataModule root (splits/trainval, splits/test, sensor_blobs)

and skips every format whose folder already holds a finished dataset made with the same
parameters (a folder made with other parameters is an error, never silently reused).
:class:`~queryocc_pl.data.mixed_datamodule.MixedDataModule` calls it from ``prepare_data``, which
Lightning runs once per node before ``setup``. :func:`ensure_simtown_nuscenes` does the same for
one nuScenes-layout world at the dataroot of a
:class:`~simtown.datamodule.SimtownDataModule` (the ``prepare_simtown`` block of
``configs/demo.yaml``, a :class:`SimtownWorld`).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

from simtown.config import SimConfig
from simtown.generate import FORMATS, write_world

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SimtownSpec:
    """What to generate (the YAML ``prepare_simtown`` block of a mixed config).

    Attributes:
        root: parent folder of the per-format folders.
        formats: any of ``nuscenes``, ``av2``, ``nuplan``.
        scenes, frames, seed, val_scenes: as ``queryocc-sim`` (the last ``val_scenes`` are val).
        image_size: ``[W, H]`` of the nuScenes cameras; AV2 and nuPlan keep their own aspect at
            width ``W`` (see the exporters).
        lidar_azimuth_steps: azimuth samples per lidar revolution.
        sweeps_per_keyframe: AV2/nuPlan lidar sweeps per 0.5 s keyframe period; None = the
            real rates (AV2 10 Hz = 5, nuPlan 20 Hz = 10). With 1, load with
            ``keyframe_hz`` 10 (AV2) and 20 (nuPlan).
        workers: scenes rendered in parallel for the nuScenes output.
    """

    root: str
    formats: tuple[str, ...] = FORMATS
    scenes: int = 4
    frames: int = 8
    seed: int = 0
    val_scenes: int = 1
    image_size: tuple[int, int] = (400, 225)
    lidar_azimuth_steps: int = 1024
    sweeps_per_keyframe: int | None = None
    workers: int = 1

    def __post_init__(self) -> None:
        unknown = [f for f in self.formats if f not in FORMATS]
        if unknown:
            raise ValueError(f"prepare_simtown.formats: unknown {unknown}; expected {FORMATS}")

    def config(self) -> SimConfig:
        return _sim_config(self)


@dataclass(frozen=True)
class SimtownWorld:
    """One simtown world in nuScenes layout, written at the datamodule's dataroot when missing.

    The defaults are the demo's split (``queryocc-sim``'s defaults, what ``make demo`` makes).

    Attributes:
        scenes, frames, seed, val_scenes: as ``queryocc-sim`` (the last ``val_scenes`` are val).
        image_size: ``[W, H]`` of the cameras.
        lidar_azimuth_steps: azimuth samples per lidar revolution.
        workers: scenes rendered in parallel.
    """

    scenes: int = SimConfig.scenes
    frames: int = SimConfig.frames
    seed: int = SimConfig.seed
    val_scenes: int = SimConfig.val_scenes
    image_size: tuple[int, int] = (SimConfig.image_width, SimConfig.image_height)
    lidar_azimuth_steps: int = SimConfig.lidar_azimuth_steps
    workers: int = 2

    def config(self) -> SimConfig:
        return _sim_config(self)


def _sim_config(spec: SimtownSpec | SimtownWorld) -> SimConfig:
    return SimConfig(
        scenes=spec.scenes,
        frames=spec.frames,
        seed=spec.seed,
        image_width=int(spec.image_size[0]),
        image_height=int(spec.image_size[1]),
        val_scenes=spec.val_scenes,
        lidar_azimuth_steps=spec.lidar_azimuth_steps,
    )


def _nuscenes_done(out: Path, config: SimConfig) -> bool:
    manifest = out / "SIMTOWN.json"
    if not manifest.is_file():
        return False
    found = json.loads(manifest.read_text())
    return all(found.get(k) == v for k, v in config.as_dict().items())


def ensure_simtown(spec: SimtownSpec) -> dict[str, Path]:
    """Generate the formats of ``spec`` that are missing; returns ``format -> folder``.

    Raises:
        ValueError: a folder holds a dataset made with other parameters, or is not writable.
    """
    config = spec.config()
    root = Path(spec.root)
    folders = {fmt: root / fmt for fmt in spec.formats}
    for fmt, folder in folders.items():
        if fmt == "nuscenes":
            ensure_simtown_nuscenes(folder, config, spec.workers)
        else:
            write_world(config, folder, fmt, sweeps_per_keyframe=spec.sweeps_per_keyframe)
    return folders


def ensure_simtown_nuscenes(out: Path, config: SimConfig, workers: int = 1) -> Path:
    """Write the nuScenes-layout world of ``config`` into ``out`` unless it is finished there.

    Raises:
        ValueError: ``out`` holds a world of other parameters, or is not writable.
    """
    if not _nuscenes_done(out, config):
        report = write_world(config, out, workers=workers)
        log.info("simtown: %d scenes (%d rendered) in %s", report.scenes, report.rendered, out)
    return out
