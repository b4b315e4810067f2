"""The scene names of a nuScenes split: ``<dataroot>/splits.json`` first (simtown writes one),
else the devkit's official splits. NumPy- and torch-free: the datamodule and the ONNX runtime's
``queryocc-export run`` read splits through it."""

from __future__ import annotations

import json
from pathlib import Path

from queryocc_pl.errors import ConfigError, InputFileError


def split_scenes(dataroot: Path, split: str) -> list[str]:
    """Scene names of ``split`` (``<dataroot>/splits.json`` first, else the devkit's).

    Raises:
        InputFileError: ``splits.json`` is not a JSON object of scene lists.
        ConfigError: ``split`` is in neither, naming the known splits.
    """
    splits_file = dataroot / "splits.json"
    local: dict[str, list[str]] = {}
    if splits_file.is_file():
        try:
            local = json.loads(splits_file.read_text())
        except ValueError as err:
            raise InputFileError(f"{splits_file}: not valid JSON ({err})") from None
        if not isinstance(local, dict):
            raise InputFileError(f"{splits_file}: expected a JSON object of split -> scenes")
        if split in local:
            return list(local[split])
    from nuscenes.utils.splits import create_splits_scenes  # only here: heavy

    official = create_splits_scenes(verbose=False)
    if split not in official:
        known = sorted(official) + sorted(local)
        raise ConfigError(f"unknown split {split!r} for {dataroot}; known splits: {known}")
    return list(official[split])
