"""What ``--ckpt_path`` changes, said in config keys: a file that is no Lightning checkpoint, the
hyper-parameters that replace the config's, and a checkpoint whose tensors do not fit the model.
"""

from __future__ import annotations

import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Final

import torch

from queryocc_pl.errors import CheckpointError

#: how many differing settings a mismatch message lists
MAX_LISTED: Final[int] = 8


def read_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint at ``path``, memory-mapped (nothing large is read).

    Raises:
        CheckpointError: ``not a Lightning checkpoint: <path>`` and why, for a file that
            ``torch.save`` did not write or whose content has no ``state_dict``.
    """
    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"not a Lightning checkpoint: {path} (not a torch.save zip archive, "
            f"{path.stat().st_size} bytes)"
        )
    try:
        checkpoint = torch.load(path, map_location="cpu", mmap=True, weights_only=True)
    except Exception as err:  # torch raises many kinds for a damaged archive
        reason = str(err).strip().splitlines()[0][:200] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"not a Lightning checkpoint: {path} ({reason})") from None
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        keys = sorted(checkpoint)[:5] if isinstance(checkpoint, dict) else type(checkpoint).__name__
        raise CheckpointError(
            f"not a Lightning checkpoint: {path} (no 'state_dict'; found {keys}: a bare "
            "state dict is loaded with model.load_state_dict, not --ckpt_path)"
        )
    return checkpoint


def _leaves(value: Any, prefix: str = "") -> Iterable[tuple[str, Any]]:
    """``(dotted key, value)`` of every leaf of nested mappings (Namespaces via ``as_dict``)."""
    if hasattr(value, "as_dict"):
        value = value.as_dict()
    if isinstance(value, Mapping):
        for key, item in value.items():
            if key == "__path__":
                continue
            yield from _leaves(item, f"{prefix}{key}.")
    else:
        yield prefix[:-1], value


def _same(a: Any, b: Any) -> bool:
    """Equal as configured values (a tuple from the checkpoint equals the config's list)."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return bool(a == b)


def changed_settings(before: Any, after: Any) -> list[tuple[str, Any, Any]]:
    """``(key, before, after)`` of every leaf whose value differs, keys in order."""
    old, new = dict(_leaves(before)), dict(_leaves(after))
    return [
        (key, old.get(key), new.get(key))
        for key in sorted(old.keys() | new.keys())
        if not _same(old.get(key), new.get(key))
    ]


def override_lines(given_model: Any, merged_model: Any) -> list[str]:
    """``model.<key>: config A -> checkpoint B`` for each model setting the checkpoint replaced."""
    return [
        f"  model.{key}: config {a!r} -> checkpoint {b!r}"
        for key, a, b in changed_settings(given_model, merged_model)
    ]


def size_mismatch_message(
    checkpoint_state: Mapping[str, Any],
    model_state: Mapping[str, Any],
    path: Path,
    hparams: Any,
    init_args: Any,
) -> str | None:
    """One message for a checkpoint whose tensors do not fit the model (instead of
    ``load_state_dict``'s line per tensor): the settings in which the checkpoint's
    hyper-parameters and the configured model differ, the count of tensors that do not fit and
    the first one (in the model's order); None when every shared tensor fits."""
    mismatches = [
        (name, list(checkpoint_state[name].shape), list(value.shape))
        for name, value in model_state.items()
        if name in checkpoint_state
        and hasattr(checkpoint_state[name], "shape")
        and hasattr(value, "shape")
        and tuple(checkpoint_state[name].shape) != tuple(value.shape)
    ]
    if not mismatches:
        return None
    settings = [
        f"{key} {a!r} (checkpoint) vs {b!r} (config)"
        for key, a, b in changed_settings(hparams or {}, init_args or {})
        if a is not None and b is not None
    ]
    name, in_checkpoint, in_model = mismatches[0]
    listed = "; ".join(settings[:MAX_LISTED]) + (" ..." if len(settings) > MAX_LISTED else "")
    return (
        f"checkpoint {path} does not fit the configured model: "
        + (f"model.init_args differ: {listed}; " if settings else "")
        + f"{len(mismatches)} tensor(s) differ in shape (first: {name} {in_checkpoint} in the "
        f"checkpoint, {in_model} in the model)"
    )
