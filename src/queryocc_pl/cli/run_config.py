"""Each run's resolved ``config.yaml`` in its own run folder, never over another run's.

LightningCLI's ``SaveConfigCallback`` writes into ``trainer.log_dir``: a CSV or TensorBoard run's
``version_N`` folder, but under a ``WandbLogger`` the ``save_dir`` that every run shares, so a
second run overwrote the first one's config (``overwrite=True``) or refused to start (``False``).
:class:`RunConfigCallback` writes into the run's own folder instead
(:func:`~queryocc_pl.evaluation.run_dir.run_report_dir`: ``<save_dir>/<project>/<run id>``
under wandb, the folder of its checkpoints and ``test_metrics.json``). A folder that already
holds a different ``config.yaml`` (a resumed run given other settings, or a logger version
given twice) keeps it: this run's goes to ``config.1.yaml``, ``config.2.yaml``, ...
"""

from __future__ import annotations

import logging
from pathlib import Path

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.cli import SaveConfigCallback

from queryocc_pl.atomic_io import atomic_write_text
from queryocc_pl.evaluation.run_dir import run_report_dir

log = logging.getLogger(__name__)


def free_config_path(folder: Path, filename: str, text: str) -> Path | None:
    """Where to write ``text`` in ``folder``: ``filename`` unless it exists, else the first free
    ``<stem>.<n><suffix>``; None when one of them already holds ``text``."""
    path = folder / filename
    n = 0
    while path.is_file():
        if path.read_text() == text:
            return None
        n += 1
        path = folder / f"{Path(filename).stem}.{n}{Path(filename).suffix}"
    return path


class RunConfigCallback(SaveConfigCallback):
    """``SaveConfigCallback`` into the run's own folder, never overwriting (module docstring)."""

    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        if self.already_saved:
            return
        log_dir = trainer.log_dir  # broadcasts: every rank calls it
        if trainer.is_global_zero:
            folder = run_report_dir(trainer, Path(log_dir) if log_dir else None)
            text = self.parser.dump(self.config, skip_none=False)
            path = free_config_path(folder, self.config_filename, text)
            if path is not None:
                folder.mkdir(parents=True, exist_ok=True)
                atomic_write_text(path, text)
                if path.name != self.config_filename:
                    log.info(
                        "%s holds another config; this run's is %s",
                        folder / self.config_filename,
                        path,
                    )
            self.save_config(trainer, pl_module, stage)
            self.already_saved = True
        self.already_saved = trainer.strategy.broadcast(self.already_saved)
