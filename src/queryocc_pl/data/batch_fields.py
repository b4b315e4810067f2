"""The unified batch's fields, declared once: the table every other part of the contract follows.

:data:`FIELDS` holds one :class:`BatchField` row per key of a sample and of a batch: its dtype,
its symbolic per-sample shape, whether it is optional and which keys must come with it, how
:func:`~queryocc_pl.data.batch.collate_samples` combines it, where the sample assembly takes it
from, and what it means. From the table follow

* the dataclasses' fields (:func:`dataclass_fields`, their docstrings :func:`attributes_doc`):
  :mod:`queryocc_pl.data.batch` makes them with :func:`dataclasses.make_dataclass` into the
  bases of ``QueryOccSample`` and ``QueryOccBatch``, whose class statements add the checks,
  properties and methods (the classes stay ordinary module-level classes, picklable for
  DataLoader workers, and the test suite's jaxtyping hook still sees them);
* the sample and batch validation (dtype, shape, symbolic sizes bound across keys, groups);
* the collate (each row's :class:`Collate` rule);
* the supervision keys of a sample (:attr:`BatchField.source`,
  :func:`queryocc_pl.data.keyframe_dataset.supervision_fields`);
* the table in ``docs/architecture.md``, "The unified batch" (:func:`markdown_table`; a test
  checks that the file holds exactly its output).

Adding an optional target is one row here plus its producer (a ``source`` attribute of the
supervision targets, or a dataset's evaluation fields). A row is placed before the first
optional one when it is required (the generated constructors take required keys first); the
row order is the order of the constructors' fields and of the validation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any, Final, Literal

import torch
from torch import Tensor


class Collate(Enum):
    """How :func:`~queryocc_pl.data.batch.collate_samples` combines one key of the samples."""

    #: pad to the batch's largest rig with :attr:`BatchField.fill`, then stack
    PAD_CAMERAS = "pad cameras"
    #: stack; the size must agree across samples and an optional key be in all or none
    STACK = "stack"
    #: stack; a sample without it gets zeros (a mask: False), so its loss term is masked
    STACK_OR_ZERO = "stack, zeros where absent"
    #: a list with one entry per sample (sizes differ per sample); all or none
    LIST = "list per sample"
    #: made by the collate itself; not a key of a sample
    BATCH = "made by the collate"


@dataclass(frozen=True)
class BatchField:
    """One key of the unified batch.

    Attributes:
        name: the key (the dataclasses' attribute and constructor keyword).
        dtype: the tensor dtype, or ``str`` for the provenance keys.
        shape: symbolic shape of one sample's value; names bind one size across the keys of a
            sample (numbers are fixed sizes); a batch prepends ``b`` unless the row collates as
            a list.
        optional: may be absent (``None``).
        group: keys with the same group are all present or all absent.
        collate: how a batch combines the samples' values.
        doc: one line of meaning (the docs table's last column).
        fill: with :attr:`Collate.PAD_CAMERAS`, what padded cameras hold: a value, or the
            identity matrix.
        source: the attribute path on the supervision targets (``SupervisionTargets``) the
            sample assembly reads the key from; ``None`` for keys made elsewhere.
    """

    name: str
    dtype: torch.dtype | type[str]
    shape: tuple[str, ...]
    optional: bool
    group: str | None
    collate: Collate
    doc: str
    fill: float | Literal["identity"] = 0.0
    source: str | None = None

    @property
    def is_tensor(self) -> bool:
        return isinstance(self.dtype, torch.dtype)

    @property
    def in_sample(self) -> bool:
        return self.collate is not Collate.BATCH


_F32, _I64, _BOOL = torch.float32, torch.int64, torch.bool
_PAD, _STACK, _ZERO, _LIST = Collate.PAD_CAMERAS, Collate.STACK, Collate.STACK_OR_ZERO, Collate.LIST

#: Every key of the unified batch, in constructor and validation order.
# fmt: off
FIELDS: Final[tuple[BatchField, ...]] = (
    BatchField("images", _F32, ("n", "3", "h", "w"), False, None, _PAD, "normalised input images"),
    BatchField(
        "camera_mask", _BOOL, ("n",), False, None, Collate.BATCH, "real cameras (False: padding)"
    ),
    BatchField(
        "intrinsics", _F32, ("n", "3", "3"), False, None, _PAD,
        "pinhole intrinsics of the resized/cropped image, px", fill="identity",
    ),
    BatchField(
        "ego_SE3_cam", _F32, ("n", "4", "4"), False, None, _PAD, "camera → ego at t0",
        fill="identity",
    ),
    BatchField("cam_time_s", _F32, ("n",), False, None, _PAD, "capture time − t0 [s]"),
    BatchField(
        "queries", _F32, ("q", "4"), False, None, _STACK, "x, y, z [m] in ego t0, t [s]",
        source="queries",
    ),
    BatchField("occ", _F32, ("q",), False, None, _STACK, "1 occupied, 0 free", source="occ"),
    BatchField(
        "sem", _I64, ("q",), False, None, _STACK, "trained class 0..14, −1 unknown or free",
        source="sem",
    ),
    BatchField(
        "depth", _F32, ("n", "hf", "wf"), False, None, _PAD,
        "depth target [m] at the feature stride, 0 = none", source="depth",
    ),
    BatchField("dataset", str, (), False, None, _LIST, "provenance: the dataset's name"),
    BatchField("token", str, (), False, None, _LIST, "provenance: the keyframe's token"),
    BatchField(
        "vfm", _F32, ("q", "d"), True, "vfm", _ZERO,
        "distillation target of the queries (with VFM features)", source="vfm",
    ),
    BatchField(
        "vfm_mask", _BOOL, ("q",), True, "vfm", _ZERO, "where `vfm` is valid",
        source="vfm_mask",
    ),
    BatchField(
        "occ3d_semantics", torch.uint8, ("200", "200", "16"), True, None, _STACK,
        "eval only: Occ3D ground truth, Occ3D ids",
    ),
    BatchField(
        "mask_camera", _BOOL, ("200", "200", "16"), True, None, _STACK,
        "eval only: Occ3D's camera-visibility mask",
    ),
    BatchField(
        "ray_origins", torch.float64, ("k", "3"), True, None, _LIST,
        "eval only: RayIoU origins [m] in ego t0 (float64 as the reference, for ray-exact "
        "RayIoU)",
    ),
    BatchField(
        "depth_rays", _F32, ("drays", "8"), True, None, _STACK,
        "eval only (validation, test): rays of the input frame's lidar points (pseudo points "
        "without lidar) for `depth_abs_rel` / `depth_delta1`: origin xyz [m], unit direction, "
        "t [s], depth [m] along the ray, 0 = padding",
        source="depth_rays",
    ),
    BatchField(
        "render_rays", _F32, ("rend", "8"), True, "render", _STACK,
        "with `supervision.render_rays`, for `supervision_mode: rendering`: camera rays "
        "(origin xyz [m], unit direction, t [s], depth target [m] along the ray, 0 = none)",
        source="render.rays",
    ),
    BatchField(
        "render_sem", _I64, ("rend",), True, "render", _STACK,
        "the rays' trained class, −1 none", source="render.sem",
    ),
    BatchField(
        "render_vfm", _F32, ("rend", "d"), True, "render_vfm", _ZERO,
        "the rays' VFM target (with VFM features)", source="render.vfm",
    ),
    BatchField(
        "render_vfm_mask", _BOOL, ("rend",), True, "render_vfm", _ZERO,
        "where `render_vfm` is valid", source="render.vfm_mask",
    ),
    BatchField(
        "lidarseg_points", _F32, ("lp", "3"), True, "lidarseg", _LIST,
        "eval only, with `data.init_args.lidarseg`: every point of the keyframe's lidar sweep in "
        "file order, [m] in ego t0 (a non-finite point is 0, 0, 0 and not evaluated)",
    ),
    BatchField(
        "lidarseg_labels", _I64, ("lp", "2"), True, "lidarseg", _LIST,
        "their trained ids: the nuScenes-lidarseg label (column 0) and the pseudo-labels' id "
        "(column 1, projected into the keyframe's semantic maps); −1 not evaluated / none",
    ),
    BatchField(
        "bad_tokens", str, (), False, None, Collate.BATCH,
        "tokens of the unreadable evaluation samples dropped from the batch "
        "(`on_bad_sample: skip`; not among the b samples)",
    ),
)
# fmt: on

#: The symbolic dimensions of :data:`FIELDS`.
DIMENSIONS: Final[dict[str, str]] = {
    "b": "samples of the batch",
    "n": "cameras (padded to the batch's largest rig)",
    "h w": "input image pixels",
    "hf wf": "pixels at the feature stride s (`encoder.feature_stride`)",
    "q": "queries",
    "d": "VFM feature width",
    "k": "RayIoU origins",
    "drays": "rays of the depth figures",
    "rend": "rendered camera rays",
    "lp": "points of the keyframe's lidar sweep",
}

#: What a collate error calls sizes of a dimension that differ between samples.
SIZE_NOUNS: Final[dict[str, str]] = {
    "q": "query counts",
    "rend": "ray counts",
    "d": "feature widths",
}


def _dtype_name(row: BatchField) -> str:
    return str(row.dtype).removeprefix("torch.") if row.is_tensor else "str"


def _batch_shape(row: BatchField) -> str:
    if not row.is_tensor:
        return "list (b)" if row.in_sample else "list"
    if row.collate is Collate.LIST:
        return f"list of ({', '.join(row.shape)})"
    return f"({', '.join(('b', *row.shape))})"


def _presence(row: BatchField) -> str:
    if row.collate is Collate.BATCH and not row.is_tensor:
        return "default empty"
    if not row.optional:
        return "required"
    others = [f"`{f.name}`" for f in FIELDS if f.group == row.group and f is not row]
    return f"optional, with {', '.join(others)}" if row.group else "optional"


def markdown_table() -> str:
    """The batch's keys as the Markdown table of ``docs/architecture.md`` (with a line naming
    the dimensions), as the file holds it."""
    lines = [
        "| key | dtype | batch shape | presence | collate | meaning |",
        "|---|---|---|---|---|---|",
    ]
    for row in FIELDS:
        cells = (f"`{row.name}`", _dtype_name(row), _batch_shape(row), _presence(row))
        collate = row.collate.value
        if row.collate is Collate.PAD_CAMERAS:
            collate = f"{collate} ({'identity' if row.fill == 'identity' else row.fill})"
        lines.append(f"| {' | '.join(cells)} | {collate} | {row.doc} |")
    dims = "; ".join(f"`{name}` {meaning}" for name, meaning in DIMENSIONS.items())
    return "\n".join([*lines, "", f"Dimensions: {dims}."]) + "\n"


def dataclass_fields(batch: bool) -> list[tuple[str, Any, Any]]:
    """The :func:`dataclasses.make_dataclass` fields of a sample (``batch`` False) or a batch, in
    table order: optional keys default to ``None``, the collate's own lists to ``[]``."""
    out: list[tuple[str, Any, Any]] = []
    for row in FIELDS:
        if not (batch or row.in_sample):
            continue
        if not row.is_tensor:
            kind: Any = list[str] if batch else str
        else:
            kind = list[Tensor] if batch and row.collate is Collate.LIST else Tensor
        if row.optional:
            out.append((row.name, kind | None, field(default=None)))
        elif row.collate is Collate.BATCH and not row.is_tensor:
            out.append((row.name, kind, field(default_factory=list)))  # made by the collate
        else:
            out.append((row.name, kind, field()))
    return out


def attributes_doc(batch: bool) -> str:
    """The ``Attributes:`` section of a class docstring, from the table."""
    lines = ["", "    Attributes:"]
    for row in FIELDS:
        if not (batch or row.in_sample):
            continue
        shape = ("b", *row.shape) if batch and row.collate is not Collate.LIST else row.shape
        kind = str(row.dtype).removeprefix("torch.") if row.is_tensor else "str"
        if batch and row.collate is Collate.LIST:
            kind = f"list of {kind}"
        lines.append(f"        {row.name}: ``({', '.join(shape)})`` {kind}, {row.doc}.")
    return "\n".join(lines) + "\n"
