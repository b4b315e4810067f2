"""ProgressLog through a real Trainer on synthetic samples: the lines a log file gets, and silence
in a terminal, where the progress bar shows the progress (the shipped config's lines:
tests/cli/test_quiet.py)."""

from __future__ import annotations

import io
import logging
import re
import sys
from pathlib import Path

import pytest
from ops_synthetic import SyntheticDataModule, _make_network_config, short_fit_trainer

from queryocc_pl.callbacks import ProgressLog
from queryocc_pl.model.lightning_module import QueryOccModule

LOGGER = "queryocc_pl.callbacks.progress_log"


class _Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self) -> bool:
        return True


def test_a_fit_written_to_a_file_logs_step_loss_rate_and_eta(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # stdout and stderr are files (a SLURM log): the progress bar is on but shows nothing useful
    monkeypatch.setattr(sys, "stdout", io.StringIO())
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    progress = ProgressLog(every_n_steps=2, every_n_seconds=0)
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1)
    trainer = short_fit_trainer(tmp_path, [progress], progress_bar=True)
    with caplog.at_level(logging.INFO, logger=LOGGER):
        trainer.fit(module, datamodule=SyntheticDataModule(n_train=4, batch_size=2))

    assert progress.active
    lines = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert len(lines) == 5, lines
    # the first step: training started (no interval measured yet: no rate, no ETA)
    assert re.fullmatch(r"train step 1/2 \(50%\), epoch 0: loss \d+\.\d+, elapsed \d:\d\d:\d\d",
                        lines[0]), lines  # fmt: skip
    # a multiple of every_n_steps and the last step: the mean loss, samples/s, ETA
    match = re.fullmatch(
        r"train step 2/2 \(100%\), epoch 0: loss (\d+\.\d+), ([\d.]+) samples/s, "
        r"elapsed \d:\d\d:\d\d, ETA 0:00:00",
        lines[1],
    )
    assert match, lines
    assert 0 < float(match[1]) < 100
    assert float(match[2]) > 0
    assert lines[2] == "validation at step 2: 1 batch"
    assert re.fullmatch(
        r"validation at step 2: 1 batch in \d:\d\d:\d\d, val/RayIoU \d\.\d{4}, val/mIoU \d\.\d{4}",
        lines[3],
    ), lines
    assert re.fullmatch(
        r"training done at step 2/2 \(100%\) in \d:\d\d:\d\d \(validation \d:\d\d:\d\d\)", lines[4]
    ), lines


def test_seconds_trigger_lines_between_the_step_multiples(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """every_n_seconds=1e-9: a line at every step and every evaluation batch, none skipped."""
    progress = ProgressLog(every_n_steps=0, every_n_seconds=1e-9)
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1)
    trainer = short_fit_trainer(tmp_path, [progress])
    with caplog.at_level(logging.INFO, logger=LOGGER):
        trainer.fit(module, datamodule=SyntheticDataModule(n_train=4, batch_size=2))
    lines = [r.getMessage() for r in caplog.records if r.name == LOGGER]
    assert [line.split(":")[0] for line in lines] == [
        "train step 1/2 (50%), epoch 0",
        "train step 2/2 (100%), epoch 0",
        "validation at step 2",
        "validation at step 2",
        "validation at step 2",
        "training done at step 2/2 (100%) in 0",
    ]
    assert re.fullmatch(r"validation at step 2: batch 1/1 \(100%\), elapsed \d:\d\d:\d\d", lines[3])


def test_in_a_terminal_the_progress_bar_shows_the_progress(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Silent beside a progress bar in a terminal; logging without a bar, or when asked to."""
    module = QueryOccModule(network=_make_network_config(), warmup_steps=1)
    monkeypatch.setattr(sys, "stdout", _Terminal())
    monkeypatch.setattr(sys, "stderr", _Terminal())
    beside_bar, always = ProgressLog(), ProgressLog(also_in_terminal=True)
    trainer = short_fit_trainer(tmp_path, [beside_bar, always], progress_bar=True)
    assert trainer.progress_bar_callback is not None
    for callback in (beside_bar, always):
        callback.setup(trainer, module, "fit")
    assert (beside_bar.active, always.active) == (False, True)
    without_bar = ProgressLog()
    without_bar.setup(short_fit_trainer(tmp_path, [without_bar]), module, "fit")
    assert without_bar.active
    monkeypatch.setattr(sys, "stdout", io.StringIO())  # stdout into a file, stderr a terminal
    beside_bar.setup(trainer, module, "fit")
    assert beside_bar.active


def test_bad_arguments_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="every_n_steps and every_n_seconds must be >= 0"):
        ProgressLog(every_n_steps=-1)
    with pytest.raises(ValueError, match=r"must be >= 0, got 50 and -1\.0"):
        ProgressLog(every_n_seconds=-1.0)
