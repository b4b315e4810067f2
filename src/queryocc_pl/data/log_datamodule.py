"""``LogDataModule``: the arguments of datasets recorded as logs (Argoverse 2, nuPlan).

A split is a set of logs, narrowed by an optional allow-list per stage (ids or names, or a
text/YAML file of them, :func:`~queryocc_pl.data.nuplan_db.read_log_list`), sampled at a
keyframe rate; such datasets have no Occ3D ground truth, so lidar supervises by default.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from queryocc_pl.data.av2_dataset import LIDAR_SUPERVISION
from queryocc_pl.data.keyframe_datamodule import KeyframeDataModule, stage_table
from queryocc_pl.data.nuplan_db import read_log_list
from queryocc_pl.supervision.config import SupervisionConfig


class LogDataModule(KeyframeDataModule):
    """Keyframes of logs: per-stage log allow-lists and a keyframe rate.

    Args:
        root: the dataset root.
        train_logs, val_logs, test_logs: log allow-lists (None = every log of the stage's
            split); the test stage takes the validation list unless the subclass has its own
            test split (``test_split_given``).
        keyframe_hz: keyframe rate (the sensors' rate subsampled; 2 Hz matches nuScenes).
        test_split_given: set by the subclass.
        supervision: how queries are made (default lidar).
        **kwargs: the shared arguments: see :class:`KeyframeDataModule`.
    """

    def __init__(
        self,
        root: str,
        train_logs: str | list[str] | None = None,
        val_logs: str | list[str] | None = None,
        test_logs: str | list[str] | None = None,
        keyframe_hz: float = 2.0,
        test_split_given: bool = False,
        supervision: SupervisionConfig = LIDAR_SUPERVISION,
        **kwargs: Any,
    ) -> None:
        super().__init__(supervision=supervision, **kwargs)
        self.root = Path(root)
        self.logs = stage_table(train_logs, val_logs, test_logs, test_split_given)
        self.keyframe_hz = keyframe_hz

    def _allowed_logs(self, stage: str) -> list[str] | None:
        """The log allow-list of ``stage``, read (None = every log)."""
        logs = self.logs[stage]
        return read_log_list(logs) if logs is not None else None
