"""The procedural simtown world: a street grid, its ground map, static structure and traffic.

The town frame is metric, z up, z = 0 on the ground. The ego drives along +x in lane
``y = EGO_LANE_Y_M`` of a four-lane main road (``|y| <= 7 m``) crossed by side streets every
~100 m and flanked by back streets at ``|y| ~ 60 m``; blocks between the streets are built
(facades, fences, hedges), parks (trees, bushes, grass) or plazas. Traffic moves at constant
velocity per lane (no collisions by construction), pedestrians walk along the sidewalks, and
a construction zone (barriers, cones, a construction vehicle) is always placed near the ego's
path, so that every one of the 15 trained classes is seen in every scene.

Everything is drawn from one ``numpy.random.Generator``, so a world is a pure function of its
seed and parameters. This module holds the world's data types, constants and the builder;
:mod:`simtown.templates` the object shapes, :mod:`simtown.layout` the scene's town and traffic
(``generate_world``: :mod:`simtown.streets`, :mod:`simtown.roadworks`, :mod:`simtown.blocks`,
:mod:`simtown.traffic`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from simtown.primitives import Primitives

TID: Final[dict[str, int]] = {name: i for i, name in enumerate(TRAIN_CLASS_NAMES)}

# Ground map codes (uint8 raster); MARKING is painted road (class driveable_surface).
GROUND_TERRAIN: Final[int] = 0
GROUND_ROAD: Final[int] = 1
GROUND_SIDEWALK: Final[int] = 2
GROUND_MARKING: Final[int] = 3
GROUND_CODE_TO_TRAIN: Final[np.ndarray] = np.array(
    [TID["terrain"], TID["driveable_surface"], TID["sidewalk"], TID["driveable_surface"]], np.int16
)
GROUND_ALBEDO: Final[np.ndarray] = np.array(
    [[0.42, 0.55, 0.20], [0.26, 0.26, 0.28], [0.66, 0.63, 0.58], [0.92, 0.92, 0.88]], np.float32
)

MAP_RESOLUTION_M: Final[float] = 0.1  # nuScenes map masks are 10 px/m
MAIN_HALF_WIDTH_M: Final[float] = 7.0
SIDEWALK_WIDTH_M: Final[float] = 3.0
CROSS_HALF_WIDTH_M: Final[float] = 5.0
BACK_HALF_WIDTH_M: Final[float] = 4.0
EGO_LANE_Y_M: Final[float] = -1.75
MARGIN_M: Final[float] = 150.0  # town extent beyond the ego path in every direction
KEYFRAME_PERIOD_S: Final[float] = 0.5

# Class colours: distinct hues so that images carry the semantics.
ALBEDO: Final[dict[str, tuple[float, float, float]]] = {
    "barrier": (0.92, 0.92, 0.90),
    "bicycle": (0.10, 0.75, 0.80),
    "bus": (0.95, 0.82, 0.10),
    "car": (0.15, 0.30, 0.80),
    "construction_vehicle": (0.95, 0.55, 0.05),
    "motorcycle": (0.75, 0.10, 0.65),
    "pedestrian": (0.90, 0.45, 0.50),
    "traffic_cone": (1.00, 0.30, 0.05),
    "trailer": (0.50, 0.35, 0.20),
    "truck": (0.60, 0.08, 0.08),
    "manmade": (0.72, 0.60, 0.50),
    "vegetation": (0.12, 0.45, 0.12),
    "trunk": (0.35, 0.24, 0.14),
    "pole": (0.45, 0.47, 0.50),
}
FACADE_TINTS: Final[np.ndarray] = np.array(
    [[0.78, 0.68, 0.55], [0.62, 0.36, 0.28], [0.70, 0.70, 0.72], [0.85, 0.82, 0.74]], np.float32
)

# nuScenes category of each "thing" class (sample_annotation); stuff has no category.
CATEGORY_OF_CLASS: Final[dict[str, str]] = {
    "barrier": "movable_object.barrier",
    "bicycle": "vehicle.bicycle",
    "bus": "vehicle.bus.rigid",
    "car": "vehicle.car",
    "construction_vehicle": "vehicle.construction",
    "motorcycle": "vehicle.motorcycle",
    "pedestrian": "human.pedestrian.adult",
    "traffic_cone": "movable_object.trafficcone",
    "trailer": "vehicle.trailer",
    "truck": "vehicle.truck",
}


@dataclass(frozen=True)
class GroundMap:
    """Ground class raster over the town, ``codes[ix, iy]`` for cell ``origin + (i + 0.5) * res``.

    Attributes:
        origin_m: (x, y) town coordinates of the raster's lower corner.
        resolution_m: cell size.
        codes: (nx, ny) uint8 ``GROUND_*`` codes; outside the raster the ground is terrain.
    """

    origin_m: tuple[float, float]
    resolution_m: float
    codes: np.ndarray

    def code_at(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Ground codes (uint8, same shape as ``x_m``) at town points."""
        ix = np.floor((x_m - self.origin_m[0]) / self.resolution_m).astype(np.int64)
        iy = np.floor((y_m - self.origin_m[1]) / self.resolution_m).astype(np.int64)
        nx, ny = self.codes.shape
        inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
        out = np.full(x_m.shape, GROUND_TERRAIN, np.uint8)
        out[inside] = self.codes[ix[inside], iy[inside]]
        return out

    def train_id_at(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Trained class ids (int16) of the ground at town points."""
        return GROUND_CODE_TO_TRAIN[self.code_at(x_m, y_m)]

    def fill(self, x0: float, x1: float, y0: float, y1: float, code: int) -> None:
        """Paint the axis-aligned rectangle ``[x0, x1] x [y0, y1]`` (town metres)."""
        nx, ny = self.codes.shape
        i0 = int(np.clip(np.floor((x0 - self.origin_m[0]) / self.resolution_m + 0.5), 0, nx))
        i1 = int(np.clip(np.floor((x1 - self.origin_m[0]) / self.resolution_m + 0.5), 0, nx))
        j0 = int(np.clip(np.floor((y0 - self.origin_m[1]) / self.resolution_m + 0.5), 0, ny))
        j1 = int(np.clip(np.floor((y1 - self.origin_m[1]) / self.resolution_m + 0.5), 0, ny))
        self.codes[i0:i1, j0:j1] = code


@dataclass(frozen=True)
class WorldObjects:
    """Per-object metadata (``m`` objects); primitive rows point here by ``object_id``.

    Attributes:
        train_id: (m,) main class of the object.
        category: (m,) nuScenes category name, "" for stuff (buildings, trees, poles, ...).
        position_m: (m, 3) object origin at t = 0 (town; z = 0 on the ground).
        yaw_rad: (m,) heading.
        velocity_mps: (m, 2) constant town-frame velocity (zero for static objects).
        box_centre_m: (m, 3) annotation box centre in the object frame.
        box_size_m: (m, 3) annotation box (width, length, height) as in nuScenes.
    """

    train_id: np.ndarray
    category: tuple[str, ...]
    position_m: np.ndarray
    yaw_rad: np.ndarray
    velocity_mps: np.ndarray
    box_centre_m: np.ndarray
    box_size_m: np.ndarray

    def positions_at(self, time_s: float) -> np.ndarray:
        """(m, 3) object origins at ``time_s`` (seconds since the scene start)."""
        out = self.position_m.copy()
        out[:, :2] += self.velocity_mps * time_s
        return out

    @property
    def is_moving(self) -> np.ndarray:
        return np.linalg.norm(self.velocity_mps, axis=-1) > 1e-6


@dataclass(frozen=True)
class World:
    """A generated town: ground map, primitives in object frames, objects and the ego motion.

    Attributes:
        ground: the ground class raster.
        local_prims: primitives with centres/yaws in their object's frame.
        objects: object metadata (poses, motion, boxes).
        ego_speed_mps: the ego's speed along +x.
        ego_start_m: (x, y) of the ego at t = 0.
        duration_s: time of the last keyframe.
    """

    ground: GroundMap
    local_prims: Primitives
    objects: WorldObjects
    ego_speed_mps: float
    ego_start_m: tuple[float, float]
    duration_s: float

    def town_SE3_ego(self, time_s: float) -> np.ndarray:  # noqa: N802 (frame-named transform)
        """(4, 4) ego pose in the town frame at ``time_s`` (heading +x, on the ground)."""
        out = np.eye(4)
        out[0, 3] = self.ego_start_m[0] + self.ego_speed_mps * time_s
        out[1, 3] = self.ego_start_m[1]
        return out

    def primitives_at(self, time_s: float) -> Primitives:
        """All primitives posed in the town frame at ``time_s``."""
        lp = self.local_prims
        obj = lp.object_id
        pos = self.objects.positions_at(time_s)[obj]
        yaw = self.objects.yaw_rad[obj]
        cos, sin = np.cos(yaw), np.sin(yaw)
        c = lp.centre_m
        centre = np.stack(
            [cos * c[:, 0] - sin * c[:, 1], sin * c[:, 0] + cos * c[:, 1], c[:, 2]], -1
        )
        return Primitives(
            kind=lp.kind,
            centre_m=centre + pos,
            half_m=lp.half_m,
            yaw_rad=lp.yaw_rad + yaw,
            train_id=lp.train_id,
            object_id=lp.object_id,
            albedo=lp.albedo,
            texture=lp.texture,
        )

    def object_boxes_at(self, time_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Annotation boxes at ``time_s``: centres (m, 3), sizes (m, 3) (w, l, h), yaws (m,)."""
        pos = self.objects.positions_at(time_s)
        yaw = self.objects.yaw_rad
        c = self.objects.box_centre_m
        cos, sin = np.cos(yaw), np.sin(yaw)
        centre = np.stack(
            [cos * c[:, 0] - sin * c[:, 1], sin * c[:, 0] + cos * c[:, 1], c[:, 2]], -1
        )
        return centre + pos, self.objects.box_size_m, yaw


@dataclass
class WorldBuilder:
    """Accumulates primitive rows and objects while a world is generated."""

    rng: np.random.Generator
    rows: list[tuple] = field(default_factory=list)
    objects: list[dict] = field(default_factory=list)

    def add_object(
        self,
        parts: list[tuple],
        position: tuple[float, float],
        yaw: float = 0.0,
        velocity: tuple[float, float] = (0.0, 0.0),
        category: str = "",
    ) -> int:
        """Add an object made of ``parts`` = (kind, centre, half, train class, albedo, texture).

        Part centres/halves are in the object frame (x = heading); returns the object id.
        """
        oid = len(self.objects)
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for kind, centre, half, cls, albedo, tex in parts:
            centre = np.asarray(centre, float)
            half = np.asarray(half, float)
            self.rows.append((kind, centre, half, TID[cls], albedo, tex, oid))
            lo = np.minimum(lo, centre - half)
            hi = np.maximum(hi, centre + half)
        main = parts[0][3]
        self.objects.append(
            {
                "train_id": TID[main],
                "category": category,
                "position": (position[0], position[1], 0.0),
                "yaw": yaw,
                "velocity": velocity,
                "box_centre": (lo + hi) / 2,
                # nuScenes size = (width, length, height) with length along the heading (x).
                "box_size": (hi[1] - lo[1], hi[0] - lo[0], hi[2] - lo[2]),
            }
        )
        return oid

    def jitter(self, rgb: tuple[float, float, float], amount: float = 0.08) -> np.ndarray:
        scale = 1.0 + self.rng.uniform(-amount, amount)
        return np.clip(np.asarray(rgb) * scale, 0.0, 1.0)

    def build(self) -> tuple[Primitives, WorldObjects]:
        rows = self.rows
        prims = Primitives(
            kind=np.array([r[0] for r in rows], np.int8),
            centre_m=np.array([r[1] for r in rows], float).reshape(-1, 3),
            half_m=np.array([r[2] for r in rows], float).reshape(-1, 3),
            yaw_rad=np.zeros(len(rows)),
            train_id=np.array([r[3] for r in rows], np.int16),
            albedo=np.array([r[4] for r in rows], np.float32).reshape(-1, 3),
            texture=np.array([r[5] for r in rows], np.int8),
            object_id=np.array([r[6] for r in rows], np.int32),
        )
        objs = self.objects
        objects = WorldObjects(
            train_id=np.array([o["train_id"] for o in objs], np.int16),
            category=tuple(o["category"] for o in objs),
            position_m=np.array([o["position"] for o in objs], float).reshape(-1, 3),
            yaw_rad=np.array([o["yaw"] for o in objs], float),
            velocity_mps=np.array([o["velocity"] for o in objs], float).reshape(-1, 2),
            box_centre_m=np.array([o["box_centre"] for o in objs], float).reshape(-1, 3),
            box_size_m=np.array([o["box_size"] for o in objs], float).reshape(-1, 3),
        )
        return prims, objects
