"""The procedural simtown world: a street grid, its ground map, static structure and traffic.

The town frame is metric, z up, z = 0 on the ground. The ego drives along +x in lane
``y = EGO_LANE_Y_M`` of a four-lane main road (``|y| <= 7 m``) crossed by side streets every
~100 m and flanked by back streets at ``|y| ~ 60 m``; blocks between the streets are built
(facades, fences, hedges), parks (trees, bushes, grass) or plazas. Traffic moves at constant
velocity per lane (no collisions by construction), pedestrians walk along the sidewalks, and
a construction zone (barriers, cones, a construction vehicle) is always placed near the ego's
path, so that every one of the 15 trained classes is seen in every scene.

Everything is drawn from one ``numpy.random.Generator``, so a world is a pure function of its
seed and parameters.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Final

import numpy as np

from queryocc_pl.classes import TRAIN_CLASS_NAMES
from queryocc_pl.sim.primitives import (
    BOX,
    CYLINDER,
    ELLIPSOID,
    TEX_FACADE,
    TEX_FOLIAGE,
    TEX_GLASS,
    TEX_NOISE,
    TEX_STRIPES,
    Primitives,
)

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
class _Builder:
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


# ---------------------------------------------------------------------- object templates
def _vehicle_parts(b: _Builder, cls: str) -> list[tuple]:
    """Parts of a vehicle of class ``cls`` in its frame (x forward, origin on the ground)."""
    rng = b.rng
    col = b.jitter(ALBEDO[cls], 0.15)
    glass = np.array([0.12, 0.14, 0.18])
    if cls == "car":
        length, width = rng.uniform(4.0, 4.9), rng.uniform(1.75, 2.0)
        body_h = rng.uniform(0.7, 0.9)
        return [
            (
                BOX,
                (0, 0, 0.2 + body_h / 2),
                (length / 2, width / 2, body_h / 2),
                cls,
                col,
                TEX_NOISE,
            ),
            (
                BOX,
                (-0.2, 0, 0.2 + body_h + 0.3),
                (length * 0.28, width * 0.45, 0.3),
                cls,
                glass,
                TEX_GLASS,
            ),
        ]
    if cls == "truck":
        length, width = rng.uniform(6.5, 9.0), rng.uniform(2.3, 2.6)
        height = rng.uniform(2.8, 3.6)
        return [
            (
                BOX,
                (-0.8, 0, 0.4 + height / 2),
                ((length - 2.2) / 2, width / 2, height / 2),
                cls,
                col,
                TEX_NOISE,
            ),
            (
                BOX,
                (length / 2 - 1.1, 0, 0.3 + 1.35),
                (1.0, width / 2 - 0.05, 1.35),
                cls,
                col * 0.8,
                TEX_GLASS,
            ),
        ]
    if cls == "bus":
        length, width, height = rng.uniform(10.5, 12.5), 2.55, rng.uniform(3.0, 3.4)
        return [
            (
                BOX,
                (0, 0, 0.3 + height / 2),
                (length / 2, width / 2, height / 2),
                cls,
                col,
                TEX_GLASS,
            )
        ]
    if cls == "trailer":
        length, width, height = rng.uniform(8.0, 12.0), 2.5, rng.uniform(3.0, 3.6)
        return [
            (
                BOX,
                (0, 0, 0.5 + height / 2),
                (length / 2, width / 2, height / 2),
                cls,
                col,
                TEX_NOISE,
            )
        ]
    if cls == "construction_vehicle":
        return [
            (BOX, (0, 0, 1.5), (3.0, 1.4, 1.2), cls, col, TEX_NOISE),
            (BOX, (-0.5, 0, 3.2), (1.0, 1.0, 0.5), cls, col * 0.9, TEX_GLASS),
            (BOX, (3.2, 0, 2.9), (2.2, 0.3, 0.3), cls, col * 0.8, TEX_STRIPES),
        ]
    if cls == "motorcycle":
        return [
            (BOX, (0, 0, 0.55), (1.05, 0.38, 0.35), cls, col, TEX_NOISE),
            (CYLINDER, (-0.1, 0, 1.25), (0.25, 0.25, 0.35), cls, col * 0.7, TEX_NOISE),
        ]
    if cls == "bicycle":
        return [
            (BOX, (0, 0, 0.5), (0.85, 0.12, 0.4), cls, col, TEX_STRIPES),
        ]
    raise ValueError(f"no vehicle template for class {cls!r}")


def _pedestrian_parts(b: _Builder) -> list[tuple]:
    height = b.rng.uniform(1.55, 1.9)
    col = b.jitter(ALBEDO["pedestrian"], 0.2)
    return [
        (
            CYLINDER,
            (0, 0, (height - 0.25) / 2),
            (0.27, 0.27, (height - 0.25) / 2),
            "pedestrian",
            col,
            TEX_NOISE,
        ),
        (
            ELLIPSOID,
            (0, 0, height - 0.12),
            (0.13, 0.13, 0.13),
            "pedestrian",
            np.array([0.85, 0.65, 0.5]),
            TEX_NOISE,
        ),
    ]


def _tree(b: _Builder, x: float, y: float, scale: float = 1.0) -> None:
    rng = b.rng
    trunk_h = rng.uniform(1.8, 3.2) * scale
    crown_r = rng.uniform(1.6, 3.0) * scale
    crown_h = rng.uniform(1.4, 2.4) * scale
    b.add_object(
        [
            (
                CYLINDER,
                (0, 0, trunk_h / 2),
                (0.2 * scale, 0.2 * scale, trunk_h / 2),
                "vegetation",
                b.jitter(ALBEDO["trunk"]),
                TEX_NOISE,
            ),
            (
                ELLIPSOID,
                (0, 0, trunk_h + crown_h * 0.8),
                (crown_r, crown_r, crown_h),
                "vegetation",
                b.jitter(ALBEDO["vegetation"], 0.2),
                TEX_FOLIAGE,
            ),
        ],
        (x, y),
    )


def _bush(b: _Builder, x: float, y: float) -> None:
    r = b.rng.uniform(0.5, 1.3)
    b.add_object(
        [
            (
                ELLIPSOID,
                (0, 0, r * 0.6),
                (r, r * b.rng.uniform(0.7, 1.3), r * 0.8),
                "vegetation",
                b.jitter(ALBEDO["vegetation"], 0.2),
                TEX_FOLIAGE,
            )
        ],
        (x, y),
    )


def _pole(b: _Builder, x: float, y: float) -> None:
    h = b.rng.uniform(5.5, 8.0)
    b.add_object(
        [
            (
                CYLINDER,
                (0, 0, h / 2),
                (0.12, 0.12, h / 2),
                "manmade",
                b.jitter(ALBEDO["pole"]),
                TEX_NOISE,
            ),
            (
                BOX,
                (0, 0, h + 0.1),
                (0.5, 0.25, 0.12),
                "manmade",
                b.jitter(ALBEDO["pole"]),
                TEX_NOISE,
            ),
        ],
        (x, y),
    )


def _box_object(
    b: _Builder,
    cls: str,
    x: float,
    y: float,
    half: tuple[float, float, float],
    yaw: float,
    albedo: np.ndarray,
    tex: int,
    z0: float = 0.0,
    category: str = "",
) -> int:
    return b.add_object(
        [(BOX, (0, 0, z0 + half[2]), half, cls, albedo, tex)], (x, y), yaw, category=category
    )


# ---------------------------------------------------------------------- layout
def _lane_traffic(
    b: _Builder,
    lane_y: float,
    direction: int,
    speed: float,
    x_lo: float,
    x_hi: float,
    required: list[tuple[float, str]],
    fill_classes: tuple[str, ...],
    fill_p: np.ndarray,
    gap_range: tuple[float, float],
    reserved: tuple[tuple[float, float], ...] = (),
) -> None:
    """Fill one lane with vehicles at constant ``speed`` (same for all, so none collide).

    ``required`` vehicles (x at t = 0, class) are placed first; fill vehicles skip any interval
    that overlaps them or a ``reserved`` interval (the ego in its own lane). A "trailer" is a
    tractor unit (truck) pulling a trailer, as two objects.
    """
    rng = b.rng
    occupied: list[tuple[float, float]] = list(reserved)
    plans: list[tuple[float, str, bool]] = [(x, c, True) for x, c in required]
    x = x_lo + rng.uniform(0, gap_range[1])
    while x < x_hi:
        plans.append((x, str(rng.choice(fill_classes, p=fill_p)), False))
        x += rng.uniform(*gap_range) + 8.0
    yaw = 0.0 if direction > 0 else np.pi
    velocity = (direction * speed, 0.0)
    for x0, cls, is_required in plans:
        if cls == "trailer":
            tractor = [
                (
                    BOX,
                    (0, 0, 1.65),
                    (1.2, 1.25, 1.35),
                    "truck",
                    b.jitter(ALBEDO["truck"], 0.15),
                    TEX_GLASS,
                )
            ]
            trailer = _vehicle_parts(b, "trailer")
            trailer_len = 2 * trailer[0][2][0]
            units = [(tractor, "truck", 0.0), (trailer, "trailer", -(1.2 + 0.4 + trailer_len / 2))]
            lo, hi = x0 - 1.2 - 0.4 - trailer_len - 1.5, x0 + 1.2 + 1.5
        else:
            parts = _vehicle_parts(b, cls)
            length = max(2 * p[2][0] + 2 * abs(p[1][0]) for p in parts)
            units = [(parts, cls, 0.0)]
            lo, hi = x0 - length / 2 - 1.5, x0 + length / 2 + 1.5
        if direction < 0:  # the tractor leads in the direction of travel
            lo, hi = 2 * x0 - hi, 2 * x0 - lo
        if not is_required and any(lo < o_hi and hi > o_lo for o_lo, o_hi in occupied):
            continue
        occupied.append((lo, hi))
        for parts, unit_cls, offset in units:
            b.add_object(
                parts, (x0 + direction * offset, lane_y), yaw, velocity, CATEGORY_OF_CLASS[unit_cls]
            )


def generate_world(rng: np.random.Generator, n_frames: int) -> World:
    """Generate one scene's town and traffic for ``n_frames`` keyframes at 2 Hz.

    Args:
        rng: the scene's generator (all randomness comes from it).
        n_frames: number of keyframes (sets the path length and the town extent).
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    b = _Builder(rng)
    duration = (n_frames - 1) * KEYFRAME_PERIOD_S
    ego_speed = float(rng.uniform(5.0, 10.0))
    path = ego_speed * duration
    x_min, x_max = -MARGIN_M, path + MARGIN_M
    y_min, y_max = -MARGIN_M, MARGIN_M
    res = MAP_RESOLUTION_M
    shape = (int(np.ceil((x_max - x_min) / res)), int(np.ceil((y_max - y_min) / res)))
    ground = GroundMap((x_min, y_min), res, np.zeros(shape, np.uint8))

    # Streets: a cross street ahead of the start (the ego passes the intersection when the
    # scene is long enough), more every ~100 m, and two back streets parallel to the main road.
    first_cross = float(rng.uniform(0.2 * path + 12.0, 0.8 * path + 30.0))
    crosses = [first_cross]
    while crosses[-1] < x_max:
        crosses.append(crosses[-1] + rng.uniform(85.0, 125.0))
    while crosses[0] > x_min:
        crosses.insert(0, crosses[0] - rng.uniform(85.0, 125.0))
    backs = [-float(rng.uniform(50.0, 70.0)), float(rng.uniform(50.0, 70.0))]
    sw = SIDEWALK_WIDTH_M
    ground.fill(x_min, x_max, -MAIN_HALF_WIDTH_M - sw, MAIN_HALF_WIDTH_M + sw, GROUND_SIDEWALK)
    for yb in backs:
        ground.fill(
            x_min, x_max, yb - BACK_HALF_WIDTH_M - sw, yb + BACK_HALF_WIDTH_M + sw, GROUND_SIDEWALK
        )
    for xc in crosses:
        ground.fill(
            xc - CROSS_HALF_WIDTH_M - sw,
            xc + CROSS_HALF_WIDTH_M + sw,
            y_min,
            y_max,
            GROUND_SIDEWALK,
        )
    ground.fill(x_min, x_max, -MAIN_HALF_WIDTH_M, MAIN_HALF_WIDTH_M, GROUND_ROAD)
    for yb in backs:
        ground.fill(x_min, x_max, yb - BACK_HALF_WIDTH_M, yb + BACK_HALF_WIDTH_M, GROUND_ROAD)
    for xc in crosses:
        ground.fill(xc - CROSS_HALF_WIDTH_M, xc + CROSS_HALF_WIDTH_M, y_min, y_max, GROUND_ROAD)
    # Lane markings on the main road: a solid centre line, dashed lane lines, kept out of
    # intersections.
    x = x_min
    while x < x_max:
        if all(abs(x - xc) > CROSS_HALF_WIDTH_M + 3.0 for xc in crosses):
            ground.fill(x, x + 3.0, -3.6, -3.45, GROUND_MARKING)
            ground.fill(x, x + 3.0, 3.45, 3.6, GROUND_MARKING)
            ground.fill(x, x + 9.0, -0.2, 0.2, GROUND_MARKING)
        x += 9.0

    def near_cross(xv: float, pad: float) -> bool:
        return any(abs(xv - xc) < CROSS_HALF_WIDTH_M + sw + pad for xc in crosses)

    # Construction zone on the far (left) side, close to the ego path.
    cz_x0 = float(rng.uniform(-5.0, max(0.0, path) + 15.0))
    while near_cross(cz_x0, 12.0) or near_cross(cz_x0 + 16.0, 12.0):
        cz_x0 += 7.0
    cz_x1 = cz_x0 + 16.0
    cz_side = 1.0
    kerb = MAIN_HALF_WIDTH_M + sw
    x = cz_x0
    barrier_col = np.array(ALBEDO["barrier"])
    while x < cz_x1:
        _box_object(
            b,
            "barrier",
            x + 1.0,
            cz_side * (kerb + 0.4),
            (1.0, 0.25, 0.5),
            0.0,
            barrier_col,
            TEX_STRIPES,
            category=CATEGORY_OF_CLASS["barrier"],
        )
        x += 2.2
    for k in range(int(rng.integers(5, 9))):
        cx = cz_x0 + 1.0 + k * (cz_x1 - cz_x0 - 2.0) / 8
        b.add_object(
            [
                (
                    CYLINDER,
                    (0, 0, 0.35),
                    (0.17, 0.17, 0.35),
                    "traffic_cone",
                    np.array(ALBEDO["traffic_cone"]),
                    TEX_STRIPES,
                )
            ],
            (cx, cz_side * (MAIN_HALF_WIDTH_M + 0.5)),
            category=CATEGORY_OF_CLASS["traffic_cone"],
        )
    # A run of jersey barriers on the main road's centre line (the lanes at |y| = 1.75 m
    # leave 0.45 m of clearance), starting near the ego's path.
    x = float(rng.uniform(-20.0, max(0.0, path) + 10.0))
    median_end = x + float(rng.uniform(20.0, 40.0))
    while x < median_end:
        if not near_cross(x, 0.0):
            _box_object(
                b,
                "barrier",
                x + 1.0,
                0.0,
                (1.0, 0.25, 0.45),
                0.0,
                barrier_col,
                TEX_STRIPES,
                category=CATEGORY_OF_CLASS["barrier"],
            )
        x += 2.1
    b.add_object(
        _vehicle_parts(b, "construction_vehicle"),
        (cz_x0 + 5.0, cz_side * (kerb + 5.5)),
        0.0,
        (float(rng.uniform(0.3, 0.8)), 0.0),
        CATEGORY_OF_CLASS["construction_vehicle"],
    )

    # Blocks between streets.
    xs = [
        x_min,
        *[
            v
            for xc in crosses
            for v in (xc - CROSS_HALF_WIDTH_M - sw, xc + CROSS_HALF_WIDTH_M + sw)
        ],
        x_max,
    ]
    ys = [
        y_min,
        backs[0] - BACK_HALF_WIDTH_M - sw,
        backs[0] + BACK_HALF_WIDTH_M + sw,
        -kerb,
        kerb,
        backs[1] - BACK_HALF_WIDTH_M - sw,
        backs[1] + BACK_HALF_WIDTH_M + sw,
        y_max,
    ]
    for i in range(0, len(xs) - 1, 2):
        bx0, bx1 = xs[i], xs[i + 1]
        if bx1 - bx0 < 5:
            continue
        for j in range(0, len(ys) - 1, 2):
            by0, by1 = ys[j], ys[j + 1]
            if by1 - by0 < 5:
                continue
            exclusion = (cz_x0 - 2.0, cz_x1 + 2.0, kerb, kerb + 14.0)
            _fill_block(b, ground, (bx0, bx1, by0, by1), exclusion)

    # Street furniture on the main road sidewalks: trees and street lights.
    for side in (-1.0, 1.0):
        x = x_min + rng.uniform(0, 10)
        while x < x_max:
            if not near_cross(x, 1.0) and not (side > 0 and cz_x0 - 3 < x < cz_x1 + 3):
                _tree(b, x, side * (MAIN_HALF_WIDTH_M + 1.0), scale=rng.uniform(0.8, 1.1))
            x += rng.uniform(9.0, 16.0)
        x = x_min + rng.uniform(0, 20)
        while x < x_max:
            if not near_cross(x, 1.0) and not (side > 0 and cz_x0 - 3 < x < cz_x1 + 3):
                _pole(b, x, side * (MAIN_HALF_WIDTH_M + 0.35))
            x += rng.uniform(25.0, 35.0)

    # Traffic on the main road. The ego lane moves with the ego; the others at their own speed.
    t_mid = duration / 2
    ego_x_mid = ego_speed * t_mid
    fill = ("car", "truck", "bus", "trailer", "motorcycle")
    fill_p = np.array([0.80, 0.10, 0.03, 0.03, 0.04])
    _lane_traffic(
        b,
        EGO_LANE_Y_M,
        1,
        ego_speed,
        x_min,
        x_max,
        [(rng.uniform(11.0, 18.0), "car"), (-rng.uniform(11.0, 16.0), "car")],
        fill,
        fill_p,
        (10.0, 40.0),
        reserved=((-4.0, 4.0),),
    )
    s_right = float(rng.uniform(4.0, 11.0))
    _lane_traffic(
        b,
        -5.25,
        1,
        s_right,
        x_min,
        x_max,
        [
            (ego_x_mid - s_right * t_mid + rng.uniform(-6.0, 6.0), "motorcycle"),
            (ego_x_mid - s_right * t_mid + rng.uniform(-30.0, -18.0), "truck"),
        ],
        fill,
        fill_p,
        (8.0, 35.0),
    )
    s_left = float(rng.uniform(5.0, 11.0))
    _lane_traffic(
        b,
        1.75,
        -1,
        s_left,
        x_min,
        x_max,
        [(ego_x_mid + s_left * t_mid + rng.uniform(-10.0, 10.0), "bus")],
        fill,
        fill_p,
        (8.0, 35.0),
    )
    s_far = float(rng.uniform(4.0, 9.0))
    _lane_traffic(
        b,
        5.25,
        -1,
        s_far,
        x_min,
        x_max,
        [
            (ego_x_mid + s_far * t_mid + rng.uniform(-15.0, 5.0), "trailer"),
            (ego_x_mid + s_far * t_mid + rng.uniform(-12.0, 12.0) - 30.0, "car"),
        ],
        fill,
        fill_p,
        (8.0, 35.0),
    )

    # Parked vehicles along the cross streets, facing along the street.
    for xc in crosses:
        for side in (-1.0, 1.0):
            y = MAIN_HALF_WIDTH_M + sw + rng.uniform(3.0, 8.0)
            while y < MARGIN_M:
                for sy in (-1.0, 1.0):
                    if rng.uniform() < 0.55:
                        cls = str(rng.choice(("car", "truck", "trailer"), p=(0.85, 0.1, 0.05)))
                        parts = _vehicle_parts(b, cls)
                        b.add_object(
                            parts,
                            (xc + side * (CROSS_HALF_WIDTH_M - 1.3), sy * y),
                            np.pi / 2 * sy,
                            category=CATEGORY_OF_CLASS[cls],
                        )
                y += rng.uniform(11.0, 16.0)

    # Cyclist at the right kerb and parked bicycles / a parked motorcycle near the path.
    s_bike = float(rng.uniform(3.0, 5.5))
    b.add_object(
        [
            *_vehicle_parts(b, "bicycle"),
            (
                CYLINDER,
                (0, 0, 1.3),
                (0.22, 0.22, 0.4),
                "bicycle",
                b.jitter(ALBEDO["bicycle"]),
                TEX_NOISE,
            ),
        ],
        (ego_x_mid - s_bike * t_mid + rng.uniform(-8.0, 12.0), -6.55),
        0.0,
        (s_bike, 0.0),
        CATEGORY_OF_CLASS["bicycle"],
    )
    for _ in range(int(rng.integers(2, 5))):
        bx = float(rng.uniform(-15.0, path + 25.0))
        if near_cross(bx, 1.0):
            continue
        b.add_object(
            _vehicle_parts(b, "bicycle"),
            (bx, -(MAIN_HALF_WIDTH_M + 2.3)),
            np.pi / 2,
            category=CATEGORY_OF_CLASS["bicycle"],
        )
    b.add_object(
        _vehicle_parts(b, "motorcycle")[:1],
        (float(rng.uniform(0.0, path + 20.0)), -(MAIN_HALF_WIDTH_M + 0.7)),
        0.0,
        category=CATEGORY_OF_CLASS["motorcycle"],
    )

    # Pedestrians walking along the main sidewalks (some standing), guaranteed near the path.
    n_peds = int(rng.integers(14, 24))
    for k in range(n_peds):
        side = -1.0 if k % 2 == 0 else 1.0
        near = k < 4
        px = float(rng.uniform(-10.0, path + 25.0) if near else rng.uniform(x_min + 10, x_max - 10))
        py = side * (MAIN_HALF_WIDTH_M + rng.uniform(1.8, 2.7))
        speed = (
            0.0 if rng.uniform() < 0.2 else float(rng.uniform(0.8, 1.6)) * rng.choice((-1.0, 1.0))
        )
        if side > 0 and cz_x0 - 2 < px + speed * t_mid < cz_x1 + 2:
            py = side * (MAIN_HALF_WIDTH_M + 2.6)
        b.add_object(
            _pedestrian_parts(b),
            (px, py),
            0.0 if speed >= 0 else np.pi,
            (speed, 0.0),
            CATEGORY_OF_CLASS["pedestrian"],
        )

    prims, objects = b.build()
    return World(ground, prims, objects, ego_speed, (0.0, EGO_LANE_Y_M), duration)


def _fill_block(
    b: _Builder,
    ground: GroundMap,
    rect: tuple[float, float, float, float],
    exclusion: tuple[float, float, float, float],
) -> None:
    """Fill one block: built (facades along the streets), park, or plaza."""
    rng = b.rng
    x0, x1, y0, y1 = rect
    kind = rng.choice(("built", "park", "plaza"), p=(0.6, 0.28, 0.12))

    def excluded(xa: float, xb: float, ya: float, yb: float) -> bool:
        ex0, ex1, ey0, ey1 = exclusion
        return xa < ex1 and xb > ex0 and ya < ey1 and yb > ey0

    if kind == "plaza":
        ground.fill(x0 + 4, x1 - 4, y0 + 4, y1 - 4, GROUND_SIDEWALK)
    if kind in ("park", "plaza"):
        area = (x1 - x0) * (y1 - y0)
        n_trees = int(area / (90.0 if kind == "park" else 260.0))
        for _ in range(n_trees):
            tx, ty = rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)
            if not excluded(tx - 3, tx + 3, ty - 3, ty + 3):
                _tree(b, tx, ty, scale=rng.uniform(0.8, 1.4))
        for _ in range(int(area / (60.0 if kind == "park" else 400.0))):
            tx, ty = rng.uniform(x0 + 1, x1 - 1), rng.uniform(y0 + 1, y1 - 1)
            if not excluded(tx - 1.5, tx + 1.5, ty - 1.5, ty + 1.5):
                _bush(b, tx, ty)
        if kind == "plaza":
            for _ in range(int(area / 300.0)):
                tx, ty = rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)
                if not excluded(tx - 1, tx + 1, ty - 1, ty + 1):
                    _pole(b, tx, ty)
        return

    # Built block: facades along all four edges, set back over a grass strip, with fences or
    # hedges in the gaps.
    setback = rng.uniform(0.0, 1.5)
    max_depth = max(4.0, min(16.0, (y1 - y0) / 2 - 1, (x1 - x0) / 2 - 1))
    for edge in range(4):
        horizontal = edge < 2
        lo, hi = (x0, x1) if horizontal else (y0, y1)
        pos = lo + rng.uniform(0, 3)
        while pos < hi - 4:
            width = min(rng.uniform(8.0, 22.0), hi - pos - 0.5)
            depth = rng.uniform(6.0, max_depth) if max_depth > 6 else max_depth
            height = rng.uniform(4.5, 20.0)
            if horizontal:
                yy = y0 + setback + depth / 2 if edge == 0 else y1 - setback - depth / 2
                cx, cy, hx, hy = pos + width / 2, yy, width / 2, depth / 2
            else:
                xx = x0 + setback + depth / 2 if edge == 2 else x1 - setback - depth / 2
                cx, cy, hx, hy = xx, pos + width / 2, depth / 2, width / 2
            if not excluded(cx - hx, cx + hx, cy - hy, cy + hy):
                tint = FACADE_TINTS[rng.integers(len(FACADE_TINTS))]
                _box_object(
                    b, "manmade", cx, cy, (hx, hy, height / 2), 0.0, b.jitter(tint), TEX_FACADE
                )
            pos += width
            gap = rng.uniform(0.0, 6.0)
            if gap > 1.5 and hi - pos > 1.0:
                fence_lo, fence_hi = pos, min(pos + gap, hi)
                mid, half = (fence_lo + fence_hi) / 2, (fence_hi - fence_lo) / 2
                line = (
                    (y0 + 0.3 if edge == 0 else y1 - 0.3)
                    if horizontal
                    else (x0 + 0.3 if edge == 2 else x1 - 0.3)
                )
                fx, fy = (mid, line) if horizontal else (line, mid)
                fhx, fhy = (half, 0.15) if horizontal else (0.15, half)
                if not excluded(fx - fhx, fx + fhx, fy - fhy, fy + fhy):
                    if rng.uniform() < 0.5:
                        _box_object(
                            b,
                            "manmade",
                            fx,
                            fy,
                            (fhx, fhy, rng.uniform(0.6, 1.2)),
                            0.0,
                            b.jitter((0.55, 0.55, 0.58)),
                            TEX_NOISE,
                        )
                    else:
                        _box_object(
                            b,
                            "vegetation",
                            fx,
                            fy,
                            (max(fhx, 0.5), max(fhy, 0.5), 0.7),
                            0.0,
                            b.jitter(ALBEDO["vegetation"], 0.2),
                            TEX_FOLIAGE,
                        )
            pos += gap
