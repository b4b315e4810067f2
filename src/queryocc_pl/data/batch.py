"""The unified batch: the contract between every datamodule and the model.

Its keys as a table for readers: ``docs/architecture.md``, "The unified batch"; the specification
below (``_SAMPLE_SPEC``) is the contract itself.

A datamodule's ``Dataset`` returns one :class:`QueryOccSample` per item; :func:`collate_samples`
pads cameras (recording real ones in ``camera_mask``) and stacks the fixed-size query tensors into
a :class:`QueryOccBatch`. Both validate shapes and dtypes on construction and raise a
``ValueError`` that names the offending key, so a bad loader fails at its source, not deep inside
the model.

Unreadable samples in evaluation (``on_bad_sample: skip``): an evaluation set returns a
:class:`BadSample` marker instead of substituting another sample (which would count that one
twice in the metrics); :func:`collate_samples` drops the markers and lists their tokens in the
batch's ``bad_tokens``, and a batch of markers only becomes a :class:`SkippedBatch`, which the
evaluation steps record and otherwise ignore.

Dimension names: ``b`` batch, ``n`` cameras, ``h w`` image pixels, ``hf wf`` feature-stride
pixels, ``q`` queries, ``d`` VFM feature width, ``k`` RayIoU origins, ``x y z`` Occ3D voxels,
``lp`` the keyframe's lidar points of the lidar-segmentation evaluation.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import torch
from torch import Tensor

from queryocc_pl.data.camera_rig import CameraRig

# key -> (dtype, symbolic shape) of one sample; ``None`` entries of the shape are free.
_SAMPLE_SPEC: dict[str, tuple[torch.dtype, tuple[str, ...]]] = {
    "images": (torch.float32, ("n", "3", "h", "w")),
    "intrinsics": (torch.float32, ("n", "3", "3")),
    "ego_SE3_cam": (torch.float32, ("n", "4", "4")),
    "cam_time_s": (torch.float32, ("n",)),
    "queries": (torch.float32, ("q", "4")),
    "occ": (torch.float32, ("q",)),
    "sem": (torch.int64, ("q",)),
    "depth": (torch.float32, ("n", "hf", "wf")),
    "vfm": (torch.float32, ("q", "d")),
    "vfm_mask": (torch.bool, ("q",)),
    "occ3d_semantics": (torch.uint8, ("200", "200", "16")),
    "mask_camera": (torch.bool, ("200", "200", "16")),
    "ray_origins": (torch.float64, ("k", "3")),  # float64 as SparseOcc, for ray-exact RayIoU
    "render_rays": (torch.float32, ("rend", "8")),
    "render_sem": (torch.int64, ("rend",)),
    "render_vfm": (torch.float32, ("rend", "d")),
    "render_vfm_mask": (torch.bool, ("rend",)),
    "lidarseg_points": (torch.float32, ("lp", "3")),
    "lidarseg_labels": (torch.int64, ("lp", "2")),  # ground truth, pseudo-labels
}
_LIDARSEG_KEYS = ("lidarseg_points", "lidarseg_labels")
_RENDER_KEYS = ("render_rays", "render_sem")
_OPTIONAL_KEYS = (
    "vfm",
    *_RENDER_KEYS,
    "render_vfm",
    "render_vfm_mask",
    "vfm_mask",
    "occ3d_semantics",
    "mask_camera",
    "ray_origins",
    *_LIDARSEG_KEYS,
)
_EVAL_KEYS = ("occ3d_semantics", "mask_camera", "ray_origins", *_LIDARSEG_KEYS)
#: keys whose size differs per sample: a batch holds them as lists of per-sample tensors
_LIST_KEYS = ("ray_origins", *_LIDARSEG_KEYS)


def _present_keys(record: Any) -> Iterator[tuple[str, Any]]:
    """The contract keys ``record`` (a sample or a batch) holds, in contract order; a missing
    required key raises."""
    for key in _SAMPLE_SPEC:
        value = getattr(record, key)
        if value is None:
            if key not in _OPTIONAL_KEYS:
                raise ValueError(f"batch key {key!r} is required but missing")
            continue
        yield key, value


def _check(key: str, value: Tensor, sizes: dict[str, int], leading: tuple[str, ...] = ()) -> None:
    """Check one tensor against the spec, binding symbolic sizes in ``sizes`` as it goes."""
    dtype, shape = _SAMPLE_SPEC[key]
    shape = leading + shape
    if not isinstance(value, Tensor):
        raise ValueError(f"batch key {key!r}: expected a torch.Tensor, got {type(value).__name__}")
    if value.dtype != dtype:
        raise ValueError(f"batch key {key!r}: expected dtype {dtype}, got {value.dtype}")
    if value.ndim != len(shape):
        raise ValueError(
            f"batch key {key!r}: expected {len(shape)} dims ({', '.join(shape)}), got shape "
            f"{tuple(value.shape)}"
        )
    for name, size in zip(shape, value.shape, strict=False):
        if name.isdigit():
            if size != int(name):
                raise ValueError(
                    f"batch key {key!r}: expected shape ({', '.join(shape)}), got {tuple(value.shape)}"
                )
        elif sizes.setdefault(name, size) != size:
            raise ValueError(
                f"batch key {key!r}: dimension {name!r} is {size} but other keys have "
                f"{sizes[name]} (shape {tuple(value.shape)})"
            )


def _check_together(record: Any, keys: tuple[str, ...]) -> None:
    """``keys`` are all present or all absent in ``record``."""
    present = [getattr(record, key) is not None for key in keys]
    if any(present) and not all(present):
        raise ValueError(f"batch keys {', '.join(map(repr, keys))} must be given together")


def _map_tensors(obj: Any, fn: Any) -> Any:
    """Apply ``fn`` to every tensor field (and tensors inside list fields) of a dataclass."""
    changes: dict[str, Any] = {}
    for f in fields(obj):
        value = getattr(obj, f.name)
        if isinstance(value, Tensor):
            changes[f.name] = fn(value)
        elif isinstance(value, list) and value and isinstance(value[0], Tensor):
            changes[f.name] = [fn(v) for v in value]
    return replace(obj, **changes)


@dataclass(frozen=True)
class QueryOccSample:
    """One training or evaluation sample, all geometry in the ego frame at t0.

    Attributes:
        images: ``(n, 3, h, w)`` normalised images.
        intrinsics: ``(n, 3, 3)`` pinhole intrinsics of the resized/cropped images, px.
        ego_SE3_cam: ``(n, 4, 4)`` camera -> ego(t0).
        cam_time_s: ``(n,)`` capture time minus t0.
        queries: ``(q, 4)`` x, y, z in metres (ego t0) and t in seconds.
        occ: ``(q,)`` 1 occupied, 0 free.
        sem: ``(q,)`` trained class id 0..14, -1 where unknown or free.
        depth: ``(n, hf, wf)`` depth target at the feature stride in metres, 0 = none.
        dataset, token: provenance.
        vfm, vfm_mask: ``(q, d)`` and ``(q,)`` distillation target and where it is valid.
        occ3d_semantics, mask_camera: ``(200, 200, 16)`` Occ3D GT (eval only).
        ray_origins: ``(k, 3)`` RayIoU origins in metres, ego t0 (eval only).
        render_rays, render_sem: ``(r, 8)`` camera rays of the rendering supervision (origin xyz
            m, unit direction xyz, time s, depth target m along the ray; 0 = none) and their
            ``(r,)`` trained id (-1 none), :mod:`queryocc_pl.supervision.render_rays`.
        render_vfm, render_vfm_mask: ``(r, d)`` and ``(r,)`` their VFM target and where valid.
        lidarseg_points, lidarseg_labels: the lidar-segmentation evaluation (``lidarseg: true``
            in the nuScenes datamodule): every point of the keyframe's LIDAR_TOP sweep in file
            order, ``(lp, 3)`` metres in ego t0 (a non-finite point is 0, 0, 0 and not
            evaluated), and ``(lp, 2)`` int64 trained ids: its nuScenes-lidarseg label (column 0)
            and the pseudo-labels' id for it (column 1: projection into the keyframe's semantic
            maps, as the lidar source labels points); -1 = not evaluated / none.
    """

    images: Tensor
    intrinsics: Tensor
    ego_SE3_cam: Tensor
    cam_time_s: Tensor
    queries: Tensor
    occ: Tensor
    sem: Tensor
    depth: Tensor
    dataset: str
    token: str
    # distillation targets
    vfm: Tensor | None = None
    vfm_mask: Tensor | None = None
    # evaluation: Occ3D mIoU and RayIoU
    occ3d_semantics: Tensor | None = None
    mask_camera: Tensor | None = None
    ray_origins: Tensor | None = None
    # rendering supervision
    render_rays: Tensor | None = None
    render_sem: Tensor | None = None
    render_vfm: Tensor | None = None
    render_vfm_mask: Tensor | None = None
    # evaluation: lidar segmentation
    lidarseg_points: Tensor | None = None
    lidarseg_labels: Tensor | None = None

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        for key, value in _present_keys(self):
            _check(key, value, sizes)
        if (self.vfm is None) != (self.vfm_mask is None):
            raise ValueError("batch keys 'vfm' and 'vfm_mask' must be given together")
        _check_together(self, _LIDARSEG_KEYS)
        _check_together(self, _RENDER_KEYS)
        _check_together(self, ("render_vfm", "render_vfm_mask"))
        for key in ("dataset", "token"):
            if not isinstance(getattr(self, key), str):
                raise ValueError(
                    f"batch key {key!r}: expected str, got {type(getattr(self, key)).__name__}"
                )

    @property
    def num_cameras(self) -> int:
        return self.images.shape[0]

    def to(self, device: torch.device | str, non_blocking: bool = False) -> QueryOccSample:
        return _map_tensors(self, lambda t: t.to(device, non_blocking=non_blocking))


@dataclass(frozen=True)
class QueryOccBatch:
    """A collated batch: the fields of :class:`QueryOccSample` with a leading ``b`` dimension.

    Cameras are padded to the batch's largest rig; ``camera_mask`` ``(b, n)`` marks real ones
    (padded cameras have zero images, identity extrinsics and intrinsics, zero depth targets).
    ``ray_origins`` stays a list of ``(k_i, 3)`` tensors because ``k`` differs per sample, and
    so do the ``lidarseg_*`` keys (a sweep's point count differs).
    ``bad_tokens`` lists the samples of this batch that could not be read and were dropped
    (evaluation with ``on_bad_sample: skip``; they are not among the ``b`` samples).
    """

    # per camera, padded to the batch's largest rig: the network input (QueryOccBatch.cameras)
    # and the depth targets
    images: Tensor
    camera_mask: Tensor
    intrinsics: Tensor
    ego_SE3_cam: Tensor
    cam_time_s: Tensor
    depth: Tensor
    # per query, stacked (every sample has the same query count)
    queries: Tensor
    occ: Tensor
    sem: Tensor
    # provenance, one entry per sample
    dataset: list[str]
    token: list[str]
    vfm: Tensor | None = None
    vfm_mask: Tensor | None = None
    occ3d_semantics: Tensor | None = None
    mask_camera: Tensor | None = None
    ray_origins: list[Tensor] | None = None
    render_rays: Tensor | None = None
    render_sem: Tensor | None = None
    render_vfm: Tensor | None = None
    render_vfm_mask: Tensor | None = None
    lidarseg_points: list[Tensor] | None = None
    lidarseg_labels: list[Tensor] | None = None
    bad_tokens: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        per_sample: list[dict[str, int]] = []
        for key, value in _present_keys(self):
            if key in _LIST_KEYS:
                if not isinstance(value, list) or len(value) != sizes["b"]:
                    raise ValueError(
                        f"batch key {key!r}: expected a list with one tensor per sample"
                    )
                per_sample = per_sample or [{} for _ in value]
                for tensor, sample_sizes in zip(value, per_sample, strict=True):
                    _check(key, tensor, sample_sizes)
                continue
            _check(key, value, sizes, leading=("b",))
        _check_together(self, _LIDARSEG_KEYS)
        _check_together(self, _RENDER_KEYS)
        _check_together(self, ("render_vfm", "render_vfm_mask"))
        if self.camera_mask.dtype != torch.bool or tuple(self.camera_mask.shape) != (
            sizes["b"],
            sizes["n"],
        ):
            raise ValueError(
                f"batch key 'camera_mask': expected bool (b, n) = ({sizes['b']}, {sizes['n']}), got "
                f"{self.camera_mask.dtype} {tuple(self.camera_mask.shape)}"
            )
        for key in ("dataset", "token"):
            if len(getattr(self, key)) != sizes["b"]:
                raise ValueError(f"batch key {key!r}: expected {sizes['b']} entries")

    @property
    def batch_size(self) -> int:
        return self.images.shape[0]

    @property
    def cameras(self) -> CameraRig:
        """The network's camera input: images, mask, intrinsics, poses and capture times."""
        return CameraRig(
            self.images, self.camera_mask, self.intrinsics, self.ego_SE3_cam, self.cam_time_s
        )

    @property
    def has_eval_targets(self) -> bool:
        return self.occ3d_semantics is not None

    def to(self, device: torch.device | str, non_blocking: bool = False) -> QueryOccBatch:
        """Move every tensor (including the ``ray_origins`` list) to ``device``."""
        return _map_tensors(self, lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> QueryOccBatch:
        """Page-lock every tensor; called by ``DataLoader(pin_memory=True)``."""
        return _map_tensors(self, lambda t: t.pin_memory())


@dataclass(frozen=True)
class BadSample:
    """An evaluation item whose files could not be read (``on_bad_sample: skip``).

    Returned by an evaluation dataset in place of a :class:`QueryOccSample`;
    :func:`collate_samples` drops it and records ``token`` in the batch's ``bad_tokens``.

    Attributes:
        dataset, token: provenance of the unreadable sample.
        error: the error that made it unreadable (type and message).
    """

    dataset: str
    token: str
    error: str


@dataclass(frozen=True)
class SkippedBatch:
    """A collated batch whose every sample was a :class:`BadSample`: nothing to evaluate.

    Has the few members that loops and callbacks look at (``batch_size`` 0, no evaluation
    targets, ``to`` / ``pin_memory`` as no-ops), so it passes through Lightning unchanged.
    """

    dataset: list[str]
    bad_tokens: list[str]

    @property
    def batch_size(self) -> int:
        return 0

    @property
    def has_eval_targets(self) -> bool:
        return False

    def to(self, device: torch.device | str, non_blocking: bool = False) -> SkippedBatch:
        return self

    def pin_memory(self) -> SkippedBatch:
        return self


def _pad_cameras(values: list[Tensor], n_max: int, fill: Tensor | float) -> Tensor:
    out = []
    for value in values:
        missing = n_max - value.shape[0]
        if missing:
            pad = (
                fill.to(value).expand(missing, *value.shape[1:])
                if isinstance(fill, Tensor)
                else value.new_full((missing, *value.shape[1:]), fill)
            )
            value = torch.cat([value, pad], dim=0)
        out.append(value)
    return torch.stack(out)


def collate_samples(
    items: Sequence[QueryOccSample | BadSample],
) -> QueryOccBatch | SkippedBatch:
    """Collate samples of possibly different camera rigs into one :class:`QueryOccBatch`.

    :class:`BadSample` markers are dropped and their tokens listed in ``bad_tokens``; when every
    item is one, the result is a :class:`SkippedBatch`.

    Raises:
        ValueError: on an empty list, differing image sizes or query counts (named by key), or
            evaluation targets present in some samples only.
    """
    if not items:
        raise ValueError("collate_samples: empty list of samples")
    bad = [s for s in items if isinstance(s, BadSample)]
    samples = [s for s in items if not isinstance(s, BadSample)]
    bad_tokens = [s.token for s in bad]
    if not samples:
        return SkippedBatch(dataset=[s.dataset for s in bad], bad_tokens=bad_tokens)
    for key in ("images", "depth"):
        shapes = {tuple(s.__getattribute__(key).shape[1:]) for s in samples}
        if len(shapes) > 1:
            raise ValueError(
                f"batch key {key!r}: samples have different per-camera shapes {sorted(shapes)}; "
                "configure the datamodules to one input size"
            )
    for key in ("queries", "occ", "sem"):
        counts = {s.__getattribute__(key).shape[0] for s in samples}
        if len(counts) > 1:
            raise ValueError(
                f"batch key {key!r}: samples have different query counts {sorted(counts)}"
            )
    n_max = max(s.num_cameras for s in samples)
    eye4 = torch.eye(4)
    eye3 = torch.eye(3)
    camera_mask = torch.zeros(len(samples), n_max, dtype=torch.bool)
    for i, s in enumerate(samples):
        camera_mask[i, : s.num_cameras] = True

    vfm = vfm_mask = None
    if any(s.vfm is not None for s in samples):
        widths = {s.vfm.shape[1] for s in samples if s.vfm is not None}
        if len(widths) > 1:
            raise ValueError(
                f"batch key 'vfm': samples have different feature widths {sorted(widths)}"
            )
        (width,) = widths
        q = samples[0].queries.shape[0]
        vfm = torch.stack([s.vfm if s.vfm is not None else torch.zeros(q, width) for s in samples])
        vfm_mask = torch.stack(
            [
                s.vfm_mask if s.vfm_mask is not None else torch.zeros(q, dtype=torch.bool)
                for s in samples
            ]
        )

    render_fields = _collate_render_rays(samples)
    eval_fields: dict[str, Any] = {}
    for key in _EVAL_KEYS:
        present = [getattr(s, key) is not None for s in samples]
        if any(present) and not all(present):
            raise ValueError(f"batch key {key!r}: present in some samples of the batch but not all")
        if all(present):
            values = [getattr(s, key) for s in samples]
            eval_fields[key] = values if key in _LIST_KEYS else torch.stack(values)

    return QueryOccBatch(
        images=_pad_cameras([s.images for s in samples], n_max, 0.0),
        camera_mask=camera_mask,
        intrinsics=_pad_cameras([s.intrinsics for s in samples], n_max, eye3),
        ego_SE3_cam=_pad_cameras([s.ego_SE3_cam for s in samples], n_max, eye4),
        cam_time_s=_pad_cameras([s.cam_time_s for s in samples], n_max, 0.0),
        queries=torch.stack([s.queries for s in samples]),
        occ=torch.stack([s.occ for s in samples]),
        sem=torch.stack([s.sem for s in samples]),
        depth=_pad_cameras([s.depth for s in samples], n_max, 0.0),
        dataset=[s.dataset for s in samples],
        token=[s.token for s in samples],
        vfm=vfm,
        vfm_mask=vfm_mask,
        bad_tokens=bad_tokens,
        **render_fields,
        **eval_fields,
    )


def _collate_render_rays(samples: list[QueryOccSample]) -> dict[str, Tensor]:
    """The stacked ``render_*`` keys (all samples or none; a sample without VFM targets gets
    zeros and a false mask)."""
    present = [s.render_rays is not None for s in samples]
    if not any(present):
        return {}
    if not all(present):
        raise ValueError(
            "batch key 'render_rays': present in some samples of the batch but not all"
        )
    counts = {s.render_rays.shape[0] for s in samples if s.render_rays is not None}
    if len(counts) > 1:
        raise ValueError(
            f"batch key 'render_rays': samples have different ray counts {sorted(counts)}"
        )
    fields = {
        "render_rays": torch.stack([s.render_rays for s in samples]),  # type: ignore[misc]
        "render_sem": torch.stack([s.render_sem for s in samples]),  # type: ignore[misc]
    }
    if any(s.render_vfm is not None for s in samples):
        (r,) = counts
        (width,) = {s.render_vfm.shape[1] for s in samples if s.render_vfm is not None}
        fields["render_vfm"] = torch.stack(
            [s.render_vfm if s.render_vfm is not None else torch.zeros(r, width) for s in samples]
        )
        fields["render_vfm_mask"] = torch.stack(
            [
                s.render_vfm_mask
                if s.render_vfm_mask is not None
                else torch.zeros(r, dtype=torch.bool)
                for s in samples
            ]
        )
    return fields
