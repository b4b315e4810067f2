"""How a sample's supervision is made: :class:`SupervisionConfig`, the ``data.init_args.supervision``
block of every datamodule, checked once at construction."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from queryocc_pl.errors import ConfigError
from queryocc_pl.geometry.strides import FEATURE_STRIDES
from queryocc_pl.supervision.lidar_source import (
    DEFAULT_MIN_DEPTH_MARGIN_M,
    DEFAULT_NEIGHBOURHOOD_PX,
)
from queryocc_pl.supervision.queries import DEFAULT_DELTA_M, check_negative_sampling

SupervisionSource = Literal["pseudo", "lidar", "union"]


@dataclass(frozen=True)
class SupervisionConfig:
    """How a sample's queries are made (paper sec. 3.2 and the supplement).

    Attributes:
        source: ``pseudo`` (lifted depth maps + semantic pseudo-labels, the camera-only QueryOcc),
            ``lidar`` (lidar labelled by camera projection), or ``union`` (QueryOcc+).
        offsets: frame offsets of the temporal window (keyframes; 0 = the input frame).
        points_per_frame: points kept per frame and source: pseudo points drawn uniformly from all
            valid pixels of the frame's cameras (every pixel with a strategy other than uniform),
            lidar points subsampled from the sweep; ``union`` takes up to this many of each.
        strategy: ``uniform`` (default), ``dynamic`` (up-weight dynamic classes by
            ``dynamic_factor``) or ``voxel`` (uniform over 0.4 m voxels).
        n_queries: queries per sample (half free, half occupied).
        delta_m: length of the occupied buffer behind each point.
        max_range_m: no query beyond this |x| or |y| (the paper's short-range LCS rows: "far
            away queries are excluded"): negatives fall only on the part of each ray inside the
            square, positives only on the part of each buffer inside it, so far points still
            give their near free space; the count stays ``n_queries`` (free-space rays keep
            their pixel share of the negatives). Depth targets are not affected.
        min_depth_margin_m, neighbourhood_px: the lidar min-depth filter.
        max_depth_m: the supervised range along a ray: pseudo depth beyond it (the sky, where a
            metric-depth model returns its far limit) is no surface.
        free_space_rays: rays whose pseudo depth lies beyond ``max_depth_m`` still observed free
            space: they give negatives up to ``max_depth_m`` (their share of the negatives equals
            their share of the window's pixels, estimated from the draw) and no positive. Off =
            such pixels give no queries. Not in the paper (``configs/queryocc_extended.yaml``).
        far_depth_targets: pixels beyond ``max_depth_m`` are depth targets of the input cameras
            at their own (far) depth, so they train the depth head's infinity bin. Off = they
            give no depth target. Not in the paper (``configs/queryocc_extended.yaml``).
        free_ray_length_m: where free-space rays end (default ``max_depth_m``); a shorter length
            concentrates their negatives in the evaluated volume (+-40 m) instead of the far sky.
        negative_sampling: ``ray`` (the paper: negatives uniform along each ray) or ``volume``
            (uniform in the swept volume, more negatives in far free space).
        use_semantics: take semantic labels from the cache when it has them.
        use_vfm: take VFM features from the cache when it has them.
        depth_stride: input pixels per depth-target cell; must equal the network's
            ``encoder.feature_stride`` (16, or 8 for a denser frustum at small inputs).
        render_rays: camera rays per sample for the rendering supervision
            (``model.init_args.supervision_mode: rendering``), drawn from the pseudo points
            (:mod:`.render_rays`); 0 = none (the query modes do not use them).
        inverse_depth_noise_std: std (1/m) of Gaussian noise added to the pseudo depth's inverse
            at load time (the supplement's pseudo-label noise ablation: 1e-3, 5e-3, 1e-2); 0 =
            off. Queries and depth targets both see it (:mod:`.label_noise`).
        label_flip_fraction: share of the known semantic pixels flipped at load time to another
            trained class (the ablation: 0.05, 0.1, 0.2); 0 = off.
    """

    source: SupervisionSource = "pseudo"
    offsets: tuple[int, ...] = (-3, -2, -1, 0, 1, 2, 3)
    points_per_frame: int = 30_000
    strategy: Literal["uniform", "dynamic", "voxel"] = "uniform"
    dynamic_factor: float = 2.0
    n_queries: int = 800_000
    delta_m: float = DEFAULT_DELTA_M
    max_range_m: float | None = None
    min_depth_margin_m: float = DEFAULT_MIN_DEPTH_MARGIN_M
    neighbourhood_px: int = DEFAULT_NEIGHBOURHOOD_PX
    max_depth_m: float = 180.0
    free_space_rays: bool = True
    far_depth_targets: bool = True
    free_ray_length_m: float | None = None
    negative_sampling: Literal["ray", "volume"] = "ray"
    use_semantics: bool = True
    use_vfm: bool = False
    depth_stride: int = 16
    render_rays: int = 0
    inverse_depth_noise_std: float = 0.0
    label_flip_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.render_rays < 0:
            raise ConfigError(
                f"supervision.render_rays must be >= 0, got {self.render_rays}",
                keys=("render_rays",),
            )
        if self.render_rays and self.source == "lidar":
            raise ConfigError(
                f"supervision.source 'lidar' conflicts with supervision.render_rays "
                f"{self.render_rays}: rendering rays are camera pixels drawn from the pseudo "
                "points, which the lidar source has none of; set render_rays: 0 (the query "
                "modes do not use them) or source 'pseudo' / 'union'",
                keys=("source", "render_rays"),
            )
        if self.source not in ("pseudo", "lidar", "union"):
            raise ConfigError(
                f"supervision.source must be pseudo, lidar or union, got {self.source!r}",
                keys=("source",),
            )
        if 0 not in self.offsets:
            raise ConfigError(
                f"supervision.offsets must contain 0 (the input frame), got {self.offsets}",
                keys=("offsets",),
            )
        if self.points_per_frame < 1 or self.n_queries < 2:
            raise ConfigError(
                "supervision.points_per_frame must be >= 1 and n_queries >= 2",
                keys=("points_per_frame", "n_queries"),
            )
        if self.depth_stride not in FEATURE_STRIDES:
            raise ConfigError(
                f"supervision.depth_stride must be {' or '.join(map(str, FEATURE_STRIDES))} (the "
                f"encoder's feature_stride), got {self.depth_stride}",
                keys=("depth_stride",),
            )
        check_negative_sampling(self.negative_sampling, "supervision.negative_sampling")
        if self.max_range_m is not None and not self.max_range_m > 0:
            raise ConfigError(
                f"supervision.max_range_m must be > 0 or null, got {self.max_range_m}",
                keys=("max_range_m",),
            )
        if not self.inverse_depth_noise_std >= 0:
            raise ConfigError(
                "supervision.inverse_depth_noise_std must be >= 0 (1/m), got "
                f"{self.inverse_depth_noise_std}",
                keys=("inverse_depth_noise_std",),
            )
        if not 0 <= self.label_flip_fraction <= 1:
            raise ConfigError(
                f"supervision.label_flip_fraction must be in [0, 1], got {self.label_flip_fraction}",
                keys=("label_flip_fraction",),
            )

    @property
    def uses_pseudo(self) -> bool:
        """Whether the pseudo points are a source (``pseudo`` or ``union``)."""
        return self.source in ("pseudo", "union")

    @property
    def uses_lidar(self) -> bool:
        """Whether the lidar sweeps are a source (``lidar`` or ``union``)."""
        return self.source in ("lidar", "union")
