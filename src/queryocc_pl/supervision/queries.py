"""4D query generation from a labelled point cloud (paper sec. 3.2, eqs. 3-4).

For a point ``p`` observed from origin ``o`` at time ``t``:

* a negative (free) query is ``o + r (p - o)``, ``r ~ U(0, 1)`` (open): the ray up to the point;
* a positive (occupied) query is ``p + r (p - o) / ||p - o||``, ``r ~ U(0, delta)`` (open): a
  buffer of length ``delta`` behind the surface, where the sensor saw matter;

both at time ``t``. Exactly ``Q // 2`` negatives, then ``Q - Q // 2`` positives (the rows
:attr:`QueryTargets.negatives` and :attr:`QueryTargets.positives` name), each half from points
drawn uniformly with replacement from the cloud, so every sample has the same ``Q`` and batches
stack. Positives take the point's semantic id and VFM feature; negatives take
``sem = -1`` and no feature.

Default ``delta`` = 0.2 m (the paper does not state it): half an Occ3D voxel (0.4 m), so positives
stay within the voxel the surface is in or its neighbour behind; thin structures (poles, sign
boards) are rarely thicker. Configurable.

Short range (``max_range_m``, the paper's short-range LCS rows: "far away queries (beyond 40 m
range) are excluded"): no query lies outside the square ``|x|, |y| <= max_range_m`` of ego t0
(the square the short-range grid covers linearly, and Occ3D's evaluated ±40 m). The queries are
drawn from the same distribution as without the range, *conditioned* on lying inside it, and
the count stays ``Q``: a negative picks a point with probability proportional to the in-range
share of its ray (the probability mass of ``r`` on the segment inside the square, one interval as
the square is convex) and ``r`` within that interval; a positive likewise within the in-range
part of its buffer. A far point thus still gives the free space of its ray's near part, and a
point whose ray never enters the square gives nothing (:func:`range_interval`).

Two stages: :func:`draw_queries` makes every random choice (each query's point and ``r``, a
:class:`QueryDraws`), then :func:`generate_queries` places the queries and gathers their targets
from those draws without further randomness.

Randomness: one 62-bit integer per query gives both draws. Its top 24 bits ``k`` give
``r = (k + 0.5) / 2**24`` (exact in float32, so ``r`` is never 0 or 1: the open interval); the
integer modulo the number of points picks the point (bias and dependence on ``k`` are of order
``points / 2**38``, below 1e-6 for a million points). One draw instead of two saves ~7 ms per
800k queries on one CPU thread.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import torch
from jaxtyping import Bool, Float, Int
from torch import Tensor

from queryocc_pl.classes import UNKNOWN_TRAIN_ID
from queryocc_pl.errors import ConfigError
from queryocc_pl.supervision.point_cloud import PointCloud, gather_rows

DEFAULT_N_QUERIES: Final[int] = 800_000
DEFAULT_DELTA_M: Final[float] = 0.2
#: Points closer than this to their origin define no ray direction and are never used.
MIN_RAY_LENGTH_M: Final[float] = 1e-3
_UNIFORM_BITS: Final[int] = 24
_RANDOM_BITS: Final[int] = 62


@dataclass(frozen=True)
class QueryTargets:
    """The queries of one sample and their targets (the ``queries/occ/sem/vfm`` batch keys).

    Attributes:
        queries: ``(q, 4)`` float32 x, y, z in metres (the cloud's frame, ego t0) and t in seconds.
        occ: ``(q,)`` float32 1 occupied / 0 free.
        sem: ``(q,)`` int64 trained id of positives (-1 unknown), -1 for negatives.
        vfm: ``(q, d)`` float32 feature of positives, zeros elsewhere; ``None`` without VFM.
        vfm_mask: ``(q,)`` bool, positives whose point has a feature; ``None`` without VFM.
        n_negatives: the rows ``[:n_negatives]`` are the negatives (free), the rest positives
            (:attr:`negatives`, :attr:`positives`).
    """

    queries: Float[Tensor, "q 4"]
    occ: Float[Tensor, " q"]
    sem: Int[Tensor, " q"]
    vfm: Float[Tensor, "q f"] | None
    vfm_mask: Bool[Tensor, " q"] | None
    n_negatives: int

    @property
    def num_queries(self) -> int:
        return self.queries.shape[0]

    @property
    def negatives(self) -> slice:
        """The rows of the negative (free) queries."""
        return slice(0, self.n_negatives)

    @property
    def positives(self) -> slice:
        """The rows of the positive (occupied) queries."""
        return slice(self.n_negatives, self.num_queries)


@dataclass(frozen=True)
class QueryDraws:
    """The random part of one sample's queries (:func:`draw_queries`): for each query the point
    it comes from and its ``r``; rows ordered as in :class:`QueryTargets`.

    Attributes:
        point_index: ``(q,)`` int64 index of the generating point in the cloud.
        ray_r: ``(q,)`` float32 the sampled ``r``: ray fraction in (0, 1) (negatives) or metres
            behind the point in (0, ``delta_m``) (positives).
        n_negatives: the rows ``[:n_negatives]`` are the negatives, the rest positives.
    """

    point_index: Int[Tensor, " q"]
    ray_r: Float[Tensor, " q"]
    n_negatives: int


NegativeSampling = Literal["ray", "volume"]
#: The values of :data:`NegativeSampling`.
NEGATIVE_SAMPLINGS: Final[tuple[NegativeSampling, ...]] = ("ray", "volume")


def check_negative_sampling(sampling: str, key: str = "negative_sampling") -> None:
    """Raise :class:`~queryocc_pl.errors.ConfigError` (a ``ValueError``) naming ``key`` unless
    ``sampling`` is one of :data:`NEGATIVE_SAMPLINGS`; the one check of this value
    (:class:`~queryocc_pl.supervision.config.SupervisionConfig` runs it at construction)."""
    if sampling not in NEGATIVE_SAMPLINGS:
        raise ConfigError(f"{key} must be 'ray' or 'volume', got {sampling!r}")


def negative_fraction(u: Float[Tensor, " q"], sampling: NegativeSampling) -> Float[Tensor, " q"]:
    """Ray fractions ``r`` in (0, 1) of negatives from uniform draws ``u`` in (0, 1).

    ``ray``: ``r = u``, uniform along each ray (the paper's eq. 3). ``volume``: ``r = u^(1/3)``,
    density proportional to ``r^2``, i.e. uniform in the cone of rays a camera sweeps, so far free
    space gets as many negatives per cubic metre as near free space (with ``ray``, the density
    falls with the square of the distance while surface positives do not).
    """
    check_negative_sampling(sampling)
    return u if sampling == "ray" else u.pow(1.0 / 3.0)


def _draw(
    n: int, n_points: int, generator: torch.Generator | None
) -> tuple[Int[Tensor, " q"], Float[Tensor, " q"]]:
    """``n`` uniform point indices in ``[0, n_points)`` and ``n`` uniform ``r`` in (0, 1)."""
    bits = torch.randint(0, 2**_RANDOM_BITS, (n,), generator=generator, dtype=torch.int64)
    r = (bits >> (_RANDOM_BITS - _UNIFORM_BITS)).float().add_(0.5).mul_(1.0 / 2**_UNIFORM_BITS)
    return bits.remainder_(n_points), r


def range_interval(
    start: Float[Tensor, "p 3"], step: Float[Tensor, "p 3"], max_range_m: float
) -> tuple[Float[Tensor, " p"], Float[Tensor, " p"]]:
    """``[lo, hi]`` (float64) of the ``s`` in [0, 1] with ``start + s * step`` inside the square
    ``|x|, |y| <= max_range_m`` (slab clipping); empty where ``hi <= lo``."""
    xy0, dxy = start[:, :2].double(), step[:, :2].double()
    inside = xy0.abs() <= max_range_m
    moving = dxy != 0
    safe = torch.where(moving, dxy, torch.ones_like(dxy))
    t1, t2 = (-max_range_m - xy0) / safe, (max_range_m - xy0) / safe
    inf = torch.full_like(xy0, torch.inf)
    lo = torch.where(moving, torch.minimum(t1, t2), torch.where(inside, -inf, inf))
    hi = torch.where(moving, torch.maximum(t1, t2), torch.where(inside, inf, -inf))
    return lo.amax(dim=1).clamp(0.0, 1.0), hi.amin(dim=1).clamp(0.0, 1.0)


def _open_uniform(n: int, generator: torch.Generator | None) -> Float[Tensor, "p 2"]:
    """``(n, 2)`` float64 uniforms in the open interval (0, 1)."""
    bits = torch.randint(0, 2**53, (n, 2), generator=generator, dtype=torch.int64)
    return (bits.double() + 0.5) * 2.0**-53


def _cdf(r: Float[Tensor, " p"], sampling: NegativeSampling) -> Float[Tensor, " p"]:
    """The distribution function of :func:`negative_fraction`'s ``r``: ``r`` or ``r^3``."""
    check_negative_sampling(sampling)
    return r if sampling == "ray" else r.pow(3)


def _draw_in_range(
    n: int,
    lo: Float[Tensor, " p"],
    hi: Float[Tensor, " p"],
    cdf: NegativeSampling,
    generator: torch.Generator | None,
    what: str,
) -> tuple[Int[Tensor, " q"], Float[Tensor, " q"]]:
    """``n`` (point, ``s``) pairs: points with probability proportional to the mass of ``s`` in
    ``[lo, hi]`` under ``cdf`` (``ray``: uniform; ``volume``: ``s^3``), ``s`` from that mass."""
    f_lo = _cdf(lo, cdf)
    mass = (_cdf(hi.maximum(lo), cdf) - f_lo).clamp_min(0.0)
    cumulative = mass.cumsum(0)
    total = float(cumulative[-1]) if len(cumulative) else 0.0
    if not total > 0:
        raise ValueError(f"max_range_m: no {what} lies within the range")
    u = _open_uniform(n, generator)
    pick = torch.searchsorted(cumulative, u[:, 0] * total, right=True).clamp_max(len(mass) - 1)
    v = f_lo[pick] + u[:, 1] * mass[pick]
    s = v if cdf == "ray" else v.pow(1.0 / 3.0)
    s = torch.minimum(torch.maximum(s, lo[pick]), hi[pick])  # round-off
    return pick, s.float()


def _ranged_draws(
    cloud: PointCloud,
    ray: Float[Tensor, "p 3"],
    usable: Bool[Tensor, " p"],
    n_queries: int,
    delta_m: float,
    max_range_m: float,
    negative_sampling: NegativeSampling,
    generator: torch.Generator | None,
) -> tuple[Int[Tensor, " q"], Float[Tensor, " q"]]:
    """Point index and ``r`` of every query, conditioned on the query lying within range."""
    if not max_range_m > 0:
        raise ValueError(f"generate_queries: max_range_m must be > 0, got {max_range_m}")
    n_neg = n_queries // 2
    ray_cpu, usable_cpu = ray.cpu(), usable.cpu()
    # negatives o + r (p - o), r in (0, 1); positives p + s delta (p - o) / |p - o|, s in (0, 1)
    lo, hi = range_interval(cloud.origins_ego.cpu(), ray_cpu, max_range_m)
    hi = torch.where(usable_cpu, hi, lo)
    neg_index, neg_r = _draw_in_range(
        n_neg, lo, hi, negative_sampling, generator, "point's ray (no negative)"
    )
    buffer = ray_cpu * (delta_m / ray_cpu.norm(dim=1).clamp_min(MIN_RAY_LENGTH_M)).unsqueeze(1)
    lo, hi = range_interval(cloud.points_ego.cpu(), buffer, max_range_m)
    hi = torch.where(usable_cpu, hi, lo)
    pos_index, pos_s = _draw_in_range(
        n_queries - n_neg, lo, hi, "ray", generator, "point's buffer (no positive)"
    )
    return torch.cat([neg_index, pos_index]), torch.cat([neg_r, pos_s * delta_m])


def draw_queries(
    cloud: PointCloud,
    ray: Float[Tensor, "p 3"],
    usable: Bool[Tensor, " p"],
    n_queries: int,
    delta_m: float,
    generator: torch.Generator | None = None,
    max_range_m: float | None = None,
    negative_sampling: NegativeSampling = "ray",
) -> QueryDraws:
    """Every random choice of :func:`generate_queries`: each query's point and ``r``.

    Args:
        cloud: the sample's supervision cloud.
        ray: ``(p, 3)`` the cloud's rays ``points_ego - origins_ego`` (metres; given so that
            :func:`generate_queries` computes them once).
        usable: ``(p,)`` the points with a ray of at least :data:`MIN_RAY_LENGTH_M`, the only
            ones drawn.
        n_queries, delta_m, generator, max_range_m, negative_sampling: as
            :func:`generate_queries`.

    Raises:
        ValueError: no usable point, or no ray / buffer within ``max_range_m``.
    """
    n_usable = int(usable.sum())
    if n_usable == 0:
        raise ValueError(
            f"generate_queries: no usable point in a cloud of {len(cloud)} (all within "
            f"{MIN_RAY_LENGTH_M} m of their origin)"
        )
    n_neg = n_queries // 2
    if max_range_m is None:
        pick, r = _draw(n_queries, n_usable, generator)
        # Negatives: [:n_neg], positives: [n_neg:]; usually every point is usable.
        if n_usable == len(cloud):
            point_index = pick
        else:
            point_index = gather_rows(usable.nonzero().squeeze(1).cpu(), pick)
        r[:n_neg] = negative_fraction(r[:n_neg], negative_sampling)
        r[n_neg:] *= delta_m
    else:
        point_index, r = _ranged_draws(
            cloud, ray, usable, n_queries, delta_m, max_range_m, negative_sampling, generator
        )
    return QueryDraws(point_index=point_index, ray_r=r, n_negatives=n_neg)


def generate_queries(
    cloud: PointCloud,
    n_queries: int = DEFAULT_N_QUERIES,
    delta_m: float = DEFAULT_DELTA_M,
    generator: torch.Generator | None = None,
    max_range_m: float | None = None,
    negative_sampling: NegativeSampling = "ray",
) -> QueryTargets:
    """Balanced positive/negative 4D queries with targets, fully vectorised.

    Args:
        cloud: the sample's supervision cloud, already in ego t0 with times relative to t0.
        n_queries: total ``Q`` (``Q // 2`` negatives, the rest positives), >= 2.
        delta_m: length of the occupied buffer behind each point, metres.
        generator: CPU generator; the same seed gives the same queries.
        max_range_m: if given, no query has ``|x|`` or ``|y|`` beyond it: the queries are drawn
            conditioned on lying within it (see the module), near parts of far rays included.
        negative_sampling: where on the ray negatives fall (:func:`negative_fraction`): ``ray``
            (the paper, r uniform) or ``volume`` (uniform in the volume the rays sweep).

    Raises:
        ValueError: on ``n_queries < 2``, ``delta_m <= 0``, or no usable point left (empty cloud,
            all at their own origin, or no ray / buffer within ``max_range_m``).
    """
    if n_queries < 2:
        raise ValueError(f"generate_queries: n_queries must be >= 2, got {n_queries}")
    if not delta_m > 0:
        raise ValueError(f"generate_queries: delta_m must be > 0, got {delta_m}")
    ray = cloud.points_ego - cloud.origins_ego
    length = ray.norm(dim=-1)
    draws = draw_queries(
        cloud,
        ray,
        length >= MIN_RAY_LENGTH_M,
        n_queries,
        delta_m,
        generator,
        max_range_m,
        negative_sampling,
    )
    device = cloud.points_ego.device
    n_neg = draws.n_negatives
    point_index = draws.point_index.to(device)
    r = draws.ray_r.to(device)
    # Per point, packed so a query costs two 4-float gathers, the first straight into the output:
    # [p | t] and [p - o | 1 / ||p - o||].
    inv_length = length.clamp_min(MIN_RAY_LENGTH_M).reciprocal().unsqueeze(1)
    point_time = torch.cat([cloud.points_ego, cloud.time_s.unsqueeze(1)], dim=1)
    ray_scale = torch.cat([ray, inv_length], dim=1)
    queries = gather_rows(point_time, point_index, out=torch.empty(n_queries, 4, device=device))
    ray_rows = gather_rows(ray_scale, point_index)
    # Both kinds as p + s (p - o): a negative o + r (p - o) is s = r - 1, a positive
    # p + r (p - o) / ||p - o|| is s = r / ||p - o||.
    s = torch.empty_like(r)
    torch.sub(r[:n_neg], 1.0, out=s[:n_neg])
    torch.mul(r[n_neg:], ray_rows[n_neg:, 3], out=s[n_neg:])
    queries[:, :3].addcmul_(ray_rows[:, :3], s.unsqueeze(1))

    occ = torch.zeros(n_queries, device=device)
    occ[n_neg:] = 1.0
    pos_index = point_index[n_neg:]
    sem = torch.empty(n_queries, dtype=torch.int64, device=device)
    sem[:n_neg] = UNKNOWN_TRAIN_ID
    gather_rows(cloud.sem, pos_index, out=sem[n_neg:])
    vfm = vfm_mask = None
    if cloud.vfm is not None and cloud.vfm_mask is not None:
        vfm_mask = torch.zeros(n_queries, dtype=torch.bool, device=device)
        gather_rows(cloud.vfm_mask, pos_index, out=vfm_mask[n_neg:])
        # Gathered straight into the output: (q, d) is the largest tensor of a sample.
        vfm = torch.empty(n_queries, cloud.vfm.shape[1], device=device)
        vfm[:n_neg] = 0.0
        gather_rows(cloud.vfm, pos_index, out=vfm[n_neg:])
        invalid = ~vfm_mask[n_neg:]
        if bool(invalid.any()):  # features without validity are not trusted to be zero
            vfm[n_neg:].masked_fill_(invalid.unsqueeze(1), 0.0)
    return QueryTargets(
        queries=queries,
        occ=occ,
        sem=sem,
        vfm=vfm,
        vfm_mask=vfm_mask,
        n_negatives=n_neg,
    )


def free_space_queries(
    rays: PointCloud,
    n_queries: int,
    generator: torch.Generator | None = None,
    negative_sampling: NegativeSampling = "ray",
    max_range_m: float | None = None,
) -> Float[Tensor, "q 4"]:
    """Negative (free) queries ``o + r (p - o)``, r in (0, 1), along rays that hit nothing.

    A pixel whose pseudo depth lies beyond the supervised range (the sky, where a metric-depth
    model returns its far limit) observed free space all along its ray but no surface; ``rays``
    holds such rays truncated at the range limit (``points_ego`` = the truncated end). They give
    negatives only, never positives. With ``max_range_m``, only the in-range part of the rays
    (as :func:`generate_queries`).

    Returns:
        ``(n_queries, 4)`` x, y, z (the cloud's frame) and t.
    """
    if len(rays) == 0:
        raise ValueError("free_space_queries: no free-space ray")
    if max_range_m is None:
        pick, r = _draw(n_queries, len(rays), generator)
        r = negative_fraction(r, negative_sampling)
    else:
        lo, hi = range_interval(
            rays.origins_ego.cpu(), (rays.points_ego - rays.origins_ego).cpu(), max_range_m
        )
        pick, r = _draw_in_range(n_queries, lo, hi, negative_sampling, generator, "free-space ray")
    pick = pick.to(rays.points_ego.device)
    r = r.to(rays.points_ego.device)
    origins = gather_rows(rays.origins_ego, pick)
    ends = gather_rows(rays.points_ego, pick)
    xyz = origins + r.unsqueeze(1) * (ends - origins)
    return torch.cat([xyz, gather_rows(rays.time_s.unsqueeze(1), pick)], dim=1)
