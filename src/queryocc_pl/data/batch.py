"""The unified batch: the contract between every datamodule and the model.

Its keys are declared once, in :data:`queryocc_pl.data.batch_fields.FIELDS` (dtype, symbolic
shape, optional, group, collate rule, meaning; the table in ``docs/architecture.md``, "The
unified batch", is generated from it). This module turns the table into the two dataclasses,
their validation and the collate:

* :class:`QueryOccSample` and :class:`QueryOccBatch` are ordinary frozen dataclasses whose fields
  come from a base made by :func:`dataclasses.make_dataclass` from the table, so a new key is one
  row, not an edit of each class; the class statements keep the checks, properties and methods,
  a module-level name (picklable for DataLoader workers) and the suite's jaxtyping hook.
* Both validate shapes and dtypes on construction and raise a ``ValueError`` that names the
  offending key, so a bad loader fails at its source, not deep inside the model.
* A datamodule's ``Dataset`` returns one :class:`QueryOccSample` per item; :func:`collate_samples`
  combines each key by its row's rule: cameras padded to the batch's largest rig (real ones in
  ``camera_mask``), fixed-size tensors stacked (zeros and a false mask where an optional
  distillation target is absent from a sample), per-sample sizes kept as lists.

Unreadable samples in evaluation (``on_bad_sample: skip``): an evaluation set returns a
:class:`BadSample` marker instead of substituting another sample (which would count that one
twice in the metrics); :func:`collate_samples` drops the markers and lists their tokens in the
batch's ``bad_tokens``, and a batch of markers only becomes a :class:`SkippedBatch`, which the
evaluation steps record and otherwise ignore.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields, make_dataclass, replace
from typing import Any, Final

import torch
from torch import Tensor

from queryocc_pl.data.batch_fields import (
    FIELDS,
    SIZE_NOUNS,
    BatchField,
    Collate,
    attributes_doc,
    dataclass_fields,
)
from queryocc_pl.geometry.camera_rig import CameraRig

_SAMPLE_ROWS: Final = tuple(row for row in FIELDS if row.in_sample)
_TENSOR_ROWS: Final = tuple(row for row in _SAMPLE_ROWS if row.is_tensor)
_STR_ROWS: Final = tuple(row for row in _SAMPLE_ROWS if not row.is_tensor)
#: group -> its keys, in table order
_GROUPS: Final = {
    group: tuple(row.name for row in FIELDS if row.group == group)
    for group in dict.fromkeys(row.group for row in FIELDS if row.group is not None)
}
#: groups whose "given together" message joins the keys with "and" (the wording the
#: distillation pair has always had; users and tests match on these messages)
_AND_JOINED_GROUPS: Final = frozenset({"vfm"})


def _present(record: Any) -> Iterator[tuple[BatchField, Any]]:
    """The tensor rows ``record`` (a sample or a batch) holds, in table order; a missing
    required key raises."""
    for row in _TENSOR_ROWS:
        value = getattr(record, row.name)
        if value is None:
            if not row.optional:
                raise ValueError(f"batch key {row.name!r} is required but missing")
            continue
        yield row, value


def _check(
    row: BatchField, value: Tensor, sizes: dict[str, int], leading: tuple[str, ...] = ()
) -> None:
    """Check one tensor against its row, binding symbolic sizes in ``sizes`` as it goes."""
    key, shape = row.name, leading + row.shape
    if not isinstance(value, Tensor):
        raise ValueError(f"batch key {key!r}: expected a torch.Tensor, got {type(value).__name__}")
    if value.dtype != row.dtype:
        raise ValueError(f"batch key {key!r}: expected dtype {row.dtype}, got {value.dtype}")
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


def _check_groups(record: Any) -> None:
    """The keys of each group are all present or all absent in ``record``."""
    for group, keys in _GROUPS.items():
        present = [getattr(record, key) is not None for key in keys]
        if any(present) and not all(present):
            names = (" and " if group in _AND_JOINED_GROUPS else ", ").join(map(repr, keys))
            raise ValueError(f"batch keys {names} must be given together")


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


# the fields of the two classes below (``namespace`` names this module as theirs, so they pickle)
_SampleFields = make_dataclass(
    "_SampleFields", dataclass_fields(batch=False), namespace={"__module__": __name__}, frozen=True
)
_BatchFields = make_dataclass(
    "_BatchFields", dataclass_fields(batch=True), namespace={"__module__": __name__}, frozen=True
)


@dataclass(frozen=True)
class QueryOccSample(_SampleFields):  # type: ignore[misc, valid-type]
    """One training or evaluation sample, all geometry in the ego frame at t0; its keys are the
    rows of :data:`~queryocc_pl.data.batch_fields.FIELDS` that a sample holds.
    """

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        for row, value in _present(self):
            _check(row, value, sizes)
        _check_groups(self)
        for row in _STR_ROWS:
            value = getattr(self, row.name)
            if not isinstance(value, str):
                raise ValueError(
                    f"batch key {row.name!r}: expected str, got {type(value).__name__}"
                )

    @property
    def num_cameras(self) -> int:
        return self.images.shape[0]

    def to(self, device: torch.device | str, non_blocking: bool = False) -> QueryOccSample:
        return _map_tensors(self, lambda t: t.to(device, non_blocking=non_blocking))


@dataclass(frozen=True)
class QueryOccBatch(_BatchFields):  # type: ignore[misc, valid-type]
    """A collated batch: the keys of :class:`QueryOccSample` with a leading ``b`` dimension,
    combined by their rows' collate rules (:data:`~queryocc_pl.data.batch_fields.FIELDS`).

    Cameras are padded to the batch's largest rig; ``camera_mask`` ``(b, n)`` marks real ones
    (padded cameras have zero images, identity extrinsics and intrinsics, zero depth targets).
    ``ray_origins`` stays a list of ``(k_i, 3)`` tensors because ``k`` differs per sample, and
    so do the ``lidarseg_*`` keys (a sweep's point count differs).
    ``bad_tokens`` lists the samples of this batch that could not be read and were dropped
    (evaluation with ``on_bad_sample: skip``; they are not among the ``b`` samples).
    """

    def __post_init__(self) -> None:
        sizes: dict[str, int] = {}
        per_sample: list[dict[str, int]] = []
        for row, value in _present(self):
            if row.collate is Collate.LIST:
                if not isinstance(value, list) or len(value) != sizes["b"]:
                    raise ValueError(
                        f"batch key {row.name!r}: expected a list with one tensor per sample"
                    )
                per_sample = per_sample or [{} for _ in value]
                for tensor, sample_sizes in zip(value, per_sample, strict=True):
                    _check(row, tensor, sample_sizes)
                continue
            _check(row, value, sizes, leading=("b",))
        _check_groups(self)
        if self.camera_mask.dtype != torch.bool or tuple(self.camera_mask.shape) != (
            sizes["b"],
            sizes["n"],
        ):
            raise ValueError(
                f"batch key 'camera_mask': expected bool (b, n) = ({sizes['b']}, {sizes['n']}), got "
                f"{self.camera_mask.dtype} {tuple(self.camera_mask.shape)}"
            )
        for row in _STR_ROWS:
            if len(getattr(self, row.name)) != sizes["b"]:
                raise ValueError(f"batch key {row.name!r}: expected {sizes['b']} entries")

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


QueryOccSample.__doc__ = f"{QueryOccSample.__doc__}{attributes_doc(batch=False)}"
QueryOccBatch.__doc__ = f"{QueryOccBatch.__doc__}{attributes_doc(batch=True)}"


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
    """Collate samples of possibly different camera rigs into one :class:`QueryOccBatch`, each
    key by its row's :class:`~queryocc_pl.data.batch_fields.Collate` rule.

    :class:`BadSample` markers are dropped and their tokens listed in ``bad_tokens``; when every
    item is one, the result is a :class:`SkippedBatch`.

    Raises:
        ValueError: on an empty list, differing image sizes, query or ray counts or feature
            widths (named by key), or evaluation or rendering targets present in some samples
            only.
    """
    if not items:
        raise ValueError("collate_samples: empty list of samples")
    bad = [s for s in items if isinstance(s, BadSample)]
    samples = [s for s in items if not isinstance(s, BadSample)]
    bad_tokens = [s.token for s in bad]
    if not samples:
        return SkippedBatch(dataset=[s.dataset for s in bad], bad_tokens=bad_tokens)
    n_max = max(s.num_cameras for s in samples)
    collated: dict[str, Any] = {}
    for row in _SAMPLE_ROWS:
        value = _collate_key(row, [getattr(s, row.name) for s in samples], n_max)
        if value is not None:
            collated[row.name] = value
    camera_mask = torch.zeros(len(samples), n_max, dtype=torch.bool)
    for i, s in enumerate(samples):
        camera_mask[i, : s.num_cameras] = True
    return QueryOccBatch(**collated, camera_mask=camera_mask, bad_tokens=bad_tokens)


def _collate_key(row: BatchField, values: list[Any], n_max: int) -> Tensor | list[Any] | None:
    """One key of the batch from the samples' ``values`` (``None`` where every sample lacks
    it); a required key is in every sample (the samples checked that)."""
    present = [value for value in values if value is not None]
    if not present:
        return None
    if row.collate is not Collate.STACK_OR_ZERO and len(present) < len(values):
        raise ValueError(
            f"batch key {row.name!r}: present in some samples of the batch but not all"
        )
    if row.collate is Collate.LIST:
        return values
    _check_same_sizes(row, present)
    if row.collate is Collate.PAD_CAMERAS:
        fill = torch.eye(int(row.shape[-1])) if row.fill == "identity" else row.fill
        return _pad_cameras(values, n_max, fill)
    if row.collate is Collate.STACK_OR_ZERO:
        zeros = torch.zeros(present[0].shape, dtype=row.dtype)  # type: ignore[arg-type]
        values = [zeros if value is None else value for value in values]
    return torch.stack(values)


def _check_same_sizes(row: BatchField, values: list[Tensor]) -> None:
    """The samples' ``values`` of one key can be stacked (cameras: after padding)."""
    if row.collate is Collate.PAD_CAMERAS:
        shapes = {tuple(value.shape[1:]) for value in values}
        if len(shapes) > 1:
            raise ValueError(
                f"batch key {row.name!r}: samples have different per-camera shapes "
                f"{sorted(shapes)}; configure the datamodules to one input size"
            )
        return
    for axis, dim in enumerate(row.shape):
        sizes = {value.shape[axis] for value in values}
        if len(sizes) > 1:
            noun = SIZE_NOUNS.get(dim, f"sizes of {dim!r}")
            raise ValueError(
                f"batch key {row.name!r}: samples have different {noun} {sorted(sizes)}"
            )
