"""A LightningModule whose ``log`` calls are recorded, for the evaluator's tests."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

from lightning.pytorch import LightningModule


class LoggingModule(LightningModule):
    """A LightningModule whose ``log`` records, on a single-process stand-in trainer."""

    def __init__(self, log_dir: Path) -> None:
        super().__init__()
        self.logged: dict[str, Any] = {}
        self._trainer = SimpleNamespace(
            is_global_zero=True,
            sanity_checking=False,
            log_dir=str(log_dir),
            default_root_dir=str(log_dir),
            logger=None,
        )

    def log(self, name: str, value: Any, **kwargs: Any) -> None:
        self.logged[name] = value
