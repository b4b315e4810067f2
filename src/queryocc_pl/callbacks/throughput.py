"""``Throughput``: training samples/s and queries/s, and bad samples the datasets replaced.

Throughput is measured between consecutive ``on_train_batch_end`` calls (so it includes data
loading, the real cost of a step) and averaged over the trainer's ``log_every_n_steps`` window.
The values are for all ranks together: this rank's rate times the world size (ranks run in
lock-step under DDP, so this is exact up to the slowest rank).

``data/bad_samples``: the number of samples the training set replaced because they could not be
read (``on_bad_sample: skip`` of the datamodules), summed over ranks at each log step.
"""

from __future__ import annotations

import time
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer


class Throughput(Callback):
    """Logs ``train/samples_per_s``, ``train/queries_per_s`` and ``data/bad_samples``."""

    def __init__(self) -> None:
        super().__init__()
        self._last_s: float | None = None
        self._window_s = 0.0
        self._window_samples = 0
        self._window_queries = 0
        self.last: dict[str, float] = {}  # the last logged values, for tests

    def on_train_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._last_s = None  # the gap across an epoch boundary or validation is not a step

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._last_s = None

    def on_train_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
    ) -> None:
        now = time.perf_counter()
        if self._last_s is not None:
            self._window_s += now - self._last_s
            self._window_samples += int(batch.batch_size)
            self._window_queries += int(batch.queries.shape[0] * batch.queries.shape[1])
        self._last_s = now
        every = max(int(trainer.log_every_n_steps), 1)
        if (trainer.global_step % every) or self._window_s <= 0:
            return
        world = int(trainer.world_size)
        values = {
            "train/samples_per_s": world * self._window_samples / self._window_s,
            "train/queries_per_s": world * self._window_queries / self._window_s,
        }
        bad = _bad_sample_count(trainer)
        if bad is not None:
            values["data/bad_samples"] = float(
                trainer.strategy.reduce(torch.tensor(float(bad)), reduce_op="sum")
            )
        for name, value in values.items():
            pl_module.log(name, value, on_step=True, on_epoch=False, batch_size=1)
        self.last = values
        self._window_s, self._window_samples, self._window_queries = 0.0, 0, 0


def _bad_sample_count(trainer: Trainer) -> int | None:
    """Bad samples replaced so far by the training set (None if it does not count them)."""
    loader = trainer.train_dataloader
    dataset = getattr(loader, "dataset", None)
    counter = getattr(dataset, "bad_sample_count", None)
    return int(counter()) if callable(counter) else None
