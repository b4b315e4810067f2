"""The parameters of a simtown dataset and the seeding of its scenes.

One scene is a pure function of ``(config, scene_index)``: its world and its noise come from
generators seeded by ``SeedSequence([seed, scene_index, stream])`` (:func:`scene_rng`), so
scenes can be made in any order, by any number of workers.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Final

import numpy as np

from simtown.rig import Rig, make_rig

GENERATOR_VERSION: Final[str] = "simtown-3"  # 3: nuScenes-lidarseg labels
DATASET_NAME: Final[str] = "simtown"
VERSION: Final[str] = "v1.0-simtown"
BASE_TIMESTAMP_US: Final[int] = 1_700_000_000_000_000
SCENE_SPACING_US: Final[int] = 3_600_000_000
STREAM_WORLD: Final[int] = 0
STREAM_NOISE: Final[int] = 1


@dataclass(frozen=True)
class SimConfig:
    """All parameters of a simtown dataset (recorded in ``SIMTOWN.json``)."""

    # the demo's split: many short scenes, so every block type (built, park, plaza) is trained on
    scenes: int = 16
    frames: int = 10
    seed: int = 0
    image_width: int = 400
    image_height: int = 225
    sweeps: int = 1
    val_scenes: int = 4
    depth_noise: float = 0.0
    label_flip: float = 0.0
    label_scale: float = 1.0
    lidar_azimuth_steps: int = 1024
    lidar_max_range_m: float = 90.0
    # Pseudo depth of sky pixels: a metric-depth network returns a far depth there rather than
    # none; beyond the supervised range it makes free-space rays (0 = sky without depth).
    sky_depth_m: float = 300.0

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.frames < 1:
            raise ValueError(
                f"--scenes and --frames must be >= 1 (got {self.scenes}, {self.frames})"
            )
        if not 0 <= self.val_scenes <= self.scenes:
            raise ValueError(f"--val-scenes must be in [0, {self.scenes}], got {self.val_scenes}")
        if self.sky_depth_m < 0:
            raise ValueError(f"--sky-depth-m must be >= 0, got {self.sky_depth_m}")
        if self.sweeps < 0 or self.depth_noise < 0 or not 0 <= self.label_flip <= 1:
            raise ValueError("--sweeps, --depth-noise must be >= 0 and --label-flip in [0, 1]")
        if not 0 < self.label_scale <= 1:
            raise ValueError(f"--label-scale must be in (0, 1], got {self.label_scale}")

    def rig(self) -> Rig:
        return make_rig(
            self.image_width, self.image_height, self.lidar_azimuth_steps, self.lidar_max_range_m
        )

    def label_rig(self) -> Rig:
        w = max(1, round(self.image_width * self.label_scale))
        h = max(1, round(self.image_height * self.label_scale))
        return make_rig(w, h, self.lidar_azimuth_steps, self.lidar_max_range_m)

    def as_dict(self) -> dict[str, Any]:
        return {"generator_version": GENERATOR_VERSION, **asdict(self)}


def scene_name(index: int) -> str:
    return f"scene-{index:04d}"


def scene_rng(config: SimConfig, index: int, stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([config.seed, index, stream]))
