"""``run_report_dir``: the run's own folder, where ``test_metrics.json`` and the run's
``config.yaml`` go."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def run_report_dir(trainer: Any, log_dir: Path | None = None) -> Path:
    """The folder ``test_metrics.json`` is written to: the run's own log directory.

    That is ``trainer.log_dir`` (``log_dir`` if already known), except under a ``WandbLogger``,
    whose ``log_dir`` is the ``save_dir`` every run shares: there it is
    ``<save_dir>/<project>/<run id>``, the folder Lightning gives the run's checkpoints, so
    consecutive tests do not overwrite each other's report.

    Args:
        trainer: the Lightning ``Trainer`` of the run.
        log_dir: ``trainer.log_dir`` when the caller already asked for it (a collective under
            DDP that every rank must make, so rank 0 alone must not ask again).

    Returns:
        The folder (not created).
    """
    from lightning.pytorch.loggers import WandbLogger

    base = Path(log_dir or trainer.log_dir or trainer.default_root_dir)
    logger = trainer.logger
    if isinstance(logger, WandbLogger) and logger.save_dir and logger.version:
        return Path(logger.save_dir) / str(logger.name) / str(logger.version)
    return base
