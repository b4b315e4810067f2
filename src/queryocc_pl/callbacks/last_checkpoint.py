"""``LastCheckpoint``: ``last.ckpt`` every N optimiser steps, whatever validation and monitors do.

Lightning's ``ModelCheckpoint(save_last=True, monitor=...)`` writes ``last.ckpt`` only when a
monitored checkpoint is saved, so a run killed between validations loses everything since the
last improvement, and a run whose last validation did not improve never saves its final weights.
This callback is a ``ModelCheckpoint`` that keeps no top-k files and writes only ``last.ckpt``:

* every ``every_n_train_steps`` optimiser steps (and at the end of training), independent of
  validation and of any monitor, so a kill at any moment loses at most N steps; when the last
  step's validation ran after its write, the end of training writes it again, so the final
  ``last.ckpt`` records the best checkpoint that validation kept;
* atomically when the trainer's checkpoint IO is :class:`~queryocc_pl.callbacks.AtomicCheckpointIO`
  (the shipped configs set it): a kill during the write leaves the previous ``last.ckpt``.

It lives in the same folder as the other checkpoints of the run, so ``--ckpt_path last`` finds it.
Give the ``ModelCheckpoint`` that keeps the best model ``save_last: false`` beside it.
"""

from __future__ import annotations

from lightning.pytorch import LightningModule, Trainer
from lightning.pytorch.callbacks import ModelCheckpoint

from queryocc_pl.errors import ConfigError


class LastCheckpoint(ModelCheckpoint):
    """Writes ``<dirpath>/last.ckpt`` every ``every_n_train_steps`` steps and at the end.

    Args:
        every_n_train_steps: optimiser steps between two writes (>= 1).
        dirpath: folder of the checkpoint; by default the run's ``checkpoints/`` folder.
    """

    def __init__(self, every_n_train_steps: int = 1000, dirpath: str | None = None) -> None:
        if every_n_train_steps < 1:
            raise ConfigError(
                f"LastCheckpoint: every_n_train_steps must be >= 1, got {every_n_train_steps}"
            )
        super().__init__(
            dirpath=dirpath,
            monitor=None,
            save_top_k=0,
            save_last=True,
            every_n_train_steps=every_n_train_steps,
            save_on_train_epoch_end=False,
            enable_version_counter=False,
        )
        self._stale_step: int | None = None  # a step written, then validated

    @property
    def state_key(self) -> str:
        return self._generate_state_key(every_n_train_steps=self._every_n_train_steps, last=True)

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Nothing is written: writes depend on the step count only. A validation right after a
        write (the same step) changes the other callbacks' states (a new best, the old one
        deleted) after ``last.ckpt`` saved them, so the end of training writes it again."""
        if not trainer.sanity_checking and trainer.global_step == self._last_global_step_saved:
            self._stale_step = trainer.global_step

    def on_train_epoch_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """Nothing: writes depend on the step count only."""

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        """The final weights, unless the last step was just written and no validation followed."""
        step = trainer.global_step
        rewrite = self._stale_step == step == self._last_global_step_saved
        if (rewrite and not trainer.fast_dev_run) or not self._should_skip_saving_checkpoint(
            trainer
        ):
            self._save_last_checkpoint(trainer, self._monitor_candidates(trainer))
