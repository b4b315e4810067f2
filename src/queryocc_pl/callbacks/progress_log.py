"""``ProgressLog``: where a run is, as log lines, when no progress bar can show it.

A progress bar needs a terminal. Written to a file (SLURM, ``nohup``, ``make demo > log 2>&1``),
tqdm's bar is one line redrawn with carriage returns and Rich's is drawn once, when training
ends. This callback logs instead (logger ``queryocc_pl.callbacks.progress_log``, INFO, global
rank 0 only) one line every ``every_n_steps`` optimiser steps or ``every_n_seconds``, whichever
comes first, and after the first and the last step::

    train step 150/1000 (15%), epoch 0: loss 2.913, 1.92 samples/s, elapsed 0:01:18, ETA 0:07:22

* ``loss``: the mean of ``training_step``'s losses since the previous line (Lightning's
  ``outputs["loss"]``, times ``accumulate_grad_batches`` to undo its normalisation);
* ``samples/s``: all ranks together (this rank's rate times the world size, as
  :class:`~queryocc_pl.callbacks.Throughput`), since the previous line, validation excluded;
* ``elapsed``: wall time since training started, validation included;
* ``ETA``: the remaining steps times the mean time of a training step so far (the first batch,
  which includes the start-up, and validation are excluded).

Validation, test and predict log their start (batch count), a line every ``every_n_seconds``
and their end with the duration; a validation's end adds the ``metrics`` of it that were logged::

    validation at step 500: 20 batches in 0:00:12, val/RayIoU 0.1734, val/mIoU 0.0912

In a terminal (stdout and stderr both TTYs) with the trainer's progress bar on, the bar shows
the progress and the callback is silent, unless ``also_in_terminal``.
"""

from __future__ import annotations

import datetime
import logging
import math
import sys
import time
from collections.abc import Mapping
from typing import Any

import torch
from lightning.pytorch import Callback, LightningModule, Trainer
from lightning.pytorch.trainer.states import TrainerFn
from lightning.pytorch.utilities.data import extract_batch_size

from queryocc_pl.errors import ConfigError

log = logging.getLogger(__name__)


class ProgressLog(Callback):
    """Logs the run's progress where no progress bar shows it (see the module docstring).

    Args:
        every_n_steps: a training line at every multiple of this many optimiser steps (0: none).
        every_n_seconds: a line when this many seconds passed since the previous one, in
            training and evaluation (0: none).
        metrics: the validation metrics a validation's end line shows, when logged.
        also_in_terminal: log the lines in a terminal too, beside the progress bar.
    """

    def __init__(
        self,
        every_n_steps: int = 50,
        every_n_seconds: float = 30.0,
        metrics: tuple[str, ...] = ("val/RayIoU", "val/mIoU"),
        also_in_terminal: bool = False,
    ) -> None:
        super().__init__()
        if every_n_steps < 0 or every_n_seconds < 0:
            raise ConfigError(
                "ProgressLog: every_n_steps and every_n_seconds must be >= 0, got "
                f"{every_n_steps} and {every_n_seconds}"
            )
        self.every_n_steps = int(every_n_steps)
        self.every_n_seconds = float(every_n_seconds)
        self.metrics = tuple(metrics)
        self.also_in_terminal = bool(also_in_terminal)
        self.active = False  # this rank logs lines in the current stage (set in setup)
        self._last_line_s = 0.0
        # training
        self._fit_start_s = 0.0
        self._start_step = 0
        self._total_steps: int | None = None
        self._last_batch_s: float | None = None  # None across an epoch boundary or evaluation
        self._last_batch_step = 0
        self._logged_step = -1
        self._train_s = 0.0  # batch-to-batch time of the steps in _train_steps
        self._train_steps = 0
        self._val_s = 0.0
        self._window_s = 0.0
        self._window_samples = 0
        self._loss_sum: torch.Tensor | None = None
        self._loss_count = 0
        # evaluation
        self._eval_start_s = 0.0
        self._eval_label = ""
        self._eval_total: int | None = None
        self._eval_done = 0

    # ------------------------------------------------------------------------------- when
    def setup(self, trainer: Trainer, pl_module: LightningModule, stage: str) -> None:
        bar = trainer.progress_bar_callback
        bar_in_terminal = (
            bar is not None
            and bool(getattr(bar, "is_enabled", True))
            and _is_tty(sys.stdout)
            and _is_tty(sys.stderr)
        )
        self.active = trainer.is_global_zero and (self.also_in_terminal or not bar_in_terminal)

    # --------------------------------------------------------------------------- training
    def on_train_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        now = time.perf_counter()
        self._fit_start_s = self._last_line_s = now
        self._start_step = self._last_batch_step = int(trainer.global_step)
        self._logged_step = -1
        self._train_s, self._train_steps, self._val_s = 0.0, 0, 0.0
        self._reset_window()
        total = trainer.estimated_stepping_batches
        self._total_steps = int(total) if math.isfinite(total) else None

    def on_train_epoch_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._last_batch_s = None

    def on_train_batch_end(
        self,
        trainer: Trainer,
        pl_module: LightningModule,
        outputs: Any,
        batch: Any,
        batch_idx: int,
    ) -> None:
        if not self.active:
            return
        now = time.perf_counter()
        step = int(trainer.global_step)
        loss = _loss_of(outputs)
        if loss is not None:
            loss = loss.detach().float() * trainer.accumulate_grad_batches
            self._loss_sum = loss if self._loss_sum is None else self._loss_sum + loss
            self._loss_count += 1
        if self._last_batch_s is not None:
            self._window_s += now - self._last_batch_s
            self._window_samples += _batch_size(batch) * int(trainer.world_size)
            self._train_s += now - self._last_batch_s
            self._train_steps += step - self._last_batch_step
        self._last_batch_s, self._last_batch_step = now, step
        if step == self._logged_step or step == self._start_step:
            return  # no optimiser step yet (gradient accumulation)
        due = (
            step == self._start_step + 1
            or (self._total_steps is not None and step >= self._total_steps)
            or (self.every_n_steps > 0 and step % self.every_n_steps == 0)
            or (self.every_n_seconds > 0 and now - self._last_line_s >= self.every_n_seconds)
        )
        if due:
            self._log_train_line(trainer, step, now)

    def on_train_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if not self.active:
            return
        elapsed = time.perf_counter() - self._fit_start_s
        log.info(
            "training done at step %s in %s (validation %s)",
            _of(int(trainer.global_step), self._total_steps),
            _duration(elapsed),
            _duration(self._val_s),
        )

    def _log_train_line(self, trainer: Trainer, step: int, now: float) -> None:
        parts = []
        if self._loss_sum is not None and self._loss_count:
            parts.append(f"loss {float(self._loss_sum) / self._loss_count:.4g}")
        if self._window_s > 0 and self._window_samples:
            parts.append(f"{self._window_samples / self._window_s:.3g} samples/s")
        parts.append(f"elapsed {_duration(now - self._fit_start_s)}")
        if self._total_steps is not None and self._train_steps > 0:
            remaining = max(self._total_steps - step, 0)
            parts.append(f"ETA {_duration(remaining * self._train_s / self._train_steps)}")
        log.info(
            "train step %s, epoch %d: %s",
            _of(step, self._total_steps),
            trainer.current_epoch,
            ", ".join(parts),
        )
        self._logged_step, self._last_line_s = step, now
        self._reset_window()

    def _reset_window(self) -> None:
        self._window_s, self._window_samples = 0.0, 0
        self._loss_sum, self._loss_count = None, 0

    # ------------------------------------------------------------------------- evaluation
    def on_validation_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if trainer.sanity_checking:
            label, counts = "sanity check", trainer.num_sanity_val_batches
        elif trainer.state.fn == TrainerFn.FITTING:
            label, counts = f"validation at step {trainer.global_step}", trainer.num_val_batches
        else:
            label, counts = "validation", trainer.num_val_batches
        self._eval_started(label, counts)

    def on_validation_batch_end(self, *args: Any, **kwargs: Any) -> None:
        self._eval_batch()

    def on_validation_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._last_batch_s = None  # the gap is not a training step
        if not self.active:
            return
        seconds = time.perf_counter() - self._eval_start_s
        if trainer.state.fn == TrainerFn.FITTING and not trainer.sanity_checking:
            self._val_s += seconds
        shown = []
        if not trainer.sanity_checking:
            for name in self.metrics:
                value = trainer.callback_metrics.get(name)
                if value is not None:
                    shown.append(f", {name} {float(value):.4f}")
        self._eval_ended(seconds, "".join(shown))

    def on_test_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._eval_started("test", trainer.num_test_batches)

    def on_test_batch_end(self, *args: Any, **kwargs: Any) -> None:
        self._eval_batch()

    def on_test_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self.active:
            self._eval_ended(time.perf_counter() - self._eval_start_s)

    def on_predict_start(self, trainer: Trainer, pl_module: LightningModule) -> None:
        self._eval_started("predict", trainer.num_predict_batches)

    def on_predict_batch_end(self, *args: Any, **kwargs: Any) -> None:
        self._eval_batch()

    def on_predict_end(self, trainer: Trainer, pl_module: LightningModule) -> None:
        if self.active:
            self._eval_ended(time.perf_counter() - self._eval_start_s)

    def _eval_started(self, label: str, counts: list[int | float]) -> None:
        if not self.active:
            return
        total = sum(counts)
        self._eval_label, self._eval_done = label, 0
        self._eval_total = int(total) if math.isfinite(total) else None
        self._eval_start_s = self._last_line_s = time.perf_counter()
        log.info("%s: %s", label, _batches(self._eval_total))

    def _eval_batch(self) -> None:
        self._eval_done += 1
        if not self.active or self.every_n_seconds <= 0:
            return
        now = time.perf_counter()
        if now - self._last_line_s < self.every_n_seconds:
            return
        log.info(
            "%s: batch %s, elapsed %s",
            self._eval_label,
            _of(self._eval_done, self._eval_total),
            _duration(now - self._eval_start_s),
        )
        self._last_line_s = now

    def _eval_ended(self, seconds: float, metrics: str = "") -> None:
        log.info(
            "%s: %s in %s%s",
            self._eval_label,
            _batches(self._eval_total),
            _duration(seconds),
            metrics,
        )
        self._last_line_s = time.perf_counter()


def _is_tty(stream: object) -> bool:
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty()) if callable(isatty) else False
    except ValueError:  # a closed stream
        return False


def _loss_of(outputs: Any) -> torch.Tensor | None:
    """The loss of ``training_step``'s outputs (a tensor, or a mapping with ``loss``)."""
    loss = outputs.get("loss") if isinstance(outputs, Mapping) else outputs
    return loss if isinstance(loss, torch.Tensor) and loss.numel() == 1 else None


def _batch_size(batch: Any) -> int:
    """Samples in ``batch``: its ``batch_size`` (the project's batches), else Lightning's guess."""
    size = getattr(batch, "batch_size", None)
    return size if isinstance(size, int) else int(extract_batch_size(batch))


def _of(count: int, total: int | None) -> str:
    """``"150/1000 (15%)"``, or ``"150"`` without a total."""
    if not total:
        return str(count)
    return f"{count}/{total} ({100 * count // total}%)"


def _batches(count: int | None) -> str:
    """``"20 batches"``, ``"1 batch"``, ``"? batches"`` (an iterable of unknown length)."""
    return "? batches" if count is None else f"{count} batch{'' if count == 1 else 'es'}"


def _duration(seconds: float) -> str:
    """``H:MM:SS``."""
    return str(datetime.timedelta(seconds=round(max(seconds, 0.0))))
