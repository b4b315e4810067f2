"""``RigLogDataModule``: a user's own recordings as rig logs (docs/datasets.md, "Rig logs").

Any number of cameras of any sizes, pinhole or distorted (OpenCV radial-tangential or fisheye,
undistorted on loading), not triggered together, with a pose stream and optionally a lidar.
Splits: the per-stage log lists when given, else the root's ``splits.json``, else every log of
``ROOT/logs`` for every stage (with a warning: validation then sees the training logs). A rig log
has no occupancy ground truth, so every split serves training-style samples, lidar-supervised by
default.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from queryocc_pl.data.log_datamodule import LogDataModule
from queryocc_pl.data.rig_log_dataset import RigLogDataset, RigLogSampleConfig
from queryocc_pl.data.rig_log_files import read_splits_json
from queryocc_pl.data.rig_log_index import (
    KeyframeRules,
    RigLogIndex,
    build_rig_log_index,
    list_logs,
)
from queryocc_pl.errors import ConfigError

log = logging.getLogger(__name__)

SPLITS_FILE = "splits.json"


class RigLogDataModule(LogDataModule):
    """Keyframes of rig logs with their temporal window, lidar and/or pseudo-labels.

    Args:
        root: the folder holding ``logs/`` (and optionally ``splits.json``).
        reference: the camera name or ``"lidar"`` whose clock makes the keyframes (None: the
            lidar when a log has sweeps, else its first camera in ``rig.yaml``).
        sync_tolerance_s: the largest time between a keyframe and the image (or sweep) it
            takes; a keyframe without one is dropped. None: per sensor, half its median frame
            interval (a 20 Hz camera: 25 ms), the nearest frame whatever the phase.
        horizon_fraction: None crops each resized camera at the bottom (nuScenes); a fraction
            places its principal-point row there instead (AV2's rule, for portrait cameras).
        dataset_name: provenance written into each sample.
        **kwargs: ``train_logs`` / ``val_logs`` / ``test_logs`` (lists or files of log ids; None
            = ``splits.json``'s, else every log), ``keyframe_hz``, supervision (default lidar):
            see :class:`LogDataModule`; image size, pseudo-label cache, limits, bad samples,
            loader: see :class:`~queryocc_pl.data.keyframe_datamodule.KeyframeDataModule`.
    """

    def __init__(
        self,
        root: str,
        reference: str | None = None,
        sync_tolerance_s: float | None = None,
        horizon_fraction: float | None = None,
        dataset_name: str = "rig",
        **kwargs: Any,
    ) -> None:
        given = kwargs.get("test_logs") is not None
        super().__init__(root, test_split_given=given, dataset_name=dataset_name, **kwargs)
        if horizon_fraction is not None and not 0.0 <= horizon_fraction <= 1.0:
            raise ConfigError(
                f"data.init_args.horizon_fraction must be in [0, 1] or null, got {horizon_fraction}"
            )
        self.rules = KeyframeRules(
            keyframe_hz=self.keyframe_hz,
            reference=reference,
            sync_tolerance_s=sync_tolerance_s,
            require_lidar=self.supervision.uses_lidar,
        )
        self.horizon_fraction = horizon_fraction

    dataset_class = RigLogDataset

    def _allowed_logs(self, stage: str) -> list[str] | None:
        """The logs of ``stage``: the given list (test: ``test_logs``, else ``val_logs``), else
        ``splits.json``'s (test: its ``test``, else its ``val``), else every log (None)."""
        given = super()._allowed_logs(stage)
        if given is not None:
            return given
        path = self.root / SPLITS_FILE
        if not path.is_file():
            if stage == "val":
                log.warning(
                    "rig logs %s: no %s and no val_logs: validating on every log (the training "
                    "logs too)",
                    self.root,
                    SPLITS_FILE,
                )
            return None
        splits = read_splits_json(path, list_logs(self.root))
        name = "val" if stage == "test" and "test" not in splits else stage
        if name not in splits:
            raise ConfigError(
                f"{path} has no {name!r} list and data.init_args.{name}_logs is not given"
            )
        return splits[name]

    def _index(self, stage: str) -> RigLogIndex:
        logs = self._allowed_logs(stage)
        if logs is not None and not logs:
            raise ConfigError(
                f"rig logs {self.root} ({stage}): the stage's log list is empty (its "
                f"data.init_args.*_logs or {self.root / SPLITS_FILE}); name at least one log "
                f"of {self.root / 'logs'}"
            )
        index = build_rig_log_index(self.root, logs, self.rules)
        if not index.keyframes:
            raise ConfigError(
                f"rig logs {self.root} ({stage}): no keyframe with every camera"
                f"{' and the lidar' if self.rules.require_lidar else ''} within the sync "
                "tolerance (see the warnings above; data.init_args.sync_tolerance_s)"
            )
        return index

    def _sample_config(self, role: str) -> RigLogSampleConfig:
        options = self._sample_options(Path(self.root), role)
        return RigLogSampleConfig(**options, horizon_fraction=self.horizon_fraction)
