"""The rendering supervision of the shipped demo config on a tiny simtown: every training step's
loss is finite and no step is skipped (``QueryOccModule`` skips a non-finite step, logs
``train/nonfinite_steps`` and a "non-finite loss at step N" warning, and the run still exits 0,
so an exit status alone proves nothing).

* ``queryocc-cli fit --config configs/demo.yaml --model.init_args.supervision_mode=rendering``
  for one training step, and the same in ``query+rendering`` mode, through the console script's
  ``cli_main`` in-process (no validation: it decodes the voxel grid as in query mode; the
  2-process run below validates).
* Two logged steps of ``rendering`` (CSV) through the installed console script itself (``slow``:
  the in-process runs above check the same terms).
* Two steps of 2-process DDP through the console script (``slow``: Lightning starts a second
  interpreter for rank 1).

Every run carries a :class:`ops_synthetic.TrainingRecord` callback (appended to the config's
callbacks): each step's returned loss (an exact 0 when the step was skipped) and whether
``train/nonfinite_steps`` was logged, per rank.
"""

from __future__ import annotations

import csv
import logging
import math
import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import torch
from ops_synthetic import TrainingRecord
from shipped_runs import CONFIGS, cli_in_process, demo_csv_args, demo_overrides, run_cli, tail

from queryocc_pl.cli.main import QueryOccCLI

HERE = Path(__file__).parent
NONFINITE_WARNING = "non-finite loss at step"
#: ``fit(args)`` of the ``in_process`` fixture
FitInProcess = Callable[[list[str]], tuple[QueryOccCLI, TrainingRecord]]


def _record_args(dirpath: Path | None = None) -> list[str]:
    """A :class:`TrainingRecord` after the config's callbacks (saving to ``dirpath``)."""
    args = ["--trainer.callbacks+=ops_synthetic.TrainingRecord"]
    return args if dirpath is None else [*args, f"--trainer.callbacks.dirpath={dirpath}"]


def _run_console_script(args: list[str]) -> subprocess.CompletedProcess[str]:
    """``queryocc-cli ARGS`` with this folder importable (``ops_synthetic``) in every rank,
    before the suite's own ``PYTHONPATH`` (its subprocess shape checks)."""
    pythonpath = os.pathsep.join([str(HERE), *filter(None, [os.environ.get("PYTHONPATH")])])
    return run_cli(args, env={"PYTHONPATH": pythonpath})


def _assert_finite_steps(losses: list[float], nonfinite_logged: list[bool], steps: int) -> None:
    """``steps`` training steps, each with a finite positive loss, none skipped."""
    assert len(losses) == steps, losses
    assert all(math.isfinite(x) and x > 0 for x in losses), losses
    assert not any(nonfinite_logged), nonfinite_logged


@pytest.fixture
def in_process(caplog: pytest.LogCaptureFixture) -> Iterator[FitInProcess]:
    """``fit(args)``: ``queryocc-cli fit ARGS`` in-process, asserting that no "non-finite loss"
    warning was logged; returns the CLI and its record. The process-wide deterministic mode
    (the demo config sets it) is restored for the tests that follow in this process."""
    deterministic = torch.are_deterministic_algorithms_enabled()
    warn_only = torch.is_deterministic_algorithms_warn_only_enabled()

    def fit(args: list[str]) -> tuple[QueryOccCLI, TrainingRecord]:
        with caplog.at_level(logging.WARNING, logger="queryocc_pl"):
            run, _ = cli_in_process(["fit", *args, *_record_args()])
        skipped = [r.getMessage() for r in caplog.records if NONFINITE_WARNING in r.getMessage()]
        assert not skipped, skipped
        (record,) = [c for c in run.trainer.callbacks if isinstance(c, TrainingRecord)]
        return run, record

    yield fit
    torch.use_deterministic_algorithms(deterministic, warn_only=warn_only)


@pytest.mark.parametrize("mode", ["rendering", "query+rendering"])
def test_one_step_of_the_demo_config(
    simtown_root: Path, tmp_path: Path, in_process: FitInProcess, mode: str
) -> None:
    run, record = in_process(
        [
            "--config",
            str(CONFIGS / "demo.yaml"),
            f"--model.init_args.supervision_mode={mode}",
            "--trainer.max_steps=1",
            "--trainer.limit_val_batches=0",  # the voxel evaluation is the query mode's
            "--trainer.num_sanity_val_steps=0",
            *demo_overrides(simtown_root, tmp_path),
        ]
    )
    assert run.trainer.state.finished  # the console script's exit 0
    assert run.trainer.global_step == 1
    _assert_finite_steps(record.losses, record.nonfinite_logged, steps=1)
    metrics = run.trainer.callback_metrics
    assert "train/nonfinite_steps" not in metrics
    terms = ["train/loss", "train/loss_render_depth", "train/loss_render_sem"]
    if mode == "query+rendering":
        terms.append("train/loss_occ")
    else:
        assert "train/loss_occ" not in metrics  # no query loss in this mode
    for key in terms:
        assert math.isfinite(float(metrics[key])), key


@pytest.mark.slow
def test_rendering_losses_are_logged(simtown_root: Path, tmp_path: Path) -> None:
    """Two logged steps of the rendering mode through the console script: its three terms, no
    query term, a finite loss logged at every step."""
    result = _run_console_script(
        [
            "fit",
            *demo_csv_args(simtown_root, tmp_path),
            "--model.init_args.supervision_mode=rendering",
            "--trainer.max_steps=2",
            "--trainer.log_every_n_steps=1",
            "--trainer.num_sanity_val_steps=0",
            "--trainer.limit_val_batches=0",
            *_record_args(tmp_path / "record"),
        ]
    )
    assert result.returncode == 0, tail(result)
    assert NONFINITE_WARNING not in result.stderr, tail(result)
    record = torch.load(tmp_path / "record" / "training_rank0.pt", weights_only=True)
    _assert_finite_steps(record["losses"], record["nonfinite_logged"], steps=2)
    (metrics,) = tmp_path.rglob("metrics.csv")
    reader = csv.DictReader(metrics.open())
    rows = list(reader)
    columns = set(reader.fieldnames or ())
    assert {"train/loss_render_depth", "train/loss_render_sem", "train/loss_depth"} <= columns
    assert "train/loss_occ" not in columns  # no query loss in this mode
    assert "train/nonfinite_steps" not in columns
    logged = [row for row in rows if row["train/loss"]]
    assert [int(row["step"]) for row in logged] == [0, 1]  # a loss logged at every step
    for row in logged:
        for key in ("train/loss", "train/loss_render_depth", "train/loss_render_sem"):
            assert math.isfinite(float(row[key])), (key, row)


@pytest.mark.slow
def test_rendering_under_two_process_ddp(simtown_root: Path, tmp_path: Path) -> None:
    """The paper's recipe runs DDP without ``find_unused_parameters``: in rendering mode the
    decoder's semantic head answers no query, and it must still take part in every reduction
    (an unused parameter would make the second step fail on every rank)."""
    result = _run_console_script(
        [
            "fit",
            "--config",
            str(CONFIGS / "demo.yaml"),
            "--model.init_args.supervision_mode=rendering",
            "--trainer.fast_dev_run=2",
            "--trainer.strategy=ddp",
            "--trainer.devices=2",
            *demo_overrides(simtown_root, tmp_path),
            *_record_args(tmp_path / "record"),
        ]
    )
    assert result.returncode == 0, tail(result)
    assert "max_steps=2` reached" in result.stderr + result.stdout
    assert NONFINITE_WARNING not in result.stderr, tail(result)
    for rank in (0, 1):
        record = torch.load(tmp_path / "record" / f"training_rank{rank}.pt", weights_only=True)
        _assert_finite_steps(record["losses"], record["nonfinite_logged"], steps=2)
